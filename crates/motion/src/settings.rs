//! Motion's settings: the `[motion]` table of the pipeline configuration, owned here (the
//! runtime kit only carries the table; `dpdl_rt::PipelineConfig::section` reads it).

use crate::trajectory::JointLimits;
use crate::watchdog::Watchdog;
use dpdl_kitchen::Panda;

/// A motion policy, as `[motion] policy`, `dpdl-motion --policy` and `dpdl-run --motion`
/// name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PolicyKind {
    /// The manually engineered operator policies ([`crate::Expert`]).
    Expert,
    /// The low-level V-TCN (the paper's π_ll, `models/vtcn-motion`): from camera frames,
    /// joints and the operator to the joints at the operator's end; no world truth.
    Vtcn,
    /// The paper's single V-TCN baseline (`models/vtcn-single`): from camera frames,
    /// joints and the task's goal to the joints at the end of the current step; it takes
    /// no operator, so no arbiter (and no perception) runs with it.
    Single,
}

impl PolicyKind {
    /// The name in the file and on command lines.
    pub fn name(self) -> &'static str {
        match self {
            PolicyKind::Expert => "expert",
            PolicyKind::Vtcn => "vtcn",
            PolicyKind::Single => "single",
        }
    }

    /// Whether it follows the arbiter's operators (all but the single V-TCN).
    pub fn takes_operators(self) -> bool {
        self != PolicyKind::Single
    }

    /// Whether it is a network that sees camera frames instead of the world truth.
    pub fn is_learned(self) -> bool {
        self != PolicyKind::Expert
    }
}

impl std::fmt::Display for PolicyKind {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for PolicyKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "expert" => Ok(PolicyKind::Expert),
            "vtcn" => Ok(PolicyKind::Vtcn),
            "single" => Ok(PolicyKind::Single),
            other => Err(format!("expected expert, vtcn or single, got {other:?}")),
        }
    }
}

/// `[motion]`: the policy run by default, the trajectories' limits, the watchdog.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionSettings {
    /// Policy run when none is named on the command line.
    pub policy: PolicyKind,
    /// Fraction of the URDF's arm joint velocity limits the trajectories use, (0, 1].
    pub speed_scale: f64,
    /// Arm joint acceleration limits, rad/s² (the Panda's datasheet).
    pub arm_acceleration_rad_s2: [f64; 7],
    /// Finger acceleration limit, m/s².
    pub finger_acceleration_m_s2: f64,
    /// Hold the arm when the last operator command is older than this, s.
    pub watchdog_operator_s: f64,
    /// ... or the last predicate state, s ...
    pub watchdog_predicates_s: f64,
    /// ... or the last joint state, s.
    pub watchdog_joint_state_s: f64,
    /// After the arm has rested this long at the end of an operator the arbiter still asks
    /// for, the policy is asked for another way to the same end (the expert: approach-obj's
    /// pre-grasp pose with the wrist turned or at another height), s; 0: never.
    pub retry_resting_s: f64,
}

impl dpdl_toml::Section for MotionSettings {
    const NAME: &'static str = "motion";

    fn check(&self) -> Result<(), (&'static str, String)> {
        if !(self.speed_scale > 0.0 && self.speed_scale <= 1.0) {
            return Err((
                "speed_scale",
                format!("expected a fraction in (0, 1], got {}", self.speed_scale),
            ));
        }
        let positive = |a: &f64| a.is_finite() && *a > 0.0;
        if !self.arm_acceleration_rad_s2.iter().all(positive) {
            return Err((
                "arm_acceleration_rad_s2",
                format!(
                    "expected accelerations above 0 rad/s², got {:?}",
                    self.arm_acceleration_rad_s2
                ),
            ));
        }
        if !positive(&self.finger_acceleration_m_s2) {
            return Err((
                "finger_acceleration_m_s2",
                format!(
                    "expected an acceleration above 0 m/s², got {}",
                    self.finger_acceleration_m_s2
                ),
            ));
        }
        for (key, s) in [
            ("watchdog_operator_s", self.watchdog_operator_s),
            ("watchdog_predicates_s", self.watchdog_predicates_s),
            ("watchdog_joint_state_s", self.watchdog_joint_state_s),
        ] {
            if !positive(&s) {
                return Err((key, format!("expected a limit above 0 s, got {s}")));
            }
        }
        if !(self.retry_resting_s.is_finite() && self.retry_resting_s >= 0.0) {
            return Err((
                "retry_resting_s",
                format!(
                    "expected 0 (never) or a time above 0 s, got {}",
                    self.retry_resting_s
                ),
            ));
        }
        Ok(())
    }
}

impl MotionSettings {
    /// The trajectories' limits: the URDF's positions, its arm velocities scaled by
    /// `speed_scale` (the fingers' as they are), and the configured accelerations.
    pub fn limits(&self, panda: &Panda) -> JointLimits {
        let (lower, upper) = panda.position_limits();
        let mut velocity = panda.velocity_limits();
        for v in &mut velocity[..7] {
            *v *= self.speed_scale;
        }
        let mut acceleration = [self.finger_acceleration_m_s2; 9];
        acceleration[..7].copy_from_slice(&self.arm_acceleration_rad_s2);
        JointLimits {
            lower,
            upper,
            velocity,
            acceleration,
        }
    }

    /// The rest after which the policy is asked for another way, s (`None`: never).
    pub fn retry_resting(&self) -> Option<f64> {
        (self.retry_resting_s > 0.0).then_some(self.retry_resting_s)
    }

    /// The stream watchdog with the configured ages.
    pub fn watchdog(&self) -> Watchdog {
        Watchdog::new(
            self.watchdog_operator_s,
            self.watchdog_predicates_s,
            self.watchdog_joint_state_s,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MOTION: &str = r#"
[motion]
policy = "expert"
speed_scale = 0.5
arm_acceleration_rad_s2 = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
finger_acceleration_m_s2 = 1.0
watchdog_operator_s = 0.5
watchdog_predicates_s = 0.5
watchdog_joint_state_s = 0.1
retry_resting_s = 2.0
"#;

    fn err(text: &str) -> String {
        dpdl_toml::section::<MotionSettings>(text, "p.toml")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn the_shipped_table_reads_and_scales_the_arm_alone() {
        let root = dpdl_test_support::root();
        let text = std::fs::read_to_string(root.join("config/pipeline.toml")).unwrap();
        let m = dpdl_toml::section::<MotionSettings>(&text, "pipeline.toml").unwrap();
        let scene = dpdl_kitchen::KitchenConfig::load(root.join("config/kitchen.toml")).unwrap();
        let panda = Panda::load(scene.urdf_path()).unwrap();
        let limits = m.limits(&panda);
        let urdf = panda.velocity_limits();
        assert_eq!(limits.velocity[0], urdf[0] * m.speed_scale);
        assert_eq!(limits.velocity[8], urdf[8], "fingers are not scaled");
        assert_eq!(limits.acceleration[7], m.finger_acceleration_m_s2);
    }

    #[test]
    fn bad_values_are_named_with_their_place() {
        let e = err(&MOTION.replace("speed_scale = 0.5", "speed_scale = 1.5"));
        assert!(
            e.starts_with("p.toml:4:") && e.contains("key `motion.speed_scale`"),
            "{e}"
        );
        let e = err(&MOTION.replace(
            "finger_acceleration_m_s2 = 1.0",
            "finger_acceleration_m_s2 = 0.0",
        ));
        assert!(e.contains("key `motion.finger_acceleration_m_s2`"), "{e}");
        let e = err(&MOTION.replace(
            "watchdog_joint_state_s = 0.1",
            "watchdog_joint_state_s = -1.0",
        ));
        assert!(e.contains("key `motion.watchdog_joint_state_s`"), "{e}");
        let e = err(&MOTION.replace("retry_resting_s = 2.0", "retry_resting_s = nan"));
        assert!(e.contains("key `motion.retry_resting_s`"), "{e}");
        let e = err(&MOTION.replace("policy = \"expert\"\n", ""));
        assert!(
            e.contains("key `motion.policy`") && e.contains("missing"),
            "{e}"
        );
        let e = err(&MOTION.replace("policy = \"expert\"", "policy = \"crystal-ball\""));
        assert!(
            e.starts_with("p.toml:3:") && e.contains("key `motion.policy`") && e.contains("expert"),
            "{e}"
        );
    }
}
