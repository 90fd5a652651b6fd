//! `dpdl-replay FILE.mcap [--rate 1.0]`: plays a recorded episode back on the wire in place
//! of the sim, so perception and the arbiter can be run, swapped and measured against
//! recorded data with no sim running.
//!
//! It publishes what the sim published: joint states and world truth (state services)
//! and the three camera streams, in recorded order (a tick's state before its frame), at
//! the recorded pace divided by `--rate`. Headers keep their sim time and trace (so
//! perception matches frames to states by `trace.sim_tick` as it does live); sequence
//! numbers are this publisher's own, and a frame's capture time is the moment it is
//! replayed. `--zero-truth` keeps each truth's header and blanks the rest.

use anyhow::{Context, Result, bail};
use clap::Parser;
use dpdl_dataset::{Episode, ImageKind};
use dpdl_rt::clock::monotonic_ns;
use dpdl_rt::{Pipeline, PipelineConfig, shutdown};
use shm_types::{ImageEncoding, ImageHeader, JointState, WorldTruth, service, topic};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(about = "DPDL-RT replay: a recorded episode back on the wire", version)]
struct Cli {
    /// The recorded episode.
    file: PathBuf,
    /// Pace: 1.0 plays at the recorded speed, 4.0 four times faster.
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Pipeline configuration.
    #[arg(long, default_value = "config/pipeline.toml")]
    config: PathBuf,
    /// Override the configured service prefix.
    #[arg(long)]
    prefix: Option<String>,
    /// Start once this many readers subscribed to the RGB camera, the joint states and the
    /// world truth each (waits at most 30 s).
    #[arg(long, default_value_t = 1)]
    wait_subscribers: usize,
    /// Publish every world truth with its header alone (object, handle and hand poses,
    /// drawer and gripper openings zeroed, nothing attached): what a backend that claims not
    /// to read the truth is checked against.
    #[arg(long)]
    zero_truth: bool,
}

/// One thing to publish, in the order the sim published them.
enum Event<'a> {
    Joint(&'a JointState),
    Truth(&'a WorldTruth),
    Image(ImageKind, ImageHeader, &'a [u8]),
}

fn main() -> std::process::ExitCode {
    dpdl_rt::exit::finish("dpdl-replay", run(&Cli::parse()).map(|()| true))
}

fn run(cli: &Cli) -> Result<()> {
    if !(cli.rate > 0.0 && cli.rate.is_finite()) {
        bail!("--rate must be a positive factor (1.0: the recorded pace)");
    }
    let mut config = PipelineConfig::load(&cli.config)?;
    if let Some(p) = &cli.prefix {
        config.set_prefix(p).map_err(dpdl_rt::Refused::new)?;
    }
    let ep = Episode::open(&cli.file)?;

    let events = schedule(&ep);
    let Some(t0) = events.first().map(|e| e.0) else {
        bail!(
            "{}: nothing to replay (no joint states, truths or frames)",
            cli.file.display()
        );
    };

    let pipeline = Pipeline::from_config(&config, "replay")?;
    let frame_bytes = ep.frames.first().map_or(1, |f| f.rgb.len() * 2);
    let mut out = Writers::open(&pipeline, frame_bytes)?;
    if !wait_for_readers(&pipeline, cli.wait_subscribers)? {
        return Ok(());
    }
    eprintln!(
        "dpdl-replay: {} ({} frames, {} joint states, {:.2} s of sim time) at {}x into prefix {}{}",
        cli.file.display(),
        ep.frames.len(),
        ep.joint_states.len(),
        events.last().map_or(0, |e| e.0 - t0) as f64 * 1e-9,
        cli.rate,
        pipeline.prefix(),
        if cli.zero_truth {
            ", world truth zeroed"
        } else {
            ""
        }
    );

    let start = Instant::now();
    let mut published = 0u64;
    for (t, _, event) in &events {
        let due = Duration::from_secs_f64((t - t0) as f64 * 1e-9 / cli.rate);
        loop {
            if shutdown::requested() {
                eprintln!("dpdl-replay: interrupted after {published} messages");
                return Ok(());
            }
            let left = due.saturating_sub(start.elapsed());
            if left.is_zero() {
                break;
            }
            out.joints.serve_late_joiners()?;
            out.truths.serve_late_joiners()?;
            std::thread::sleep(left.min(Duration::from_millis(20)));
        }
        out.publish(event, cli.zero_truth)?;
        published += 1;
    }
    eprintln!(
        "dpdl-replay: done, {published} messages in {:.2} s",
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Everything to publish as (sim time, order within a tick, event), in the order the sim
/// published it: a tick's joint state and truth first, then its frame's RGB, depth and
/// segmentation.
fn schedule(ep: &Episode) -> Vec<(u64, u8, Event<'_>)> {
    // (sim time, order within a tick, event): state first, then the frame's images.
    let mut events: Vec<(u64, u8, Event)> = Vec::new();
    for j in &ep.joint_states {
        events.push((j.header.sim_time_ns, 0, Event::Joint(j)));
    }
    for t in &ep.truths {
        events.push((t.header.sim_time_ns, 1, Event::Truth(t)));
    }
    for f in &ep.frames {
        let t = f.header.header.sim_time_ns;
        events.push((t, 2, Event::Image(ImageKind::Rgb, f.header, &f.rgb)));
        let with = |encoding| {
            let mut h = ImageHeader::packed(f.header.width, f.header.height, encoding);
            h.header = f.header.header;
            h
        };
        if let Some(d) = &f.depth {
            events.push((
                t,
                3,
                Event::Image(ImageKind::Depth, with(ImageEncoding::DepthF32M), d),
            ));
        }
        if let Some(s) = &f.seg {
            events.push((
                t,
                4,
                Event::Image(ImageKind::Seg, with(ImageEncoding::SegU8), s),
            ));
        }
    }
    events.sort_by_key(|(t, order, _)| (*t, *order));
    events
}

/// Waits (at most 30 s) until `n` readers subscribed to the RGB camera, the joint states
/// and the world truth each; `false` when a shutdown was asked for meanwhile.
fn wait_for_readers(pipeline: &Pipeline, n: usize) -> Result<bool> {
    let waited = Instant::now();
    let fewest = || -> Result<usize> {
        Ok(pipeline
            .image_subscribers(topic::CAMERA_RGB)?
            .min(pipeline.subscribers(topic::JOINT_STATE)?)
            .min(pipeline.subscribers(topic::WORLD_TRUTH)?))
    };
    while fewest()? < n {
        if shutdown::requested() {
            return Ok(false);
        }
        if waited.elapsed() > Duration::from_secs(30) {
            bail!(
                "fewer than {} readers on {}, {} and {} after 30 s",
                n,
                service::CAMERA_RGB,
                service::JOINT_STATE,
                service::WORLD_TRUTH
            );
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(true)
}

/// What the replay publishes on: the sim's services.
struct Writers {
    joints: dpdl_rt::Writer<JointState>,
    truths: dpdl_rt::Writer<WorldTruth>,
    images: [(ImageKind, dpdl_rt::ImageWriter); 3],
}

impl Writers {
    /// The writers, images of `frame_bytes` at most (depth twice that).
    fn open(pipeline: &Pipeline, frame_bytes: usize) -> Result<Self> {
        Ok(Self {
            joints: pipeline.writer(topic::JOINT_STATE)?,
            truths: pipeline.writer(topic::WORLD_TRUTH)?,
            images: [
                (
                    ImageKind::Rgb,
                    pipeline.image_writer(topic::CAMERA_RGB, frame_bytes)?,
                ),
                (
                    ImageKind::Depth,
                    pipeline.image_writer(topic::CAMERA_DEPTH, frame_bytes * 2)?,
                ),
                (
                    ImageKind::Seg,
                    pipeline.image_writer(topic::CAMERA_SEG, frame_bytes)?,
                ),
            ],
        })
    }

    /// Publishes one recorded message (`zero_truth`: a truth's header alone); a frame's
    /// capture time is now.
    fn publish(&mut self, event: &Event, zero_truth: bool) -> Result<()> {
        match event {
            Event::Joint(j) => {
                self.joints.publish(j)?;
            }
            Event::Truth(w) if zero_truth => {
                self.truths.publish(&WorldTruth {
                    header: w.header,
                    object_count: w.object_count,
                    attached_object: shm_types::NO_OBJECT,
                    ..Default::default()
                })?;
            }
            Event::Truth(w) => {
                self.truths.publish(w)?;
            }
            Event::Image(kind, header, pixels) => {
                let mut h = *header;
                h.header.trace.frame_capture_ns = monotonic_ns();
                let (_, writer) = self
                    .images
                    .iter_mut()
                    .find(|(k, _)| k == kind)
                    .context("every image kind has a writer")?;
                writer.publish_from_slice(&h, pixels)?;
            }
        }
        Ok(())
    }
}
