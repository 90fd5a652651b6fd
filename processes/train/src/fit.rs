//! `dpdl-train perception`, `motion` and `single`: the training run, its fine-tuning start
//! and its progress bar.

use anyhow::{Context, Result};
use dpdl_rt::Refused;
use dpdl_vtcn::cache::Cache;
use dpdl_vtcn::train::{self, Event, TrainOptions};
use dpdl_vtcn::{Manifest, ModelKind, VtcnConfig};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

use crate::FIRST_TRAINING_SEED;
use crate::cli::*;
use crate::data::*;
use crate::ship::*;

/// Trains the high-level (`kind` perception) or the low-level V-TCN on the episodes of
/// `a.data` and ships it to `a.out`.
pub fn train_model(a: &TrainArgs, kind: ModelKind) -> Result<()> {
    if let Some(t) = a.threads {
        // Before burn's first use: its thread pool reads this once.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", t.to_string()) };
    }
    let input_px = checked_input_px(a)?;
    let points_px = if a.fine_object_points { input_px } else { 0 };
    let cache = open_cache(&a.data, (input_px, input_px / 2, points_px), &a.crop)?;
    let seeds: Vec<u64> = cache.header.episodes.iter().map(|e| e.seed).collect();
    if let Some(e) = cache
        .header
        .episodes
        .iter()
        .find(|e| e.seed < FIRST_TRAINING_SEED)
    {
        return Err(Refused::new(format!(
            "{} is from scene seed {}: seeds below {FIRST_TRAINING_SEED} are evaluation scenes and are never trained on",
            e.file, e.seed
        ))
        .into());
    }
    let facts = cache.header.facts.len();
    let mut architecture = if a.quick {
        VtcnConfig::tiny(facts)
    } else {
        VtcnConfig::shipped(facts)
    };
    architecture.input_px = input_px;
    architecture.crop = a.crop;
    if let Some(c) = &a.channels {
        architecture.conv_channels = c
            .as_slice()
            .try_into()
            .map_err(|_| Refused::new("--channels takes five widths"))?;
    }
    if let Some(latent) = a.latent {
        architecture.latent = latent;
    }
    if let Some(history) = a.history {
        architecture.history = history;
    }
    let mut task_goals = train::TaskGoals::new();
    match kind {
        ModelKind::Perception => {}
        ModelKind::Motion => architecture = architecture.motion(cache.header.operators.len()),
        ModelKind::Single => {
            architecture = architecture.single(facts);
            task_goals = goals_of(&a.config, &cache)?;
        }
        ModelKind::Pose => {
            if cache.header.pose.is_empty() {
                return Err(Refused::new(
                    "dpdl-train pose: the cache has no pose targets (they come from the recorded truth: --labels truth)",
                )
                .into());
            }
            let binary = pose_layout(&a.data)?.binary();
            architecture = architecture.pose(cache.header.pose.len(), binary);
        }
    }
    architecture.residual = a.residual;
    architecture.keypoints = a.keypoints;
    architecture.wrist_symmetric = a.wrist_symmetric;
    architecture.hold_gate = a.hold_gate;
    architecture.object_points = a.object_points.clone();
    architecture.fine_object_points = a.fine_object_points;
    if a.pose_aux > 0.0 {
        if cache.header.pose.is_empty() {
            return Err(Refused::new(
                "--pose-aux: the cache has no pose targets (they come from the recorded truth: --labels truth)",
            )
            .into());
        }
        // The regressed entries: the detections (the layout's last) are left out.
        architecture.pose_aux =
            (cache.header.pose.len()).saturating_sub(pose_layout(&a.data)?.binary());
    }
    // The head's flags combine as the network allows (one rule, VtcnConfig::validate),
    // refused before any weights are read or written.
    architecture.validate().map_err(|e| {
        Refused::new(format!(
            "{}: --residual, --wrist-symmetric, --hold-gate, --pose-aux and --object-points: {e}",
            kind.name()
        ))
    })?;
    let init = fine_tune_from(a, &cache, &architecture)?;
    let hand_loss = hand_loss(a, &architecture)?;
    let options = TrainOptions {
        architecture,
        epochs: a.epochs,
        batch: a.batch,
        lr: a.lr,
        seed: a.seed,
        validation_fraction: a.validation,
        pos_weight_max: a.pos_weight_max,
        init: init.as_ref().map(|(copy, _)| copy.clone()),
        joint_dropout: a.joint_dropout,
        joint_noise_rad: a.joint_noise_rad,
        arrived_rad: a.arrived_rad,
        operator_balance: a.operator_balance,
        max_progress: a.max_progress,
        hand_loss,
        pose_aux: a.pose_aux,
        object_points: if a.object_points.is_empty() {
            0.0
        } else {
            a.object_points_weight
        },
        points_only: a.points_only,
        task_goals,
    };
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let t0 = std::time::Instant::now();
    let mut progress = TrainProgress::new(a.epochs)?;
    let state = train::train(&cache, &a.out, &options, a.resume, &mut |e| progress.on(e))?;
    progress.bar.finish_and_clear();
    let wall_s = t0.elapsed().as_secs_f64();
    ship(a, &cache, &state, &seeds, wall_s, init.map(|(_, p)| p))
}

/// `--hand-loss`: its weight and the chain of the scene's robot from base to TCP, or none
/// at 0. Refused for a model whose answer is not the arm's joints.
fn hand_loss(a: &TrainArgs, architecture: &VtcnConfig) -> Result<Option<train::HandLoss>> {
    if a.hand_loss == 0.0 {
        return Ok(None);
    }
    let loss = train::HandLoss {
        weight_per_m2: a.hand_loss,
        chain: arm_chain(&robot_of(&a.data)?)?,
        lever_m: a.hand_lever_m,
    };
    // The rule is the library's; refused here, before any weights are read or written.
    loss.check(architecture)
        .map_err(|e| Refused::new(format!("--hand-loss: {e}")))?;
    Ok(Some(loss))
}

/// The goal of each task the cache's episodes demonstrate, as bits over the cache's fact
/// table, from the domain and tasks of the pipeline configuration `config`.
fn goals_of(path: &std::path::Path, cache: &Cache) -> Result<train::TaskGoals> {
    let config = dpdl_rt::PipelineConfig::load(path)?;
    let arbiter: dpdl_symbolic::ArbiterSettings = config.section()?;
    let mut goals = train::TaskGoals::new();
    for e in &cache.header.episodes {
        if goals.contains_key(&e.task) {
            continue;
        }
        let ground = arbiter
            .task_world(&config.dir, &e.task)
            .with_context(|| format!("the goal of task {} (episode {})", e.task, e.file))?
            .ground;
        let facts: Vec<String> = ground.facts.iter().map(|f| f.to_string()).collect();
        if facts != cache.header.facts {
            return Err(Refused::new(format!(
                "task {} of {} grounds to another fact table than the cache's",
                e.task,
                path.display()
            ))
            .into());
        }
        goals.insert(e.task.clone(), ground.goal_bits());
    }
    Ok(goals)
}

/// The input size, once the numeric flags are checked.
pub fn checked_input_px(a: &TrainArgs) -> Result<usize> {
    if a.epochs == 0
        || a.batch == 0
        || a.lr.is_nan()
        || a.lr <= 0.0
        || !(0.0..1.0).contains(&a.validation)
        || !(0.0..=1.0).contains(&a.joint_dropout)
        || !(0.0..=1.0).contains(&a.joint_noise_rad)
        || !(0.0..=std::f64::consts::PI).contains(&a.arrived_rad)
        || !(0.0..=1.0).contains(&a.operator_balance)
        || !(0.0..=1.0).contains(&a.max_progress)
        || !(a.hand_loss.is_finite() && a.hand_loss >= 0.0)
        || !(0.0..=1.0).contains(&a.hand_lever_m)
        || !(a.pose_aux.is_finite() && a.pose_aux >= 0.0)
        || !(a.object_points_weight.is_finite() && a.object_points_weight >= 0.0)
    {
        return Err(Refused::new("--epochs and --batch must be at least 1, --lr above 0, --validation in [0, 1), --joint-dropout in [0, 1], --joint-noise-rad in [0, 1], --arrived-rad in [0, pi], --operator-balance in [0, 1], --max-progress in [0, 1], --hand-loss at least 0, --hand-lever-m in [0, 1], --pose-aux at least 0, --object-points-weight at least 0")
        .into());
    }
    let probe = VtcnConfig::shipped(1);
    let tiny = VtcnConfig::tiny(1);
    let input_px = a.input_px.unwrap_or(if a.quick {
        tiny.input_px
    } else {
        probe.input_px
    });
    if input_px < 32 || !input_px.is_multiple_of(32) {
        return Err(Refused::new(format!("--input-px {input_px} must be a multiple of 32")).into());
    }
    if a.channels
        .as_ref()
        .is_some_and(|c| c.len() != 5 || c.contains(&0))
        || a.latent == Some(0)
        || a.history == Some(0)
    {
        return Err(Refused::new(
            "--channels takes five widths and --latent and --history one size, each at least 1",
        )
        .into());
    }
    Ok(input_px)
}

/// Fine-tuning (`--init DIR`): the starting model must be this very network, for these
/// facts. Its weights are copied first, since `--out` may be the same directory; returns
/// the copy and where it came from, for the manifest.
pub fn fine_tune_from(
    a: &TrainArgs,
    cache: &Cache,
    architecture: &VtcnConfig,
) -> Result<Option<(PathBuf, serde_json::Value)>> {
    Ok(match &a.init {
        Some(dir) => {
            let m = Manifest::load(dir).with_context(|| format!("--init {}", dir.display()))?;
            check_tables(&m, cache, dir).map_err(|e| Refused::new(e.to_string()))?;
            // A model trained before the wrist's half-turn pair, the hold gate or the
            // keypoints: its weights, the new parts added.
            let widened = m.architecture.widens_to(architecture);
            if m.architecture != *architecture && !widened {
                return Err(Refused::new(format!(
                    "--init {}: its architecture {:?} is not the one trained here {:?}",
                    dir.display(),
                    m.architecture,
                    architecture
                ))
                .into());
            }
            std::fs::create_dir_all(&a.out)
                .with_context(|| format!("creating {}", a.out.display()))?;
            let copy = a.out.join("init.bpk");
            if widened && !(a.resume && copy.exists()) {
                let device = dpdl_vtcn::device();
                let (_, net) = dpdl_vtcn::load_model(dir, &device)
                    .with_context(|| format!("loading --init {}", dir.display()))?;
                let net = net
                    .widened_to(architecture)
                    .context("adding the wrist's pair, the hold gate, the keypoints, the object points or the pose head, or going to one frame")?;
                dpdl_vtcn::save_weights(&net, &copy)
                    .with_context(|| format!("writing {}", copy.display()))?;
            } else if !(a.resume && copy.exists()) {
                std::fs::copy(dir.join("model.bpk"), &copy).with_context(|| {
                    format!(
                        "copying {} to {}",
                        dir.join("model.bpk").display(),
                        copy.display()
                    )
                })?;
            }
            let provenance = serde_json::json!({
                "from": dir, "command": m.command, "commit": m.commit, "data": m.data,
                "metrics": m.metrics, "init": m.init,
            });
            Some((copy, provenance))
        }
        None => None,
    })
}

/// Training's progress on the terminal: a bar over each epoch's batches (a line every
/// tenth of an epoch when stderr is a log file), and each epoch's validation.
pub struct TrainProgress {
    pub bar: ProgressBar,
    pub t0: std::time::Instant,
    pub steps: usize,
    pub epochs: usize,
}

impl TrainProgress {
    pub fn new(epochs: usize) -> Result<Self> {
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template(
                "epoch {prefix} {bar:25} {pos}/{len} [{elapsed} < {eta}] {per_sec} {msg}",
            )
            .context("progress style")?,
        );
        Ok(Self {
            bar,
            t0: std::time::Instant::now(),
            steps: 0,
            epochs,
        })
    }

    pub fn on(&mut self, e: Event) {
        let (bar, epochs) = (&self.bar, self.epochs);
        match e {
            Event::Start {
                epoch,
                steps: s,
                train_samples,
                validation_samples,
            } => {
                self.steps = s;
                eprintln!(
                    "dpdl-train: {train_samples} training and {validation_samples} validation samples, {s} batches an epoch, from epoch {epoch}"
                );
                bar.set_length(s as u64);
            }
            Event::Step {
                epoch, step, loss, ..
            } => {
                bar.set_prefix(format!("{epoch}/{epochs}"));
                bar.set_position(step as u64);
                let main = if loss.joints > 0.0 {
                    // A low level's hand and auxiliary pose terms, where it has them.
                    let mut m = format!("joints {:.4}", loss.joints);
                    if loss.hand > 0.0 {
                        m += &format!(" hand {:.4} m²", loss.hand);
                    }
                    if loss.pose_aux > 0.0 {
                        m += &format!(" pose {:.4}", loss.pose_aux);
                    }
                    m
                } else if loss.pose > 0.0 {
                    format!("pose {:.4} detections {:.4}", loss.pose, loss.pred)
                } else {
                    format!("pred {:.4}", loss.pred)
                };
                let points = if loss.object_points > 0.0 {
                    format!(" points {:.3}", loss.object_points)
                } else {
                    String::new()
                };
                let msg = format!(
                    "loss {:.3} (depth {:.4} seg {:.3} {main}{points} kl {:.1})",
                    loss.total, loss.depth, loss.seg, loss.kl
                );
                // Not a terminal (a log file): a line every tenth of an epoch instead of a bar.
                let steps = self.steps;
                if bar.is_hidden() && step % (steps / 10).max(1) == 0 {
                    let s = self.t0.elapsed().as_secs_f64();
                    eprintln!("epoch {epoch}/{epochs} batch {step}/{steps}, {s:.0} s in: {msg}");
                }
                bar.set_message(msg);
            }
            Event::Validating { epoch } => bar.set_message(format!("validating epoch {epoch}")),
            Event::Epoch(r) => {
                let worst: Vec<String> = (r.validation.worst(3).iter())
                    .map(|m| format!("{} F1 {:.2}", m.fact, m.f1))
                    .collect();
                let points = if r.validation.loss.object_points > 0.0 {
                    let deg: Vec<String> = (r.validation.object_points_heading_deg.iter())
                        .map(|d| d.map_or("-".into(), |d| format!("{d:.0}")))
                        .collect();
                    format!(
                        " (object points {:.3}, {:.2} px off, their elongations {} deg off)",
                        r.validation.loss.object_points,
                        r.validation.loss.object_points_px,
                        deg.join("/")
                    )
                } else {
                    String::new()
                };
                let line = if let Some(m) = &r.validation.motion {
                    let ops: Vec<String> = (m.per_operator.iter())
                        .map(|o| format!("{} {:.3}", o.operator, o.arm_mean_abs_rad))
                        .collect();
                    let pose = if r.validation.loss.pose_aux > 0.0 {
                        format!(", auxiliary pose {:.4}", r.validation.loss.pose_aux)
                    } else {
                        String::new()
                    };
                    format!(
                        "epoch {}: train loss {:.4}, validation loss {:.4}, joints {:.4}{pose}, arm mean |error| {:.4} rad, {:.1} samples/s; per operator (rad): {}",
                        r.epoch,
                        r.train.total,
                        r.validation.loss.total,
                        r.validation.loss.joints,
                        m.arm_mean_abs_rad,
                        r.samples_per_s,
                        ops.join(", ")
                    )
                } else if let Some(p) = &r.validation.pose {
                    let entries: Vec<String> = (p.per_entry.iter())
                        .map(|e| format!("{} {:.3}", e.entry, e.mean_abs))
                        .collect();
                    format!(
                        "epoch {}: train loss {:.4}, validation loss {:.4}, pose mean |error| {:.4}, detections right {:.4}, {:.1} samples/s; per entry: {}",
                        r.epoch,
                        r.train.total,
                        r.validation.loss.total,
                        p.regression_mean_abs,
                        p.detection_accuracy,
                        r.samples_per_s,
                        entries.join(", ")
                    )
                } else {
                    format!(
                        "epoch {}: train loss {:.4}, validation loss {:.4}, accuracy {:.4}, mean F1 {:.4}, frames all right {:.3}, {:.1} samples/s; worst: {}",
                        r.epoch,
                        r.train.total,
                        r.validation.loss.total,
                        r.validation.accuracy,
                        r.validation.mean_f1,
                        r.validation.frame_accuracy,
                        r.samples_per_s,
                        worst.join(", ")
                    )
                };
                let line = line + &points;
                // println draws above the bar, and not at all when the bar is hidden (a log).
                if bar.is_hidden() {
                    eprintln!("{line}")
                } else {
                    bar.println(line)
                }
                bar.reset();
                bar.set_length(self.steps as u64);
            }
        }
    }
}
