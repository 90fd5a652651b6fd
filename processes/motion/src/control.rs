//! Motion's two loops, realtime and lockstep, around one control tick
//! ([`dpdl_motion::Controller::tick`]): when to act, with what, and what to send.

use crate::inputs::Inputs;
use anyhow::{Context, Result, bail};
use dpdl_kitchen::wire::WireState;
use dpdl_motion::{Ask, CameraFrame, Controller, OperatorKey, PolicyInput, TickInput};
use dpdl_rt::ports::Ipc;
use dpdl_rt::{Writer, monotonic_ns, shutdown, wait_for_input, wait_until};
use iceoryx2::prelude::*;
use shm_types::{JointCommand, Trace};
use std::time::{Duration, Instant};

/// The running process: inputs in, one joint command per control tick out.
pub struct Motion<'a> {
    pub inputs: Inputs<'a>,
    pub controller: Controller,
    pub joint_commands: Writer<JointCommand>,
    pub waitset: &'a WaitSet<Ipc>,
    pub sent: u64,
    /// With no arbiter (the single V-TCN): the pseudo-operator of the whole task, run from
    /// the first tick to the last instead of the arbiter's decisions.
    pub whole_task: Option<OperatorKey>,
}

impl Motion<'_> {
    /// Realtime: control ticks on absolute deadlines (late ones are skipped, not
    /// replayed); between them a new decision is acted on at once, not at the next tick.
    pub fn realtime(&mut self, control_hz: f64) -> Result<()> {
        let period_ns = (1e9 / control_hz) as u64;
        let start_ns = monotonic_ns();
        let mut next_ns = start_ns;
        while !shutdown::requested() {
            let now_ns = monotonic_ns();
            self.inputs.drain()?;
            let hold = self.inputs.stale(now_ns);
            let tick = self.inputs.joints.map_or(0, |j| j.header.trace.sim_tick);
            self.act(tick, (now_ns - start_ns) as f64 / 1e9, hold)?;
            while next_ns <= monotonic_ns() {
                next_ns += period_ns;
            }
            let acted_on = self.inputs.decision();
            while monotonic_ns() < next_ns && !shutdown::requested() {
                let Inputs {
                    ports, anticipate, ..
                } = &mut self.inputs;
                wait_for_input(self.waitset, anticipate.as_mut(), next_ns, || {
                    ports.operator_commands.has_samples()
                })?;
                self.inputs.drain()?;
                if self.inputs.decision() != acted_on {
                    break;
                }
            }
        }
        Ok(())
    }

    /// Lockstep: for tick k, wait for the joint state and truth of k and, when k has a
    /// camera frame, for the decision that answers it (`trace.sim_tick == k`); then
    /// answer k. No decision within `timeout` is the lockstep watchdog: the arm holds.
    pub fn lockstep(&mut self, control_hz: f64, frame_every: u64, timeout: Duration) -> Result<()> {
        let mut answered = None;
        while !shutdown::requested() {
            let inputs = &mut self.inputs;
            let soon = Instant::now() + Duration::from_millis(500);
            let Some(k) = wait_until(self.waitset, soon, || {
                inputs.drain()?;
                anyhow::Ok(inputs.unanswered_tick(answered))
            })?
            else {
                continue;
            };
            let mut hold = None;
            if self.whole_task.is_some() {
                // No arbiter: nothing to wait for but the tick's own state.
                answered = Some(k);
                self.act(k, k as f64 / control_hz, None)?;
                continue;
            }
            if k.is_multiple_of(frame_every) {
                let answers_k = |o: &shm_types::OperatorCommand| o.header.trace.sim_tick == k;
                let decided = wait_until(self.waitset, Instant::now() + timeout, || {
                    inputs.drain()?;
                    anyhow::Ok(inputs.operator.filter(answers_k))
                })?;
                if decided.is_none() && !shutdown::requested() {
                    let s = timeout.as_secs_f64();
                    hold = Some(format!("no decision for tick {k} within {s} s"));
                    inputs.operator = None;
                }
            }
            if inputs.operator.is_none() && hold.is_none() {
                hold = Some("no decision yet".into());
            }
            answered = Some(k);
            self.act(k, k as f64 / control_hz, hold)?;
        }
        Ok(())
    }

    /// One control tick: the controller's command for the newest inputs, sent with the
    /// trace of the decision it follows (nothing before the sim's first state).
    fn act(&mut self, tick: u64, time_s: f64, hold: Option<String>) -> Result<()> {
        let (Some(js), Some(wt)) = (self.inputs.joints, self.inputs.truth) else {
            let waiting = "waiting for the sim's joint state and truth".to_string();
            if let Some(line) = self.controller.say(waiting) {
                eprintln!("dpdl-motion: {line}");
            }
            return Ok(());
        };
        let state = WireState::new(&js, &wt);
        let obs = state.observation();
        // A learned policy sees the joints and the newest frame, never the truth.
        let policy = match (&self.inputs.ports.camera, &self.inputs.frame) {
            (None, _) => PolicyInput::with_truth(&obs),
            (Some(_), frame) => PolicyInput::learned(
                &js.position,
                // A frame whose tick's state is already gone (never, at 0.5 s of states)
                // goes with the newest joints.
                frame.as_ref().map(|f| {
                    let h = f.header();
                    CameraFrame {
                        rgb: f.pixels(),
                        width: h.width as usize,
                        height: h.height as usize,
                        stride: (h.row_stride_bytes as usize).max(3 * h.width as usize),
                        sim_time_ns: h.header.sim_time_ns,
                        joints: (self.inputs)
                            .joints_at(h.header.trace.sim_tick)
                            .unwrap_or(&js.position),
                    }
                }),
            ),
        };
        let out = self
            .controller
            .tick(TickInput {
                time_s,
                sim_time_ns: js.header.sim_time_ns,
                policy,
                // Refused commands were counted and dropped on arrival (`Inputs::drain`).
                operator: Ok(match &self.whole_task {
                    Some(task) => Ask::Run(task.clone()),
                    None => self.inputs.ask(),
                }),
                hold,
            })
            .context("cannot even hold the arm")?;
        for line in out.said {
            eprintln!("dpdl-motion: {line}");
        }
        let c = out.command;
        // The last line of defence: the trajectory checked its targets, and samples of a
        // checked trajectory are finite; a NaN here would be a bug, and it is not sent.
        if !c.position.iter().chain(&c.velocity).all(|v| v.is_finite()) {
            bail!("internal error: non-finite joint command {:?}", c.position);
        }
        let mut msg = JointCommand {
            position: c.position,
            velocity: c.velocity,
            ..Default::default()
        };
        msg.header.trace = self
            .inputs
            .operator
            .map_or(Trace::default(), |o| o.header.trace);
        msg.header.trace.sim_tick = tick;
        msg.header.sim_time_ns = js.header.sim_time_ns;
        self.joint_commands.publish(&msg)?;
        self.sent += 1;
        Ok(())
    }
}
