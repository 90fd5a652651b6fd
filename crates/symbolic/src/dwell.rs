//! Demonstration pacing: a change of decision is held back for a random time.
//!
//! An expert that switches operators the moment the next one may enter leaves almost no
//! frames of the arm at rest at an operator's end state, so a perception model trained on
//! its demonstrations has never seen a still arm there (it then reads `arm-moving` on a
//! resting arm and the closed loop stalls). When collecting, the arbiter keeps publishing
//! its previous decision for a uniform random 0..`max` of sim time after the choice
//! changes; the arm finishes its trajectory and rests. Not for evaluation runs.
//!
//! [`Confirm`] is the run-time sibling: a change of decision passes once the new choice
//! has been made on every frame for a fixed time, so that a predicate flickering for a
//! frame or two (a learned perception's noise) cannot switch operators back and forth.
//! Some choices may pass it at once ([`Confirm::passing_at_once`]): the arbiter's "goal
//! reached", which a learned perception may see only now and then once the object is shut
//! away in the drawer, and which ends the episode only where the world agrees.

/// What to publish at sim time `now_ns` when the arbiter chose `(key, value)`: the choice,
/// or the one held while a change is held back ([`Dwell`], [`Confirm`]).
pub trait Pace<K, V> {
    /// What to publish now.
    fn pace(&mut self, key: K, value: V, now_ns: u64) -> (K, V);
}

impl<K: Copy + PartialEq, V: Copy> Pace<K, V> for Dwell<K, V> {
    fn pace(&mut self, key: K, value: V, now_ns: u64) -> (K, V) {
        Dwell::pace(self, key, value, now_ns)
    }
}

impl<K: Copy + PartialEq, V: Copy> Pace<K, V> for Confirm<K, V> {
    fn pace(&mut self, key: K, value: V, now_ns: u64) -> (K, V) {
        Confirm::pace(self, key, value, now_ns)
    }
}

/// Holds each change of a keyed value for a seeded random dwell of sim time.
#[derive(Debug, Clone)]
pub struct Dwell<K, V> {
    max_ns: u64,
    rng: u64,
    held: Option<(K, V)>,
    until_ns: Option<u64>,
}

impl<K: Copy + PartialEq, V: Copy> Dwell<K, V> {
    /// Dwells of up to `max_s` seconds (clamped to 0..=60), drawn from `seed`; the first
    /// choice passes at once.
    pub fn new(max_s: f64, seed: u64) -> Self {
        let max_s = if max_s.is_finite() {
            max_s.clamp(0.0, 60.0)
        } else {
            0.0
        };
        Self {
            max_ns: (max_s * 1e9) as u64,
            rng: seed ^ 0x0d3e_11a7_5eed_0001,
            held: None,
            until_ns: None,
        }
    }

    /// Like [`Dwell::new`], but starting from `(key, value)` (e.g. "no decision yet"), so
    /// that the first choice waits its dwell too: the episode's first frames show the arm
    /// at rest in its start pose.
    pub fn starting_with(max_s: f64, seed: u64, key: K, value: V) -> Self {
        Self {
            held: Some((key, value)),
            ..Self::new(max_s, seed)
        }
    }

    /// What to publish at sim time `now_ns` when the arbiter chose `(key, value)`: the
    /// first choice at once; a changed key only once its dwell has passed (the value held
    /// until then); a choice that returns to the held key cancels the pending dwell.
    pub fn pace(&mut self, key: K, value: V, now_ns: u64) -> (K, V) {
        let Some((held_key, held_value)) = self.held else {
            self.held = Some((key, value));
            return (key, value);
        };
        if held_key == key {
            self.until_ns = None;
            self.held = Some((key, value));
            return (key, value);
        }
        let until = match self.until_ns {
            Some(u) => u,
            None => {
                let u = now_ns.saturating_add(self.next_below(self.max_ns));
                self.until_ns = Some(u);
                u
            }
        };
        if now_ns >= until {
            self.until_ns = None;
            self.held = Some((key, value));
            (key, value)
        } else {
            (held_key, held_value)
        }
    }

    /// Whether a change is being held back now.
    pub fn holding(&self) -> bool {
        self.until_ns.is_some()
    }

    /// splitmix64, reduced to 0..=bound.
    fn next_below(&mut self, bound: u64) -> u64 {
        self.rng = self.rng.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.rng;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        if bound == 0 { 0 } else { z % (bound + 1) }
    }
}

/// Holds each change of a keyed value until the same new key has been chosen for
/// `confirm` of sim time without a break (a debounce).
#[derive(Debug, Clone)]
pub struct Confirm<K, V> {
    confirm_ns: u64,
    held: Option<(K, V)>,
    /// The new key being confirmed, and since when it has been chosen.
    pending: Option<(K, u64)>,
    /// Keys that pass without confirmation.
    at_once: Option<fn(&K) -> bool>,
}

impl<K: Copy + PartialEq, V: Copy> Confirm<K, V> {
    /// Changes confirmed over `confirm_s` seconds (0, negative or NaN: every change at
    /// once); the first choice passes at once.
    pub fn new(confirm_s: f64) -> Self {
        let s = if confirm_s.is_finite() {
            confirm_s.clamp(0.0, 60.0)
        } else {
            0.0
        };
        Self {
            confirm_ns: (s * 1e9) as u64,
            held: None,
            pending: None,
            at_once: None,
        }
    }

    /// The same, but a change to a key for which `at_once` holds passes without waiting
    /// (a change away from it is confirmed as any other).
    pub fn passing_at_once(self, at_once: fn(&K) -> bool) -> Self {
        Self {
            at_once: Some(at_once),
            ..self
        }
    }

    /// What to publish at sim time `now_ns` when the arbiter chose `(key, value)`.
    pub fn pace(&mut self, key: K, value: V, now_ns: u64) -> (K, V) {
        let Some((held_key, held_value)) = self.held else {
            self.held = Some((key, value));
            return (key, value);
        };
        if held_key == key || self.at_once.is_some_and(|f| f(&key)) {
            self.pending = None;
            self.held = Some((key, value));
            return (key, value);
        }
        let since = match self.pending {
            Some((k, since)) if k == key => since,
            // A new candidate (or another one than the one being confirmed) starts over.
            _ => {
                self.pending = Some((key, now_ns));
                now_ns
            }
        };
        if now_ns.saturating_sub(since) >= self.confirm_ns {
            self.pending = None;
            self.held = Some((key, value));
            (key, value)
        } else {
            (held_key, held_value)
        }
    }

    /// Whether a change is being confirmed now.
    pub fn holding(&self) -> bool {
        self.pending.is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_change_waits_for_its_dwell_then_passes() {
        let mut d = Dwell::new(1.0, 7);
        assert_eq!(d.pace(1, 'a', 0), (1, 'a'));
        // The change to 2 is held for some time in 0..=1 s, then passes and stays.
        let mut passed_at = None;
        for t in (0..=1100).step_by(10) {
            let (k, _) = d.pace(2, 'b', 10 * MS + t * MS);
            if k == 2 && passed_at.is_none() {
                passed_at = Some(t);
            }
            if passed_at.is_some() {
                assert_eq!(k, 2, "once passed, the new choice stays");
            } else {
                assert_eq!(k, 1);
                assert!(d.holding());
            }
        }
        assert!(passed_at.is_some_and(|t| t <= 1000), "{passed_at:?}");
    }

    #[test]
    fn a_dwell_from_the_start_holds_the_first_choice_too() {
        let mut d = Dwell::starting_with(1.0, 5, 0, 'i');
        assert_eq!(d.pace(1, 'a', 0), (0, 'i'));
        let mut t = 0;
        while d.pace(1, 'a', t).0 != 1 {
            t += MS;
        }
        assert!(t > 0 && t <= 1000 * MS, "{t}");
    }

    #[test]
    fn returning_to_the_held_choice_cancels_the_dwell() {
        let mut d = Dwell::new(1.0, 3);
        d.pace(1, (), 0);
        d.pace(2, (), 0);
        assert_eq!(d.pace(1, (), 1).0, 1);
        assert!(!d.holding());
    }

    #[test]
    fn zero_dwell_passes_every_change_at_once() {
        let mut d = Dwell::new(0.0, 1);
        d.pace(1, (), 0);
        assert_eq!(d.pace(2, (), 5).0, 2);
        assert_eq!(d.pace(3, (), 5).0, 3);
        let mut nan = Dwell::new(f64::NAN, 1);
        nan.pace(1, (), 0);
        assert_eq!(nan.pace(2, (), 0).0, 2);
    }

    #[test]
    fn dwells_differ_between_changes_and_repeat_with_the_seed() {
        let waits = |seed| {
            let mut d = Dwell::new(1.0, seed);
            d.pace(0u32, (), 0);
            let mut out = Vec::new();
            let mut t = 0u64;
            for k in 1..6u32 {
                let start = t;
                while d.pace(k, (), t).0 != k {
                    t += MS;
                }
                out.push(t - start);
            }
            out
        };
        let a = waits(11);
        assert_eq!(a, waits(11));
        assert_ne!(a, waits(12));
        assert!(a.windows(2).any(|w| w[0] != w[1]), "{a:?}");
    }

    #[test]
    fn a_change_passes_once_chosen_for_the_confirm_time_without_a_break() {
        let mut c = Confirm::new(0.3);
        assert_eq!(c.pace(1, 'a', 0), (1, 'a'), "the first choice at once");
        assert_eq!(c.pace(2, 'b', 100 * MS), (1, 'a'));
        assert!(c.holding());
        assert_eq!(c.pace(2, 'b', 399 * MS), (1, 'a'));
        assert_eq!(c.pace(2, 'b', 400 * MS), (2, 'b'));
        assert!(!c.holding());
        assert_eq!(
            c.pace(2, 'c', 401 * MS),
            (2, 'c'),
            "the held key's value follows"
        );
    }

    #[test]
    fn a_flicker_shorter_than_the_confirm_time_changes_nothing() {
        let mut c = Confirm::new(0.3);
        c.pace(1, (), 0);
        // 2 for 0.2 s, back to 1: cancelled; 2 again starts over.
        assert_eq!(c.pace(2, (), 100 * MS).0, 1);
        assert_eq!(c.pace(1, (), 300 * MS).0, 1);
        assert!(!c.holding());
        assert_eq!(c.pace(2, (), 350 * MS).0, 1);
        assert_eq!(c.pace(2, (), 600 * MS).0, 1);
        // A third choice restarts the confirmation too.
        assert_eq!(c.pace(3, (), 640 * MS).0, 1);
        assert_eq!(c.pace(3, (), 900 * MS).0, 1);
        assert_eq!(c.pace(3, (), 940 * MS).0, 3);
    }

    #[test]
    fn a_key_passing_at_once_is_not_held_but_leaving_it_is() {
        let mut c = Confirm::new(0.3).passing_at_once(|k: &u32| *k == 9);
        c.pace(1, (), 0);
        assert_eq!(c.pace(2, (), 100 * MS).0, 1, "others wait");
        assert_eq!(c.pace(9, (), 150 * MS).0, 9, "9 passes at once");
        assert!(!c.holding(), "and cancels the pending change");
        assert_eq!(c.pace(1, (), 200 * MS).0, 9, "leaving 9 is confirmed");
        assert_eq!(c.pace(1, (), 500 * MS).0, 1);
    }

    #[test]
    fn zero_confirm_passes_every_change_at_once() {
        for s in [0.0, -1.0, f64::NAN] {
            let mut c = Confirm::new(s);
            c.pace(1, (), 0);
            assert_eq!(c.pace(2, (), 0).0, 2);
            assert_eq!(c.pace(3, (), 0).0, 3);
        }
    }
}
