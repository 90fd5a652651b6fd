//! `dpdl-motion`: motion execution.
//!
//! Follows the arbiter's `OperatorCommand`: the policy turns the operator into target
//! joints, the executor drives there within the joint limits, and a `JointCommand` goes out
//! every control tick carrying the trace of the decision it follows. When the arbiter
//! reports the goal reached, the movement in progress is finished and the arm rests at
//! its end; with no plan (or nothing chosen) it holds where it is.
//!
//! Modes:
//! - realtime: one tick per control period against CLOCK_MONOTONIC, and one more at once
//!   when a new decision arrives between ticks (a disturbance is acted on without waiting
//!   for the next tick). A watchdog holds the arm (and says so) while the operator,
//!   predicate or joint-state stream is older than its limit in `[motion]`, and lets it go
//!   on when they are fresh again.
//! - lockstep: the sim's tick is the clock. For tick k it waits for the joint state and
//!   truth of k and, when k has a camera frame, for the decision that answers that frame
//!   (`trace.sim_tick == k`); then it answers with the command for k. A decision that does
//!   not come within `--lockstep-timeout-s` is the lockstep watchdog: the arm holds.

mod inputs;

use anyhow::{Context, Result, bail};
use clap::Parser;
use dpdl_codec::OperatorTable;
use dpdl_kitchen::wire::WireState;
use dpdl_kitchen::{ExpertPolicy, KitchenConfig, Panda};
use dpdl_motion::{
    Controller, Executor, Expert, MotionSettings, PolicyInput, PolicyKind, TickInput,
};
use dpdl_rt::ports::Ipc;
use dpdl_rt::{
    Mode, Pipeline, PipelineArgs, Writer, monotonic_ns, shutdown, wait_for_input, wait_until,
};
use dpdl_symbolic::ArbiterSettings;
use iceoryx2::prelude::*;
use inputs::{Inputs, Ports};
use shm_types::{JointCommand, Trace, topic};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(about = "DPDL-RT motion execution", version)]
struct Cli {
    #[command(flatten)]
    pipeline: PipelineArgs,
    /// Policy (default: the configured `[motion] policy`): expert.
    #[arg(long)]
    policy: Option<PolicyKind>,
    /// Lockstep: longest wait for the decision answering a frame before holding, s
    /// (keep it below the sim's own lockstep timeout).
    #[arg(long, default_value_t = 2.0)]
    lockstep_timeout_s: f64,
}

fn main() -> std::process::ExitCode {
    dpdl_rt::exit::finish("dpdl-motion", run(&Cli::parse()).map(|()| true))
}

fn run(cli: &Cli) -> Result<()> {
    let config = cli.pipeline.load()?;
    let m: MotionSettings = config.section()?;
    let policy = cli.policy.unwrap_or(m.policy);
    let scene = KitchenConfig::load(config.scene_file())?;
    let panda = Panda::load(scene.urdf_path())?;
    let limits = m.limits(&panda);
    let controller = Controller::new(Executor::new(
        match policy {
            PolicyKind::Expert => Box::new(Expert::new(ExpertPolicy::new(scene, panda))),
        },
        limits,
    ));
    // The ground operators do not depend on the task (the kitchen's things are domain
    // constants): the configured task's grounding gives the operator table.
    let arbiter: ArbiterSettings = config.section()?;
    let operators = OperatorTable::new(&arbiter.task_world(&config.dir, &arbiter.task)?.ground);

    // Realtime: SCHED_FIFO, so that each message wakes this process ahead of the rest.
    if let Some(warning) = config.realtime.apply(config.mode) {
        eprintln!("dpdl-motion: {warning}");
    }
    let pipeline = Pipeline::from_config(&config, "motion")?;
    let ports = Ports::open(&pipeline)?;
    let joint_commands = pipeline.writer(topic::JOINT_COMMAND)?;
    let waitset = pipeline.waitset()?;
    let _on_state = waitset.attach_notification(&ports.joint_states)?;
    let _on_truth = waitset.attach_notification(&ports.truths)?;
    let _on_operator = waitset.attach_notification(&ports.operator_commands)?;
    eprintln!(
        "dpdl-motion: {}, policy {policy}, {} Hz, speed {:.0} % of the velocity limits, prefix {}",
        config.mode,
        config.rates.control_hz,
        m.speed_scale * 100.0,
        pipeline.prefix()
    );
    // Decisions come at the camera's rate (the arbiter publishes every one when waits are
    // rate-aware): between control ticks, sleep until one is due, then poll.
    let anticipate = (config.realtime).anticipator(config.mode, config.rates.camera_hz as f64)?;
    let mut motion = Motion {
        inputs: Inputs::new(&ports, &operators, m.watchdog(), anticipate),
        controller,
        joint_commands,
        waitset: &waitset,
        sent: 0,
    };
    let control_hz = config.rates.control_hz as f64;
    match config.mode {
        Mode::Realtime => motion.realtime(control_hz)?,
        Mode::Lockstep => motion.lockstep(
            control_hz,
            (config.rates.control_hz / config.rates.camera_hz) as u64,
            Duration::from_secs_f64(cli.lockstep_timeout_s),
        )?,
    }
    let polling = (motion.inputs.anticipate.as_ref())
        .map_or(String::new(), |a| format!("; decisions {}", a.stats()));
    eprintln!(
        "dpdl-motion: stopped ({} joint commands sent, {} operator commands refused{polling})",
        motion.sent,
        motion.inputs.refused.count()
    );
    Ok(())
}

/// The running process: inputs in, one joint command per control tick out.
struct Motion<'a> {
    inputs: Inputs<'a>,
    controller: Controller,
    joint_commands: Writer<JointCommand>,
    waitset: &'a WaitSet<Ipc>,
    sent: u64,
}

impl Motion<'_> {
    /// Realtime: control ticks on absolute deadlines (late ones are skipped, not
    /// replayed); between them a new decision is acted on at once, not at the next tick.
    fn realtime(&mut self, control_hz: f64) -> Result<()> {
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
    fn lockstep(&mut self, control_hz: f64, frame_every: u64, timeout: Duration) -> Result<()> {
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
            if k.is_multiple_of(frame_every) {
                let answers_k = |o: &shm_types::OperatorCommand| o.header.trace.sim_tick == k;
                let decided = wait_until(self.waitset, Instant::now() + timeout, || {
                    inputs.drain()?;
                    anyhow::Ok(inputs.operator.filter(answers_k))
                })?;
                if decided.is_none() && !shutdown::requested() {
                    hold = Some(format!("no decision for tick {k} within {timeout:?}"));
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
        let out = self
            .controller
            .tick(TickInput {
                time_s,
                sim_time_ns: js.header.sim_time_ns,
                policy: PolicyInput::with_truth(&obs),
                operator: self.inputs.ask(),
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
