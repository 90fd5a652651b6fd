//! Joint trajectories that respect position, velocity and acceleration limits.
//!
//! A trajectory is a queue of segments. A move is a straight line in joint space with a
//! trapezoidal (or triangular) speed profile along it, scaled so that no joint exceeds its
//! velocity or acceleration limit; it starts and ends at rest. A stop brings a moving arm
//! to rest with each joint decelerating uniformly, in the time the most constrained joint
//! needs, so a trajectory can be replaced mid-motion without a velocity jump.

/// Joint limits, wire order (7 arm joints rad, 2 fingers m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lower position limits.
    pub lower: [f64; 9],
    /// Upper position limits.
    pub upper: [f64; 9],
    /// Velocity limits (rad/s, m/s), already scaled by the caller's speed factor.
    pub velocity: [f64; 9],
    /// Acceleration limits (rad/s², m/s²).
    pub acceleration: [f64; 9],
}

/// A target the trajectory refuses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TargetError {
    /// NaN or infinite.
    #[error("joint {joint}: target {value} is not a number")]
    NotFinite {
        /// Wire index.
        joint: usize,
        /// The value.
        value: f64,
    },
    /// Outside the position limits.
    #[error("joint {joint}: target {value} is outside [{lower}, {upper}]")]
    OutOfLimits {
        /// Wire index.
        joint: usize,
        /// The value.
        value: f64,
        /// Lower limit.
        lower: f64,
        /// Upper limit.
        upper: f64,
    },
}

impl JointLimits {
    /// Refuses NaN, infinite and out-of-limit targets.
    pub fn check(&self, q: &[f64; 9]) -> Result<(), TargetError> {
        for (joint, &value) in q.iter().enumerate() {
            if !value.is_finite() {
                return Err(TargetError::NotFinite { joint, value });
            }
            let (lower, upper) = (self.lower[joint], self.upper[joint]);
            if value < lower - 1e-9 || value > upper + 1e-9 {
                return Err(TargetError::OutOfLimits {
                    joint,
                    value,
                    lower,
                    upper,
                });
            }
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Segment {
    /// From `from` to `to` along a straight line; `s(t)` trapezoidal with peak rate
    /// `v_s` (1/s) and acceleration `a_s` (1/s²).
    Move {
        from: [f64; 9],
        to: [f64; 9],
        v_s: f64,
        a_s: f64,
        duration_s: f64,
    },
    /// From `from` at velocity `v0` to rest in `duration_s`, uniform deceleration.
    Stop {
        from: [f64; 9],
        v0: [f64; 9],
        duration_s: f64,
    },
}

impl Segment {
    fn duration_s(&self) -> f64 {
        match self {
            Segment::Move { duration_s, .. } | Segment::Stop { duration_s, .. } => *duration_s,
        }
    }

    fn end(&self) -> [f64; 9] {
        self.sample(self.duration_s()).0
    }

    /// Position and velocity at `t` s into the segment (clamped to its span).
    fn sample(&self, t: f64) -> ([f64; 9], [f64; 9]) {
        let t = t.clamp(0.0, self.duration_s());
        match *self {
            Segment::Move {
                from,
                to,
                v_s,
                a_s,
                duration_s,
            } => {
                if duration_s == 0.0 {
                    return (to, [0.0; 9]);
                }
                let t_acc = v_s / a_s;
                let (s, ds) = if t < t_acc {
                    (0.5 * a_s * t * t, a_s * t)
                } else if t <= duration_s - t_acc {
                    (0.5 * a_s * t_acc * t_acc + v_s * (t - t_acc), v_s)
                } else {
                    let r = duration_s - t;
                    (1.0 - 0.5 * a_s * r * r, a_s * r)
                };
                (
                    std::array::from_fn(|i| from[i] + (to[i] - from[i]) * s),
                    std::array::from_fn(|i| (to[i] - from[i]) * ds),
                )
            }
            Segment::Stop {
                from,
                v0,
                duration_s,
            } => {
                if duration_s == 0.0 {
                    return (from, [0.0; 9]);
                }
                let f = t / duration_s;
                (
                    std::array::from_fn(|i| from[i] + v0[i] * (t - 0.5 * t * f)),
                    std::array::from_fn(|i| v0[i] * (1.0 - f)),
                )
            }
        }
    }
}

/// A queue of segments, sampled by time since its start.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    segments: Vec<Segment>,
    /// Start of each segment, s.
    starts: Vec<f64>,
    duration_s: f64,
    start: [f64; 9],
}

impl Trajectory {
    /// At rest at `q`.
    pub fn hold(q: [f64; 9]) -> Self {
        Self {
            segments: Vec::new(),
            starts: Vec::new(),
            duration_s: 0.0,
            start: q,
        }
    }

    /// From `q` moving at `v` (what the previous trajectory commanded last) through each
    /// waypoint, stopping at each. Every waypoint is checked first: a refused one leaves
    /// nothing planned.
    pub fn through(
        q: [f64; 9],
        v: [f64; 9],
        waypoints: &[[f64; 9]],
        limits: &JointLimits,
    ) -> Result<Self, TargetError> {
        for w in waypoints {
            limits.check(w)?;
        }
        let mut t = Self::hold(q);
        let stop_s = (0..9)
            .map(|i| v[i].abs() / limits.acceleration[i])
            .fold(0.0, f64::max);
        if stop_s > 0.0 {
            t.push(Segment::Stop {
                from: q,
                v0: v,
                duration_s: stop_s,
            });
        }
        for w in waypoints {
            let from = t.end();
            t.push(move_segment(from, *w, limits));
        }
        Ok(t)
    }

    fn push(&mut self, s: Segment) {
        self.starts.push(self.duration_s);
        self.duration_s += s.duration_s();
        self.segments.push(s);
    }

    /// Where the trajectory ends.
    pub fn end(&self) -> [f64; 9] {
        self.segments.last().map_or(self.start, |s| s.end())
    }

    /// When each waypoint is reached, s after the start (a leading stop is not a waypoint).
    pub fn waypoint_ends_s(&self) -> impl Iterator<Item = f64> + '_ {
        self.segments
            .iter()
            .zip(&self.starts)
            .filter(|(s, _)| matches!(s, Segment::Move { .. }))
            .map(|(s, start)| start + s.duration_s())
    }

    /// Total duration, s.
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Position and velocity `t` s after the start (at rest at the end after it).
    pub fn sample(&self, t: f64) -> ([f64; 9], [f64; 9]) {
        if self.segments.is_empty() || t >= self.duration_s {
            return (self.end(), [0.0; 9]);
        }
        let k = self.starts.partition_point(|&s| s <= t).saturating_sub(1);
        self.segments[k].sample(t - self.starts[k])
    }
}

fn move_segment(from: [f64; 9], to: [f64; 9], limits: &JointLimits) -> Segment {
    // Along s in [0, 1]: joint i moves d_i * s, so ds/dt <= v_i / d_i and d²s/dt² <= a_i / d_i.
    let (mut v_s, mut a_s) = (f64::INFINITY, f64::INFINITY);
    for i in 0..9 {
        let d = (to[i] - from[i]).abs();
        if d > 1e-12 {
            v_s = v_s.min(limits.velocity[i] / d);
            a_s = a_s.min(limits.acceleration[i] / d);
        }
    }
    if !v_s.is_finite() {
        return Segment::Move {
            from,
            to,
            v_s: 1.0,
            a_s: 1.0,
            duration_s: 0.0,
        };
    }
    // Triangular when the peak rate is never reached.
    let v_s = v_s.min(a_s.sqrt());
    let duration_s = 1.0 / v_s + v_s / a_s;
    Segment::Move {
        from,
        to,
        v_s,
        a_s,
        duration_s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> JointLimits {
        JointLimits {
            lower: [-3.0; 9],
            upper: [3.0; 9],
            velocity: [1.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.1, 0.1],
            acceleration: [5.0, 5.0, 2.0, 5.0, 5.0, 5.0, 5.0, 1.0, 1.0],
        }
    }

    /// Samples at 1 kHz and checks the limits and continuity.
    fn within_limits(t: &Trajectory, l: &JointLimits) {
        let dt = 1e-3;
        let (mut q_prev, mut v_prev) = t.sample(0.0);
        let mut time = dt;
        while time < t.duration_s() + 0.05 {
            let (q, v) = t.sample(time);
            for i in 0..9 {
                assert!(
                    v[i].abs() <= l.velocity[i] + 1e-9,
                    "joint {i} speed {}",
                    v[i]
                );
                let a = (v[i] - v_prev[i]) / dt;
                assert!(
                    a.abs() <= l.acceleration[i] * 1.01 + 1e-6,
                    "joint {i} accel {a} at {time}"
                );
                assert!(
                    (q[i] - q_prev[i]).abs() <= l.velocity[i] * dt + 1e-9,
                    "joint {i} jump"
                );
                assert!(q[i] >= l.lower[i] - 1e-9 && q[i] <= l.upper[i] + 1e-9);
            }
            (q_prev, v_prev) = (q, v);
            time += dt;
        }
    }

    #[test]
    fn a_move_reaches_its_target_at_rest_within_every_limit() {
        let l = limits();
        let mut to = [0.0; 9];
        to[0] = 1.5;
        to[2] = -0.8;
        to[7] = 0.04;
        let t = Trajectory::through([0.0; 9], [0.0; 9], &[to], &l).unwrap();
        within_limits(&t, &l);
        let (q, v) = t.sample(t.duration_s());
        assert_eq!(q, to);
        assert_eq!(v, [0.0; 9]);
        // The slowest joint sets the pace: joint 0 needs at least 1.5 s at 1 rad/s.
        assert!(t.duration_s() > 1.5, "{}", t.duration_s());
    }

    #[test]
    fn a_short_move_is_triangular_and_a_null_move_is_instant() {
        let l = limits();
        let mut to = [0.0; 9];
        to[0] = 0.01;
        let t = Trajectory::through([0.0; 9], [0.0; 9], &[to], &l).unwrap();
        within_limits(&t, &l);
        assert!((t.duration_s() - 2.0 * (0.01f64 / 5.0).sqrt()).abs() < 1e-9);
        let t = Trajectory::through(to, [0.0; 9], &[to], &l).unwrap();
        assert_eq!(t.duration_s(), 0.0);
        assert_eq!(t.sample(0.0).0, to);
    }

    #[test]
    fn a_new_trajectory_from_motion_stops_smoothly_first() {
        let l = limits();
        let mut far = [0.0; 9];
        far[0] = 2.0;
        let first = Trajectory::through([0.0; 9], [0.0; 9], &[far], &l).unwrap();
        let (q, v) = first.sample(first.duration_s() / 2.0);
        assert!(v[0] > 0.5);
        let back = Trajectory::through(q, v, &[[0.0; 9], far], &l).unwrap();
        within_limits(&back, &l);
        assert_eq!(
            back.sample(0.0),
            (q, v),
            "continues where the first one was"
        );
        assert_eq!(back.end(), far);
    }

    #[test]
    fn nan_and_out_of_limit_targets_are_refused() {
        let l = limits();
        let mut nan = [0.0; 9];
        nan[3] = f64::NAN;
        assert!(matches!(
            Trajectory::through([0.0; 9], [0.0; 9], &[[0.0; 9], nan], &l),
            Err(TargetError::NotFinite { joint: 3, .. })
        ));
        let mut far = [0.0; 9];
        far[5] = 3.5;
        assert!(matches!(
            Trajectory::through([0.0; 9], [0.0; 9], &[far], &l),
            Err(TargetError::OutOfLimits { joint: 5, .. })
        ));
    }
}
