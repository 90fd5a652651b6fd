//! Clocks: the one the pipeline's timestamps use (CLOCK_MONOTONIC) and a simulated one, so a
//! process runs the same loop code in realtime and in lockstep mode.

use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

/// Nanoseconds of CLOCK_MONOTONIC: the time base of every `_ns` field on the wire. It is
/// shared by all processes of a host, so a time stamped in one process can be subtracted
/// from a time read in another.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Asks the kernel to wake this thread's timed sleeps on time: by default Linux may
/// delay a normal thread's timer by up to 50 us ("timer slack") to batch wake-ups, which
/// shows up directly as loop jitter. Call it on each thread that runs a fixed-rate loop.
pub fn minimize_timer_slack() {
    // SAFETY: PR_SET_TIMERSLACK takes a plain integer and affects only this thread.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
}

/// How a [`Clock::sleep_until`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// The deadline has passed.
    Reached,
    /// Woken early (a signal, or a simulated clock that did not advance in time): the
    /// caller should check for shutdown and wait again.
    Early,
}

/// A source of time that loops can wait on.
pub trait Clock {
    /// Current time, ns.
    fn now_ns(&self) -> u64;
    /// Blocks until `now_ns() >= deadline_ns`, or returns [`Wake::Early`].
    fn sleep_until(&self, deadline_ns: u64) -> Wake;
}

/// CLOCK_MONOTONIC with absolute-deadline sleeps (`clock_nanosleep(TIMER_ABSTIME)`), so
/// loops do not drift by the time their own work takes.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }

    fn sleep_until(&self, deadline_ns: u64) -> Wake {
        let ts = libc::timespec {
            tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc == 0 { Wake::Reached } else { Wake::Early }
    }
}

/// Simulated time, advanced by whoever owns it (in lockstep mode: the time stamped on the
/// sim's messages). Clones share the same time.
#[derive(Debug, Clone)]
pub struct SimClock {
    shared: Arc<(Mutex<u64>, Condvar)>,
    /// Longest wall-clock wait before `sleep_until` returns [`Wake::Early`], so a loop on a
    /// stalled simulation still gets to check for shutdown.
    poll_wall: Duration,
}

impl SimClock {
    /// A simulated clock at `start_ns`.
    pub fn new(start_ns: u64) -> Self {
        Self {
            shared: Arc::new((Mutex::new(start_ns), Condvar::new())),
            poll_wall: Duration::from_millis(100),
        }
    }

    /// Moves time forward to `t_ns` (never backwards) and wakes sleepers.
    pub fn advance_to(&self, t_ns: u64) {
        let (lock, cv) = &*self.shared;
        let mut now = lock.lock().unwrap_or_else(|p| p.into_inner());
        if t_ns > *now {
            *now = t_ns;
            cv.notify_all();
        }
    }
}

impl Clock for SimClock {
    fn now_ns(&self) -> u64 {
        *self.shared.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn sleep_until(&self, deadline_ns: u64) -> Wake {
        let (lock, cv) = &*self.shared;
        let now = lock.lock().unwrap_or_else(|p| p.into_inner());
        let (now, _) = cv
            .wait_timeout_while(now, self.poll_wall, |now| *now < deadline_ns)
            .unwrap_or_else(|p| p.into_inner());
        if *now >= deadline_ns {
            Wake::Reached
        } else {
            Wake::Early
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_moves_forward_and_sleeps_to_absolute_deadlines() {
        let c = MonotonicClock;
        let t0 = c.now_ns();
        assert_eq!(c.sleep_until(t0 + 1_000_000), Wake::Reached);
        assert!(c.now_ns() >= t0 + 1_000_000);
        // A deadline in the past returns at once.
        assert_eq!(c.sleep_until(t0), Wake::Reached);
    }

    #[test]
    fn sim_clock_wakes_sleepers_when_advanced() {
        let clock = SimClock::new(0);
        let sleeper = clock.clone();
        let handle = std::thread::spawn(move || sleeper.sleep_until(5_000));
        clock.advance_to(2_000);
        clock.advance_to(5_000);
        assert_eq!(handle.join().unwrap(), Wake::Reached);
        clock.advance_to(1_000);
        assert_eq!(clock.now_ns(), 5_000, "time never goes backwards");
    }

    #[test]
    fn sim_clock_returns_early_when_time_stalls() {
        let clock = SimClock {
            poll_wall: Duration::from_millis(1),
            ..SimClock::new(0)
        };
        assert_eq!(clock.sleep_until(10), Wake::Early);
    }
}
