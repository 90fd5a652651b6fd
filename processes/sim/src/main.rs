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

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use dpdl_disturb::Resolved;
use dpdl_kitchen::KitchenConfig;
use dpdl_kitchen::wire::pose;
use dpdl_render::{Renderer, SceneView};
use dpdl_rt::{
    ImageWriter, Mode, MonotonicClock, Pipeline, PipelineArgs, PipelineConfig, RateLoop, Refusals,
    StreamKind, monotonic_ns, shutdown,
};
use dpdl_world::{Truth, World};
use glam::{DAffine3, DQuat, DVec3};
use shm_types::{
    Disturbance, DisturbanceKind, EpisodeCommand, EpisodeControl, ImageEncoding, ImageHeader,
    JointState, NO_OBJECT, Trace, WorldTruth, topic,
};
use std::path::PathBuf;
use std::time::{Duration, Instant};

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

/// The sim's outputs, with their own counters.
struct Outputs {
    joint_state: dpdl_rt::Writer<JointState>,
    truth: dpdl_rt::Writer<WorldTruth>,
    rgb: ImageWriter,
    depth: ImageWriter,
    seg: ImageWriter,
    frame_seq: u64,
}

/// The latest disturbance applied, stamped into everything published after it.
#[derive(Default, Clone, Copy)]
struct Applied {
    id: u64,
    at_ns: u64,
}

struct Sim {
    scene: KitchenConfig,
    world: World,
    renderer: Renderer,
    physics_hz: u32,
    applied: Applied,
    last_frame: (u64, u64),
    running: bool,
    /// The current episode's number (0: the one started from `--seed`).
    episode: u64,
}

impl Sim {
    fn sim_time_ns(&self) -> u64 {
        (self.world.steps() as f64 * self.world.dt() * 1e9) as u64
    }

    fn trace(&self, tick: u64) -> Trace {
        Trace {
            frame_seq: self.last_frame.0,
            frame_capture_ns: self.last_frame.1,
            disturbance_id: self.applied.id,
            disturbance_applied_ns: self.applied.at_ns,
            sim_tick: tick,
        }
    }

    fn publish_state(&self, out: &Outputs, tick: u64) -> Result<()> {
        let t: Truth = self.world.truth();
        let mut js = JointState {
            position: t.joints,
            velocity: t.joint_velocities,
            ..Default::default()
        };
        js.header.sim_time_ns = self.sim_time_ns();
        js.header.trace = self.trace(tick);
        out.joint_state.publish(&js)?;
        let mut wt = WorldTruth {
            handle_pose: pose(&t.handle),
            tcp_pose: pose(&t.tcp),
            drawer_opening_m: t.drawer_opening_m,
            gripper_opening_m: t.gripper_opening_m,
            object_count: t.objects.len() as u32,
            attached_object: t.attached.map_or(NO_OBJECT, |a| a as u32),
            ..Default::default()
        };
        for (slot, o) in wt.object_pose.iter_mut().zip(&t.objects) {
            *slot = pose(o);
        }
        wt.header = js.header;
        out.truth.publish(&wt)?;
        Ok(())
    }

    fn publish_frame(&mut self, out: &mut Outputs, tick: u64) -> Result<()> {
        let t = self.world.truth();
        let capture_ns = monotonic_ns();
        let frame = self.renderer.render(&SceneView {
            links: &self.world.link_poses(),
            objects: &t.objects,
            drawer_opening_m: t.drawer_opening_m,
        })?;
        self.last_frame = (out.frame_seq, capture_ns);
        let (w, h) = (frame.width, frame.height);
        let stamp = |mut m: ImageHeader| {
            m.header.seq = out.frame_seq;
            m.header.sim_time_ns = self.sim_time_ns();
            m.header.trace = self.trace(tick);
            m
        };
        out.rgb.publish_from_slice(
            &stamp(ImageHeader::packed(w, h, ImageEncoding::Rgb8)),
            &frame.rgb,
        )?;
        out.depth.publish_from_slice(
            &stamp(ImageHeader::packed(w, h, ImageEncoding::DepthF32M)),
            frame.depth_bytes(),
        )?;
        out.seg.publish_from_slice(
            &stamp(ImageHeader::packed(w, h, ImageEncoding::SegU8)),
            &frame.seg,
        )?;
        out.frame_seq += 1;
        Ok(())
    }

    /// Applies a disturbance from the wire, or says why not (any process may send one: an
    /// unknown kind, object slot, a pose that is no pose or is off the counter, a drawer
    /// opening outside its travel are refused and nothing changes).
    fn apply(&mut self, d: &Disturbance) -> Result<(), String> {
        let resolved = match d.kind() {
            Some(DisturbanceKind::Teleport) => {
                let p = &d.pose;
                let q = DQuat::from_array(p.orientation_xyzw);
                if !(q.is_finite() && (q.length() - 1.0).abs() < 0.1) {
                    return Err(format!(
                        "disturbance {}: orientation {:?} is not a unit quaternion",
                        d.id, p.orientation_xyzw
                    ));
                }
                Resolved::Teleport(
                    d.object as usize,
                    DAffine3::from_rotation_translation(
                        q.normalize(),
                        DVec3::from_array(p.position_m),
                    ),
                )
            }
            Some(DisturbanceKind::SetDrawer) => Resolved::SetDrawer(d.drawer_opening_m),
            Some(DisturbanceKind::DropHeld) => Resolved::Drop,
            None => return Err(format!("disturbance {}: unknown kind {}", d.id, d.kind)),
        };
        dpdl_disturb::check_resolved(&self.scene, &resolved, &format!("disturbance {}", d.id))
            .map_err(|e| e.to_string())?;
        match resolved {
            Resolved::Teleport(i, pose) => {
                self.world.teleport(i, &pose).map_err(|e| e.to_string())?
            }
            Resolved::SetDrawer(o) => self.world.set_drawer(o),
            Resolved::Drop => self.world.release(),
        }
        self.applied = Applied {
            id: d.id,
            at_ns: monotonic_ns(),
        };
        Ok(())
    }

    /// Follows an episode control from the wire, or says why not. Episodes are numbered
    /// upwards from the one the sim started with (0): a reset must name a later episode
    /// (a stale or replayed one is refused), a start or stop the current one.
    fn episode(&mut self, e: &EpisodeControl) -> Result<(), String> {
        let current = self.episode;
        match e.command() {
            Some(EpisodeCommand::Reset) => {
                if e.episode <= current {
                    return Err(format!(
                        "reset of episode {}: not after the current episode {current}",
                        e.episode
                    ));
                }
                let Some(task) = e.task() else {
                    return Err(format!(
                        "reset of episode {}: the task name is not UTF-8 within {} bytes",
                        e.episode,
                        shm_types::TASK_NAME_LEN
                    ));
                };
                self.world = World::new(
                    &self.scene,
                    &self.scene.sample(e.seed),
                    self.physics_hz as f64,
                )
                .map_err(|err| format!("reset of episode {}: {err}", e.episode))?;
                self.applied = Applied::default();
                self.running = false;
                self.episode = e.episode;
                eprintln!(
                    "dpdl-sim: episode {} reset (seed {}, task {task})",
                    e.episode, e.seed
                );
            }
            Some(command @ (EpisodeCommand::Start | EpisodeCommand::Stop)) => {
                if e.episode != current {
                    return Err(format!(
                        "{command:?} of episode {}: the current episode is {current}",
                        e.episode
                    ));
                }
                self.running = command == EpisodeCommand::Start;
            }
            None => return Err(format!("unknown episode command {}", e.command)),
        }
        Ok(())
    }
}

fn run(cli: &Cli) -> Result<()> {
    let config = cli.config()?;
    let mode = config.mode;
    let scene = KitchenConfig::load(config.scene_file())?;
    let r = config.rates;
    let world = World::new(&scene, &scene.sample(cli.seed), r.physics_hz as f64)?;
    let renderer = Renderer::new(&scene, config.camera.width, config.camera.height)?;
    let mut sim = Sim {
        scene,
        world,
        renderer,
        physics_hz: r.physics_hz,
        applied: Applied::default(),
        last_frame: (shm_types::NO_FRAME, 0),
        running: true,
        episode: 0,
    };

    let pipeline = Pipeline::from_config(&config, "sim")?;
    let frame_bytes = (config.camera.width * config.camera.height * 4) as usize;
    let mut out = Outputs {
        joint_state: pipeline.writer(topic::JOINT_STATE)?,
        truth: pipeline.writer(topic::WORLD_TRUTH)?,
        rgb: pipeline.image_writer(topic::CAMERA_RGB, frame_bytes)?,
        depth: pipeline.image_writer(topic::CAMERA_DEPTH, frame_bytes)?,
        seg: pipeline.image_writer(topic::CAMERA_SEG, frame_bytes)?,
        frame_seq: 0,
    };
    let commands = pipeline.reader(topic::JOINT_COMMAND, StreamKind::Queue(8))?;
    let disturbances = pipeline.reader(topic::DISTURBANCE, StreamKind::Queue(16))?;
    let episodes = pipeline.reader(topic::EPISODE, StreamKind::Queue(8))?;
    let waitset = pipeline.waitset()?;
    let _on_command = waitset.attach_notification(&commands)?;
    eprintln!(
        "dpdl-sim: {mode:?}, physics {} Hz, joint state {} Hz, camera {} Hz {}x{}, prefix {}, renderer {}",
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
    let mut tick: u64 = 0;
    // Any process may write commands, disturbances and episode controls: what cannot be
    // followed is refused whole, counted, and logged at a falling rate.
    let mut commands_refused = Refusals::new("dpdl-sim", "a joint command");
    let mut disturbances_refused = Refusals::new("dpdl-sim", "a disturbance");
    let mut episodes_refused = Refusals::new("dpdl-sim", "an episode control");
    // The tick goes on across resets. A command that answers a tick before the current
    // episode began was decided on the previous episode's world (motion has not seen the
    // reset yet): it is stale, dropped and counted, never applied or taken for a jump.
    let mut episode_first_tick: u64 = 0;
    let mut stale_commands: u64 = 0;
    while !shutdown::requested() && cli.ticks.is_none_or(|n| tick < n) {
        // Inputs first: episode control, disturbances.
        let mut eps = Vec::new();
        episodes.drain(|e| eps.push(*e))?;
        for e in eps {
            match sim.episode(&e) {
                Ok(()) if e.command() == Some(EpisodeCommand::Reset) => episode_first_tick = tick,
                Ok(()) => {}
                Err(why) => episodes_refused.log(why),
            }
        }
        let mut ds = Vec::new();
        disturbances.drain(|d| ds.push(*d))?;
        for d in ds {
            if let Err(why) = sim.apply(&d) {
                disturbances_refused.log(why);
            }
        }
        // Publish tick k: the state first, so that perception already has the state of
        // the frame's tick when the frame arrives (one wake-up less on the reaction path).
        if tick.is_multiple_of(state_every) {
            sim.publish_state(&out, tick)?;
        }
        if tick.is_multiple_of(frame_every) {
            sim.publish_frame(&mut out, tick)?;
        }
        // The command for tick k: in lockstep the one answering k, in realtime the newest.
        let command = match mode {
            Mode::Lockstep => {
                let deadline = Instant::now() + Duration::from_secs_f64(cli.lockstep_timeout_s);
                let answer = dpdl_rt::wait_until(&waitset, deadline, || {
                    let mut answer = None;
                    commands.drain(|c| {
                        if c.header.trace.sim_tick == tick {
                            answer = Some(*c);
                        }
                    })?;
                    anyhow::Ok(answer)
                })?;
                if answer.is_none() && !shutdown::requested() {
                    bail!(
                        "lockstep: no joint command answered tick {tick} within {} s",
                        cli.lockstep_timeout_s
                    );
                }
                answer
            }
            Mode::Realtime => {
                let mut newest = None;
                commands.drain(|c| {
                    if c.header.trace.sim_tick >= episode_first_tick {
                        newest = Some(*c);
                    } else {
                        stale_commands += 1;
                    }
                })?;
                newest
            }
        };
        if let Some(c) = command
            && let Err(why) = sim.world.accept_command(&c.position)
        {
            // The previous target holds.
            commands_refused.log(format_args!("tick {}: {why}", c.header.trace.sim_tick));
        }
        if sim.running {
            for _ in 0..substeps {
                sim.world.step();
            }
        }
        tick += 1;
        if mode == Mode::Realtime {
            while rate.wait().is_none() {
                if shutdown::requested() {
                    break;
                }
            }
        }
    }
    let stats = rate.stats();
    eprintln!(
        "dpdl-sim: stopped at tick {tick} ({} frames, {} joint commands, {} disturbances and {} episode controls refused, {stale_commands} stale commands of an earlier episode dropped, {} overruns)",
        out.frame_seq,
        commands_refused.count(),
        disturbances_refused.count(),
        episodes_refused.count(),
        stats.overruns
    );
    Ok(())
}
