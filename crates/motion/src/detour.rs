//! Demonstrations that miss and correct (DART, Laskey et al. 2017): a policy wrapper that
//! sends the arm first to a random stop short of and beside an operator's end, then to the
//! end itself.
//!
//! A learned low level trained on the expert's clean demonstrations has only seen arms on
//! the expert's own paths; in closed loop its small errors put the arm where no
//! demonstration went, and what it answers there is untrained. With [`Detours`] the
//! collected demonstrations visit such places on purpose: on a chosen share of the
//! approaches, the wrapped policy's plan gets one more waypoint before its last, 10 to 50 %
//! of the way short of it, each arm joint then offset by up to `amplitude_rad` (uniform,
//! seeded). The operator still ends where the expert's plan does, so every frame of the
//! detour is labelled (by the joints reached at the operator's end) with where the arm
//! should have gone: the correction. Collection only; never for evaluation.

use crate::executor::OperatorKey;
use crate::policy::{Policy, PolicyInput};
use crate::trajectory::JointLimits;
use dpdl_kitchen::{PolicyError, Waypoint};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The operators whose ends are places to reach, where a learned arm misses. Not the
/// cages: a miss of a cage leaves the approach region the cage needs, the arbiter goes
/// back to the approach at once, and the cage's frames would be labelled with a point on
/// the way to the miss.
pub const DETOUR_OPERATORS: &[&str] =
    &["approach-obj", "approach-obj-in-drawer", "approach-drawer"];

/// What the executor's status says while the arm goes to a miss.
pub const DETOUR_WHAT: &str = "a detour (missing the end on purpose)";

/// How far short of the end a miss stops: a uniform share of the way there (from, to).
const SHORT_OF_END: (f64, f64) = (0.1, 0.5);

/// How far past the end a miss past it stops ([`Detours::with_past_share`]): a uniform
/// share of the way there, beyond it (from, to).
const PAST_END: (f64, f64) = (0.1, 0.4);

/// A detour stays this far inside each joint's limits (rad), so that it is never refused.
const LIMIT_MARGIN_RAD: f64 = 0.05;

/// Why detours cannot be made as asked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DetourError {
    /// The amplitude is not a finite angle within 0..=0.5 rad.
    #[error("detour amplitude {0} rad is not within 0..=0.5")]
    Amplitude(f64),
    /// The share is not a probability.
    #[error("detour share {0} is not within 0..=1")]
    Share(f64),
    /// The share past the end is not a probability.
    #[error("the share of detours past the end {0} is not within 0..=1")]
    PastShare(f64),
}

/// A policy whose plans, now and then, miss their end once before reaching it.
pub struct Detours<P> {
    inner: P,
    amplitude_rad: f64,
    share: f64,
    /// Of the detours, the share that stop past the end instead of short of it.
    past_share: f64,
    limits: JointLimits,
    rng: ChaCha8Rng,
}

impl<P: Policy> Detours<P> {
    /// Detours of up to `amplitude_rad` on each arm joint on `share` of the operators in
    /// [`DETOUR_OPERATORS`], drawn from `seed` (the scene's, for a collection that repeats).
    pub fn new(
        inner: P,
        amplitude_rad: f64,
        share: f64,
        limits: JointLimits,
        seed: u64,
    ) -> Result<Self, DetourError> {
        if !(amplitude_rad.is_finite() && (0.0..=0.5).contains(&amplitude_rad)) {
            return Err(DetourError::Amplitude(amplitude_rad));
        }
        if !(share.is_finite() && (0.0..=1.0).contains(&share)) {
            return Err(DetourError::Share(share));
        }
        Ok(Self {
            inner,
            amplitude_rad,
            share,
            past_share: 0.0,
            limits,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xde70_0a5e_ed00_0001),
        })
    }

    /// These detours with `share` of them stopping past the end (10 to 40 % of the way
    /// beyond it, then the same offsets) instead of short of it. Why: a learned arm that
    /// answers from where its own arm is going creeps on past an object it did not place
    /// (README, "Where the objects are"), and the demonstrations that stop short never
    /// show an arm past its end with the way back as its label. The way to a stop past
    /// the end may cross the approach region, which ends the operator there (its frames
    /// then labelled with where it entered the region, within the region's few cm).
    /// Measured (q1, README): a low level trained with them crept further, to the joint
    /// limits.
    pub fn with_past_share(self, share: f64) -> Result<Self, DetourError> {
        if !(share.is_finite() && (0.0..=1.0).contains(&share)) {
            return Err(DetourError::PastShare(share));
        }
        Ok(Self {
            past_share: share,
            ..self
        })
    }

    /// A stop short of `end` on the way from `from` (a uniform share of the way), each arm
    /// joint then offset by a uniform draw within the amplitude, kept inside the limits; the
    /// fingers as at the end. Short of the end by default, because a way to a point beyond
    /// the approach's end may cross the approach region, which ends the operator there (and
    /// because a learned arm comes to rest short of where it should go); past it on
    /// [`Detours::with_past_share`]'s share.
    fn miss(&mut self, from: &[f64; 9], end: &[f64; 9]) -> [f64; 9] {
        let mut q = *end;
        // Drawn only when asked for, so that detours without it repeat those of before.
        let past = self.past_share > 0.0 && self.rng.random_bool(self.past_share);
        let short = if past {
            -self.rng.random_range(PAST_END.0..=PAST_END.1)
        } else {
            self.rng.random_range(SHORT_OF_END.0..=SHORT_OF_END.1)
        };
        for (i, qi) in q.iter_mut().enumerate().take(7) {
            let offset =
                self.rng.random_range(-1.0..=1.0) * self.amplitude_rad - short * (end[i] - from[i]);
            let lower = self.limits.lower[i] + LIMIT_MARGIN_RAD;
            let upper = self.limits.upper[i] - LIMIT_MARGIN_RAD;
            // An end already within the margin of a limit bounds the miss itself.
            *qi = (*qi + offset).clamp(lower.min(*qi), upper.max(*qi));
        }
        q
    }
}

impl<P: Policy> Policy for Detours<P> {
    fn name(&self) -> &'static str {
        self.inner.name()
    }

    fn plan(
        &mut self,
        op: &OperatorKey,
        started: bool,
        input: &PolicyInput,
    ) -> Result<Option<Vec<Waypoint>>, PolicyError> {
        let planned = self.inner.plan(op, started, input)?;
        // Only a fresh plan detours: a re-plan (the target moved) goes straight there.
        let detour = started
            && DETOUR_OPERATORS.contains(&op.name.as_str())
            && self.rng.random_bool(self.share);
        Ok(planned.map(|mut wps| {
            if let (true, Some(last)) = (detour, wps.last()) {
                let from = match wps.len() {
                    1 => input.joints,
                    n => &wps[n - 2].joints,
                };
                let miss = Waypoint {
                    joints: self.miss(from, &last.joints),
                    what: DETOUR_WHAT,
                };
                wps.insert(wps.len() - 1, miss);
            }
            wps
        }))
    }

    fn retries_refused(&self) -> bool {
        self.inner.retries_refused()
    }

    fn retry(
        &mut self,
        op: &OperatorKey,
        attempt: u32,
        input: &PolicyInput,
    ) -> Result<Option<Vec<Waypoint>>, PolicyError> {
        self.inner.retry(op, attempt, input)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Always plans one waypoint, `END`.
    struct Fixed;
    const END: [f64; 9] = [0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.8, 0.04, 0.04];

    impl Policy for Fixed {
        fn name(&self) -> &'static str {
            "fixed"
        }
        fn plan(
            &mut self,
            _op: &OperatorKey,
            _started: bool,
            _input: &PolicyInput,
        ) -> Result<Option<Vec<Waypoint>>, PolicyError> {
            Ok(Some(vec![Waypoint {
                joints: END,
                what: "the end",
            }]))
        }
    }

    fn limits() -> JointLimits {
        JointLimits {
            lower: [-2.8, -1.7, -2.8, -3.0, -2.8, -0.0, -2.8, 0.0, 0.0],
            upper: [2.8, 1.7, 2.8, -0.07, 2.8, 3.7, 2.8, 0.04, 0.04],
            velocity: [1.0; 9],
            acceleration: [1.0; 9],
        }
    }

    fn op(name: &str) -> OperatorKey {
        OperatorKey {
            name: name.into(),
            args: vec![],
        }
    }

    fn plan(d: &mut Detours<Fixed>, name: &str, started: bool) -> Vec<Waypoint> {
        plan_from(d, name, started, END)
    }

    fn plan_from(
        d: &mut Detours<Fixed>,
        name: &str,
        started: bool,
        joints: [f64; 9],
    ) -> Vec<Waypoint> {
        let input = PolicyInput::learned(&joints, None);
        d.plan(&op(name), started, &input).unwrap().unwrap()
    }

    #[test]
    fn a_detour_misses_the_end_within_the_amplitude_then_reaches_it() {
        let mut d = Detours::new(Fixed, 0.2, 1.0, limits(), 7).unwrap();
        let mut largest = 0.0_f64;
        for _ in 0..50 {
            let wps = plan(&mut d, "approach-obj", true);
            assert_eq!(wps.len(), 2, "one detour, then the end");
            assert_eq!(wps[1].joints, END, "the end is the inner plan's");
            let miss = wps[0].joints;
            for i in 0..7 {
                let off = (miss[i] - END[i]).abs();
                assert!(off <= 0.2 + 1e-12, "joint {i} off by {off}");
                assert!(miss[i] >= limits().lower[i] && miss[i] <= limits().upper[i]);
                largest = largest.max(off);
            }
            assert_eq!(miss[7..], END[7..], "the fingers do not detour");
        }
        assert!(largest > 0.1, "the misses spread over the amplitude");
    }

    #[test]
    fn a_detour_stops_short_of_the_end_on_the_way_from_the_arm() {
        let mut from = END;
        from[0] = -1.0;
        let mut d = Detours::new(Fixed, 0.0, 1.0, limits(), 2).unwrap();
        let shares: Vec<f64> = (0..50)
            .map(|_| {
                let miss = plan_from(&mut d, "approach-drawer", true, from)[0].joints;
                assert_eq!(miss[1..7], END[1..7], "joints that do not move stay");
                (END[0] - miss[0]) / (END[0] - from[0])
            })
            .collect();
        for s in &shares {
            assert!(
                (0.1 - 1e-12..=0.5 + 1e-12).contains(s),
                "{s} of the way short"
            );
        }
        let spread =
            shares.iter().cloned().fold(0.0, f64::max) - shares.iter().cloned().fold(1.0, f64::min);
        assert!(spread > 0.2, "the stops spread: {spread}");
    }

    #[test]
    fn a_detour_past_the_end_stops_beyond_it_as_often_as_asked() {
        let mut from = END;
        from[0] = -1.0;
        let mut d = Detours::new(Fixed, 0.0, 1.0, limits(), 4)
            .unwrap()
            .with_past_share(0.5)
            .unwrap();
        let shares: Vec<f64> = (0..200)
            .map(|_| {
                let miss = plan_from(&mut d, "approach-obj", true, from)[0].joints;
                (END[0] - miss[0]) / (END[0] - from[0])
            })
            .collect();
        let past: Vec<f64> = shares.iter().copied().filter(|s| *s < 0.0).collect();
        for s in &shares {
            assert!(
                (-0.4 - 1e-12..=-0.1 + 1e-12).contains(s)
                    || (0.1 - 1e-12..=0.5 + 1e-12).contains(s),
                "{s} of the way short"
            );
        }
        assert!(
            (70..130).contains(&past.len()),
            "{} of 200 past at 0.5",
            past.len()
        );
        // Without it, the detours of before, draw for draw.
        let plain = |past: Option<f64>| {
            let d = Detours::new(Fixed, 0.2, 1.0, limits(), 9).unwrap();
            let mut d = match past {
                Some(p) => d.with_past_share(p).unwrap(),
                None => d,
            };
            plan_from(&mut d, "approach-obj", true, from)[0].joints
        };
        assert_eq!(plain(None), plain(Some(0.0)));
        assert_eq!(
            Detours::new(Fixed, 0.1, 1.0, limits(), 0)
                .unwrap()
                .with_past_share(-0.1)
                .err(),
            Some(DetourError::PastShare(-0.1))
        );
    }

    #[test]
    fn only_fresh_plans_of_reaching_operators_detour_and_as_often_as_asked() {
        let mut d = Detours::new(Fixed, 0.2, 1.0, limits(), 1).unwrap();
        assert_eq!(plan(&mut d, "approach-obj", false).len(), 1, "a re-plan");
        assert_eq!(plan(&mut d, "cage-obj", true).len(), 1, "not an approach");
        let mut d = Detours::new(Fixed, 0.2, 0.0, limits(), 1).unwrap();
        assert_eq!(plan(&mut d, "approach-obj", true).len(), 1, "share 0");
        let mut d = Detours::new(Fixed, 0.2, 0.5, limits(), 3).unwrap();
        let detoured = (0..400)
            .filter(|_| plan(&mut d, "approach-drawer", true).len() == 2)
            .count();
        assert!((150..250).contains(&detoured), "{detoured} of 400 at 0.5");
        // The same seed, the same detours.
        let a = Detours::new(Fixed, 0.2, 1.0, limits(), 9);
        let b = Detours::new(Fixed, 0.2, 1.0, limits(), 9);
        let (mut a, mut b) = (a.unwrap(), b.unwrap());
        assert_eq!(
            plan(&mut a, "approach-obj-in-drawer", true)[0].joints,
            plan(&mut b, "approach-obj-in-drawer", true)[0].joints
        );
    }

    #[test]
    fn a_detour_near_a_limit_stays_inside_it_and_bad_settings_are_refused() {
        let mut near = limits();
        near.upper[3] = END[3] + 0.01;
        let mut d = Detours::new(Fixed, 0.5, 1.0, near, 5).unwrap();
        for _ in 0..50 {
            let miss = plan(&mut d, "approach-obj", true)[0].joints;
            assert!(
                miss[3] <= near.upper[3],
                "{} past {}",
                miss[3],
                near.upper[3]
            );
        }
        assert!(matches!(
            Detours::new(Fixed, f64::NAN, 1.0, limits(), 0),
            Err(DetourError::Amplitude(_))
        ));
        assert!(matches!(
            Detours::new(Fixed, 0.6, 1.0, limits(), 0),
            Err(DetourError::Amplitude(_))
        ));
        assert_eq!(
            Detours::new(Fixed, 0.1, 1.5, limits(), 0).err(),
            Some(DetourError::Share(1.5))
        );
    }
}
