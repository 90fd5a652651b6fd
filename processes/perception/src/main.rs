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

use anyhow::{Context, Result, bail};
use backend::{Backend, FrameInput, Oracle};
use clap::Parser;
use dpdl_codec::predicate_state;
use dpdl_kitchen::{KitchenConfig, ObjectPermanence, SegImage, visible_pixels};
use dpdl_rt::{
    Pipeline, PipelineConfig, Refusals, RtError, StreamKind, monotonic_ns, shutdown, wait_for_input,
};
use dpdl_symbolic::ArbiterSettings;
use pairing::Pairing;
use shm_types::{ImageEncoding, ImageHeader, MAX_PREDICATES, topic};
use std::path::{Path, PathBuf};

#[derive(Parser)]
#[command(about = "DPDL-RT perception", version)]
struct Cli {
    /// Pipeline configuration.
    #[arg(long, default_value = "config/pipeline.toml")]
    config: PathBuf,
    /// Kitchen scene (object names and sizes, predicate thresholds); default: the
    /// configuration's `scene`.
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Override the configured service prefix.
    #[arg(long)]
    prefix: Option<String>,
    /// Override the configured mode (realtime waits may be rate-aware, lockstep's never).
    #[arg(long)]
    mode: Option<String>,
    /// Backend: `oracle` (ground truth from the sim's privileged world state) or `vtcn`
    /// (the learned V-TCN: pixels and joints only).
    #[arg(long, default_value = "oracle")]
    backend: String,
    /// The V-TCN model directory (manifest.json + model.bpk); default: the shipped model,
    /// `models/vtcn-perception` beside the configuration's directory.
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
}

/// The shipped V-TCN, relative to the configuration file's directory.
const SHIPPED_MODEL: &str = "../models/vtcn-perception";
/// Longest wait for input before checking for shutdown, ns.
const WAIT_NS: u64 = 500_000_000;
/// Frames held while waiting for their state (below the reader's borrow limit).
const MAX_HELD_FRAMES: usize = dpdl_rt::ports::MAX_BORROWED - 1;

fn main() -> std::process::ExitCode {
    dpdl_rt::exit::finish("dpdl-perception", run(&Cli::parse()).map(|()| true))
}

fn run(cli: &Cli) -> Result<()> {
    let mut config = PipelineConfig::load(&cli.config)?;
    config
        .apply_flags(cli.prefix.as_deref(), cli.mode.as_deref())
        .map_err(anyhow::Error::msg)?;
    config
        .apply_scene_flag(cli.scene.as_deref())
        .map_err(anyhow::Error::msg)?;
    let scene = KitchenConfig::load(config.scene_file())?;
    // The ground facts do not depend on the task (the kitchen's things are domain
    // constants), so the configured task's grounding gives the wire order.
    let arbiter: ArbiterSettings = config.section()?;
    let ground = arbiter.task_world(&config.dir, &arbiter.task)?.ground;
    let facts: Vec<(String, Vec<String>)> = ground
        .facts
        .iter()
        .map(|f| (f.predicate.clone(), f.args.clone()))
        .collect();
    if facts.len() > MAX_PREDICATES {
        bail!(
            "the domain has {} ground facts; the wire carries at most {MAX_PREDICATES}",
            facts.len()
        );
    }
    let mut backend = match cli.backend.as_str() {
        "oracle" => Backend::Oracle(Box::new(Oracle::new(scene.clone(), facts.clone())?)),
        "vtcn" => {
            // Before burn's first use: its thread pool reads this once.
            // SAFETY: no other thread exists yet.
            unsafe { std::env::set_var("RAYON_NUM_THREADS", cli.threads.max(1).to_string()) };
            let names: Vec<String> = ground.facts.iter().map(|f| f.to_string()).collect();
            let model = cli
                .model
                .clone()
                .unwrap_or_else(|| config.resolve(Path::new(SHIPPED_MODEL)));
            Backend::Learned(Box::new(backend::Vtcn::load(&model, &names).with_context(
                || format!("loading the V-TCN from {}", model.display()),
            )?))
        }
        other => bail!("unknown --backend {other:?} (available: oracle, vtcn)"),
    };
    let hash = ground.table_hash();
    let mut permanence =
        (!backend.needs_truth() && !cli.no_permanence).then(|| ObjectPermanence::new(&facts));

    // Realtime: SCHED_FIFO, so that each message wakes this process ahead of the rest; not
    // for a learned backend, whose milliseconds of compute on FIFO would starve the sim and
    // its renderer on a 2-core machine.
    if backend.needs_truth()
        && let Some(warning) = config.realtime.apply(config.mode)
    {
        eprintln!("dpdl-perception: {warning}");
    }
    let pipeline = Pipeline::from_config(&config, "perception")?;
    // The segmentation's reader before the RGB's: a supervisor takes an RGB subscriber as
    // "perception is listening", and images have no history for a late reader.
    let segs = if backend.needs_truth() {
        Some(pipeline.image_reader(topic::CAMERA_SEG, 4)?)
    } else {
        None
    };
    let frames = pipeline.image_reader(topic::CAMERA_RGB, 4)?;
    let joints = pipeline.reader(topic::JOINT_STATE, StreamKind::Queue(16))?;
    let truths = if backend.needs_truth() {
        Some(pipeline.reader(topic::WORLD_TRUTH, StreamKind::Queue(16))?)
    } else {
        None
    };
    let predicates = pipeline.writer(topic::PREDICATES)?;
    let waitset = pipeline.waitset()?;
    let _on_frame = waitset.attach_notification(&frames)?;
    let _on_truth = truths
        .as_ref()
        .map(|t| waitset.attach_notification(t))
        .transpose()?;
    let _on_seg = segs
        .as_ref()
        .map(|s| waitset.attach_notification(s))
        .transpose()?;
    let _on_joiner =
        waitset.attach_notification(predicates.connect_listener().context("state writer")?)?;
    // Frames come at the camera's rate: rate-aware, sleep until one is due, then poll.
    let mut anticipate = config
        .realtime
        .anticipator(config.mode, config.rates.camera_hz as f64)?;
    eprintln!(
        "dpdl-perception: backend {}{}, {} ground facts, table hash {hash:#018x}, prefix {}, {} waits",
        backend.name(),
        permanence.as_ref().map_or(String::new(), |k| format!(
            " (object permanence for {} objects)",
            k.objects()
        )),
        facts.len(),
        pipeline.prefix(),
        if anticipate.is_some() {
            "rate-aware"
        } else {
            "blocking"
        }
    );

    // Frames wait for their tick's state still in shared memory (no copy).
    let mut pairing = Pairing::new(backend.needs_truth(), MAX_HELD_FRAMES);
    let mut published = 0u64;
    let mut refused = Refusals::new("dpdl-perception", "a camera image");
    let camera = ExpectedImage {
        width: config.camera.width,
        height: config.camera.height,
    };
    while !shutdown::requested() {
        wait_for_input(
            &waitset,
            anticipate.as_mut(),
            monotonic_ns() + WAIT_NS,
            || frames.has_samples(),
        )?;
        predicates.serve_late_joiners()?;
        joints.drain(|j| pairing.joints(*j))?;
        if let Some(truths) = &truths {
            truths.drain(|t| pairing.truth(*t))?;
        }
        if let Some(segs) = &segs {
            segs.clear_events()?;
            // Each segmentation frame is reduced to its objects' pixel counts on arrival.
            while let Some(s) = camera.next(segs, ImageEncoding::SegU8, &mut refused)? {
                let h = *s.header();
                let seg = SegImage {
                    ids: s.pixels(),
                    width: h.width as usize,
                    height: h.height as usize,
                    stride: h.row_stride_bytes as usize,
                };
                pairing.visible_px(h.header.trace.sim_tick, visible_pixels(&scene, &seg));
            }
        }
        frames.clear_events()?;
        while let Some(f) = camera.next(&frames, ImageEncoding::Rgb8, &mut refused)? {
            if let Some(a) = anticipate.as_mut() {
                a.arrived(f.header().header.publish_ns);
            }
            pairing.frame(f);
        }
        pairing.answer(
            |f| f.header().header.trace.sim_tick,
            |f, joints, truth| {
                let frame = FrameInput {
                    header: f.header(),
                    rgb: f.pixels(),
                    joints,
                };
                let started = std::time::Instant::now();
                let mut probs = backend.predicates(&frame, truth.as_ref());
                if let Some(k) = permanence.as_mut() {
                    k.apply(frame.header.header.sim_time_ns, &mut probs);
                }
                let compute_us = started.elapsed().as_micros().min(u32::MAX as u128) as u32;
                let msg = predicate_state(hash, &probs, compute_us, f.header());
                if let Err(e) = predicates.publish(&msg) {
                    eprintln!("dpdl-perception: {e}");
                }
                published += 1;
            },
        );
    }
    let polling = anticipate.map_or(String::new(), |a| format!("; frames {}", a.stats()));
    eprintln!(
        "dpdl-perception: stopped ({published} predicate states published, {} images refused{polling})",
        refused.count()
    );
    Ok(())
}

/// The images a backend is built for: the configured camera's size.
struct ExpectedImage {
    width: u32,
    height: u32,
}

impl ExpectedImage {
    /// The next image of `reader` that matches its header and is the camera's, in
    /// `encoding`. Any process may publish images: the others are refused, counted and
    /// skipped.
    fn next(
        &self,
        reader: &dpdl_rt::ImageReader,
        encoding: ImageEncoding,
        refused: &mut Refusals,
    ) -> Result<Option<dpdl_rt::ImageSample>> {
        loop {
            match reader.receive() {
                Ok(Some(image)) => match self.check(image.header(), encoding) {
                    Ok(()) => return Ok(Some(image)),
                    Err(why) => refused.log(why),
                },
                Ok(None) => return Ok(None),
                Err(e @ RtError::BadImage { .. }) => refused.log(e),
                Err(e) => return Err(e.into()),
            }
        }
    }

    fn check(&self, h: &ImageHeader, encoding: ImageEncoding) -> Result<(), String> {
        if h.encoding() != Some(encoding) {
            return Err(format!(
                "frame {}: encoding {}, expected {encoding:?}",
                h.header.seq, h.encoding
            ));
        }
        if (h.width, h.height) != (self.width, self.height) {
            return Err(format!(
                "frame {}: {}x{} px, the camera is {}x{}",
                h.header.seq, h.width, h.height, self.width, self.height
            ));
        }
        Ok(())
    }
}
