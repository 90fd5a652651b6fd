//! The runtime's error type.

/// What the runtime can fail at. Port errors name the service they concern.
#[derive(Debug, thiserror::Error)]
pub enum RtError {
    /// A service, port or node could not be set up.
    #[error("service `{service}`: cannot {action}: {reason}{hint}")]
    Port {
        /// Full service name (or node name for node errors).
        service: String,
        /// What was being done ("open as publish-subscribe of dpdl::v1::JointState", ...).
        action: String,
        /// iceoryx2's reason.
        reason: String,
        /// Extra advice for common causes (may be empty).
        hint: &'static str,
    },
    /// Sending or receiving failed at run time.
    #[error("service `{service}`: {action} failed: {reason}")]
    Io {
        /// Full service name.
        service: String,
        /// "send", "receive", "notify", ...
        action: &'static str,
        /// iceoryx2's reason.
        reason: String,
    },
    /// An image did not match its own header.
    #[error("service `{service}`: bad image: {reason}")]
    BadImage {
        /// Full service name.
        service: String,
        /// What was inconsistent.
        reason: String,
    },
    /// A rate that is not a positive, finite number of Hz.
    #[error("invalid rate {0} Hz: expected a positive, finite number")]
    InvalidRate(f64),
    /// Real-time scheduling was asked for and refused.
    #[error("cannot use SCHED_FIFO priority {priority}: {reason}")]
    Scheduling {
        /// The priority asked for.
        priority: u8,
        /// The OS's answer.
        reason: String,
    },
}

impl RtError {
    pub(crate) fn port(service: &str, action: impl Into<String>, e: impl core::fmt::Debug) -> Self {
        let reason = format!("{e:?}");
        let hint = if reason.contains("IncompatibleTypes") {
            " (another process uses this service with a different payload type, user header \
             or layout: both sides must use the same shm-types version)"
        } else if reason.contains("DoesNotExist") {
            " (no process has created it yet)"
        } else {
            ""
        };
        RtError::Port {
            service: service.to_string(),
            action: action.into(),
            reason,
            hint,
        }
    }

    pub(crate) fn io(service: &str, action: &'static str, e: impl core::fmt::Debug) -> Self {
        RtError::Io {
            service: service.to_string(),
            action,
            reason: format!("{e:?}"),
        }
    }
}
