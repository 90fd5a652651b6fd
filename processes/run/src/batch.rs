//! `dpdl-run eval` and `dpdl-run collect`: many lockstep episodes, several pipelines at a
//! time with distinct prefixes (a worker pool), then the success table or the
//! demonstrations' index.

use crate::cli::{COLLECT_TASKS, Common, TASKS};
use crate::episode::{self, Outcome, Quiet, Spec};
use crate::matrix::Shard;
use crate::{check, scenario, write_json};
use anyhow::{Context, Result, bail};
use dpdl_rt::{Mode, PipelineConfig, Refused};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The spec of a pooled lockstep episode (`kind`: eval, collect): its own prefix per job
/// and its logs under `target/runs/<kind>-<pid>/<task>-<seed>`; no scenario, no recording.
pub(crate) fn pool_spec(common: &Common, kind: &str, job: usize, task: &str, seed: u64) -> Spec {
    let pid = std::process::id();
    Spec {
        config_path: common.config.clone(),
        task: task.to_string(),
        scenario: None,
        record: None,
        view: common.view,
        seed,
        mode: Mode::Lockstep,
        perception: common.perception,
        motion: common.motion,
        log_dir: PathBuf::from("target/runs")
            .join(format!("{kind}-{pid}"))
            .join(format!("{task}-{seed}")),
        prefix: format!("dpdl-{kind}-{pid}-{job}"),
        timeout_s: common.timeout,
        max_sim_s: common.max_sim_s,
        dwell_max_s: None,
    }
}

/// Refuses a live view for parallel pipelines: they would all serve on one address.
pub(crate) fn one_view(common: &Common, jobs: usize) -> Result<()> {
    match common.view {
        Some(addr) if jobs > 1 => Err(Refused::new(format!(
            "--view {addr} serves one pipeline: use it with --jobs 1, or start dpdl-view --prefix dpdl-<kind>-<pid>-<job> for one of the pipelines"
        ))
        .into()),
        _ => Ok(()),
    }
}

/// What a pool ran: the outcomes with their items' indices, and the items that could not
/// be run at all, with why.
pub(crate) type Pooled = (Vec<(usize, Outcome)>, Vec<(usize, String)>);

/// Runs the lockstep episodes `work`, `jobs` at a time, each with the spec
/// `spec(job, item)`, under a progress bar; returns the outcomes with the index of their
/// item in `work` (in completion order) and the items that could not be run at all (with
/// their index and why).
pub(crate) fn run_pool<W: Sync>(
    config: &PipelineConfig,
    work: &[W],
    jobs: usize,
    spec: impl Fn(usize, &W) -> Spec + Sync,
) -> Result<Pooled> {
    let bar = ProgressBar::new(work.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} episodes, {elapsed} elapsed, ~{eta} left  {msg}",
        )
        .context("progress style")?,
    );
    let bar = &bar;
    let next = AtomicUsize::new(0);
    let outcomes: Mutex<Vec<(usize, Outcome)>> = Mutex::new(Vec::new());
    let errors: Mutex<Vec<(usize, String)>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for job in 0..jobs {
            let (next, outcomes, errors, spec) = (&next, &outcomes, &errors, &spec);
            s.spawn(move || {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(item) = work.get(i) else {
                        break;
                    };
                    if dpdl_rt::shutdown::requested() {
                        break;
                    }
                    let spec = spec(job, item);
                    let (task, seed) = (&spec.task, spec.seed);
                    match episode::run(config, &spec, &Quiet) {
                        Ok(o) => {
                            if !o.success {
                                bar.println(format!("{task} seed {seed}: FAILED: {}", o.reason));
                            }
                            outcomes
                                .lock()
                                .expect("no panics while locked")
                                .push((i, o));
                        }
                        Err(e) => {
                            bar.println(format!("{task} seed {seed}: ERROR: {e:#}"));
                            errors
                                .lock()
                                .expect("no panics while locked")
                                .push((i, format!("{task} {seed}: {e:#}")));
                        }
                    }
                    bar.inc(1);
                }
            });
        }
    });
    bar.finish_and_clear();
    Ok((
        outcomes.into_inner().expect("threads joined"),
        errors.into_inner().expect("threads joined"),
    ))
}

/// The pool's results without their items' indices.
fn drop_index(
    outcomes: Vec<(usize, Outcome)>,
    errors: Vec<(usize, String)>,
) -> (Vec<Outcome>, Vec<String>) {
    (
        outcomes.into_iter().map(|(_, o)| o).collect(),
        errors.into_iter().map(|(_, e)| e).collect(),
    )
}

/// Episodes to run: (task, seed).
type Work = Vec<(String, u64)>;

/// The tasks asked for; with none, a scenario's own task, else `default`.
fn tasks_or(
    tasks: Vec<String>,
    scenario: &Option<(PathBuf, String)>,
    default: &[&str],
) -> Vec<String> {
    match (scenario, tasks.is_empty()) {
        (_, false) => tasks,
        (Some((_, t)), true) => vec![t.clone()],
        (None, true) => default.iter().map(|s| s.to_string()).collect(),
    }
}

/// `collect`: demonstrations as MCAP episodes plus an index.
pub fn collect(
    common: &Common,
    episodes: usize,
    out: &std::path::Path,
    (jobs, shard): (usize, Option<Shard>),
    (rate, dwell_max_s): (f64, f64),
    (first_seed, shared_scenes): (u64, bool),
    tasks: Vec<String>,
) -> Result<bool> {
    // As eval: a scenario without --tasks demonstrates the scenario's own task.
    let tasks = tasks_or(tasks, &scenario(common)?, &COLLECT_TASKS);
    let config = check(common, &tasks)?;
    if jobs == 0 || episodes == 0 {
        return Err(Refused::new("--jobs and --episodes must be at least 1").into());
    }
    one_view(common, jobs)?;
    if !(rate > 0.0 && rate.is_finite()) {
        return Err(Refused::new("--rate must be above 0 (frames per second of sim time)").into());
    }
    if !(dwell_max_s.is_finite() && (0.0..=60.0).contains(&dwell_max_s)) {
        return Err(Refused::new("--dwell-max-s must be within 0..=60 s").into());
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut work = collect_work(&config, &tasks, episodes, first_seed, shared_scenes)?;
    if let Some(s) = shard {
        work = s.take(&work).into_iter().map(|(_, w)| w).collect();
    }
    let file_of = |task: &str, seed: u64| out.join(format!("{task}-seed{seed:04}.mcap"));
    let t0 = std::time::Instant::now();
    let (outcomes, errors) = run_pool(&config, &work, jobs, |job, (task, seed)| Spec {
        record: Some((file_of(task, *seed), rate)),
        dwell_max_s: (dwell_max_s > 0.0).then_some(dwell_max_s),
        ..pool_spec(common, "collect", job, task, *seed)
    })?;
    let (outcomes, errors) = drop_index(outcomes, errors);
    let wall_s = t0.elapsed().as_secs_f64();
    let (index, bytes, unreadable) = read_back(&work, &outcomes, file_of);
    let ok = index.iter().filter(|e| e["success"] == true).count();
    let sim_s: f64 = outcomes.iter().map(|o| o.sim_time_s).sum();
    let job_wall_s: f64 = outcomes.iter().map(|o| o.wall_time_s).sum();
    let x_realtime = sim_s / job_wall_s.max(1e-9);
    let median_bytes = median(bytes.clone());
    let summary = serde_json::json!({
        "episodes": index,
        // What made the labels: training keeps the failed episodes of a learned
        // perception's runs, and leaves out the oracle's.
        "perception": common.perception,
        "motion": common.motion,
        "rate_hz": rate,
        "dwell_max_s": dwell_max_s,
        "shared_scenes": shared_scenes,
        "shard": shard,
        "tasks": tasks,
        "succeeded": ok,
        "wall_s": wall_s,
        "jobs": jobs,
        "sim_s": sim_s,
        "x_realtime_per_job": x_realtime,
        "median_bytes": median_bytes,
        "errors": errors,
        "unreadable": unreadable,
    });
    write_json(&out.join("index.json"), &summary)?;
    println!(
        "collected {} episodes into {} ({ok} succeeded; failed ones are kept and flagged in index.json)",
        index.len(),
        out.display()
    );
    println!(
        "  {sim_s:.1} s of sim time in {wall_s:.1} s of wall time with {jobs} job(s): {x_realtime:.1}x real time per job"
    );
    println!(
        "  {:.1} MB per episode (median), {:.1} MB in all, images at {rate} Hz",
        median_bytes / 1e6,
        bytes.iter().sum::<f64>() / 1e6
    );
    for e in errors.iter().chain(&unreadable) {
        println!("  error: {e}");
    }
    if dpdl_rt::shutdown::requested() {
        bail!("interrupted after {} episodes", outcomes.len());
    }
    Ok(errors.is_empty() && unreadable.is_empty())
}

/// The tasks in turn, each on the next seed whose scene does not already satisfy its goal:
/// one seed cursor for all tasks (a scene per episode), or one per task (shared scenes).
fn collect_work(
    config: &PipelineConfig,
    tasks: &[String],
    episodes: usize,
    first_seed: u64,
    shared_scenes: bool,
) -> Result<Work> {
    let goals: Vec<episode::GoalCheck> = (tasks.iter())
        .map(|t| episode::GoalCheck::load(config, t))
        .collect::<Result<_>>()?;
    let mut next_seed = vec![first_seed; if shared_scenes { tasks.len() } else { 1 }];
    let mut work = Vec::new();
    for i in 0..episodes {
        let k = i % tasks.len();
        let cursor = &mut next_seed[if shared_scenes { k } else { 0 }];
        while goals[k].holds_at_start(*cursor) {
            *cursor += 1;
        }
        work.push((tasks[k].clone(), *cursor));
        *cursor += 1;
    }
    Ok(work)
}

/// Every recorded episode read back (the index says what is really in the files): its
/// index entry and size, and the files that could not be read.
fn read_back(
    work: &[(String, u64)],
    outcomes: &[Outcome],
    file_of: impl Fn(&str, u64) -> PathBuf,
) -> (Vec<serde_json::Value>, Vec<f64>, Vec<String>) {
    let mut index = Vec::new();
    let mut bytes = Vec::new();
    let mut unreadable = Vec::new();
    for (task, seed) in work {
        let Some(o) = outcomes.iter().find(|o| &o.task == task && o.seed == *seed) else {
            continue;
        };
        let file = file_of(task, *seed);
        let size = std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0);
        match dpdl_dataset::Episode::open(&file) {
            Ok(ep) => {
                bytes.push(size as f64);
                index.push(serde_json::json!({
                    "file": file.file_name().map(|f| f.to_string_lossy().to_string()),
                    "task": task,
                    "seed": seed,
                    "success": o.success,
                    "reason": o.reason,
                    "frames": ep.frames.len(),
                    "samples": ep.samples(3).len(),
                    "operators": o.operators,
                    "sim_time_s": o.sim_time_s,
                    "wall_time_s": o.wall_time_s,
                    "bytes": size,
                    "drops": ep.drops,
                }));
            }
            Err(e) => unreadable.push(format!("{}: {e}", file.display())),
        }
    }
    (index, bytes, unreadable)
}

/// `eval`: every task over seeded scenes, and the success table.
pub fn eval(
    common: &Common,
    seeds: u64,
    first_seed: u64,
    tasks: Vec<String>,
    jobs: usize,
    json: Option<PathBuf>,
) -> Result<bool> {
    let scenario = scenario(common)?;
    let tasks = tasks_or(tasks, &scenario, &TASKS);
    let config = check(common, &tasks)?;
    if jobs == 0 || seeds == 0 {
        return Err(Refused::new("--jobs and --seeds must be at least 1").into());
    }
    one_view(common, jobs)?;
    let (work, skipped) = eval_work(&config, &tasks, seeds, first_seed)?;
    let (outcomes, errors) = run_pool(&config, &work, jobs, |job, (task, seed)| Spec {
        scenario: scenario.as_ref().map(|s| s.0.clone()),
        ..pool_spec(common, "eval", job, task, *seed)
    })?;
    let (outcomes, errors) = drop_index(outcomes, errors);
    if dpdl_rt::shutdown::requested() {
        bail!("interrupted after {} episodes", outcomes.len());
    }
    println!(
        "Success over {seeds} seeded scenes per task (lockstep, perception {}, motion {}{}), {} job(s):",
        common.perception,
        common.motion,
        scenario
            .as_ref()
            .map(|s| format!(", scenario {}", s.0.display()))
            .unwrap_or_default(),
        jobs
    );
    if !skipped.is_empty() {
        println!(
            "({} scenes skipped because their goal already held at the start: {})",
            skipped.len(),
            skipped
                .iter()
                .map(|s| format!("{} {}", s["task"].as_str().unwrap_or("?"), s["seed"]))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let rows = success_table(&tasks, &outcomes);
    // An episode that could not be run has no outcome in the table: say why here.
    if !errors.is_empty() {
        println!("{} episode(s) could not be run:", errors.len());
        for e in &errors {
            println!("  error: {e}");
        }
    }
    let all_ok = errors.is_empty() && rows.iter().all(|r| r["episodes"] == r["successes"]);
    if let Some(path) = json {
        write_json(
            &path,
            &serde_json::json!({
                "perception": common.perception, "motion": common.motion, "mode": "lockstep",
                "scenario": scenario.as_ref().map(|s| s.0.display().to_string()),
                "seeds": seeds, "first_seed": first_seed, "jobs": jobs,
                "table": rows, "episodes": outcomes, "errors": errors, "skipped_at_goal": skipped,
            }),
        )?;
    }
    Ok(all_ok)
}

/// The first `seeds` scenes of each task from `first_seed` on whose sampled start is not
/// already at the goal (open-drawer's goal holds in every scene sampled with the drawer
/// open and the arm near its driving posture), and those skipped.
fn eval_work(
    config: &PipelineConfig,
    tasks: &[String],
    seeds: u64,
    first_seed: u64,
) -> Result<(Work, Vec<serde_json::Value>)> {
    let mut work = Vec::new();
    let mut skipped = Vec::new();
    for t in tasks {
        let goal = episode::GoalCheck::load(config, t)?;
        let (taken, at_goal) = scenes(&goal, seeds, first_seed);
        work.extend(taken.into_iter().map(|seed| (t.clone(), seed)));
        skipped.extend(
            at_goal
                .into_iter()
                .map(|seed| serde_json::json!({"task": t, "seed": seed})),
        );
    }
    Ok((work, skipped))
}

/// The first `seeds` scenes from `first_seed` on whose sampled start is not already at
/// `goal`, and those skipped on the way.
pub(crate) fn scenes(
    goal: &episode::GoalCheck,
    seeds: u64,
    first_seed: u64,
) -> (Vec<u64>, Vec<u64>) {
    let (mut taken, mut skipped) = (Vec::new(), Vec::new());
    let mut seed = first_seed;
    while (taken.len() as u64) < seeds {
        if goal.holds_at_start(seed) {
            skipped.push(seed);
        } else {
            taken.push(seed);
        }
        seed += 1;
    }
    (taken, skipped)
}

/// Prints the success table, a row a task, and returns its rows for the JSON.
fn success_table(tasks: &[String], outcomes: &[Outcome]) -> Vec<serde_json::Value> {
    println!(
        "{:<16} {:>9} {:>8} {:>12} {:>12} {:>11} {:>12}",
        "task", "success", "rate", "sim s (p50)", "wall s (p50)", "x realtime", "x stepping"
    );
    let mut rows = Vec::new();
    for t in tasks {
        let of: Vec<&Outcome> = outcomes.iter().filter(|o| &o.task == t).collect();
        let ok = of.iter().filter(|o| o.success).count();
        let p50 = |f: &dyn Fn(&Outcome) -> f64| median(of.iter().map(|o| f(o)).collect());
        let sim = p50(&|o| o.sim_time_s);
        let wall = p50(&|o| o.wall_time_s);
        let speed = p50(&|o| o.sim_time_s / o.wall_time_s.max(1e-9));
        // Stepping alone: without the start of the four processes.
        let stepping = p50(&|o| o.sim_time_s / (o.wall_time_s - o.startup_s).max(1e-9));
        println!(
            "{t:<16} {:>9} {:>7.0}% {sim:>12.1} {wall:>12.2} {speed:>11.1} {stepping:>12.1}",
            format!("{ok}/{}", of.len()),
            100.0 * ok as f64 / of.len().max(1) as f64
        );
        rows.push(serde_json::json!({
            "task": t, "episodes": of.len(), "successes": ok,
            "sim_time_s_p50": sim, "wall_time_s_p50": wall, "realtime_factor_p50": speed,
            "stepping_realtime_factor_p50": stepping,
        }));
    }
    rows
}
