//! `dpdl-train` (behind `scripts/train`): the V-TCN from recorded demonstrations.
//!
//! `dpdl-train perception --data DIR --out DIR` reads the MCAP episodes of `DIR` once into
//! a training cache (`DIR/cache-<px>px/`, rebuilt when missing), trains with a progress
//! bar, validates after every epoch, checkpoints (`--resume` continues a stopped run), and
//! writes the shipped model: `model.bpk`, `manifest.json`, `metrics.json`, `curves.svg`.
//! `dpdl-train motion` does the same for the low-level V-TCN (π_ll) on the same data, and
//! `dpdl-train single` for the paper's single V-TCN baseline (the task's goal in place of
//! the operator).
//! Exit status: 0 trained, 1 failure, 2 refused input.

mod cli;
mod data;
mod fit;
mod ship;

use anyhow::{Context, Result};
use clap::Parser;
use cli::{Cli, Command, DataArgs};
use dpdl_vtcn::train;
use std::path::Path;

/// Scene seeds below this are evaluation scenes: never trained on.
const FIRST_TRAINING_SEED: u64 = 1_000_000;
/// The paper's 5 Hz between the input frames, s.
const FRAME_SPACING_S: f64 = 0.2;

use data::{cache_dir, open_cache};
use dpdl_vtcn::ModelKind;

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Perception(a) => fit::train_model(a, ModelKind::Perception),
        Command::Motion(a) => fit::train_model(a, ModelKind::Motion),
        Command::Single(a) => fit::train_model(a, ModelKind::Single),
        Command::Pose(a) => fit::train_model(a, ModelKind::Pose),
        Command::Evaluate {
            model,
            data,
            json,
            threads,
            max_progress,
        } => evaluate(model, data, json.as_deref(), *threads, *max_progress),
        Command::Cache {
            data,
            input_px,
            crop,
            fine_object_points,
        } => {
            let points_px = if *fine_object_points { *input_px } else { 0 };
            open_cache(data, (*input_px, *input_px / 2, points_px), crop).map(|c| {
                println!(
                    "{}: {} episodes, {} frames ({} labels, {} frames unlabelled)",
                    cache_dir(data, *input_px, crop, points_px).display(),
                    c.header.episodes.len(),
                    c.header.frames(),
                    c.header.labels,
                    c.header.unlabelled
                )
            })
        }
    };
    dpdl_rt::exit::finish("dpdl-train", result.map(|()| true))
}

fn evaluate(
    model: &Path,
    data: &DataArgs,
    json: Option<&Path>,
    threads: Option<usize>,
    max_progress: f64,
) -> Result<()> {
    if !(0.0..=1.0).contains(&max_progress) {
        return Err(dpdl_rt::Refused::new("--max-progress in [0, 1]").into());
    }
    if let Some(t) = threads {
        // SAFETY: before burn's first use, no other thread exists yet.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", t.to_string()) };
    }
    let device = dpdl_vtcn::device();
    let (manifest, net) = dpdl_vtcn::load_model(model, &device)
        .with_context(|| format!("loading {}", model.display()))?;
    let px = manifest.architecture.input_px;
    let arch = &manifest.architecture;
    let points_px = if arch.fine_object_points { px } else { 0 };
    let cache = open_cache(data, (px, arch.target_px(), points_px), &arch.crop)?;
    let kind = manifest.architecture.kind;
    if kind == ModelKind::Single {
        anyhow::bail!(
            "{}: evaluate reads perception, motion and pose models; a single V-TCN needs its tasks' goals (its training's validation says its error)",
            model.display()
        );
    }
    data::check_tables(&manifest, &cache, model)?;
    let all: Vec<usize> = (0..cache.header.episodes.len()).collect();
    let mut samples = train::samples_of(&cache, &all, kind);
    if kind.predicts_joints() {
        samples = train::early_in_their_run(&cache, &samples, max_progress);
    }
    let ones = vec![1.0; cache.header.facts.len()];
    // The hand's error needs the arm's kinematics (the base at the origin: a distance
    // between two hands of one arm does not depend on where the arm stands).
    let chain = (kind.predicts_joints())
        .then(|| data::robot_of(data).and_then(|p| data::arm_chain(&p)))
        .transpose()?;
    let v = train::validate(
        &net,
        &cache,
        &samples,
        32,
        &ones,
        &Default::default(),
        chain.as_ref(),
    );
    let mut seeds: Vec<u64> = cache.header.episodes.iter().map(|e| e.seed).collect();
    seeds.sort();
    println!(
        "{}: {} frames{} of {} episodes (seeds {}..={})",
        model.display(),
        v.frames,
        if max_progress < 1.0 {
            format!(" (at most {max_progress} of the way)")
        } else {
            String::new()
        },
        cache.header.episodes.len(),
        seeds.first().unwrap_or(&0),
        seeds.last().unwrap_or(&0),
    );
    if kind == ModelKind::Perception {
        println!(
            "mean accuracy {:.4}, mean F1 {:.4}, frames with every fact right {:.3}",
            v.accuracy, v.mean_f1, v.frame_accuracy
        );
        println!(
            "| fact | accuracy | precision | recall | F1 | frames true |\n|---|---|---|---|---|---|"
        );
        for m in &v.per_fact {
            println!(
                "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {} |",
                m.fact, m.accuracy, m.precision, m.recall, m.f1, m.positives
            );
        }
    }
    if let Some(m) = &v.motion {
        print_motion(m);
    }
    if !manifest.architecture.object_points.is_empty() {
        let each: Vec<String> = (manifest.architecture.object_points.iter())
            .zip(&v.object_points_px)
            .zip(&v.object_points_heading_deg)
            .map(|((&c, px), deg)| {
                let name = dpdl_vtcn::frame::SEG_CLASS_NAMES.get(c as usize);
                let deg = deg.map_or("-".into(), |d| format!("{d:.0}"));
                format!("{} {px:.2} px, {deg} deg", name.unwrap_or(&"?"))
            })
            .collect();
        println!(
            "object points: divergence {:.3} nats, {:.2} px of the {px} px input from their classes' drawn centres; per class, that and the median angle between the point's spread and its class's drawn elongation ({})",
            v.loss.object_points,
            v.loss.object_points_px,
            each.join(", ")
        );
    }
    if let Some(m) = &v.pose {
        println!(
            "regressed entries' mean |error| {:.3}, detections right {:.3}",
            m.regression_mean_abs, m.detection_accuracy
        );
        for e in &m.per_entry {
            println!("  {}: {:.3}", e.entry, e.mean_abs);
        }
    }
    if let Some(path) = json {
        let out = serde_json::json!({
            "model": model, "data": data.data, "labels": data.labels.word(), "seeds": [seeds.first(), seeds.last()], "max_progress": max_progress,
            "episodes": cache.header.episodes.len(), "validation": v,
        });
        std::fs::write(path, serde_json::to_string_pretty(&out)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// The low level's error: per joint, then per operator and arm joint (rad).
fn print_motion(m: &train::MotionMetrics) {
    let joints: Vec<String> = m.per_joint_abs.iter().map(|e| format!("{e:.3}")).collect();
    println!(
        "arm mean |error| {:.4} rad; per joint (7 rad, 2 fingers m): {}",
        m.arm_mean_abs_rad,
        joints.join(", ")
    );
    let cm = |h: &Option<train::HandError>| {
        h.as_ref().map_or("- | - | - | -".to_string(), |h| {
            format!(
                "{:.1} / {:.1} / {:.1} | {:.1} | {} | {:.0} / {:.0} / {:.0}",
                100.0 * h.mean_m,
                100.0 * h.p50_m,
                100.0 * h.p90_m,
                100.0 * h.target_spread_m,
                h.explained.map_or("-".to_string(), |e| format!("{e:.2}")),
                h.angle_mean_deg,
                h.angle_p50_deg,
                h.angle_p90_deg
            )
        })
    };
    if m.hand.is_some() {
        println!(
            "hand |error| mean / p50 / p90, cm | targets' spread, cm | share explained | its grasp's angle, deg: {}",
            cm(&m.hand)
        );
    }
    if let Some(p) = &m.pose_aux {
        let entries: Vec<String> = (p.per_entry.iter())
            .map(|e| format!("{} {:.3}", e.entry, e.mean_abs))
            .collect();
        println!(
            "auxiliary pose head, mean |error| per entry: {}",
            entries.join(", ")
        );
    }
    println!(
        "| operator | samples | arm mean, rad | hand mean / p50 / p90, cm | targets' spread, cm | share explained | grasp angle mean / p50 / p90, deg | joints 1-7, rad |\n|---|---|---|---|---|---|---|---|"
    );
    for o in &m.per_operator {
        let j: Vec<String> = o
            .per_joint_abs_rad
            .iter()
            .map(|e| format!("{e:.3}"))
            .collect();
        println!(
            "| {} | {} | {:.3} | {} | {} |",
            o.operator,
            o.samples,
            o.arm_mean_abs_rad,
            cm(&o.hand),
            j.join(", ")
        );
    }
}
