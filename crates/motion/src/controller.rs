//! The motion process's per-tick step, without any transport: what the arbiter asks for
//! and why the arm must hold in, the joint command and what to say about it out.

use crate::{Command, ExecError, Executor, OperatorKey, PolicyInput};

/// What the arbiter asks motion to do.
#[derive(Debug, Clone, PartialEq)]
pub enum Ask {
    /// Run this operator.
    Run(OperatorKey),
    /// The goal is reached: finish the movement of the operator in progress (the
    /// expert's push shuts the drawer to its stop), then rest there. Stopping at once
    /// would leave a drawer a perception read as shut a centimetre open.
    Finish,
    /// Hold the arm where it is (no plan, nothing chosen yet).
    Hold,
}

/// One control tick's inputs.
pub struct TickInput<'a> {
    /// The trajectory clock, s (the control tick's time in lockstep, wall time in realtime).
    pub time_s: f64,
    /// The joint state's sim time, ns: a step back is an episode reset.
    pub sim_time_ns: u64,
    /// What the policy sees.
    pub policy: PolicyInput<'a>,
    /// What the arbiter asks for, or why its command was refused.
    pub operator: Result<Ask, String>,
    /// Why the arm holds whatever was asked (a stale stream, a missed lockstep decision).
    pub hold: Option<String>,
}

/// One control tick's output.
pub struct TickOutput {
    /// The joint command to send (checked by the trajectory: finite, within the limits).
    pub command: Command,
    /// What changed, to log (each line once, until something else is said).
    pub said: Vec<String>,
}

/// The executor, what it last said, and the sim time it last saw.
pub struct Controller {
    executor: Executor,
    last_sim_ns: u64,
    last_said: String,
}

impl Controller {
    /// A controller over `executor`.
    pub fn new(executor: Executor) -> Self {
        Self {
            executor,
            last_sim_ns: 0,
            last_said: String::new(),
        }
    }

    /// `what`, if it differs from what was said last.
    pub fn say(&mut self, what: String) -> Option<String> {
        (what != self.last_said).then(|| {
            self.last_said = what.clone();
            what
        })
    }

    /// One control tick. A refused target is never sent: the executor holds where it was
    /// and says why; only a hold that cannot be computed is an error.
    pub fn tick(&mut self, t: TickInput<'_>) -> Result<TickOutput, ExecError> {
        let mut said = Vec::new();
        // An episode reset (sim time going back) puts the arm back at its start pose:
        // start again from where it is, not from the old setpoint.
        if t.sim_time_ns < self.last_sim_ns {
            self.executor.reset();
            said.extend(self.say(format!(
                "the sim was reset ({:.2} s -> {:.2} s of sim time): starting from the current joints",
                self.last_sim_ns as f64 / 1e9,
                t.sim_time_ns as f64 / 1e9
            )));
        }
        self.last_sim_ns = t.sim_time_ns;
        let mut asked = false;
        let (op, why) = match (t.hold, t.operator) {
            (Some(reason), _) => (None, format!("watchdog: holding the arm: {reason}")),
            (None, Err(refused)) => (None, format!("holding: {refused}")),
            (None, Ok(Ask::Run(op))) => {
                asked = true;
                let what = format!("executing {op}");
                (Some(op), what)
            }
            (None, Ok(Ask::Finish)) => match self.executor.active().cloned() {
                Some(op) => {
                    let what = format!("goal reached: finishing {op}, then resting");
                    (Some(op), what)
                }
                None => (None, "goal reached: holding".into()),
            },
            (None, Ok(Ask::Hold)) => (None, "holding: no operator to run".into()),
        };
        let command = match self.executor.step(t.time_s, op.as_ref(), &t.policy) {
            Ok(c) => {
                said.extend(self.say(why));
                c
            }
            Err(e) => {
                said.extend(self.say(format!("refused: {e}")));
                self.executor.step(t.time_s, op.as_ref(), &t.policy)?
            }
        };
        if asked {
            said.extend(self.executor.retry_resting(t.time_s, &t.policy));
        }
        Ok(TickOutput { command, said })
    }
}
