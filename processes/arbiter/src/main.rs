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

mod loaded;
mod offline;
mod serve;
mod trace;

pub(crate) use loaded::{Loaded, load};

use anyhow::{Context, Result};
use clap::Parser;
use dpdl_rt::{Mode, Pipeline, PipelineArgs, StreamKind};
use dpdl_symbolic::SearchKind;
use offline::Command;
use shm_types::topic;
use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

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
    let (mut wire, planned) = serve::wire_arbiter(cli, &a, ground, search, publish_every)?;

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

    let refused = serve::serve(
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
