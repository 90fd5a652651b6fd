//! `dpdl-run`: the supervisor behind `scripts/run-pipeline` and `scripts/eval`.
//!
//! `dpdl-run [--task T --seed N --mode M ...]` runs one episode: it starts the four roles
//! of the graph in the pipeline configuration (`[roles.*]`, in the order it gives: the sim
//! last),
//! shows the operators as the arbiter chooses them with the predicates that changed, and
//! ends on success (the arbiter reports the goal and the world's ground truth agrees), on
//! a failure (a role exits, a timeout) or on Ctrl-C, stopping every role and leaving no
//! shared memory of its prefix behind. Exit status: 0 success, 1 failure, 2 bad arguments.
//!
//! `dpdl-run eval` runs every task over seeded scenes in lockstep, several pipelines at a
//! time with distinct prefixes, and prints the success table; `eval --matrix paper` runs
//! the paper's Table II (columns: systems, rows: tasks), or one `--shard` of it, and
//! `dpdl-run merge` joins the shards' parts.

mod batch;
mod cli;
mod control;
mod episode;
mod eval_matrix;
mod figure;
mod launcher;
mod matrix;
mod monitor;
mod names;
mod preflight;
mod setup;
mod soak;
mod stall;

use anyhow::{Context, Result};
use clap::Parser;
use cli::{Cli, Command, RunArgs};
use dpdl_rt::Refused;
use episode::{Spec, Terminal};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::time::Duration;

pub(crate) use setup::{check, load_config, scenario};

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Command::Swap {
            role,
            prefix,
            command,
        }) => control::swap(&role, prefix, command),
        Some(Command::Soak {
            common,
            episodes,
            task,
            first_seed,
            mode,
            disturb_share,
            prefix,
            json,
        }) => soak::command(
            &common,
            (episodes, disturb_share),
            (task, first_seed, mode),
            prefix,
            json,
        ),
        Some(Command::Eval {
            common,
            seeds,
            first_seed,
            jobs,
            json,
            matrix: Some(matrix),
            shard,
            figure,
            ..
        }) => eval_matrix::run(
            &common,
            &matrix,
            (seeds, first_seed),
            jobs,
            shard,
            &eval_matrix::Outputs { json, figure },
        ),
        Some(Command::Eval {
            common,
            seeds,
            first_seed,
            tasks,
            jobs,
            json,
            matrix: None,
            ..
        }) => batch::eval(&common, seeds, first_seed, tasks, jobs, json),
        Some(Command::Merge {
            parts,
            json,
            figure,
        }) => eval_matrix::merge(&parts, &eval_matrix::Outputs { json, figure }),
        Some(Command::Collect {
            common,
            episodes,
            out,
            jobs,
            rate,
            first_seed,
            tasks,
            dwell_max_s,
            shared_scenes,
            shard,
        }) => batch::collect(
            &common,
            episodes,
            &out,
            (jobs, shard),
            (rate, dwell_max_s),
            (first_seed, shared_scenes),
            tasks,
        ),
        None => run_one(&cli.run),
    };
    dpdl_rt::exit::finish("dpdl-run", result)
}

fn run_one(a: &RunArgs) -> Result<bool> {
    if a.check {
        return preflight::preflight(a);
    }
    let scenario = scenario(&a.common)?;
    let task = a
        .task
        .clone()
        .or_else(|| scenario.as_ref().map(|s| s.1.clone()))
        .unwrap_or_else(|| "put-away-sugar".into());
    let config = check(&a.common, std::slice::from_ref(&task))?;
    let prefix = a
        .prefix
        .clone()
        .unwrap_or_else(|| format!("dpdl-run-{}", std::process::id()));
    config.clone().set_prefix(&prefix).map_err(Refused)?;
    let spec = Spec {
        config_path: a.common.config.clone(),
        task,
        scenario: scenario.map(|s| s.0),
        record: a.record.clone().map(|p| (p, a.record_rate)),
        view: a.common.view,
        seed: a.seed,
        mode: a.mode,
        perception: a.common.perception,
        motion: a.common.motion,
        log_dir: a
            .logs
            .clone()
            .unwrap_or_else(|| PathBuf::from("target/runs").join(&prefix)),
        prefix,
        timeout_s: a.common.timeout,
        max_sim_s: a.common.max_sim_s,
        dwell_max_s: None,
    };
    let bar = ProgressBar::new_spinner();
    bar.set_style(ProgressStyle::with_template("{spinner} {msg}").context("progress style")?);
    bar.enable_steady_tick(Duration::from_millis(200));
    let progress = Terminal { bar };
    progress.line(format!(
        "DPDL-RT: task {} seed {} in {} mode, perception {}, motion {}, prefix {} (logs in {})",
        spec.task,
        spec.seed,
        spec.mode,
        spec.perception,
        spec.motion,
        spec.prefix,
        spec.log_dir.display()
    ));
    let outcome = episode::run(&config, &spec, &progress)?;
    progress.bar.finish_and_clear();
    println!(
        "{} after {:.2} s of sim time, {:.2} s of wall time ({:.1}x real time), {} operators, {} replans, {} restarts: {}",
        if outcome.success { "SUCCESS" } else { "FAILED" },
        outcome.sim_time_s,
        outcome.wall_time_s,
        outcome.sim_time_s / outcome.wall_time_s.max(1e-9),
        outcome.operators.len(),
        outcome.replans,
        outcome.restarts.len(),
        outcome.reason
    );
    if let Some(path) = &a.result {
        write_json(path, &outcome)?;
    }
    Ok(outcome.success)
}

pub(crate) fn write_json(path: &PathBuf, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}
