//! `dpdl-train` (behind `scripts/train`): the V-TCN from recorded demonstrations.
//!
//! `dpdl-train perception --data DIR --out DIR` reads the MCAP episodes of `DIR` once into
//! a training cache (`DIR/cache-<px>px/`, rebuilt when missing), trains with a progress
//! bar, validates after every epoch, checkpoints (`--resume` continues a stopped run), and
//! writes the shipped model: `model.bpk`, `manifest.json`, `metrics.json`, `curves.svg`.
//! Exit status: 0 trained, 1 failure, 2 refused input.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use dpdl_kitchen::FactTable;
use dpdl_rt::Refused;
use dpdl_vtcn::cache::{self, Cache};
use dpdl_vtcn::train::{self, Event, TrainOptions};
use dpdl_vtcn::{Manifest, VtcnConfig, facts_hash};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

/// Scene seeds below this are evaluation scenes: never trained on.
const FIRST_TRAINING_SEED: u64 = 1_000_000;
/// The paper's 5 Hz between the input frames, s.
const FRAME_SPACING_S: f64 = 0.2;

#[derive(Parser)]
#[command(
    about = "DPDL-RT training: the V-TCN from recorded demonstrations",
    version
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The high-level V-TCN: frames + joints -> the domain's predicates.
    Perception(PerceptionArgs),
    /// A trained model's per-fact accuracy, precision, recall and F1 on the episodes of
    /// a data directory (e.g. scenes of evaluation seeds, labelled by the oracle).
    Evaluate {
        /// The model directory.
        #[arg(long, default_value = "models/vtcn-perception")]
        model: PathBuf,
        #[command(flatten)]
        data: DataArgs,
        /// Write the metrics as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Only build the training cache of a data directory.
    Cache {
        #[command(flatten)]
        data: DataArgs,
        /// Input size, px.
        #[arg(long, default_value_t = 96)]
        input_px: usize,
    },
}

/// Where a frame's labels come from.
#[derive(clap::ValueEnum, Clone, Copy, PartialEq, Eq, Debug)]
enum Labels {
    /// The ground-truth predicates of the frame's tick, computed from the recorded world
    /// truth and joint state (the paper's Oracle, with today's `[predicates]`): right
    /// whichever perception ran while recording (DAgger-style data from closed-loop runs
    /// of a learned perception).
    Truth,
    /// The predicates published while recording.
    Recorded,
}

impl Labels {
    fn word(self) -> &'static str {
        match self {
            Labels::Truth => "truth",
            Labels::Recorded => "recorded",
        }
    }
}

/// The episodes a command reads.
#[derive(clap::Args)]
struct DataArgs {
    /// Directory of MCAP episodes (scripts/collect's output); repeat to train on several.
    /// The episodes index.json flags as failed are left out of a directory recorded with
    /// the oracle perception (the expert stuck in one situation), and kept from one
    /// recorded with a learned perception (its failures are what it must learn).
    #[arg(long, required = true)]
    data: Vec<PathBuf>,
    /// Where the labels come from.
    #[arg(long, value_enum, default_value = "truth")]
    labels: Labels,
    /// The kitchen scene whose predicate definitions make the truth labels.
    #[arg(long, default_value = "config/kitchen.toml")]
    scene: PathBuf,
}

#[derive(clap::Args)]
struct PerceptionArgs {
    #[command(flatten)]
    data: DataArgs,
    /// Where the model, its manifest, metrics, curves and checkpoints go.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 12)]
    epochs: usize,
    #[arg(long, default_value_t = 16)]
    batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// CPU threads (RAYON_NUM_THREADS; default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Continue the run checkpointed in --out.
    #[arg(long)]
    resume: bool,
    /// A tiny network (32 px) for tests: seconds on a few episodes.
    #[arg(long)]
    quick: bool,
    /// Share of episodes held out for validation.
    #[arg(long, default_value_t = 0.15)]
    validation: f64,
    /// Input size, px (a multiple of 32).
    #[arg(long)]
    input_px: Option<usize>,
    /// Cap of the weight on a fact's positive frames (1: unweighted).
    #[arg(long, default_value_t = 8.0)]
    pos_weight_max: f64,
    /// Share of training samples whose joint input is zeroed (modality dropout), so the
    /// network learns from the image what the image shows.
    #[arg(long, default_value_t = 0.0)]
    joint_dropout: f64,
    /// Standard deviation of a Gaussian offset on each training sample's arm joints, rad
    /// (the start pose must not identify the scene).
    #[arg(long, default_value_t = 0.0)]
    joint_noise_rad: f64,
    /// Fine-tune: start from this model directory's weights (same architecture and fact
    /// table) instead of random ones. Its provenance goes into the new manifest.
    #[arg(long, value_name = "MODEL_DIR")]
    init: Option<PathBuf>,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Perception(a) => perception(a),
        Command::Evaluate {
            model,
            data,
            json,
            threads,
        } => evaluate(model, data, json.as_deref(), *threads),
        Command::Cache { data, input_px } => open_cache(data, *input_px, *input_px / 2).map(|c| {
            println!(
                "{}: {} episodes, {} frames ({} labels, {} frames unlabelled)",
                cache_dir(data, *input_px).display(),
                c.header.episodes.len(),
                c.header.frames(),
                c.header.labels,
                c.header.unlabelled
            )
        }),
    };
    dpdl_rt::exit::finish("dpdl-train", result.map(|()| true))
}

fn evaluate(
    model: &Path,
    data: &DataArgs,
    json: Option<&Path>,
    threads: Option<usize>,
) -> Result<()> {
    if let Some(t) = threads {
        // SAFETY: before burn's first use, no other thread exists yet.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", t.to_string()) };
    }
    let device = dpdl_vtcn::device();
    let (manifest, net) = dpdl_vtcn::load_model(model, &device)
        .with_context(|| format!("loading {}", model.display()))?;
    let px = manifest.architecture.input_px;
    let cache = open_cache(data, px, manifest.architecture.target_px())?;
    manifest.check_facts(&cache.header.facts, model)?;
    let all: Vec<usize> = (0..cache.header.episodes.len()).collect();
    let samples: Vec<(usize, usize)> = all
        .iter()
        .flat_map(|&e| (0..cache.header.episodes[e].len).map(move |i| (e, i)))
        .collect();
    let ones = vec![1.0; cache.header.facts.len()];
    let v = train::validate(&net, &cache, &samples, 32, &ones);
    let mut seeds: Vec<u64> = cache.header.episodes.iter().map(|e| e.seed).collect();
    seeds.sort();
    println!(
        "{}: {} frames of {} episodes (seeds {}..={}): mean accuracy {:.4}, mean F1 {:.4}, frames with every fact right {:.3}",
        model.display(),
        v.frames,
        cache.header.episodes.len(),
        seeds.first().unwrap_or(&0),
        seeds.last().unwrap_or(&0),
        v.accuracy,
        v.mean_f1,
        v.frame_accuracy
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
    if let Some(path) = json {
        let out = serde_json::json!({
            "model": model, "data": data.data, "labels": data.labels.word(), "seeds": [seeds.first(), seeds.last()],
            "episodes": cache.header.episodes.len(), "validation": v,
        });
        std::fs::write(path, serde_json::to_string_pretty(&out)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// The cache of one data directory is in it; the cache of several is in the first, named
/// after the others; recorded labels are a cache of their own.
fn cache_dir(data: &DataArgs, input_px: usize) -> PathBuf {
    let others: String = data
        .data
        .iter()
        .skip(1)
        .map(|d| {
            format!(
                "+{}",
                d.file_name().map_or("".into(), |n| n.to_string_lossy())
            )
        })
        .collect();
    let labels = match data.labels {
        Labels::Truth => "",
        Labels::Recorded => "-recorded",
    };
    data.data[0].join(format!("cache-{input_px}px{others}{labels}"))
}

/// The episode files of a data directory, sorted, less the failed episodes of an oracle
/// recording (see [`DataArgs::data`]).
fn episodes(data: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(data)
        .with_context(|| format!("reading {}", data.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    let index = data.join("index.json");
    if let Ok(text) = std::fs::read_to_string(&index) {
        let v: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("reading {}", index.display()))?;
        // Collections older than the `perception` key were all made with the oracle.
        let perception = v["perception"].as_str().unwrap_or("oracle");
        let failed: Vec<String> = v["episodes"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter(|e| e["success"] == serde_json::Value::Bool(false))
                    .filter_map(|e| e["file"].as_str().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default();
        if perception != "oracle" {
            eprintln!(
                "dpdl-train: keeping the {} failed episode(s) of {} (recorded with the {perception} perception)",
                failed.len(),
                data.display()
            );
        } else if !failed.is_empty() {
            eprintln!(
                "dpdl-train: leaving out {} failed episode(s) flagged in {}: {}",
                failed.len(),
                index.display(),
                failed.join(", ")
            );
            files.retain(|f| {
                let name = f.file_name().map(|n| n.to_string_lossy().into_owned());
                !name.is_some_and(|n| failed.contains(&n))
            });
        }
    }
    if files.is_empty() {
        return Err(Refused::new(format!(
            "{} has no .mcap episodes (scripts/collect makes them)",
            data.display()
        ))
        .into());
    }
    Ok(files)
}

/// The cache of `data`, built first when it is missing or stale (other episodes, labels or
/// sizes).
fn open_cache(data: &DataArgs, input_px: usize, target_px: usize) -> Result<Cache> {
    let mut files: Vec<(PathBuf, usize)> = Vec::new();
    for (group, dir) in data.data.iter().enumerate() {
        files.extend(episodes(dir)?.into_iter().map(|f| (f, group)));
    }
    let dir = cache_dir(data, input_px);
    if let Ok(c) = Cache::open(&dir)
        && c.header.episodes.len() == files.len()
        && c.header.target_px == target_px
        && c.header.labels == data.labels.word()
    {
        return Ok(c);
    }
    let truth = truth_table(data, &files)?;
    // Episodes are read in order, frame after frame: the tracker's window (`obj-tracked`)
    // spans an episode's recorded frames, and each episode's sim time starting again at 0
    // resets it.
    let tracker = truth
        .as_ref()
        .map(|t| std::cell::RefCell::new(dpdl_kitchen::Tracker::new(t.scene())));
    let labeler = |s: &dpdl_dataset::Sample<'_>| match (&truth, &tracker) {
        (Some(t), Some(tracker)) => {
            let (js, wt) = s.truth?;
            let f = s.frames.last()?;
            let h = &f.header;
            let ids = f.seg.as_deref()?;
            let seg = dpdl_kitchen::SegImage {
                ids,
                width: h.width as usize,
                height: h.height as usize,
                stride: ids.len() / (h.height as usize).max(1),
            };
            let seen = tracker.borrow_mut().see_image(h.header.sim_time_ns, &seg);
            t.eval_wire(js, wt, Some(&seen))
        }
        _ => Some(s.labels.clone()),
    };
    let bar = ProgressBar::new(files.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "cache {bar:30} {pos}/{len} episodes, {elapsed} ({eta} left) {msg}",
        )
        .context("progress style")?,
    );
    let t0 = std::time::Instant::now();
    let header = cache::build(
        &files,
        &dir,
        input_px,
        target_px,
        (data.labels.word(), &labeler),
        |n, p| {
            bar.set_position(n as u64);
            bar.set_message(
                p.file_name()
                    .map_or(String::new(), |f| f.to_string_lossy().into_owned()),
            );
        },
    )?;
    bar.finish_and_clear();
    eprintln!(
        "dpdl-train: cache {} built: {} episodes, {} frames ({} labels, {} frames without them left out), {:.0} MB, {:.1} s",
        dir.display(),
        header.episodes.len(),
        header.frames(),
        header.labels,
        header.unlabelled,
        (header.frames() * header.record_len()) as f64 / 1e6,
        t0.elapsed().as_secs_f64()
    );
    Ok(Cache::open(&dir)?)
}

/// `--labels truth`: the fact table that labels each frame from its recorded truth
/// (`None`: the recorded labels are used).
fn truth_table(data: &DataArgs, files: &[(PathBuf, usize)]) -> Result<Option<FactTable>> {
    Ok(match data.labels {
        Labels::Truth => {
            let scene = dpdl_kitchen::KitchenConfig::load(&data.scene)
                .with_context(|| format!("--scene {}", data.scene.display()))?;
            let facts = dpdl_dataset::Episode::open(&files[0].0)?.facts;
            Some(FactTable::from_names(scene, &facts).with_context(|| {
                format!(
                    "labelling the facts of {} from the truth",
                    files[0].0.display()
                )
            })?)
        }
        Labels::Recorded => None,
    })
}

fn perception(a: &PerceptionArgs) -> Result<()> {
    if let Some(t) = a.threads {
        // Before burn's first use: its thread pool reads this once.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", t.to_string()) };
    }
    let input_px = checked_input_px(a)?;
    let cache = open_cache(&a.data, input_px, input_px / 2)?;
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
    let init = fine_tune_from(a, &cache, &architecture)?;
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
    };
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let t0 = std::time::Instant::now();
    let mut progress = TrainProgress::new(a.epochs)?;
    let state = train::train(&cache, &a.out, &options, a.resume, &mut |e| progress.on(e))?;
    progress.bar.finish_and_clear();
    let wall_s = t0.elapsed().as_secs_f64();
    ship(a, &cache, &state, &seeds, wall_s, init.map(|(_, p)| p))
}

/// The input size, once the numeric flags are checked.
fn checked_input_px(a: &PerceptionArgs) -> Result<usize> {
    if a.epochs == 0
        || a.batch == 0
        || a.lr.is_nan()
        || a.lr <= 0.0
        || !(0.0..1.0).contains(&a.validation)
        || !(0.0..=1.0).contains(&a.joint_dropout)
        || !(0.0..=1.0).contains(&a.joint_noise_rad)
    {
        return Err(Refused::new("--epochs and --batch must be at least 1, --lr above 0, --validation in [0, 1), --joint-dropout in [0, 1], --joint-noise-rad in [0, 1]")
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
    Ok(input_px)
}

/// Fine-tuning (`--init DIR`): the starting model must be this very network, for these
/// facts. Its weights are copied first, since `--out` may be the same directory; returns
/// the copy and where it came from, for the manifest.
fn fine_tune_from(
    a: &PerceptionArgs,
    cache: &Cache,
    architecture: &VtcnConfig,
) -> Result<Option<(PathBuf, serde_json::Value)>> {
    Ok(match &a.init {
        Some(dir) => {
            let m = Manifest::load(dir).with_context(|| format!("--init {}", dir.display()))?;
            m.check_facts(&cache.header.facts, dir)
                .map_err(|e| Refused::new(e.to_string()))?;
            if m.architecture != *architecture {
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
            if !(a.resume && copy.exists()) {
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
struct TrainProgress {
    bar: ProgressBar,
    t0: std::time::Instant,
    steps: usize,
    epochs: usize,
}

impl TrainProgress {
    fn new(epochs: usize) -> Result<Self> {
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

    fn on(&mut self, e: Event) {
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
                let msg = format!(
                    "loss {:.3} (depth {:.4} seg {:.3} pred {:.4} kl {:.1})",
                    loss.total, loss.depth, loss.seg, loss.pred, loss.kl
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
                let line = format!(
                    "epoch {}: train loss {:.4}, validation loss {:.4}, accuracy {:.4}, mean F1 {:.4}, frames all right {:.3}, {:.1} samples/s; worst: {}",
                    r.epoch,
                    r.train.total,
                    r.validation.loss.total,
                    r.validation.accuracy,
                    r.validation.mean_f1,
                    r.validation.frame_accuracy,
                    r.samples_per_s,
                    worst.join(", ")
                );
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

/// What the model was trained on, for its manifest.
fn data_summary(
    a: &PerceptionArgs,
    cache: &Cache,
    state: &train::TrainState,
    seeds: &[u64],
) -> serde_json::Value {
    let mut tasks: Vec<&str> = cache
        .header
        .episodes
        .iter()
        .map(|e| e.task.as_str())
        .collect();
    tasks.sort();
    tasks.dedup();
    let val_frames: usize = state
        .validation_episodes
        .iter()
        .map(|&e| cache.header.episodes[e].len)
        .sum();
    serde_json::json!({
        "seed_range": [seeds.iter().min(), seeds.iter().max()],
        "episodes": cache.header.episodes.len(),
        "validation_episodes": state.validation_episodes.len(),
        "frames": cache.header.frames(),
        "validation_frames": val_frames,
        "tasks": tasks,
        "cache_input_px": cache.header.input_px,
        "dirs": a.data.data,
        "labels": cache.header.labels,
    })
}

/// The checked-out commit (`unknown` outside a git checkout).
fn git_commit() -> String {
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
fn ship(
    a: &PerceptionArgs,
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
    let manifest = Manifest {
        kind: "perception".into(),
        architecture: state.options.architecture.clone(),
        frame_spacing_s: FRAME_SPACING_S,
        facts: cache.header.facts.clone(),
        facts_hash: facts_hash(&cache.header.facts),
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
        metrics: serde_json::json!({
            "validation_accuracy": best.validation.accuracy,
            "validation_mean_f1": best.validation.mean_f1,
            "validation_frame_accuracy": best.validation.frame_accuracy,
            "validation_loss": best.validation.loss,
            "worst": best.validation.worst(5).iter().map(|m| serde_json::json!({"fact": m.fact, "f1": m.f1, "accuracy": m.accuracy})).collect::<Vec<_>>(),
        }),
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
