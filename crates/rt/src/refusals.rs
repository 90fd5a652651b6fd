//! Counting what a process refuses from the wire, logged at a falling rate.
//!
//! Any process may be replaced by a user's own, so every input is untrusted: a message that
//! cannot be taken is dropped whole, counted, and reported on the 1st, 2nd, 4th, 8th, ...
//! refusal, so a peer sending garbage at 1 kHz costs a few log lines, not one per message.

use std::fmt::Display;

/// Refusals of one kind of input (e.g. "a joint command") by one process.
#[derive(Debug, Clone)]
pub struct Refusals {
    process: &'static str,
    what: &'static str,
    count: u64,
}

impl Refusals {
    /// Refusals of `what` (with its article: "an operator command") by `process` (the log line's prefix, e.g. `dpdl-sim`).
    pub fn new(process: &'static str, what: &'static str) -> Self {
        Refusals {
            process,
            what,
            count: 0,
        }
    }

    /// Counts one refusal; returns the line to log when this one is logged (the count is a
    /// power of two), else `None`.
    pub fn refuse(&mut self, why: impl Display) -> Option<String> {
        self.count += 1;
        self.count.is_power_of_two().then(|| {
            format!(
                "{}: refusing {}: {why}; {} refused so far",
                self.process, self.what, self.count
            )
        })
    }

    /// [`Refusals::refuse`], printing the line on stderr (the process's log).
    pub fn log(&mut self, why: impl Display) {
        if let Some(line) = self.refuse(why) {
            eprintln!("{line}");
        }
    }

    /// How many were refused.
    pub fn count(&self) -> u64 {
        self.count
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thousand_refusals_are_logged_ten_times() {
        let mut r = Refusals::new("dpdl-test", "a joint command");
        let logged: Vec<String> = (0..1000).filter_map(|i| r.refuse(i)).collect();
        assert_eq!(r.count(), 1000);
        assert_eq!(logged.len(), 10, "1, 2, 4, ..., 512");
        assert_eq!(
            logged[0],
            "dpdl-test: refusing a joint command: 0; 1 refused so far"
        );
        assert!(logged[9].ends_with("512 refused so far"), "{}", logged[9]);
    }
}
