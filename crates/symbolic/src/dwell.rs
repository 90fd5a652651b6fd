//! Demonstration pacing: a change of decision is held back for a random time.
//!
//! An expert that switches operators the moment the next one may enter leaves almost no
//! frames of the arm at rest at an operator's end state, so a perception model trained on
//! its demonstrations has never seen a still arm there (it then reads `arm-moving` on a
//! resting arm and the closed loop stalls). When collecting, the arbiter keeps publishing
//! its previous decision for a uniform random 0..`max` of sim time after the choice
//! changes; the arm finishes its trajectory and rests. Not for evaluation runs.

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
}
