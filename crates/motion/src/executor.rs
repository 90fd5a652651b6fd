//! The operator executor (copper-style: `step(input) -> output`, no transport).
//!
//! On a new operator it asks the expert policy for waypoints and plans a trajectory from
//! where the last command left the arm (stopping smoothly first if it was moving); each
//! control tick it samples that trajectory. With no operator to run (goal reached, no plan,
//! a stale input) it stops and holds. It re-plans the same operator when the thing the
//! operator goes to has moved (a teleported object, a drawer pushed), so the expert reacts
//! to disturbances as well as to operator switches.

use crate::trajectory::{JointLimits, TargetError, Trajectory};
use dpdl_kitchen::{ExpertPolicy, Observation, PolicyError};
use glam::{DAffine3, DVec3};

/// Re-plan when the operator's target thing moved this far since planning, m ...
const REPLAN_MOVED_M: f64 = 0.02;
/// ... or turned this far about the vertical (its grasp side turned; a half turn is the
/// same grasp), rad.
const REPLAN_TURNED_RAD: f64 = 0.15;

/// An operator to run: name and arguments, as in the domain.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OperatorKey {
    /// Operator name (`cage-obj`).
    pub name: String,
    /// Arguments (`["sugar_box"]`).
    pub args: Vec<String>,
}

impl std::fmt::Display for OperatorKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "({}", self.name)?;
        for a in &self.args {
            write!(f, " {a}")?;
        }
        write!(f, ")")
    }
}

/// What the executor is doing.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    /// Moving for the operator, towards waypoint `what`.
    Moving(String),
    /// The operator's last waypoint is reached; holding there.
    Reached,
    /// Holding, not following any operator.
    Holding,
}

/// The joint command of one control tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Command {
    /// Position target, wire order.
    pub position: [f64; 9],
    /// Velocity, wire order.
    pub velocity: [f64; 9],
    /// What the executor is doing.
    pub status: Status,
}

/// Why an operator could not be executed (the arm holds meanwhile).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExecError {
    /// The policy has no target for it.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// The policy's target is refused (NaN, out of limits).
    #[error("{op}: target refused: {source}")]
    Target {
        /// The operator.
        op: String,
        /// Why.
        source: TargetError,
    },
}

struct Active {
    key: OperatorKey,
    /// Pose of the thing the operator goes to, when planned.
    anchor: Option<DAffine3>,
    /// Waypoint names, and when each ends (s after `t0_s`).
    names: Vec<(&'static str, f64)>,
    failed: bool,
}

/// Whether a thing moved or turned enough since `then` that its grasp must be re-planned.
fn moved_or_turned(then: &DAffine3, now: &DAffine3) -> bool {
    let side = |p: &DAffine3| (p.matrix3 * DVec3::X).truncate().normalize_or_zero();
    let cos = side(then).dot(side(now)).abs().min(1.0);
    then.translation.distance(now.translation) > REPLAN_MOVED_M || cos.acos() > REPLAN_TURNED_RAD
}

/// The executor.
pub struct Executor {
    policy: ExpertPolicy,
    limits: JointLimits,
    trajectory: Trajectory,
    t0_s: f64,
    /// The last command (position, velocity); `None` before the first tick.
    last: Option<([f64; 9], [f64; 9])>,
    active: Option<Active>,
}

impl Executor {
    /// An executor driving within `limits` with the expert `policy`.
    pub fn new(policy: ExpertPolicy, limits: JointLimits) -> Self {
        Self {
            policy,
            limits,
            trajectory: Trajectory::hold([0.0; 9]),
            t0_s: 0.0,
            last: None,
            active: None,
        }
    }

    /// Forgets the trajectory and the operator: the next tick holds the arm where the
    /// observation says it is (after the world was reset under it: its old setpoint would
    /// be a jump the sim refuses).
    pub fn reset(&mut self) {
        self.last = None;
        self.active = None;
    }

    /// The operator being executed, if any.
    pub fn active(&self) -> Option<&OperatorKey> {
        self.active.as_ref().map(|a| &a.key)
    }

    /// The thing `op` goes to, and where it is now.
    fn anchor(&self, op: &OperatorKey, obs: &Observation) -> Option<DAffine3> {
        let scene = self.policy.scene();
        match op.name.as_str() {
            "approach-obj" | "approach-obj-in-drawer" | "cage-obj" => {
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

    fn replan(
        &mut self,
        now_s: f64,
        from: ([f64; 9], [f64; 9]),
        waypoints: &[[f64; 9]],
    ) -> Result<(), TargetError> {
        self.trajectory = Trajectory::through(from.0, from.1, waypoints, &self.limits)?;
        self.t0_s = now_s;
        Ok(())
    }

    /// One control tick at `now_s` (any monotonic clock, s): the operator to run (`None`:
    /// hold) and the privileged observation. An error means the operator cannot be run;
    /// the returned command of the next ticks holds the arm until the operator changes.
    pub fn step(
        &mut self,
        now_s: f64,
        op: Option<&OperatorKey>,
        obs: &Observation,
    ) -> Result<Command, ExecError> {
        let from = match self.last {
            Some(_) => self.trajectory.sample(now_s - self.t0_s),
            None => {
                self.trajectory = Trajectory::hold(obs.joints);
                self.t0_s = now_s;
                (obs.joints, [0.0; 9])
            }
        };
        let mut result = Ok(());
        match op {
            None => {
                if self.active.take().is_some() {
                    // Stop smoothly where the arm is.
                    self.replan(now_s, from, &[])
                        .map_err(|source| ExecError::Target {
                            op: "hold".into(),
                            source,
                        })?;
                }
            }
            Some(op) => {
                let anchor = self.anchor(op, obs);
                let moved = match (&self.active, anchor) {
                    (Some(a), Some(now)) if a.key == *op && !a.failed => {
                        a.anchor.is_some_and(|then| moved_or_turned(&then, &now))
                    }
                    _ => false,
                };
                let same = self.active.as_ref().is_some_and(|a| a.key == *op);
                if !same || moved {
                    let args: Vec<&str> = op.args.iter().map(|s| s.as_str()).collect();
                    let planned = self
                        .policy
                        .waypoints(&op.name, &args, obs)
                        .map_err(ExecError::from)
                        .and_then(|wps| {
                            let joints: Vec<[f64; 9]> = wps.iter().map(|w| w.joints).collect();
                            self.replan(now_s, from, &joints).map_err(|source| {
                                ExecError::Target {
                                    op: op.to_string(),
                                    source,
                                }
                            })?;
                            // Each waypoint's end time, for the status line.
                            let names = wps
                                .iter()
                                .map(|w| w.what)
                                .zip(self.trajectory.waypoint_ends_s())
                                .collect();
                            Ok(names)
                        });
                    let (names, failed) = match planned {
                        Ok(n) => (n, false),
                        Err(e) => {
                            // Hold where the arm is; the error is reported once.
                            let _ = self.replan(now_s, from, &[]);
                            result = Err(e);
                            (Vec::new(), true)
                        }
                    };
                    self.active = Some(Active {
                        key: op.clone(),
                        anchor,
                        names,
                        failed,
                    });
                }
            }
        }
        let t = now_s - self.t0_s;
        let (position, velocity) = self.trajectory.sample(t);
        self.last = Some((position, velocity));
        result?;
        let status = match &self.active {
            None => Status::Holding,
            Some(a) if a.failed => Status::Holding,
            Some(a) => match a.names.iter().find(|(_, end)| t < *end) {
                Some((what, _)) => Status::Moving(what.to_string()),
                None => Status::Reached,
            },
        };
        Ok(Command {
            position,
            velocity,
            status,
        })
    }
}
