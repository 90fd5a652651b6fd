//! Ends an episode that makes no progress, with a reason that names what it was doing,
//! instead of letting it run to the sim-time limit: the same few operators chosen in turn
//! over and over, or one operator running far longer than any of the kitchen's take.

/// Times a cycle of operators must repeat to count as no progress...
pub const CYCLE_REPEATS: usize = 5;
/// ...over at least this much sim time, s (a perception that flickers for a few seconds
/// may still settle and finish the task).
pub const CYCLE_MIN_S: f64 = 15.0;
/// Longest cycle looked for, operators.
pub const MAX_PERIOD: usize = 3;
/// Sim time one operator may run before the episode counts as stuck, s (the expert's
/// longest operator takes a few seconds; a whole put-away takes about 15).
pub const STUCK_S: f64 = 60.0;

/// What the supervisor records when the arbiter has no plan (no operator applies to what
/// perception sees, e.g. an object knocked off the counter).
pub const NO_PLAN: &str = "no plan";

/// The operators chosen so far (name, sim time when chosen; [`NO_PLAN`] when none).
#[derive(Debug, Default)]
pub struct Stall {
    chosen: Vec<(String, f64)>,
}

impl Stall {
    /// The arbiter chose `name` at `sim_s`.
    pub fn chosen(&mut self, name: &str, sim_s: f64) {
        self.chosen.push((name.to_string(), sim_s));
    }

    /// Why the episode is making no progress at `sim_s`, if it is not.
    pub fn check(&self, sim_s: f64) -> Option<String> {
        let n = self.chosen.len();
        for period in 2..=MAX_PERIOD {
            // How far back the choices repeat with this period: the whole stretch counts,
            // not just its last few turns (a fast cycle repeats 5 times well within 15 s).
            let mut start = n;
            while start > period && self.chosen[start - 1 - period].0 == self.chosen[start - 1].0 {
                start -= 1;
            }
            let start = start.saturating_sub(period);
            if n - start < period * CYCLE_REPEATS {
                continue;
            }
            let since = self.chosen[start].1;
            if sim_s - since >= CYCLE_MIN_S {
                let cycle: Vec<&str> = self.chosen[n - period..]
                    .iter()
                    .map(|(s, _)| s.as_str())
                    .collect();
                return Some(format!(
                    "no progress: {} chosen in turn {} times since {since:.2} s",
                    cycle.join(" -> "),
                    (n - start) / period,
                ));
            }
        }
        let (name, since) = self.chosen.last()?;
        (sim_s - since > STUCK_S).then(|| {
            let lasted = sim_s - since;
            if name == NO_PLAN {
                format!("no progress: no plan for {lasted:.0} s of sim time (since {since:.2} s)")
            } else {
                format!(
                    "no progress: {name} has run for {lasted:.0} s of sim time (since {since:.2} s)"
                )
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_repeated_cycle_ends_the_episode_naming_it() {
        let mut s = Stall::default();
        for name in ["(approach-drawer)", "(cage-handle)", "(grasp-handle)"] {
            s.chosen(name, 1.0);
        }
        assert_eq!(s.check(2.0), None);
        for k in 0..CYCLE_REPEATS {
            assert_eq!(s.check(3.0 + k as f64), None, "after {k} repeats");
            s.chosen("(cage-obj sugar_box)", 3.0 + k as f64);
            s.chosen("(approach-obj sugar_box)", 3.5 + k as f64);
        }
        // Repeated, but only for a few seconds so far: it may still settle.
        assert_eq!(s.check(9.0), None);
        let why = s.check(3.0 + CYCLE_MIN_S).expect("a cycle");
        assert!(
            why.contains("(cage-obj sugar_box) -> (approach-obj sugar_box)"),
            "{why}"
        );
        assert!(why.contains("since 3.00 s"), "{why}");
    }

    #[test]
    fn a_fast_cycle_is_caught_once_it_has_lasted_long_enough() {
        // Approach, cage, grasp every 2.2 s (pick-sugar seed 300001, a box the fingers could
        // not hold): the last 15 choices span only 11 s, the stretch of them much longer.
        let mut s = Stall::default();
        s.chosen("(approach-drawer)", 0.0);
        let mut t = 4.0;
        let mut why = None;
        while t < 60.0 && why.is_none() {
            for name in ["(approach-obj a)", "(cage-obj a)", "(grasp-obj a)"] {
                s.chosen(name, t);
                t += 2.2 / 3.0;
                why = why.or(s.check(t));
            }
        }
        let why = why.expect("a cycle");
        assert!(t < 4.0 + CYCLE_MIN_S + 2.5, "caught at {t:.1} s");
        assert!(why.contains("since 4.00 s"), "{why}");
        for name in ["(approach-obj a)", "(cage-obj a)", "(grasp-obj a)"] {
            assert!(why.contains(name), "{why}");
        }
    }

    #[test]
    fn a_disturbance_that_sends_it_back_a_few_times_is_progress() {
        // The reactive pick: approach, cage, (teleport) approach, cage, grasp, lift.
        let mut s = Stall::default();
        for (k, name) in ["a", "c", "a", "c", "a", "c", "g", "l"].iter().enumerate() {
            s.chosen(name, k as f64);
            assert_eq!(s.check(k as f64), None);
        }
    }

    #[test]
    fn one_operator_far_past_any_expected_length_is_stuck() {
        let mut s = Stall::default();
        s.chosen("(lower-obj-into-drawer sugar_box)", 10.0);
        assert_eq!(s.check(10.0 + STUCK_S - 1.0), None);
        let why = s.check(10.0 + STUCK_S + 1.0).expect("stuck");
        assert!(
            why.contains("(lower-obj-into-drawer sugar_box) has run"),
            "{why}"
        );
        // No operator chosen yet (the arbiter finds no plan): nothing to say here.
        assert_eq!(Stall::default().check(1000.0), None);
        // No plan left after an operator: said so, not blamed on that operator.
        s.chosen(NO_PLAN, 80.0);
        let why = s.check(80.0 + STUCK_S + 1.0).expect("stuck");
        assert!(why.starts_with("no progress: no plan for 61 s"), "{why}");
    }
}
