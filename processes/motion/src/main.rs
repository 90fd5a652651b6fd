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
//!
//! With `--policy single` (the paper's single V-TCN) no arbiter runs: motion follows one
//! pseudo-operator, `(task <name>)`, from the first tick to the last, the network deciding
//! from the frames where the task stands; only the joint state is watched, and lockstep
//! waits for no decision.

mod control;
mod inputs;
mod learned;

use control::Motion;

use anyhow::Result;
use clap::Parser;
use dpdl_codec::OperatorTable;
use dpdl_kitchen::{ExpertPolicy, KitchenConfig, Panda};
use dpdl_motion::{Controller, Detours, Executor, Expert, MotionSettings, PolicyKind};
use dpdl_rt::{Mode, Pipeline, PipelineArgs};
use dpdl_symbolic::ArbiterSettings;
use inputs::{Inputs, Ports};
use shm_types::topic;
use std::time::Duration;

#[derive(Parser)]
#[command(about = "DPDL-RT motion execution", version)]
struct Cli {
    #[command(flatten)]
    pipeline: PipelineArgs,
    /// Policy (default: the configured `[motion] policy`): expert, or vtcn (the learned
    /// low-level V-TCN: camera frames and joints, no world truth).
    #[arg(long)]
    policy: Option<PolicyKind>,
    /// The model directory (manifest.json + model.bpk); default: the shipped model,
    /// `models/vtcn-motion` (`single`: `models/vtcn-single`) beside the configuration's
    /// directory.
    #[arg(long)]
    model: Option<std::path::PathBuf>,
    /// The task whose goal the single V-TCN is given (default: the configured `[arbiter]
    /// task`); the other policies follow the arbiter's operators instead.
    #[arg(long)]
    task: Option<String>,
    /// CPU threads of a learned policy (on 2 cores the sim and its renderer need the other).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// A learned policy: write every query of the network (the frame's sim time, the
    /// operator, the joints shown, the answer) to FILE, one JSON object a line.
    #[arg(long, value_name = "FILE")]
    query_log: Option<std::path::PathBuf>,
    /// A learned policy: the goal is the mean of the running operator's answers so far,
    /// the i-th from the oldest weighted exp(-DECAY i) (temporal ensembling, Zhao et al.
    /// 2023; 0: all alike). Off: each answer is the goal. For `single` the running operator
    /// is the whole episode.
    #[arg(long, value_name = "DECAY")]
    temporal_ensemble: Option<f64>,
    /// A learned policy: ask the network while the arm has covered at most this share of
    /// the way from where the operator's run started to its goal, then keep the goal
    /// (default: the share the model was trained on, `dpdl-train --max-progress`; 1: ask
    /// on every frame).
    #[arg(long, value_name = "SHARE")]
    ask_until_progress: Option<f64>,
    /// The expert, collecting: on a share of the approaches (to an object, to the handle)
    /// stop first 10 to 50 % of the way short of the approach's end, each arm joint offset
    /// by up to this much, then go on to the end (DART-style demonstrations of a miss and
    /// its correction; see `dpdl_motion::detour`). Never for evaluation.
    #[arg(long, value_name = "RAD")]
    detour_rad: Option<f64>,
    /// With --detour-rad: the share of the approaches that detour.
    #[arg(long, default_value_t = 0.5, requires = "detour_rad")]
    detour_share: f64,
    /// With --detour-rad: the share of the detours that stop 10 to 40 % of the way past
    /// the approach's end instead of short of it (the arm past its end, the way back as
    /// its label).
    #[arg(long, default_value_t = 0.0, requires = "detour_rad")]
    detour_past_share: f64,
    /// With --detour-rad: the detours' seed (`scripts/collect --role` can pass `{seed}`, the
    /// scene's).
    #[arg(long, default_value_t = 0, requires = "detour_rad")]
    detour_seed: u64,
    /// Lockstep: longest wait for the decision answering a frame before holding, s
    /// (keep it below the sim's own lockstep timeout).
    #[arg(long, default_value_t = 2.0)]
    lockstep_timeout_s: f64,
}

/// The shipped low-level V-TCN and single V-TCN, relative to the configuration file's
/// directory.
const SHIPPED_MODEL: &str = "../models/vtcn-motion";
const SHIPPED_SINGLE: &str = "../models/vtcn-single";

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
    // The ground operators do not depend on the task (the kitchen's things are domain
    // constants): the configured task's grounding gives the operator table.
    let arbiter: ArbiterSettings = config.section()?;
    let task = cli.task.clone().unwrap_or_else(|| arbiter.task.clone());
    let ground = arbiter.task_world(&config.dir, &task)?.ground;
    let operators = OperatorTable::new(&ground);
    let learned = policy.is_learned();
    if learned {
        // Before burn's first use: its thread pool reads this once.
        // SAFETY: no other thread exists yet.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", cli.threads.max(1).to_string()) };
    }
    let model_dir = |shipped: &str| {
        (cli.model.clone()).unwrap_or_else(|| config.resolve(std::path::Path::new(shipped)))
    };
    // The flags that tune how a network is asked, refused for the expert.
    for (given, flag) in [
        (cli.query_log.is_some(), "--query-log"),
        (cli.temporal_ensemble.is_some(), "--temporal-ensemble"),
        (cli.ask_until_progress.is_some(), "--ask-until-progress"),
    ] {
        if given && !learned {
            let why = format!("{flag}: only a learned policy (vtcn, single) is queried");
            return Err(dpdl_rt::Refused::new(why).into());
        }
    }
    if cli.detour_rad.is_some() && policy != PolicyKind::Expert {
        let why = "--detour-rad: only the expert's demonstrations detour";
        return Err(dpdl_rt::Refused::new(why).into());
    }
    let refused = |e: anyhow::Error| dpdl_rt::Refused::new(e.to_string());
    let ensemble = cli.temporal_ensemble.map(learned::Ensemble::new);
    let ensemble = ensemble.transpose().map_err(refused)?;
    let window = cli.ask_until_progress.map(learned::AskWindow::new);
    let window = window.transpose().map_err(refused)?;
    // Created once the model is open, so that a refused model leaves no empty log.
    let query_log = || {
        cli.query_log
            .as_deref()
            .map(learned::QueryLog::create)
            .transpose()
    };
    let executor = Executor::new(
        match policy {
            PolicyKind::Expert => {
                let expert = Expert::new(ExpertPolicy::new(scene, panda));
                match cli.detour_rad {
                    None => Box::new(expert),
                    Some(rad) => Box::new(
                        Detours::new(expert, rad, cli.detour_share, limits, cli.detour_seed)
                            .and_then(|d| d.with_past_share(cli.detour_past_share))
                            .map_err(|e| dpdl_rt::Refused::new(format!("--detour-rad: {e}")))?,
                    ),
                }
            }
            PolicyKind::Vtcn => {
                let names: Vec<String> = ground.ops.iter().map(|o| o.to_string()).collect();
                let dir = model_dir(SHIPPED_MODEL);
                Box::new(
                    learned::VtcnPolicy::open(&dir, &names, limits)?
                        .with_log(query_log()?)
                        .with_ensemble(ensemble.clone())
                        .with_window(window.clone()),
                )
            }
            PolicyKind::Single => {
                let facts: Vec<String> = ground.facts.iter().map(|f| f.to_string()).collect();
                let dir = model_dir(SHIPPED_SINGLE);
                let goal = ground.goal_bits();
                Box::new(
                    learned::VtcnPolicy::open_single(&dir, &facts, goal, limits)?
                        .with_log(query_log()?)
                        .with_ensemble(ensemble.clone())
                        .with_window(window.clone()),
                )
            }
        },
        limits,
    );
    let controller = Controller::new(match m.retry_resting() {
        Some(after_s) => executor.with_retry_resting(after_s),
        None => executor,
    });
    // No arbiter: the whole task is one pseudo-operator.
    let whole_task = (!policy.takes_operators()).then(|| dpdl_motion::OperatorKey {
        name: "task".into(),
        args: vec![task.clone()],
    });
    let watchdog = match whole_task {
        Some(_) => m.watchdog().joint_state_only(),
        None => m.watchdog(),
    };

    // Realtime: SCHED_FIFO, so that each message wakes this process ahead of the rest; not
    // for a learned policy, whose milliseconds of inference would starve the sim.
    if !learned && let Some(warning) = config.realtime.apply(config.mode) {
        eprintln!("dpdl-motion: {warning}");
    }
    let pipeline = Pipeline::from_config(&config, "motion")?;
    let ports = Ports::open(&pipeline, learned)?;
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
        inputs: Inputs::new(
            &ports,
            &operators,
            watchdog,
            anticipate,
            dpdl_rt::ExpectedImage {
                width: config.camera.width,
                height: config.camera.height,
            },
        ),
        controller,
        joint_commands,
        waitset: &waitset,
        sent: 0,
        whole_task,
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
