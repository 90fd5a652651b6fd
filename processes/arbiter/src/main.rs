//! `dpdl-arbiter`: symbolic arbitration.
//!
//! Run mode: plans the task's goal, then at every `PredicateState` picks the
//! highest-priority operator that may run (the paper's Algorithm 1) and publishes it as an
//! `OperatorCommand` at once when the choice changes, and at the heartbeat rate otherwise
//! (every decision in lockstep, and with rate-aware waits, where motion's poll for it
//! needs to know when to stop).
//!
//! `plan` mode (no IPC): prints a task's plan and every operator's entry and run
//! conditions, or plans any PDDL domain/problem of the supported subset.

mod offline;
mod trace;

use anyhow::{Context, Result, bail};
use clap::Parser;
use dpdl_codec::WireArbiter;
use dpdl_rt::ports::Ipc;
use dpdl_rt::{Anticipator, Reader, Writer};
use dpdl_rt::{
    Mode, Pipeline, PipelineArgs, PipelineConfig, Refusals, StreamKind, monotonic_ns, shutdown,
    wait_for_input,
};
use dpdl_symbolic::{
    Arbiter, ArbiterSettings, ArbiterStep, Domain, GroundTask, Limits, SearchKind, Task, TaskWorld,
};
use iceoryx2::prelude::WaitSet;
use offline::Command;
use shm_types::{OperatorCommand, PredicateState, topic};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(about = "DPDL-RT symbolic arbiter", version)]
pub(crate) struct Cli {
    #[command(flatten)]
    pipeline: PipelineArgs,
    /// Task to run (a file in the configured tasks directory, without `.toml`).
    #[arg(long, global = true)]
    task: Option<String>,
    /// Search: astar or gbfs (default: the configuration's).
    #[arg(long, global = true)]
    search: Option<SearchKind>,
    /// Write a decision trace (JSON lines) to this file.
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Demonstration pacing (for collecting training data, not for evaluation): after the
    /// choice changes, keep publishing the previous one for a random 0..S seconds of sim
    /// time, so that recordings show the arm at rest at operators' end states.
    #[arg(long, value_name = "S")]
    dwell_max_s: Option<f64>,
    /// Seed of the dwell times (scripts/collect passes the scene seed).
    #[arg(long, default_value_t = 0)]
    dwell_seed: u64,
    /// Decision debounce: a change of operator is published once the arbiter has made the
    /// new choice on every frame for S seconds of sim time (0: at once). Default: the
    /// configured `[arbiter] confirm_s`.
    #[arg(long, value_name = "S")]
    confirm_s: Option<f64>,
    /// Entering an operator needs p >= P for each needed predicate. Default: the
    /// configured `[arbiter] enter_threshold`.
    #[arg(long, value_name = "P")]
    enter_threshold: Option<f32>,
    #[command(subcommand)]
    command: Option<Command>,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Some(Command::Plan {
            domain: Some(d),
            problem: Some(p),
            ..
        }) => offline::plan_pddl(d, p, cli.search.unwrap_or(SearchKind::Astar)),
        Some(Command::Plan { facts, .. }) => offline::plan_task(&cli, *facts),
        Some(Command::Facts) => offline::print_facts(&cli),
        Some(Command::Export { out }) => offline::export(&cli, out),
        None => run(&cli),
    };
    dpdl_rt::exit::finish("dpdl-arbiter", result.map(|()| true))
}

/// Loads the configuration and the task named on the command line (or configured).
pub(crate) fn load(cli: &Cli) -> Result<Loaded> {
    let config = cli.pipeline.load()?;
    let settings: ArbiterSettings = config.section()?;
    let name = cli.task.clone().unwrap_or_else(|| settings.task.clone());
    let TaskWorld {
        domain,
        task,
        ground,
    } = settings.task_world(&config.dir, &name)?;
    let search = cli.search.unwrap_or(settings.search);
    Ok(Loaded {
        config,
        settings,
        domain,
        task,
        ground,
        search,
    })
}

/// The configuration, the arbiter's settings and the task to run.
pub(crate) struct Loaded {
    config: PipelineConfig,
    settings: ArbiterSettings,
    domain: Domain,
    task: Task,
    ground: GroundTask,
    search: SearchKind,
}

fn run(cli: &Cli) -> Result<()> {
    let Loaded {
        config,
        settings: a,
        task,
        ground,
        search,
        ..
    } = load(cli)?;
    let mut trace = match &cli.trace {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => None,
    };
    // Predicates come at the camera's rate: rate-aware, sleep until they are due, then poll.
    let anticipate = config
        .realtime
        .anticipator(config.mode, config.rates.camera_hz as f64)?;
    // Every decision goes out in lockstep (motion answers a frame's tick only after the
    // decision on it) and to a rate-aware reader (which must know when to stop polling).
    let publish_every = config.mode == Mode::Lockstep || anticipate.is_some();
    let (mut wire, planned) = wire_arbiter(cli, &a, ground, search, publish_every)?;

    // Realtime: SCHED_FIFO, so that each message wakes this process ahead of the rest.
    if let Some(warning) = config.realtime.apply(config.mode) {
        eprintln!("dpdl-arbiter: {warning}");
    }
    let pipeline = Pipeline::from_config(&config, "arbiter")?;
    let predicates = pipeline.reader(topic::PREDICATES, StreamKind::State)?;
    let operator = pipeline.writer(topic::OPERATOR)?;
    let waitset = pipeline.waitset()?;
    let _on_predicates = waitset.attach_notification(&predicates)?;
    let _on_joiner =
        waitset.attach_notification(operator.connect_listener().context("state writer")?)?;
    let heartbeat_period = Duration::from_secs_f64(1.0 / a.heartbeat_hz);
    let _heartbeat = waitset.attach_interval(heartbeat_period)?;
    eprintln!(
        "dpdl-arbiter: task {} ({planned} operators planned), prefix {}, table hash {:#018x}",
        task.name,
        pipeline.prefix(),
        wire.table().hash()
    );

    let refused = serve(
        &waitset,
        anticipate,
        (&predicates, &operator),
        &mut wire,
        trace.as_mut(),
        heartbeat_period,
    )?;
    if let Some(mut w) = trace {
        w.flush()?;
    }
    eprintln!(
        "dpdl-arbiter: stopped ({} replans, {} predicate states refused)",
        wire.arbiter().replans(),
        refused
    );
    Ok(())
}

/// The loop: every predicate state answered, the last answer repeated at the heartbeat
/// rate when none comes. Returns how many predicate states were refused.
fn serve(
    waitset: &WaitSet<Ipc>,
    mut anticipate: Option<Anticipator>,
    (predicates, operator): (&Reader<PredicateState>, &Writer<OperatorCommand>),
    wire: &mut WireArbiter,
    mut trace: Option<&mut BufWriter<File>>,
    heartbeat_period: Duration,
) -> Result<u64> {
    let (hash, facts) = (wire.table().hash(), wire.arbiter().task().num_facts());
    let mut last_sent = Instant::now();
    let mut refused = Refusals::new("dpdl-arbiter", "a predicate state");
    while !shutdown::requested() {
        // At most 500 ms, so that shutdown is noticed.
        let deadline_ns = monotonic_ns() + 500_000_000;
        wait_for_input(waitset, anticipate.as_mut(), deadline_ns, || {
            predicates.has_samples()
        })?;
        // Due by the clock, not by the interval's event (a rate-aware wait does not
        // take events while it sleeps).
        let beat = last_sent.elapsed() >= heartbeat_period;
        operator.serve_late_joiners()?;
        let mut newest = None;
        predicates.drain(|p| newest = Some(*p))?;
        let send = match &newest {
            Some(p) => {
                if let Some(a) = anticipate.as_mut() {
                    a.arrived(p.header.publish_ns);
                }
                match wire.answer(p, beat) {
                    Ok(answer) => {
                        if let Some(w) = trace.as_mut() {
                            trace::write(w, wire.arbiter(), p, answer)?;
                        }
                        answer.publish.then_some(answer.command)
                    }
                    Err(why) => {
                        let expected = format!("expected table {hash:#018x}, {facts} facts");
                        refused.log(format_args!("{why} ({expected})"));
                        None
                    }
                }
            }
            None => wire.last().copied().filter(|_| beat),
        };
        if let Some(cmd) = send {
            operator.publish(&cmd)?;
            last_sent = Instant::now();
        }
    }
    Ok(refused.count())
}

/// The arbiter of the task's initial plan behind its wire step (and how many operators
/// that plan has), with the command line's thresholds and pacing.
fn wire_arbiter(
    cli: &Cli,
    a: &ArbiterSettings,
    ground: GroundTask,
    search: SearchKind,
    publish_every: bool,
) -> Result<(WireArbiter, usize)> {
    let mut thresholds = a.thresholds();
    if let Some(enter) = cli.enter_threshold {
        if !(thresholds.stay..=1.0).contains(&enter) {
            bail!(
                "--enter-threshold must be within stay_threshold ({})..=1, not {enter}",
                thresholds.stay
            );
        }
        thresholds.enter = enter;
    }
    let facts = ground.num_facts();
    anyhow::ensure!(
        facts <= shm_types::MAX_PREDICATES,
        "the domain has {facts} ground facts; the wire carries at most {}",
        shm_types::MAX_PREDICATES
    );
    let initial = offline::plan_or_unsolvable(&ground, search)?;
    let arbiter = Arbiter::with_plan(ground, &initial.ops, thresholds, search, Limits::default())?;
    let step = paced(cli, a.confirm_s, ArbiterStep::new(arbiter, publish_every))?;
    Ok((WireArbiter::new(step), initial.ops.len()))
}

/// The step with the debounce (`--confirm-s`, else the configured one) and, when
/// collecting, the demonstration pacing, in that order.
fn paced(cli: &Cli, configured_confirm_s: f64, step: ArbiterStep) -> Result<ArbiterStep> {
    let confirm_s = cli.confirm_s.unwrap_or(configured_confirm_s);
    if !(confirm_s.is_finite() && (0.0..=60.0).contains(&confirm_s)) {
        bail!("--confirm-s must be within 0..=60 s, not {confirm_s}");
    }
    let mut step = step.with_debounce(confirm_s);
    if confirm_s > 0.0 {
        eprintln!(
            "dpdl-arbiter: a change of operator is published once chosen for {confirm_s} s of sim time (the goal's being reached at once)"
        );
    }
    if let Some(max_s) = cli.dwell_max_s {
        if !(max_s.is_finite() && (0.0..=60.0).contains(&max_s)) {
            bail!("--dwell-max-s must be within 0..=60 s, not {max_s}");
        }
        step = step.with_pacing(max_s, cli.dwell_seed);
        eprintln!(
            "dpdl-arbiter: demonstration pacing: each change of choice held 0..{max_s} s of sim time"
        );
    }
    Ok(step)
}
