//! `dpdl-sim`: the kitchen's sim/render process.
//!
//! Steps the rapier world at the physics rate, applies joint commands, disturbances and
//! episode control, and publishes joint state and world truth (joint-state rate) and the
//! camera's RGB, depth and segmentation (camera rate), every message with its trace.
//!
//! Modes:
//! - realtime: physics steps are paced against CLOCK_MONOTONIC;
//! - lockstep: time advances one control tick at a time. At tick k the sim publishes
//!   `JointState` and `WorldTruth` with `trace.sim_tick = k` (and the camera frame when one
//!   is due), then waits for a `JointCommand` whose `trace.sim_tick` is k; only then does it
//!   step physics to tick k+1. No answer within `--lockstep-timeout-s` stops the episode
//!   with an error naming the tick. An episode is thus a pure function of its seed.
//!
//! `snapshot` writes what the camera sees of a seeded scene as PNG, with no IPC.

mod png_out;
mod sim;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use dpdl_kitchen::KitchenConfig;
use dpdl_render::{Renderer, SceneView};
use dpdl_rt::{Mode, MonotonicClock, Pipeline, PipelineArgs, PipelineConfig, RateLoop, shutdown};
use dpdl_world::World;
use sim::{Inputs, Outputs, Refused, Sim};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser)]
#[command(about = "DPDL-RT kitchen simulator", version)]
struct Cli {
    #[command(flatten)]
    pipeline: PipelineArgs,
    /// Kitchen scene; default: the configuration's `scene`.
    #[arg(long, global = true)]
    scene: Option<PathBuf>,
    /// Scene seed of the first episode.
    #[arg(long, default_value_t = 0, global = true)]
    seed: u64,
    /// Lockstep: longest wait for the joint command answering a tick, s.
    #[arg(long, default_value_t = 5.0)]
    lockstep_timeout_s: f64,
    /// Stop after this many control ticks (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    ticks: Option<u64>,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Print the render adapter the camera gets here (and fail if there is none).
    Adapter,
    /// Write the camera's RGB, depth (false colour) and segmentation of a seeded scene as PNG.
    Snapshot {
        /// Directory to write into.
        #[arg(long)]
        out: PathBuf,
        /// Image width (default: the configured camera width).
        #[arg(long)]
        width: Option<u32>,
        /// Image height (default: the configured camera height).
        #[arg(long)]
        height: Option<u32>,
    },
}

impl Cli {
    /// The configuration with the flags applied.
    fn config(&self) -> Result<PipelineConfig> {
        self.pipeline.load_with_scene(self.scene.as_deref())
    }
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Some(Command::Snapshot { out, width, height }) => snapshot(&cli, out, *width, *height),
        Some(Command::Adapter) => cli
            .config()
            .and_then(|config| Ok(KitchenConfig::load(config.scene_file())?))
            .and_then(|scene| Ok(Renderer::new(&scene, 64, 64)?))
            .map(|r| println!("{}", r.adapter())),
        None => run(&cli),
    };
    dpdl_rt::exit::finish("dpdl-sim", result.map(|()| true))
}

fn snapshot(
    cli: &Cli,
    out: &std::path::Path,
    width: Option<u32>,
    height: Option<u32>,
) -> Result<()> {
    let config = cli.config()?;
    let scene = KitchenConfig::load(config.scene_file())?;
    let world = World::new(
        &scene,
        &scene.sample(cli.seed),
        config.rates.physics_hz as f64,
    )?;
    let (w, h) = (
        width.unwrap_or(config.camera.width),
        height.unwrap_or(config.camera.height),
    );
    let mut renderer = Renderer::new(&scene, w, h)?;
    let t = world.truth();
    let frame = renderer.render(&SceneView {
        links: &world.link_poses(),
        objects: &t.objects,
        drawer_opening_m: t.drawer_opening_m,
    })?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    png_out::write_rgb(&out.join("rgb.png"), w, h, &frame.rgb)?;
    png_out::write_rgb(
        &out.join("depth.png"),
        w,
        h,
        &png_out::depth_false_colour(&frame.depth_m),
    )?;
    png_out::write_rgb(
        &out.join("seg.png"),
        w,
        h,
        &png_out::seg_palette(&frame.seg),
    )?;
    println!(
        "seed {}: wrote rgb.png, depth.png, seg.png ({w}x{h}) to {} using {}",
        cli.seed,
        out.display(),
        renderer.adapter()
    );
    Ok(())
}

fn run(cli: &Cli) -> Result<()> {
    let config = cli.config()?;
    let mode = config.mode;
    let scene = KitchenConfig::load(config.scene_file())?;
    let r = config.rates;
    let camera = (config.camera.width, config.camera.height);
    let mut sim = Sim::new(scene, cli.seed, r.physics_hz, camera)?;
    let pipeline = Pipeline::from_config(&config, "sim")?;
    let mut out = Outputs::open(&pipeline, camera)?;
    let inputs = Inputs::open(&pipeline)?;
    let waitset = pipeline.waitset()?;
    let _on_command = waitset.attach_notification(&inputs.commands)?;
    eprintln!(
        "dpdl-sim: {mode}, physics {} Hz, joint state {} Hz, camera {} Hz {}x{}, prefix {}, renderer {}",
        r.physics_hz,
        r.joint_state_hz,
        r.camera_hz,
        config.camera.width,
        config.camera.height,
        pipeline.prefix(),
        sim.renderer.adapter()
    );

    let substeps = (r.physics_hz / r.control_hz) as u64;
    let frame_every = (r.control_hz / r.camera_hz) as u64;
    let state_every = (r.control_hz / r.joint_state_hz).max(1) as u64;
    let mut rate = RateLoop::new(MonotonicClock, r.control_hz as f64)?;
    let lockstep_timeout = Duration::from_secs_f64(cli.lockstep_timeout_s);
    let mut tick: u64 = 0;
    let mut refused = Refused::default();
    while !shutdown::requested() && cli.ticks.is_none_or(|n| tick < n) {
        // Inputs first: episode control, disturbances.
        sim.take_controls(&inputs, &mut refused, tick)?;
        // Publish tick k: the state first, so that perception already has the state of
        // the frame's tick when the frame arrives (one wake-up less on the reaction path).
        if tick.is_multiple_of(state_every) {
            sim.publish_state(&out, tick)?;
        }
        if tick.is_multiple_of(frame_every) {
            sim.publish_frame(&mut out, tick)?;
        }
        let command = match mode {
            Mode::Lockstep => inputs.answer(&waitset, tick, lockstep_timeout)?,
            Mode::Realtime => inputs.newest(sim.episode_first_tick, &mut refused)?,
        };
        if let Some(c) = command
            && let Err(why) = sim.world.accept_command(&c.position)
        {
            // The previous target holds.
            let why = format_args!("tick {}: {why}", c.header.trace.sim_tick);
            refused.commands.log(why);
        }
        if sim.running {
            for _ in 0..substeps {
                sim.world.step();
            }
        }
        tick += 1;
        if mode == Mode::Realtime {
            while rate.wait().is_none() && !shutdown::requested() {}
        }
    }
    eprintln!(
        "dpdl-sim: stopped at tick {tick} ({} frames, {} joint commands, {} disturbances and {} episode controls refused, {} stale commands of an earlier episode dropped, {} overruns)",
        out.frame_seq,
        refused.commands.count(),
        refused.disturbances.count(),
        refused.episodes.count(),
        refused.stale_commands,
        rate.stats().overruns
    );
    Ok(())
}
