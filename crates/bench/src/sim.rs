//! The simulator benchmark: physics steps per second of the full kitchen, camera frames
//! per second (RGB + depth + segmentation, read back to the CPU), and the time to publish
//! one camera frame (three images) into shared memory.

use anyhow::{Context, Result};
use clap::Args;
use dpdl_kitchen::KitchenConfig;
use dpdl_render::{Renderer, SceneView};
use dpdl_rt::{LatencyHistogram, Pipeline, monotonic_ns};
use dpdl_world::World;
use serde::Serialize;
use shm_types::{ImageEncoding, ImageHeader, topic};
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct SimArgs {
    /// Kitchen scene.
    #[arg(long, default_value = "config/kitchen.toml")]
    scene: PathBuf,
    /// Physics steps timed (at 240 Hz, with the arm moving).
    #[arg(long, default_value_t = 4800)]
    steps: usize,
    /// Frames rendered per size.
    #[arg(long, default_value_t = 200)]
    frames: usize,
    /// Render sizes.
    #[arg(long, value_delimiter = ',', default_value = "256x256,640x480")]
    sizes: Vec<String>,
    /// Also write the results as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Serialize)]
struct RenderRow {
    width: u32,
    height: u32,
    fps: f64,
    p50_ms: f64,
    p99_ms: f64,
}

pub fn run(args: &SimArgs) -> Result<()> {
    let scene = KitchenConfig::load(&args.scene)?;
    let state = scene.sample(1);
    let mut world = World::new(&scene, &state, 240.0)?;
    let mut target = scene.robot.home;
    let t0 = monotonic_ns();
    for k in 0..args.steps {
        // Swing the first joint back and forth so the links really move.
        target[0] = if (k / 240) % 2 == 0 { 0.8 } else { -0.8 };
        world.command(&target);
        world.step();
    }
    let physics_s = (monotonic_ns() - t0) as f64 / 1e9;
    let steps_per_s = args.steps as f64 / physics_s;
    println!(
        "physics: {} steps in {physics_s:.2} s = {steps_per_s:.0} steps/s = {:.1}x real time at 240 Hz",
        args.steps,
        steps_per_s / 240.0
    );

    let mut renders = Vec::new();
    let mut publish_us = 0.0;
    for size in &args.sizes {
        let (w, h) = size
            .split_once('x')
            .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)))
            .context("--sizes: expected WIDTHxHEIGHT")?;
        let mut r = Renderer::new(&scene, w, h)?;
        let t = world.truth();
        let links = world.link_poses();
        let view = SceneView {
            links: &links,
            objects: &t.objects,
            drawer_opening_m: t.drawer_opening_m,
        };
        r.render(&view)?; // warm-up (shader compilation)
        let mut hist = LatencyHistogram::new();
        let start = monotonic_ns();
        let mut last = None;
        for _ in 0..args.frames {
            let f0 = monotonic_ns();
            last = Some(r.render(&view)?);
            hist.record_ns(monotonic_ns() - f0);
        }
        let fps = args.frames as f64 / ((monotonic_ns() - start) as f64 / 1e9);
        let s = hist.summary();
        println!(
            "render {w}x{h} (RGB + depth + segmentation, read back): {fps:.0} fps, p50 {:.2} ms, p99 {:.2} ms on {}",
            s.p50_us / 1e3,
            s.p99_us / 1e3,
            r.adapter()
        );
        renders.push(RenderRow {
            width: w,
            height: h,
            fps,
            p50_ms: s.p50_us / 1e3,
            p99_ms: s.p99_us / 1e3,
        });
        if renders.len() == 1
            && let Some(frame) = last
        {
            publish_us = publish(&frame)?;
        }
    }
    println!("publish one frame (3 images) into shared memory: p50 {publish_us:.1} us");
    if let Some(path) = &args.json {
        let v = serde_json::json!({
            "physics_steps_per_s": steps_per_s,
            "realtime_factor": steps_per_s / 240.0,
            "render": renders,
            "publish_us": publish_us,
        });
        std::fs::write(path, serde_json::to_string_pretty(&v)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// Median time to publish the three images of `frame` (with a subscriber connected).
fn publish(frame: &dpdl_render::Frame) -> Result<f64> {
    let pipeline = Pipeline::new(
        &format!("dpdl-bench-sim-{}", std::process::id()),
        "bench-sim",
    )?;
    let bytes = (frame.width * frame.height * 4) as usize;
    let rgb = pipeline.image_writer(topic::CAMERA_RGB, bytes)?;
    let depth = pipeline.image_writer(topic::CAMERA_DEPTH, bytes)?;
    let seg = pipeline.image_writer(topic::CAMERA_SEG, bytes)?;
    let readers = [topic::CAMERA_RGB, topic::CAMERA_DEPTH, topic::CAMERA_SEG]
        .map(|t| pipeline.image_reader(t, 2));
    let mut hist = LatencyHistogram::new();
    for _ in 0..500 {
        let t0 = monotonic_ns();
        rgb.publish_from_slice(
            &ImageHeader::packed(frame.width, frame.height, ImageEncoding::Rgb8),
            &frame.rgb,
        )?;
        depth.publish_from_slice(
            &ImageHeader::packed(frame.width, frame.height, ImageEncoding::DepthF32M),
            frame.depth_bytes(),
        )?;
        seg.publish_from_slice(
            &ImageHeader::packed(frame.width, frame.height, ImageEncoding::SegU8),
            &frame.seg,
        )?;
        hist.record_ns(monotonic_ns() - t0);
        for r in readers.iter().flatten() {
            while r.receive()?.is_some() {}
        }
    }
    Ok(hist.summary().p50_us)
}
