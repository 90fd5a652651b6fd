//! The operator executor (copper-style: `step(input) -> output`, no transport).
//!
//! Each control tick it asks its [`Policy`] whether to (re)plan the operator to run: on a
//! new operator always, otherwise when the policy says so (the expert: its target moved; a
//! learned policy: a new frame). A plan becomes a trajectory from where the last command
//! left the arm (stopping smoothly first if it was moving), checked against the joint
//! limits; each tick samples it. With no operator to run (goal reached, no plan, a stale
//! input) it stops and holds; a refused plan holds the arm until the operator changes (a
//! learned policy is asked again at its next frame).

use crate::policy::{Policy, PolicyInput};
use crate::trajectory::{JointLimits, TargetError, Trajectory};
use dpdl_kitchen::{PolicyError, Waypoint};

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

impl OperatorKey {
    /// The arguments as string slices (what the expert's waypoints take).
    pub fn arg_strs(&self) -> Vec<&str> {
        self.args.iter().map(String::as_str).collect()
    }

    /// The key a ground operator's name spells (`(cage-obj sugar_box)`, as [`Display`]
    /// writes it); `None` for an empty one.
    ///
    /// [`Display`]: std::fmt::Display
    pub fn parse(ground: &str) -> Option<Self> {
        let mut words = ground.trim_matches(['(', ')']).split_whitespace();
        Some(Self {
            name: words.next()?.to_string(),
            args: words.map(str::to_string).collect(),
        })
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
    /// Waypoint names, and when each ends (s after `t0_s`).
    names: Vec<(&'static str, f64)>,
    failed: bool,
    /// Since when the arm has rested at the plan's end (s, the step clock).
    reached_since_s: Option<f64>,
    /// Other ways to the same end asked of the policy so far ([`Policy::retry`]).
    retries: u32,
}

/// The executor.
pub struct Executor {
    policy: Box<dyn Policy + Send>,
    limits: JointLimits,
    trajectory: Trajectory,
    t0_s: f64,
    /// The last command (position, velocity); `None` before the first tick.
    last: Option<([f64; 9], [f64; 9])>,
    active: Option<Active>,
    /// Ask the policy for another way after resting this long at a plan's end, s.
    retry_resting_s: Option<f64>,
}

impl Executor {
    /// An executor driving within `limits` with `policy`.
    pub fn new(policy: Box<dyn Policy + Send>, limits: JointLimits) -> Self {
        Self {
            policy,
            limits,
            trajectory: Trajectory::hold([0.0; 9]),
            t0_s: 0.0,
            last: None,
            active: None,
            retry_resting_s: None,
        }
    }

    /// Asks the policy for another way to the operator's end ([`Policy::retry`]) once the
    /// arm has rested `after_s` at the end of its plan and the operator is still asked for
    /// (see [`Executor::retry_resting`]).
    pub fn with_retry_resting(mut self, after_s: f64) -> Self {
        self.retry_resting_s = Some(after_s);
        self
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

    /// The policy's name.
    pub fn policy_name(&self) -> &'static str {
        self.policy.name()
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

    /// A trajectory through `wps` from `from`, and each waypoint's name with its end time
    /// (for the status line).
    fn follow(
        &mut self,
        now_s: f64,
        from: ([f64; 9], [f64; 9]),
        wps: &[Waypoint],
    ) -> Result<Vec<(&'static str, f64)>, TargetError> {
        let joints: Vec<[f64; 9]> = wps.iter().map(|w| w.joints).collect();
        self.replan(now_s, from, &joints)?;
        Ok(wps
            .iter()
            .map(|w| w.what)
            .zip(self.trajectory.waypoint_ends_s())
            .collect())
    }

    /// One control tick at `now_s` (any monotonic clock, s): the operator to run (`None`:
    /// hold) and what the policy sees. An error means the operator cannot be run; the
    /// returned command of the next ticks holds the arm until the operator changes.
    pub fn step(
        &mut self,
        now_s: f64,
        op: Option<&OperatorKey>,
        input: &PolicyInput,
    ) -> Result<Command, ExecError> {
        let from = match self.last {
            Some(_) => self.trajectory.sample(now_s - self.t0_s),
            None => {
                self.trajectory = Trajectory::hold(*input.joints);
                self.t0_s = now_s;
                (*input.joints, [0.0; 9])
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
                let started = self.active.as_ref().is_none_or(|a| a.key != *op);
                // A refused operator is not asked again until it changes (unless the
                // policy's next plan may differ: a learned one's next frame).
                let failed = !started
                    && !self.policy.retries_refused()
                    && self.active.as_ref().is_some_and(|a| a.failed);
                let plan = if failed {
                    Ok(None)
                } else {
                    self.policy.plan(op, started, input)
                };
                if let Some(planned) = plan.map_err(ExecError::from).transpose() {
                    let planned = planned.and_then(|wps| {
                        self.follow(now_s, from, &wps)
                            .map_err(|source| ExecError::Target {
                                op: op.to_string(),
                                source,
                            })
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
                        names,
                        failed,
                        reached_since_s: None,
                        retries: 0,
                    });
                }
            }
        }
        let t = now_s - self.t0_s;
        let (position, velocity) = self.trajectory.sample(t);
        self.last = Some((position, velocity));
        result?;
        let status = match &mut self.active {
            None => Status::Holding,
            Some(a) if a.failed => Status::Holding,
            Some(a) => match a.names.iter().find(|(_, end)| t < *end) {
                Some((what, _)) => Status::Moving(what.to_string()),
                None => {
                    a.reached_since_s.get_or_insert(now_s);
                    Status::Reached
                }
            },
        };
        Ok(Command {
            position,
            velocity,
            status,
        })
    }

    /// Called after a tick of an operator the arbiter still asks for (not one it lets
    /// finish): when the arm has rested at the end of the operator's plan for the time
    /// set by [`Executor::with_retry_resting`], asks the policy for another way to the
    /// same end and follows it from the next tick. An operator's effect that is never
    /// perceived at one resting pose may be at another; a resting arm shows a perception
    /// the same frames for good. Returns what to say, if anything happened.
    pub fn retry_resting(&mut self, now_s: f64, input: &PolicyInput) -> Option<String> {
        let after_s = self.retry_resting_s?;
        let from = self.last?;
        let a = self.active.as_mut().filter(|a| !a.failed)?;
        if now_s - a.reached_since_s? < after_s {
            return None;
        }
        // Rest again before the next attempt, whatever this one gives.
        a.reached_since_s = None;
        a.retries += 1;
        let (key, attempt) = (a.key.clone(), a.retries);
        let planned = match self.policy.retry(&key, attempt, input) {
            Ok(None) => return None,
            Ok(Some(wps)) => wps,
            Err(e) => return Some(format!("{key}: rested {after_s} s, no other way: {e}")),
        };
        let names = match self.follow(now_s, from, &planned) {
            Ok(names) => names,
            Err(e) => return Some(format!("{key}: rested {after_s} s, other way refused: {e}")),
        };
        if let Some(a) = self.active.as_mut() {
            a.names = names;
        }
        Some(format!(
            "{key}: rested {after_s} s at its end and still asked for: another way (attempt {attempt})"
        ))
    }
}
