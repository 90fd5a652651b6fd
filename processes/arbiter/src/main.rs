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

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use dpdl_codec::OperatorTable;
use dpdl_rt::{
    Pipeline, PipelineConfig, Refusals, Refused, StreamKind, monotonic_ns, shutdown, wait_for_input,
};
use dpdl_symbolic::{
    Arbiter, ArbiterSettings, ArbiterStep, Decision, Domain, Frame, GroundTask, Limits, Problem,
    RldsChain, SearchKind, Task, TaskWorld, plan,
};
use shm_types::{Header, OperatorCommand, PredicateState, topic};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(about = "DPDL-RT symbolic arbiter", version)]
struct Cli {
    /// Pipeline configuration.
    #[arg(long, default_value = "config/pipeline.toml", global = true)]
    config: PathBuf,
    /// Task to run (a file in the configured tasks directory, without `.toml`).
    #[arg(long, global = true)]
    task: Option<String>,
    /// Search: astar or gbfs (default: the configuration's).
    #[arg(long, global = true)]
    search: Option<SearchKind>,
    /// Override the configured service prefix.
    #[arg(long, global = true)]
    prefix: Option<String>,
    /// Override the configured mode. In lockstep every decision is published (the motion
    /// process answers each frame's tick only after the decision for that frame).
    #[arg(long)]
    mode: Option<String>,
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

#[derive(Subcommand)]
enum Command {
    /// Print a plan (no IPC): the task's RLDS chain, or with --domain/--problem any PDDL problem.
    Plan {
        /// A PDDL domain (with --problem), instead of a task.
        #[arg(long, requires = "problem")]
        domain: Option<PathBuf>,
        /// A PDDL problem for --domain.
        #[arg(long, requires = "domain")]
        problem: Option<PathBuf>,
        /// Also print the ground fact table (the wire order of predicate bits).
        #[arg(long)]
        facts: bool,
    },
    /// Print the ground fact table as JSON (no IPC): the wire order of `PredicateState`
    /// bits and its table hash, for perception processes written outside this workspace.
    Facts,
    /// Write the task as standard PDDL (domain.pddl without :run-condition, problem.pddl)
    /// into a directory, for outside planners such as Fast Downward.
    Export {
        /// Directory to write into (created if missing).
        #[arg(long)]
        out: PathBuf,
    },
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Some(Command::Plan {
            domain: Some(d),
            problem: Some(p),
            ..
        }) => plan_pddl(d, p, cli.search.unwrap_or(SearchKind::Astar)),
        Some(Command::Plan { facts, .. }) => plan_task(&cli, *facts),
        Some(Command::Facts) => print_facts(&cli),
        Some(Command::Export { out }) => export(&cli, out),
        None => run(&cli),
    };
    dpdl_rt::exit::finish("dpdl-arbiter", result.map(|()| true))
}

fn plan_or_unsolvable(task: &GroundTask, search: SearchKind) -> Result<dpdl_symbolic::Plan> {
    match plan(task, &task.init, &task.goal, search, Limits::default()) {
        Ok(p) => Ok(p),
        Err(e @ dpdl_symbolic::SymbolicError::NoPlan(_)) => Err(anyhow::Error::new(Refused::new(
            "the problem is unsolvable",
        ))
        .context(e.to_string())),
        Err(e) => Err(e.into()),
    }
}

fn plan_pddl(domain: &Path, problem: &Path, search: SearchKind) -> Result<()> {
    let d = Domain::load(domain)?;
    let p = Problem::load(problem, &d)?;
    let t = GroundTask::new(&d, &p)?;
    let pl = plan_or_unsolvable(&t, search)?;
    for &o in &pl.ops {
        println!("{}", t.ops[o]);
    }
    println!("plan length: {}", pl.ops.len());
    Ok(())
}

/// Loads the configuration and the task named on the command line (or configured).
fn load(cli: &Cli) -> Result<Loaded> {
    let mut config = PipelineConfig::load(&cli.config)?;
    config
        .apply_flags(cli.prefix.as_deref(), cli.mode.as_deref())
        .map_err(anyhow::Error::msg)?;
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
struct Loaded {
    config: PipelineConfig,
    settings: ArbiterSettings,
    domain: Domain,
    task: Task,
    ground: GroundTask,
    search: SearchKind,
}

fn plan_task(cli: &Cli, facts: bool) -> Result<()> {
    let Loaded {
        task,
        ground: t,
        search,
        ..
    } = load(cli)?;
    let pl = plan_or_unsolvable(&t, search)?;
    let chain = RldsChain::regress(&t, &pl.ops, &t.goal)?;
    println!("task {}: {}", task.name, task.description);
    println!(
        "start: {}",
        t.init
            .iter()
            .map(|f| t.facts[f].to_string())
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!(
        "plan ({} operators, {search:?}, {} states expanded), lowest priority first:",
        pl.ops.len(),
        pl.expanded
    );
    print!("{}", chain.describe(&t));
    if facts {
        println!(
            "ground facts (wire order of PredicateState bits), table hash {:#018x}:",
            t.table_hash()
        );
        print!("{}", t.fact_table());
    }
    Ok(())
}

fn print_facts(cli: &Cli) -> Result<()> {
    let Loaded {
        task, ground: t, ..
    } = load(cli)?;
    let facts: Vec<_> = t
        .facts
        .iter()
        .map(|f| serde_json::json!({"predicate": f.predicate, "args": f.args}))
        .collect();
    let table = serde_json::json!({
        "task": task.name,
        "table_hash": t.table_hash(),
        "facts": facts,
    });
    println!("{table}");
    Ok(())
}

fn export(cli: &Cli, out: &Path) -> Result<()> {
    let Loaded { domain, task, .. } = load(cli)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let write = |name: &str, text: String| {
        let path = out.join(name);
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
    };
    write("domain.pddl", domain.to_pddl(false))?;
    write("problem.pddl", task.problem.to_pddl(&domain))?;
    println!("wrote {0}/domain.pddl and {0}/problem.pddl", out.display());
    Ok(())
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
    let lockstep = config.mode == dpdl_rt::Mode::Lockstep;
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
    let hash = ground.table_hash();
    let facts = ground.num_facts();
    anyhow::ensure!(
        facts <= shm_types::MAX_PREDICATES,
        "the domain has {facts} ground facts; the wire carries at most {}",
        shm_types::MAX_PREDICATES
    );
    let initial = plan_or_unsolvable(&ground, search)?;
    let arbiter = Arbiter::with_plan(ground, &initial.ops, thresholds, search, Limits::default())?;
    let mut trace = match &cli.trace {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => None,
    };

    // Predicates come at the camera's rate: rate-aware, sleep until they are due, then poll.
    let mut anticipate = config
        .realtime
        .anticipator(config.mode, config.rates.camera_hz as f64)?;
    let publish_every = lockstep || anticipate.is_some();
    let table = OperatorTable::new(arbiter.task());
    let mut step = paced(cli, a.confirm_s, ArbiterStep::new(arbiter, publish_every))?;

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
        "dpdl-arbiter: task {} ({} operators planned), prefix {}, table hash {hash:#018x}",
        task.name,
        initial.ops.len(),
        pipeline.prefix()
    );

    let mut last: Option<OperatorCommand> = None;
    let mut last_sent = Instant::now();
    let mut refused = Refusals::new("dpdl-arbiter", "a predicate state");
    while !shutdown::requested() {
        // At most 500 ms, so that shutdown is noticed.
        wait_for_input(
            &waitset,
            anticipate.as_mut(),
            monotonic_ns() + 500_000_000,
            || predicates.has_samples(),
        )?;
        // Due by the clock, not by the interval's event (a rate-aware wait does not
        // take events while it sleeps).
        let beat = last_sent.elapsed() >= heartbeat_period;
        operator.serve_late_joiners()?;
        let mut newest = None;
        predicates.drain(|p| newest = Some(*p))?;
        if let (Some(a), Some(p)) = (anticipate.as_mut(), &newest) {
            a.arrived(p.header.publish_ns);
        }
        if let Some(p) = newest {
            // Any process may publish predicates: a message from another table, or with a
            // probability that is no probability (a learned backend's NaN), is refused
            // whole, counted, and logged at a falling rate.
            let probs = match p.checked(hash, facts) {
                Ok(probs) => probs,
                Err(why) => {
                    refused.log(format_args!(
                        "{why} (expected table {hash:#018x}, {facts} facts)"
                    ));
                    continue;
                }
            };
            let frame = Frame {
                probs,
                sim_time_ns: p.header.sim_time_ns,
                disturbance_id: p.header.trace.disturbance_id,
            };
            let out = step.step(frame, beat);
            // The command answers this frame (lockstep matches ticks), held choice or not.
            let header = Header {
                trace: p.header.trace,
                sim_time_ns: p.header.sim_time_ns,
                ..Default::default()
            };
            let cmd = table.encode(out.choice, header);
            if out.publish {
                operator.publish(&cmd)?;
                last_sent = Instant::now();
            }
            if let Some(w) = trace.as_mut() {
                write_trace(w, step.arbiter(), &p, probs, out.decision, out.changed)?;
            }
            last = Some(cmd);
        } else if beat && let Some(cmd) = &last {
            operator.publish(cmd)?;
            last_sent = Instant::now();
        }
    }
    if let Some(mut w) = trace {
        w.flush()?;
    }
    eprintln!(
        "dpdl-arbiter: stopped ({} replans, {} predicate states refused)",
        step.arbiter().replans(),
        refused.count()
    );
    Ok(())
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

fn write_trace(
    w: &mut impl Write,
    arbiter: &Arbiter,
    p: &PredicateState,
    probs: &[f32],
    d: Decision,
    changed: bool,
) -> Result<()> {
    let t = arbiter.task();
    let (chosen, step) = match d {
        Decision::Run { op, step } => {
            (serde_json::Value::String(t.ops[op].to_string()), Some(step))
        }
        Decision::GoalReached => (serde_json::Value::String("goal-reached".into()), None),
        Decision::NoPlan => (serde_json::Value::String("no-plan".into()), None),
    };
    let below = match d {
        Decision::Run { step, .. } => Some(step),
        _ => None,
    };
    let line = serde_json::json!({
        "t_ns": monotonic_ns(),
        "frame_seq": p.header.trace.frame_seq,
        "predicates_seq": p.header.seq,
        "true": probs.iter().enumerate().filter(|(_, v)| **v >= 0.5).map(|(f, _)| t.facts[f].to_string()).collect::<Vec<_>>(),
        "uncertain": probs.iter().enumerate().filter(|(_, v)| **v > 0.0 && **v < 1.0).map(|(f, v)| (t.facts[f].to_string(), *v)).collect::<Vec<_>>(),
        "chosen": chosen,
        "step": step,
        "changed": changed,
        "epoch": arbiter.epoch(),
        "replans": arbiter.replans(),
        "unmet_above": arbiter.unmet_above(below, probs),
        "replan_error": arbiter.last_error(),
    });
    writeln!(w, "{line}")?;
    Ok(())
}
