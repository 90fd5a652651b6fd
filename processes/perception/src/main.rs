//! `dpdl-perception`: one `PredicateState` for every camera frame.
//!
//! For each RGB frame it takes the joint state of the frame's control tick
//! (`trace.sim_tick`; for the oracle also that tick's world truth and the frame's
//! segmentation image, whose pixels say which objects are visible), runs the backend, and
//! publishes the probabilities and truth bits in the domain's ground fact order, with the
//! frame's trace and the table hash of the grounding (so the arbiter can refuse predicates
//! of another domain). Learned backends never open the world truth's or the
//! segmentation's service.

mod backend;
mod pairing;
mod serve;

use anyhow::{Context, Result};
use backend::{Backend, BackendKind, Filters, Perceiver, ground_facts};
use clap::Parser;
use dpdl_kitchen::KitchenConfig;
use dpdl_rt::{
    ExpectedImage, Pipeline, PipelineArgs, Refusals, monotonic_ns, shutdown, wait_for_input,
};
use pairing::Pairing;
use serve::{Perception, Ports};
use std::path::{Path, PathBuf};

#[derive(Parser)]
#[command(about = "DPDL-RT perception", version)]
struct Cli {
    #[command(flatten)]
    pipeline: PipelineArgs,
    /// Kitchen scene (object names and sizes, predicate thresholds); default: the
    /// configuration's `scene`.
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Backend: oracle (ground truth from the sim's privileged world state), vtcn (the
    /// learned V-TCN: pixels and joints only) or pose (the Pose estimation baseline: a
    /// network's poses through the ground-truth predicate code).
    #[arg(long, value_enum, default_value_t = BackendKind::Oracle)]
    backend: BackendKind,
    /// The model directory (manifest.json + model.bpk); default: the backend's shipped
    /// model beside the configuration's directory, `models/vtcn-perception` (vtcn) or
    /// `models/pose` (pose).
    #[arg(long)]
    model: Option<PathBuf>,
    /// CPU threads of a learned backend (on 2 cores the sim and its renderer need the other).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Publish a learned backend's beliefs as they are, without keeping an object it does
    /// not see where it was last seen (`dpdl_kitchen::permanence`): for A/B runs. The
    /// oracle's predicates are never filtered.
    #[arg(long)]
    no_permanence: bool,
    /// Publish a learned backend's cage and hold beliefs as they are, without clearing an
    /// object's when the fingers are too close to have it between them
    /// (`dpdl_kitchen::grip_gap`): for A/B runs.
    #[arg(long)]
    no_gap_rule: bool,
}

/// Longest wait for input before checking for shutdown, ns.
const WAIT_NS: u64 = 500_000_000;
/// Frames held while waiting for their state (below the reader's borrow limit).
const MAX_HELD_FRAMES: usize = dpdl_rt::ports::MAX_BORROWED - 1;

fn main() -> std::process::ExitCode {
    dpdl_rt::exit::finish("dpdl-perception", run(&Cli::parse()).map(|()| true))
}

fn run(cli: &Cli) -> Result<()> {
    let config = cli.pipeline.load_with_scene(cli.scene.as_deref())?;
    let scene = KitchenConfig::load(config.scene_file())?;
    let (facts, hash) = ground_facts(&config)?;
    let model = (cli.model.clone())
        .unwrap_or_else(|| config.resolve(Path::new(cli.backend.shipped_model())));
    let backend = Backend::open(cli.backend, &scene, &facts, &model, cli.threads)?;
    let needs_truth = backend.needs_truth();
    let filters = Filters {
        permanence: !cli.no_permanence,
        gap_rule: !cli.no_gap_rule,
    };
    let perceiver = Perceiver::new(backend, &scene, &facts, hash, filters);

    // Realtime: SCHED_FIFO, so that each message wakes this process ahead of the rest; not
    // for a learned backend, whose milliseconds of compute on FIFO would starve the sim and
    // its renderer on a 2-core machine.
    if needs_truth && let Some(warning) = config.realtime.apply(config.mode) {
        eprintln!("dpdl-perception: {warning}");
    }
    let pipeline = Pipeline::from_config(&config, "perception")?;
    let ports = Ports::open(&pipeline, needs_truth)?;
    let waitset = pipeline.waitset()?;
    let _on_frame = waitset.attach_notification(&ports.frames)?;
    let _on_truth = (ports
        .truths
        .as_ref()
        .map(|t| waitset.attach_notification(t)))
    .transpose()?;
    let _on_seg = (ports.segs.as_ref().map(|s| waitset.attach_notification(s))).transpose()?;
    let joiner = ports
        .predicates
        .connect_listener()
        .context("state writer")?;
    let _on_joiner = waitset.attach_notification(joiner)?;
    // Frames come at the camera's rate: rate-aware, sleep until one is due, then poll.
    let anticipate = (config.realtime).anticipator(config.mode, config.rates.camera_hz as f64)?;
    let kept = match perceiver.permanent_objects() {
        0 => String::new(),
        n => format!(" (object permanence for {n} objects)"),
    } + &match perceiver.gap_rule_below_m() {
        Some(gap) => format!(" (no object caged or held below a {:.1} mm gap)", gap * 1e3),
        None => String::new(),
    };
    let waits = if anticipate.is_some() {
        "rate-aware"
    } else {
        "blocking"
    };
    eprintln!(
        "dpdl-perception: backend {}{kept}, {} ground facts, table hash {hash:#018x}, prefix {}, {waits} waits",
        perceiver.backend().name(),
        facts.len(),
        pipeline.prefix(),
    );

    let mut p = Perception {
        ports: &ports,
        scene: &scene,
        camera: ExpectedImage {
            width: config.camera.width,
            height: config.camera.height,
        },
        // Frames wait for their tick's state still in shared memory (no copy).
        pairing: Pairing::new(needs_truth, MAX_HELD_FRAMES),
        perceiver,
        anticipate,
        refused: Refusals::new("dpdl-perception", "a camera image"),
        published: 0,
    };
    while !shutdown::requested() {
        let deadline_ns = monotonic_ns() + WAIT_NS;
        wait_for_input(&waitset, p.anticipate.as_mut(), deadline_ns, || {
            ports.frames.has_samples()
        })?;
        ports.predicates.serve_late_joiners()?;
        p.take_inputs()?;
        p.answer_frames();
    }
    let polling = (p.anticipate).map_or(String::new(), |a| format!("; frames {}", a.stats()));
    eprintln!(
        "dpdl-perception: stopped ({} predicate states published, {} images refused{polling})",
        p.published,
        p.refused.count()
    );
    Ok(())
}
