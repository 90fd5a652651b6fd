//! The learned perception's cost: one V-TCN inference per new camera frame (the frame
//! encoded once, the temporal head over the kept encodings) and cold (all three frames
//! encoded), on frames the real renderer draws of a kitchen scene, with the resident memory
//! of this process once the model is loaded and has run (the same code the perception
//! process runs).

use anyhow::{Context, Result};
use clap::Args;
use dpdl_kitchen::KitchenConfig;
use dpdl_render::{Renderer, SceneView};
use dpdl_rt::{LatencyHistogram, PipelineConfig, monotonic_ns};
use dpdl_world::World;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct PerceptionArgs {
    /// The model directory.
    #[arg(long, default_value = "models/vtcn-perception")]
    model: PathBuf,
    /// Pipeline configuration (camera size, rates).
    #[arg(long, default_value = "config/pipeline.toml")]
    config: PathBuf,
    /// Kitchen scene.
    #[arg(long, default_value = "config/kitchen.toml")]
    scene: PathBuf,
    /// Frames timed (each case).
    #[arg(long, default_value_t = 300)]
    frames: usize,
    /// CPU threads for inference (the perception process's `--threads`).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Also write the results as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
}

fn rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(0.0, |kib| kib / 1024.0)
}

pub fn run(args: &PerceptionArgs) -> Result<()> {
    // Before burn's first use: its thread pool reads this once.
    // SAFETY: no other thread exists yet.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", args.threads.max(1).to_string()) };
    let config = PipelineConfig::load(&args.config)?;
    let scene = KitchenConfig::load(&args.scene)?;
    let device = dpdl_vtcn::device();
    let (manifest, model) = dpdl_vtcn::load_model(&args.model, &device)
        .with_context(|| format!("loading {}", args.model.display()))?;
    let input = model.config().input_px;
    let mut predictor = dpdl_vtcn::Predictor::new(model, device, manifest.frame_spacing_s);
    let (w, h) = (config.camera.width, config.camera.height);
    let mut renderer = Renderer::new(&scene, w, h)?;
    let state = scene.sample(1);
    let mut world = World::new(&scene, &state, 240.0)?;
    // Frames of a moving arm, as the camera sends them (30 Hz of sim time apart).
    let mut frames = Vec::new();
    let mut joints = Vec::new();
    let mut target = scene.robot.home;
    for k in 0..args.frames.max(3) {
        target[0] = 0.6 * ((k as f64) * 0.05).sin();
        world.command(&target);
        for _ in 0..8 {
            world.step();
        }
        let t = world.truth();
        let links = world.link_poses();
        let f = renderer.render(&SceneView {
            links: &links,
            objects: &t.objects,
            drawer_opening_m: t.drawer_opening_m,
        })?;
        frames.push(f.rgb);
        joints.push(t.joints);
    }
    let frame = |k: usize| dpdl_vtcn::FrameIn {
        rgb: &frames[k],
        width: w as usize,
        height: h as usize,
        stride: 3 * w as usize,
        joints: &joints[k],
        sim_time_ns: k as u64 * 1_000_000_000 / config.rates.camera_hz as u64,
    };
    predictor.predict(&frame(0)); // warm-up
    predictor.reset();
    let mut per_frame = LatencyHistogram::new();
    for k in 0..args.frames {
        let t0 = monotonic_ns();
        let p = predictor.predict(&frame(k));
        per_frame.record_ns(monotonic_ns() - t0);
        anyhow::ensure!(p.len() == manifest.facts.len(), "wrong output size");
    }
    let mut cold = LatencyHistogram::new();
    for k in 2..args.frames {
        let three = [frame(k - 2), frame(k - 1), frame(k)];
        let t0 = monotonic_ns();
        predictor.predict_cold(&three);
        cold.record_ns(monotonic_ns() - t0);
    }
    let rss = rss_mib();
    let (a, b) = (per_frame.summary(), cold.summary());
    println!(
        "V-TCN {input}x{input} input from {w}x{h} frames, {} thread(s), {}:",
        args.threads,
        args.model.display()
    );
    println!(
        "  per new frame (one encoder pass + head): p50 {:.2} ms, p99 {:.2} ms",
        a.p50_us / 1e3,
        a.p99_us / 1e3
    );
    println!(
        "  cold (three frames encoded + head):      p50 {:.2} ms, p99 {:.2} ms ({:.2}x per frame)",
        b.p50_us / 1e3,
        b.p99_us / 1e3,
        b.p50_us / a.p50_us.max(1e-9)
    );
    println!("  resident memory after loading and running: {rss:.0} MiB");
    if let Some(path) = &args.json {
        let v = serde_json::json!({
            "per_frame": {"p50_us": a.p50_us, "p99_us": a.p99_us},
            "cold": {"p50_us": b.p50_us, "p99_us": b.p99_us},
            "rss_mib": rss,
            "input": [input, input],
            "camera": [w, h],
            "threads": args.threads,
            "frames": args.frames,
        });
        std::fs::write(path, serde_json::to_string_pretty(&v)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
