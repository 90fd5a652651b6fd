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

use anyhow::{Context, Result, bail};
use clap::Parser;
use dpdl_codec::OperatorTable;
use dpdl_kitchen::wire::WireState;
use dpdl_kitchen::{ExpertPolicy, KitchenConfig, Panda};
use dpdl_motion::{
    Ask, Command, Controller, Executor, Expert, MotionSettings, OperatorKey, PolicyInput, Stream,
    TickInput, Watchdog,
};
use dpdl_rt::{
    Mode, Pipeline, PipelineConfig, Refusals, StreamKind, monotonic_ns, shutdown, wait_for_input,
};
use dpdl_symbolic::ArbiterSettings;
use iceoryx2::prelude::*;
use shm_types::{
    JointCommand, JointState, OperatorCommand, OperatorStatus, Trace, WorldTruth, topic,
};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(about = "DPDL-RT motion execution", version)]
struct Cli {
    /// Pipeline configuration.
    #[arg(long, default_value = "config/pipeline.toml")]
    config: PathBuf,
    /// Override the configured service prefix.
    #[arg(long)]
    prefix: Option<String>,
    /// Override the configured mode.
    #[arg(long)]
    mode: Option<String>,
    /// Policy: `expert` (default: the configured one).
    #[arg(long)]
    policy: Option<String>,
    /// Lockstep: longest wait for the decision answering a frame before holding, s
    /// (keep it below the sim's own lockstep timeout).
    #[arg(long, default_value_t = 2.0)]
    lockstep_timeout_s: f64,
}

fn main() -> std::process::ExitCode {
    dpdl_rt::exit::finish("dpdl-motion", run(&Cli::parse()).map(|()| true))
}

/// The newest input of each stream.
#[derive(Default)]
struct Latest {
    joints: Option<JointState>,
    truth: Option<WorldTruth>,
    operator: Option<OperatorCommand>,
}

/// What a command asks motion to do, refusing another table's command.
fn ask(table: &OperatorTable, cmd: &OperatorCommand) -> Result<Ask> {
    let d = table.decode(cmd)?;
    Ok(match (d.status, d.op) {
        (OperatorStatus::Running, Some(o)) => Ask::Run(OperatorKey {
            name: o.name.clone(),
            args: o.args.clone(),
        }),
        (OperatorStatus::GoalReached, _) => Ask::Finish,
        _ => Ask::Hold,
    })
}

fn run(cli: &Cli) -> Result<()> {
    let mut config = PipelineConfig::load(&cli.config)?;
    config
        .apply_flags(cli.prefix.as_deref(), cli.mode.as_deref())
        .map_err(anyhow::Error::msg)?;
    let mode = config.mode;
    let m: MotionSettings = config.section()?;
    let policy = cli.policy.clone().unwrap_or(m.policy.clone());
    if policy != "expert" {
        bail!("unknown --policy {policy:?} (available: expert)");
    }
    let scene = KitchenConfig::load(config.scene_file())?;
    let panda = Panda::load(scene.urdf_path())?;
    let limits = m.limits(&panda);
    let mut controller = Controller::new(Executor::new(
        Box::new(Expert::new(ExpertPolicy::new(scene, panda))),
        limits,
    ));
    // The ground operators do not depend on the task (the kitchen's things are domain
    // constants): the configured task's grounding gives the operator table.
    let arbiter: ArbiterSettings = config.section()?;
    let ground = arbiter.task_world(&config.dir, &arbiter.task)?.ground;
    let operators = OperatorTable::new(&ground);

    // Realtime: SCHED_FIFO, so that each message wakes this process ahead of the rest.
    if let Some(warning) = config.realtime.apply(config.mode) {
        eprintln!("dpdl-motion: {warning}");
    }
    let pipeline = Pipeline::from_config(&config, "motion")?;
    let joint_states = pipeline.reader(topic::JOINT_STATE, StreamKind::Queue(16))?;
    let truths = pipeline.reader(topic::WORLD_TRUTH, StreamKind::Queue(16))?;
    let operator_commands = pipeline.reader(topic::OPERATOR, StreamKind::Queue(16))?;
    let predicates = pipeline.reader(topic::PREDICATES, StreamKind::State)?;
    let joint_commands = pipeline.writer(topic::JOINT_COMMAND)?;
    let waitset = pipeline.waitset()?;
    let _on_state = waitset.attach_notification(&joint_states)?;
    let _on_truth = waitset.attach_notification(&truths)?;
    let _on_operator = waitset.attach_notification(&operator_commands)?;
    eprintln!(
        "dpdl-motion: {mode:?}, policy {policy}, {} Hz, speed {:.0} % of the velocity limits, prefix {}",
        config.rates.control_hz,
        m.speed_scale * 100.0,
        pipeline.prefix()
    );

    let control_hz = config.rates.control_hz as f64;
    let frame_every = (config.rates.control_hz / config.rates.camera_hz) as u64;
    let mut watchdog = m.watchdog();
    // Decisions come at the camera's rate (the arbiter publishes every one when waits are
    // rate-aware): between control ticks, sleep until one is due, then poll.
    let mut anticipate = config
        .realtime
        .anticipator(mode, config.rates.camera_hz as f64)?;
    let mut latest = Latest::default();
    let mut refused = Refusals::new("dpdl-motion", "an operator command");
    let mut sent = 0u64;
    let start_ns = monotonic_ns();
    // Realtime: control ticks on absolute deadlines (late ones are skipped, not replayed);
    // between them a new decision is acted on at once, not at the next tick.
    let period_ns = (1e9 / control_hz) as u64;
    let mut next_ns = start_ns;
    let decision = |o: &Option<OperatorCommand>| {
        o.map(|c| {
            (
                c.status,
                c.operator_index,
                c.plan_epoch,
                c.header.trace.disturbance_id,
            )
        })
    };
    // Lockstep: the tick answered last (any other tick is new, so a restarted sim that
    // counts from 0 again is answered too).
    let mut answered: Option<u64> = None;
    let wait = |timeout: Duration| {
        waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
            .map_err(|e| anyhow::anyhow!("WaitSet: {e:?}"))
    };
    while !shutdown::requested() {
        let now_ns = monotonic_ns();
        let drain = |latest: &mut Latest, watchdog: &mut Watchdog, refused: &mut Refusals| {
            if joint_states.drain(|j| latest.joints = Some(*j))? > 0 {
                watchdog.fed(Stream::JointState, monotonic_ns());
            }
            truths.drain(|t| latest.truth = Some(*t))?;
            // Any process may write operator commands: one that names no operator of the
            // table (another domain, an index beyond it, an unknown status) is refused at
            // once, counted, and neither followed nor taken as the arbiter's heartbeat.
            let mut got = false;
            // Checked only here (no names copied); the tick decodes the newest.
            operator_commands.drain(|o| match operators.decode(o) {
                Ok(_) => {
                    latest.operator = Some(*o);
                    got = true;
                }
                Err(e) => refused.log(format_args!("{e}")),
            })?;
            if got {
                watchdog.fed(Stream::Operator, monotonic_ns());
            }
            if predicates.latest()?.is_some() {
                watchdog.fed(Stream::Predicates, monotonic_ns());
            }
            anyhow::Ok(())
        };
        let (tick, time_s, hold_reason) = match mode {
            Mode::Realtime => {
                drain(&mut latest, &mut watchdog, &mut refused)?;
                if let (Some(a), Some(o)) = (anticipate.as_mut(), &latest.operator) {
                    a.arrived(o.header.publish_ns);
                }
                let reason = watchdog.stale(now_ns).map(|(s, age)| match age {
                    Some(a) => format!("{s} stream is {:.0} ms old", a as f64 / 1e6),
                    None => format!("no {s} yet"),
                });
                let tick = latest.joints.map_or(0, |j| j.header.trace.sim_tick);
                (tick, (now_ns - start_ns) as f64 / 1e9, reason)
            }
            Mode::Lockstep => {
                // The state of a tick not answered yet.
                let k = loop {
                    drain(&mut latest, &mut watchdog, &mut refused)?;
                    if let (Some(j), Some(t)) = (latest.joints, latest.truth)
                        && j.header.trace.sim_tick == t.header.trace.sim_tick
                        && answered != Some(j.header.trace.sim_tick)
                    {
                        break Some(j.header.trace.sim_tick);
                    }
                    if shutdown::requested() {
                        break None;
                    }
                    wait(Duration::from_millis(100))?;
                };
                let Some(k) = k else { break };
                let mut reason = None;
                if k.is_multiple_of(frame_every) {
                    let deadline = Instant::now() + Duration::from_secs_f64(cli.lockstep_timeout_s);
                    while latest.operator.is_none_or(|o| o.header.trace.sim_tick != k) {
                        if shutdown::requested() {
                            break;
                        }
                        let left = deadline.saturating_duration_since(Instant::now());
                        if left.is_zero() {
                            reason = Some(format!(
                                "no decision for tick {k} within {} s",
                                cli.lockstep_timeout_s
                            ));
                            latest.operator = None;
                            break;
                        }
                        wait(left.min(Duration::from_millis(100)))?;
                        drain(&mut latest, &mut watchdog, &mut refused)?;
                    }
                }
                if latest.operator.is_none() && reason.is_none() {
                    reason = Some("no decision yet".into());
                }
                answered = Some(k);
                (k, k as f64 / control_hz, reason)
            }
        };
        let (Some(js), Some(wt)) = (latest.joints, latest.truth) else {
            if let Some(line) = controller.say("waiting for the sim's joint state and truth".into())
            {
                eprintln!("dpdl-motion: {line}");
            }
            if mode == Mode::Realtime {
                next_ns += period_ns;
                let now = monotonic_ns();
                if next_ns > now {
                    wait(Duration::from_nanos(next_ns - now))?;
                }
            }
            continue;
        };
        let state = WireState::new(&js, &wt);
        let obs = state.observation();
        let trace = latest.operator.map_or(Trace::default(), |c| c.header.trace);
        let out = controller
            .tick(TickInput {
                time_s,
                sim_time_ns: js.header.sim_time_ns,
                policy: PolicyInput::with_truth(&obs),
                operator: latest
                    .operator
                    .map_or(Ok(Ask::Hold), |cmd| ask(&operators, &cmd))
                    .map_err(|e| format!("{e:#}")),
                hold: hold_reason,
            })
            .context("cannot even hold the arm")?;
        for line in out.said {
            eprintln!("dpdl-motion: {line}");
        }
        let command = out.command;
        publish(
            &joint_commands,
            &command,
            trace,
            tick,
            js.header.sim_time_ns,
        )?;
        sent += 1;
        let acted_on = decision(&latest.operator);
        if mode == Mode::Realtime {
            while next_ns <= monotonic_ns() {
                next_ns += period_ns;
            }
            loop {
                let now = monotonic_ns();
                if now >= next_ns || shutdown::requested() {
                    break;
                }
                wait_for_input(&waitset, anticipate.as_mut(), next_ns, || {
                    operator_commands.has_samples()
                })?;
                drain(&mut latest, &mut watchdog, &mut refused)?;
                if let (Some(a), Some(o)) = (anticipate.as_mut(), &latest.operator) {
                    a.arrived(o.header.publish_ns);
                }
                if decision(&latest.operator) != acted_on {
                    break;
                }
            }
        }
    }
    let polling = anticipate.map_or(String::new(), |a| format!("; decisions {}", a.stats()));
    eprintln!(
        "dpdl-motion: stopped ({sent} joint commands sent, {} operator commands refused{polling})",
        refused.count()
    );
    Ok(())
}

fn publish(
    out: &dpdl_rt::Writer<JointCommand>,
    c: &Command,
    trace: Trace,
    tick: u64,
    sim_time_ns: u64,
) -> Result<()> {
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
    msg.header.trace = trace;
    msg.header.trace.sim_tick = tick;
    msg.header.sim_time_ns = sim_time_ns;
    out.publish(&msg)?;
    Ok(())
}
