//! `dpdl-run eval --matrix NAME` (every column of a matrix on its rows, or one shard of
//! it) and `dpdl-run merge PARTS...` (the shards' parts joined into the whole table).

use crate::batch::{one_view, pool_spec, run_pool, scenes};
use crate::cli::Common;
use crate::episode::{GoalCheck, Spec};
use crate::matrix::{self, Episode, Matrix, Report, Shard, System, Unavailable};
use crate::names::Perception;
use crate::{check, setup, write_json};
use anyhow::{Context, Result, bail};
use dpdl_motion::PolicyKind;
use dpdl_rt::Refused;
use std::collections::HashMap;
use std::path::PathBuf;

/// Where a matrix run's results go.
pub struct Outputs {
    /// The report as JSON.
    pub json: Option<PathBuf>,
    /// The grouped-bar figure as SVG.
    pub figure: Option<PathBuf>,
}

/// Runs the matrix `name` (or the shard of it), prints the table, writes the outputs.
/// Exit status: 0 when every episode that ran succeeded.
pub fn run(
    common: &Common,
    name: &str,
    (seeds, first_seed): (u64, u64),
    jobs: usize,
    shard: Option<Shard>,
    out: &Outputs,
) -> Result<bool> {
    let path = Matrix::path_of(name);
    let m = Matrix::load(&path)?;
    if jobs == 0 || seeds == 0 {
        return Err(Refused::new("--jobs and --seeds must be at least 1").into());
    }
    one_view(common, jobs)?;
    let resolved: Vec<matrix::Resolved> = (m.rows.iter())
        .map(|r| match &r.scenario {
            Some(s) => {
                let (file, task) = setup::scenario_named(s)?;
                if r.task.as_ref().is_some_and(|t| t != &task) {
                    return Err(Refused::new(format!(
                        "{}: row {:?}: scenario {s} is for task {task}, not {}",
                        path.display(),
                        r.label,
                        r.task.as_deref().unwrap_or_default()
                    ))
                    .into());
                }
                Ok((task, Some(file)))
            }
            None => Ok((r.task.clone().unwrap_or_default(), None)),
        })
        .collect::<Result<_>>()?;
    let tasks: Vec<String> = resolved.iter().map(|r| r.0.clone()).collect();
    let config = check(common, &tasks)?;
    // What each column runs, checked once: its names and its models.
    let systems: Vec<Result<System, String>> = (m.columns.iter())
        .map(|c| c.system().and_then(|s| models_present(&config, s)))
        .collect();
    let unavailable: Vec<Unavailable> = (m.columns.iter().zip(&systems))
        .filter_map(|(c, s)| {
            (s.clone().err()).map(|why| Unavailable {
                column: c.name.clone(),
                why,
            })
        })
        .collect();
    let runnable: Vec<bool> = systems.iter().map(Result::is_ok).collect();
    let mut goals: HashMap<String, Vec<u64>> = HashMap::new();
    let all = matrix::items(&m, &resolved, &runnable, &mut |task| {
        if let Some(s) = goals.get(task) {
            return Ok(s.clone());
        }
        let (taken, _) = scenes(&GoalCheck::load(&config, task)?, seeds, first_seed);
        goals.insert(task.to_string(), taken.clone());
        Ok(taken)
    })?;
    let mine = match shard {
        Some(s) => s.take(&all),
        None => all.iter().cloned().enumerate().collect(),
    };
    eprintln!(
        "matrix {} ({}): {} columns x {} rows, {seeds} scenes each from seed {first_seed}: {} episodes{}",
        name,
        path.display(),
        m.columns.len() - unavailable.len(),
        m.rows.len(),
        all.len(),
        shard
            .map(|s| format!(", this shard ({s}) {}", mine.len()))
            .unwrap_or_default()
    );
    for u in &unavailable {
        eprintln!("  not run: {}: {}", u.column, u.why);
    }
    let t0 = std::time::Instant::now();
    let pid = std::process::id();
    let (outcomes, errors) = run_pool(&config, &mine, jobs, |job, (_, item)| {
        let column = &m.columns[item.column];
        let system = *(systems[item.column].as_ref()).expect("only runnable columns have items");
        let base = pool_spec(common, "matrix", job, &item.task, item.seed);
        Spec {
            perception: system.perception,
            motion: system.motion,
            scenario: item.scenario.clone(),
            log_dir: PathBuf::from("target/runs")
                .join(format!("matrix-{pid}"))
                .join(format!(
                    "{}-{}-{}",
                    slug(&column.name),
                    slug(&m.rows[item.row].label),
                    item.seed
                )),
            ..base
        }
    })?;
    if dpdl_rt::shutdown::requested() {
        bail!("interrupted after {} episodes", outcomes.len());
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let mut episodes: Vec<Episode> = Vec::new();
    let record = |k: usize, success: bool, reason: String, outcome| {
        let (index, item) = &mine[k];
        Episode {
            index: *index,
            column: m.columns[item.column].name.clone(),
            row: m.rows[item.row].label.clone(),
            task: item.task.clone(),
            scenario: m.rows[item.row].scenario.clone(),
            seed: item.seed,
            success,
            reason,
            outcome,
        }
    };
    for (k, o) in &outcomes {
        let value = serde_json::to_value(o).context("an outcome as JSON")?;
        episodes.push(record(*k, o.success, o.reason.clone(), Some(value)));
    }
    // An episode that could not be run at all counts as failed, with why.
    for (k, e) in &errors {
        episodes.push(record(*k, false, format!("could not run: {e}"), None));
    }
    episodes.sort_by_key(|e| e.index);
    let report = Report {
        cells: matrix::cells(&m, &unavailable, &episodes),
        matrix: m,
        seeds,
        first_seed,
        shard,
        planned: all.len(),
        unavailable,
        episodes,
    };
    println!(
        "Matrix {name}, lockstep, {} episodes in {wall_s:.0} s with {jobs} job(s):\n",
        report.episodes.len()
    );
    finish(&report, out)?;
    Ok(report.episodes.iter().all(|e| e.success))
}

/// The system, if the shipped models its learned parts load are there.
fn models_present(config: &dpdl_rt::PipelineConfig, s: System) -> Result<System, String> {
    let need = |learned: bool, dir: &str, make: &str| -> Result<(), String> {
        let path = config
            .resolve(std::path::Path::new(dir))
            .join("manifest.json");
        match learned && !path.exists() {
            true => Err(format!("no model at {} ({make} makes it)", path.display())),
            false => Ok(()),
        }
    };
    need(
        s.perception == Perception::Vtcn,
        "../models/vtcn-perception",
        "scripts/train perception",
    )?;
    need(
        s.perception == Perception::Pose,
        "../models/pose",
        "scripts/train pose",
    )?;
    need(
        s.motion == PolicyKind::Vtcn,
        "../models/vtcn-motion",
        "scripts/train motion",
    )?;
    need(
        s.motion == PolicyKind::Single,
        "../models/vtcn-single",
        "scripts/train single",
    )?;
    Ok(s)
}

/// `merge`: the parts of a sharded matrix run joined into the table of the whole.
pub fn merge(parts: &[PathBuf], out: &Outputs) -> Result<bool> {
    let read = |p: &PathBuf| -> Result<(PathBuf, Report)> {
        let text = std::fs::read_to_string(p)
            .map_err(|e| Refused::new(format!("merge: cannot read {}: {e}", p.display())))?;
        let r: Report = serde_json::from_str(&text).map_err(|e| {
            Refused::new(format!(
                "merge: {} is not a matrix report (`eval --matrix ... --json`): {e}",
                p.display()
            ))
        })?;
        Ok((p.clone(), r))
    };
    let report = Report::merge(parts.iter().map(read).collect::<Result<_>>()?)?;
    println!(
        "{} parts merged, {} episodes:\n",
        parts.len(),
        report.episodes.len()
    );
    finish(&report, out)?;
    Ok(report.episodes.iter().all(|e| e.success))
}

fn finish(report: &Report, out: &Outputs) -> Result<()> {
    print!("{}", report.table());
    if let Some(path) = &out.json {
        write_json(path, report)?;
    }
    if let Some(path) = &out.figure {
        crate::figure::bars(report, path).with_context(|| format!("drawing {}", path.display()))?;
        println!("figure: {}", path.display());
    }
    Ok(())
}

/// A name as a file name: lowercase letters and digits, the rest dashes.
fn slug(name: &str) -> String {
    let s: String = (name.chars())
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '-'
            }
        })
        .collect();
    s.split('-')
        .filter(|w| !w.is_empty())
        .collect::<Vec<_>>()
        .join("-")
}
