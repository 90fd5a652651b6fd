//! The stream watchdog: motion acts only on fresh inputs. When the operator, the
//! predicates it follows or the joint state is older than its limit, the arm holds.

/// An input stream motion depends on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// The arbiter's `OperatorCommand`.
    Operator,
    /// The `PredicateState` perception publishes.
    Predicates,
    /// The sim's `JointState`.
    JointState,
}

impl std::fmt::Display for Stream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Stream::Operator => "operator",
            Stream::Predicates => "predicates",
            Stream::JointState => "joint state",
        })
    }
}

/// Age limits per stream, and when each was last received (ns, one clock).
#[derive(Debug, Clone)]
pub struct Watchdog {
    limits_ns: [u64; 3],
    last_ns: [Option<u64>; 3],
}

impl Watchdog {
    /// Limits in seconds for the operator, predicate and joint-state streams.
    pub fn new(operator_s: f64, predicates_s: f64, joint_state_s: f64) -> Self {
        let ns = |s: f64| (s * 1e9) as u64;
        Self {
            limits_ns: [ns(operator_s), ns(predicates_s), ns(joint_state_s)],
            last_ns: [None; 3],
        }
    }

    fn index(s: Stream) -> usize {
        match s {
            Stream::Operator => 0,
            Stream::Predicates => 1,
            Stream::JointState => 2,
        }
    }

    /// Watches the joint state alone: motion running with no arbiter (and no perception)
    /// has no operator or predicate stream to wait for.
    pub fn joint_state_only(mut self) -> Self {
        for s in [Stream::Operator, Stream::Predicates] {
            self.limits_ns[Self::index(s)] = u64::MAX;
            self.last_ns[Self::index(s)] = Some(0);
        }
        self
    }

    /// `stream` was received at `now_ns`.
    pub fn fed(&mut self, stream: Stream, now_ns: u64) {
        self.last_ns[Self::index(stream)] = Some(now_ns);
    }

    /// The first stream that is missing or older than its limit at `now_ns`, with its age
    /// (None: never received).
    pub fn stale(&self, now_ns: u64) -> Option<(Stream, Option<u64>)> {
        [Stream::Operator, Stream::Predicates, Stream::JointState]
            .into_iter()
            .find_map(|s| {
                let i = Self::index(s);
                match self.last_ns[i] {
                    None => Some((s, None)),
                    Some(t) => {
                        let age = now_ns.saturating_sub(t);
                        (age > self.limits_ns[i]).then_some((s, Some(age)))
                    }
                }
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_stream_goes_stale_on_its_own_limit() {
        let mut w = Watchdog::new(0.5, 0.3, 0.1);
        assert_eq!(w.stale(0), Some((Stream::Operator, None)));
        for s in [Stream::Operator, Stream::Predicates, Stream::JointState] {
            w.fed(s, 1_000_000_000);
        }
        assert_eq!(w.stale(1_050_000_000), None);
        assert_eq!(
            w.stale(1_150_000_000),
            Some((Stream::JointState, Some(150_000_000)))
        );
        w.fed(Stream::JointState, 1_350_000_000);
        assert_eq!(
            w.stale(1_400_000_000),
            Some((Stream::Predicates, Some(400_000_000)))
        );
        w.fed(Stream::Predicates, 1_400_000_000);
        assert_eq!(w.stale(1_400_000_000), None);
        assert_eq!(w.stale(1_600_000_001).map(|s| s.0), Some(Stream::Operator));
    }

    #[test]
    fn without_an_arbiter_only_the_joint_state_is_watched() {
        let mut w = Watchdog::new(0.5, 0.3, 0.1).joint_state_only();
        assert_eq!(w.stale(5), Some((Stream::JointState, None)));
        w.fed(Stream::JointState, 1_000_000_000);
        assert_eq!(
            w.stale(1_050_000_000),
            None,
            "no operator or predicates needed"
        );
        assert_eq!(
            w.stale(1_200_000_000).map(|s| s.0),
            Some(Stream::JointState)
        );
    }
}
