//! Real-time scheduling for the reaction path's processes.

/// Moves the calling process (every thread created after this, too) to SCHED_FIFO at
/// `priority` (1-99). Fails without root, CAP_SYS_NICE or a high enough rtprio limit.
pub fn set_fifo_priority(priority: u8) -> Result<(), crate::RtError> {
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: a valid sched_param; pid 0 is this process.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(crate::RtError::Scheduling {
            priority,
            reason: std::io::Error::last_os_error().to_string(),
        })
    }
}

/// Whether SCHED_FIFO at `priority` is permitted here, tried on a short-lived thread so
/// that the caller's own scheduling is untouched.
pub fn fifo_permitted(priority: u8) -> Result<(), crate::RtError> {
    std::thread::spawn(move || {
        let param = libc::sched_param {
            sched_priority: i32::from(priority),
        };
        // SAFETY: a valid sched_param; pthread_self is this (throwaway) thread.
        let rc =
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
        if rc == 0 {
            Ok(())
        } else {
            Err(crate::RtError::Scheduling {
                priority,
                reason: std::io::Error::from_raw_os_error(rc).to_string(),
            })
        }
    })
    .join()
    .unwrap_or_else(|_| {
        Err(crate::RtError::Scheduling {
            priority,
            reason: "the probe thread panicked".into(),
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_probe_answers_without_changing_the_caller() {
        // Permitted or not depends on the machine; either way the caller stays normal.
        let _ = fifo_permitted(10);
        // SAFETY: querying our own policy.
        assert_eq!(unsafe { libc::sched_getscheduler(0) }, libc::SCHED_OTHER);
    }
}
