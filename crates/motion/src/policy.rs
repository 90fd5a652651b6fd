//! The motion policy seam: what turns the operator the arbiter chose into the joint
//! waypoints the executor's limit-respecting trajectory goes through (the paper's GoTo).
//!
//! The executor asks its policy on every control tick; the policy answers with new
//! waypoints when it (re)plans and `None` to keep the current trajectory. It must plan when
//! the operator has just started; beyond that each policy has its own reason: the expert
//! re-plans when the thing its operator goes to has moved, a learned one on each new camera
//! frame. Whatever a policy returns is checked by the executor (finite, within the joint
//! limits) before the arm follows it; a refused plan holds the arm.

use crate::executor::OperatorKey;
use dpdl_kitchen::{ExpertPolicy, Observation, PolicyError, Waypoint};
use glam::{DAffine3, DVec3};

/// Re-plan when the operator's target thing moved this far since planning, m ...
const REPLAN_MOVED_M: f64 = 0.02;
/// ... or turned this far about the vertical (its grasp side turned; a half turn is the
/// same grasp), rad.
const REPLAN_TURNED_RAD: f64 = 0.15;

/// The newest camera frame, as a learned policy sees it.
#[derive(Debug, Clone, Copy)]
pub struct CameraFrame<'a> {
    /// RGB8 pixels, rows `stride` bytes apart.
    pub rgb: &'a [u8],
    pub width: usize,
    pub height: usize,
    pub stride: usize,
    /// The frame's sim time, ns since the episode's reset.
    pub sim_time_ns: u64,
    /// The joint positions of the frame's own tick (wire order), which a learned policy
    /// was trained to see beside it; in real time the newest joint state is a few ticks
    /// later than the newest frame (the render's latency).
    pub joints: &'a [f64; 9],
}

/// What a policy sees at one control tick.
#[derive(Debug, Clone, Copy)]
pub struct PolicyInput<'a> {
    /// Joint positions of this tick, wire order (7 arm rad, 2 fingers m).
    pub joints: &'a [f64; 9],
    /// The sim's privileged state of this tick, for the expert; `None` where the policy
    /// must do without (a learned policy is given none).
    pub truth: Option<&'a Observation<'a>>,
    /// The newest camera frame, for a learned policy (`None` for the expert).
    pub camera: Option<CameraFrame<'a>>,
}

impl<'a> PolicyInput<'a> {
    /// The input of a tick whose privileged state is `obs`.
    pub fn with_truth(obs: &'a Observation<'a>) -> Self {
        Self {
            joints: &obs.joints,
            truth: Some(obs),
            camera: None,
        }
    }

    /// The input of a learned policy: joints and the newest frame, no truth.
    pub fn learned(joints: &'a [f64; 9], camera: Option<CameraFrame<'a>>) -> Self {
        Self {
            joints,
            truth: None,
            camera,
        }
    }
}

/// A motion policy.
pub trait Policy {
    /// Short name for logs (`expert`).
    fn name(&self) -> &'static str;

    /// Waypoints for `op` if the policy (re)plans at this tick, `None` to keep following the
    /// current plan. `started` is true on the operator's first tick, where a policy must
    /// plan.
    fn plan(
        &mut self,
        op: &OperatorKey,
        started: bool,
        input: &PolicyInput,
    ) -> Result<Option<Vec<Waypoint>>, PolicyError>;

    /// Whether a refused plan is asked again when the policy next wants to plan, rather
    /// than only once the operator changes. A learned policy's next frame brings a new
    /// prediction (one refused target is noise, not a verdict); the expert's plan for
    /// the same state would be refused again.
    fn retries_refused(&self) -> bool {
        false
    }

    /// Another way to the end of `op`, asked when the arm has rested at the end of its plan
    /// for a while and the arbiter still asks for `op` (its effect was not perceived);
    /// `attempt` counts from 1. `None` (the default): keep resting.
    fn retry(
        &mut self,
        _op: &OperatorKey,
        _attempt: u32,
        _input: &PolicyInput,
    ) -> Result<Option<Vec<Waypoint>>, PolicyError> {
        Ok(None)
    }
}

/// The expert (the paper's demonstrator): waypoints from the privileged state, planned
/// again when the thing the operator goes to has moved (a teleported object, a drawer
/// pushed), so that it reacts to disturbances as well as to operator switches.
pub struct Expert {
    policy: ExpertPolicy,
    /// Pose of the thing the running operator goes to, when it was planned.
    anchor: Option<DAffine3>,
}

impl Expert {
    /// The expert over `policy`'s scene and robot.
    pub fn new(policy: ExpertPolicy) -> Self {
        Self {
            policy,
            anchor: None,
        }
    }

    /// The thing `op` goes to, and where it is now.
    fn anchor(&self, op: &OperatorKey, obs: &Observation) -> Option<DAffine3> {
        let scene = self.policy.scene();
        match op.name.as_str() {
            "approach-obj" | "approach-obj-in-drawer" | "cage-obj" | "grasp-obj" => {
                let i = scene
                    .objects
                    .iter()
                    .position(|o| Some(&o.name) == op.args.first())?;
                obs.objects.get(i).copied()
            }
            "approach-drawer" | "cage-handle" => Some(DAffine3::from_translation(
                scene.handle_center(obs.drawer_opening_m),
            )),
            _ => None,
        }
    }
}

/// Whether a thing moved or turned enough since `then` that its grasp must be re-planned.
fn moved_or_turned(then: &DAffine3, now: &DAffine3) -> bool {
    let side = |p: &DAffine3| (p.matrix3 * DVec3::X).truncate().normalize_or_zero();
    let cos = side(then).dot(side(now)).abs().min(1.0);
    then.translation.distance(now.translation) > REPLAN_MOVED_M || cos.acos() > REPLAN_TURNED_RAD
}

impl Policy for Expert {
    fn name(&self) -> &'static str {
        "expert"
    }

    fn plan(
        &mut self,
        op: &OperatorKey,
        started: bool,
        input: &PolicyInput,
    ) -> Result<Option<Vec<Waypoint>>, PolicyError> {
        let obs = input.truth.ok_or(PolicyError::NoTruth)?;
        let now = self.anchor(op, obs);
        let moved = match (self.anchor, now) {
            (Some(then), Some(now)) => moved_or_turned(&then, &now),
            _ => false,
        };
        if !started && !moved {
            return Ok(None);
        }
        self.anchor = now;
        let args = op.arg_strs();
        self.policy.waypoints(&op.name, &args, obs).map(Some)
    }

    fn retry(
        &mut self,
        op: &OperatorKey,
        attempt: u32,
        input: &PolicyInput,
    ) -> Result<Option<Vec<Waypoint>>, PolicyError> {
        let obs = input.truth.ok_or(PolicyError::NoTruth)?;
        let args = op.arg_strs();
        let planned = self.policy.retry_waypoints(&op.name, &args, obs, attempt)?;
        if planned.is_some() {
            self.anchor = self.anchor(op, obs);
        }
        Ok(planned)
    }
}
