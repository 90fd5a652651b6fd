//! The shipped model: the best epoch's weights, its manifest, metrics and curves.

use anyhow::{Context, Result, bail};
use dpdl_vtcn::cache::Cache;
use dpdl_vtcn::train::{self};
use dpdl_vtcn::{Manifest, ModelKind, facts_hash};

use crate::FRAME_SPACING_S;
use crate::cli::*;
use crate::data::*;

/// The checked-out commit (`unknown` outside a git checkout).
pub fn git_commit() -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map_or("unknown".to_string(), |o| {
            String::from_utf8_lossy(&o.stdout).trim().to_string()
        })
}

/// The best epoch's weights as the model, with its manifest, metrics and curves.
pub fn ship(
    a: &TrainArgs,
    cache: &Cache,
    state: &train::TrainState,
    seeds: &[u64],
    wall_s: f64,
    init: Option<serde_json::Value>,
) -> Result<()> {
    let best = state
        .history
        .iter()
        .find(|r| r.epoch == state.best_epoch)
        .context("no epoch was trained")?;
    std::fs::copy(a.out.join("best.bpk"), a.out.join("model.bpk")).context("copying best.bpk")?;
    let commit = git_commit();
    let per_s: Vec<f64> = state.history.iter().map(|r| r.samples_per_s).collect();
    let kind = state.options.architecture.kind;
    // The high level outputs the facts; the low level takes the operators; the single
    // V-TCN takes the goal over the facts.
    let (facts, operators) = match kind {
        ModelKind::Motion => (Vec::new(), cache.header.operators.clone()),
        ModelKind::Perception | ModelKind::Single => (cache.header.facts.clone(), Vec::new()),
        // The pose estimator's `facts` are its output entries.
        ModelKind::Pose => (cache.header.pose.clone(), Vec::new()),
    };
    let metrics = match (&best.validation.motion, &best.validation.pose) {
        (_, Some(p)) => serde_json::json!({
            "validation_regression_mean_abs": p.regression_mean_abs,
            "validation_detection_accuracy": p.detection_accuracy,
            "validation_per_entry": p.per_entry,
            "validation_loss": best.validation.loss,
            "validation_samples": best.validation.frames,
        }),
        (Some(m), _) => serde_json::json!({
            "validation_arm_mean_abs_rad": m.arm_mean_abs_rad,
            "validation_per_joint_abs": m.per_joint_abs,
            "validation_per_operator": m.per_operator,
            "validation_loss": best.validation.loss,
            "validation_samples": best.validation.frames,
        }),
        (None, None) => serde_json::json!({
            "validation_accuracy": best.validation.accuracy,
            "validation_mean_f1": best.validation.mean_f1,
            "validation_frame_accuracy": best.validation.frame_accuracy,
            "validation_loss": best.validation.loss,
            "worst": best.validation.worst(5).iter().map(|m| serde_json::json!({"fact": m.fact, "f1": m.f1, "accuracy": m.accuracy})).collect::<Vec<_>>(),
        }),
    };
    let manifest = Manifest {
        kind: kind.name().into(),
        architecture: state.options.architecture.clone(),
        frame_spacing_s: FRAME_SPACING_S,
        facts_hash: facts_hash(&facts),
        facts,
        operators_hash: dpdl_vtcn::operators_hash(&operators),
        operators,
        data: data_summary(a, cache, state, seeds),
        command: std::env::args().collect::<Vec<_>>().join(" "),
        commit,
        training: serde_json::json!({
            "options": state.options,
            "epochs_run": state.history.len(),
            "best_epoch": state.best_epoch,
            "this_run_wall_s": wall_s,
            "epoch_wall_s": state.history.iter().map(|r| r.wall_s).collect::<Vec<_>>(),
            "samples_per_s": per_s,
            "threads": std::env::var("RAYON_NUM_THREADS").ok(),
        }),
        metrics,
        init,
    };
    let write = |name: &str, v: &dyn Fn() -> serde_json::Result<String>| -> Result<()> {
        let path = a.out.join(name);
        std::fs::write(&path, v()?).with_context(|| format!("writing {}", path.display()))
    };
    write("manifest.json", &|| serde_json::to_string_pretty(&manifest))?;
    write("metrics.json", &|| {
        serde_json::to_string_pretty(&state.history)
    })?;
    train::plot_curves(&state.history, &a.out.join("curves.svg"))?;
    if let Some(m) = &best.validation.motion {
        println!(
            "dpdl-train: {} (epoch {} of {}): validation arm mean |error| {:.4} rad over {} samples",
            a.out.join("model.bpk").display(),
            state.best_epoch,
            state.history.len(),
            m.arm_mean_abs_rad,
            best.validation.frames
        );
        return Ok(());
    }
    println!(
        "dpdl-train: {} (epoch {} of {}): validation accuracy {:.4}, mean F1 {:.4}, frames all right {:.3}",
        a.out.join("model.bpk").display(),
        state.best_epoch,
        state.history.len(),
        best.validation.accuracy,
        best.validation.mean_f1,
        best.validation.frame_accuracy
    );
    if state.history.is_empty() {
        bail!("nothing trained");
    }
    Ok(())
}
