//! The planning benchmark: planning time per task (A* and GBFS) and the arbiter's
//! operator-choice time per tick, on the kitchen domain and its tasks.

use anyhow::{Context, Result};
use clap::Args;
use dpdl_rt::{LatencyHistogram, monotonic_ns};
use dpdl_symbolic::{
    Arbiter, Domain, GroundTask, Limits, SearchKind, Task, Thresholds, crisp, plan,
};
use serde::Serialize;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct PlanArgs {
    /// Planning domain.
    #[arg(long, default_value = "config/domain/kitchen.pddl")]
    domain: PathBuf,
    /// Directory of task files.
    #[arg(long, default_value = "config/tasks")]
    tasks_dir: PathBuf,
    /// Tasks to measure.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "open-drawer,pick-spam,pick-sugar,put-away-spam,put-away-sugar,put-away-both"
    )]
    tasks: Vec<String>,
    /// Plans made per (task, search).
    #[arg(long, default_value_t = 200)]
    repeats: usize,
    /// Operator choices timed per task.
    #[arg(long, default_value_t = 100_000)]
    ticks: usize,
    /// Also write the results as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Serialize)]
struct PlanRow {
    task: String,
    search: &'static str,
    plan_length: usize,
    expanded: usize,
    samples: u64,
    p50_us: f64,
    p99_us: f64,
    max_us: f64,
}

#[derive(Serialize)]
struct ChoiceRow {
    task: String,
    states: usize,
    samples: u64,
    p50_us: f64,
    p99_us: f64,
    max_us: f64,
}

pub fn run(args: &PlanArgs) -> Result<()> {
    let domain = Domain::load(&args.domain)?;
    let mut plans = Vec::new();
    let mut choices = Vec::new();
    println!(
        "{:<16} {:<6} {:>6} {:>9} {:>10} {:>10} {:>10}",
        "task", "search", "length", "expanded", "p50_us", "p99_us", "max_us"
    );
    for name in &args.tasks {
        let path = args.tasks_dir.join(format!("{name}.toml"));
        let task = Task::load(&path, &domain).with_context(|| format!("task {name}"))?;
        let t = GroundTask::new(&domain, &task.problem)?;
        for (search, label) in [(SearchKind::Astar, "astar"), (SearchKind::Gbfs, "gbfs")] {
            let mut h = LatencyHistogram::new();
            let mut last = None;
            for _ in 0..args.repeats {
                let t0 = monotonic_ns();
                let p = plan(&t, &t.init, &t.goal, search, Limits::default())?;
                h.record_ns(monotonic_ns() - t0);
                last = Some(p);
            }
            let p = last.context("--repeats must be positive")?;
            let s = h.summary();
            println!(
                "{:<16} {:<6} {:>6} {:>9} {:>10.1} {:>10.1} {:>10.1}",
                name,
                label,
                p.ops.len(),
                p.expanded,
                s.p50_us,
                s.p99_us,
                s.max_us
            );
            plans.push(PlanRow {
                task: name.clone(),
                search: label,
                plan_length: p.ops.len(),
                expanded: p.expanded,
                samples: s.samples,
                p50_us: s.p50_us,
                p99_us: s.p99_us,
                max_us: s.max_us,
            });
        }
        // Operator choice: cycle through the states the plan passes, one decision a tick.
        let p = plan(&t, &t.init, &t.goal, SearchKind::Astar, Limits::default())?;
        let mut states = vec![crisp(&t, &t.init)];
        let mut s = t.init.clone();
        for &o in &p.ops {
            s = t.ops[o].apply(&s);
            states.push(crisp(&t, &s));
        }
        let mut arbiter = Arbiter::with_plan(
            t.clone(),
            &p.ops,
            Thresholds::default(),
            SearchKind::Astar,
            Limits::default(),
        )?;
        let mut h = LatencyHistogram::new();
        for i in 0..args.ticks {
            let probs = &states[i % states.len()];
            let t0 = monotonic_ns();
            let d = arbiter.decide(probs);
            h.record_ns(monotonic_ns() - t0);
            std::hint::black_box(d);
        }
        let s = h.summary();
        choices.push(ChoiceRow {
            task: name.clone(),
            states: states.len(),
            samples: s.samples,
            p50_us: s.p50_us,
            p99_us: s.p99_us,
            max_us: s.max_us,
        });
    }
    println!("\noperator choice per tick (states along the plan, cycled):");
    println!(
        "{:<16} {:>7} {:>9} {:>9} {:>9}",
        "task", "states", "p50_us", "p99_us", "max_us"
    );
    for c in &choices {
        println!(
            "{:<16} {:>7} {:>9.2} {:>9.2} {:>9.1}",
            c.task, c.states, c.p50_us, c.p99_us, c.max_us
        );
    }
    if let Some(path) = &args.json {
        let v = serde_json::json!({ "planning": plans, "choice": choices });
        std::fs::write(path, serde_json::to_string_pretty(&v)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
