//! The simulated kitchen on the wire: the world and its camera published each tick, the
//! commands, disturbances and episode controls that any process may send, followed or
//! refused.

use anyhow::{Result, bail};
use dpdl_disturb::Resolved;
use dpdl_kitchen::KitchenConfig;
use dpdl_render::{Renderer, SceneView};
use dpdl_rt::ports::Ipc;
use dpdl_rt::{ImageWriter, Refusals, StreamKind, monotonic_ns, shutdown};
use dpdl_world::World;
use iceoryx2::prelude::*;
use shm_types::{
    Disturbance, EpisodeCommand, EpisodeControl, ImageEncoding, ImageHeader, JointCommand,
    JointState, Trace, WorldTruth, topic,
};
use std::time::{Duration, Instant};

/// The sim's outputs, with their own counters.
pub struct Outputs {
    pub joint_state: dpdl_rt::Writer<JointState>,
    pub truth: dpdl_rt::Writer<WorldTruth>,
    pub rgb: ImageWriter,
    pub depth: ImageWriter,
    pub seg: ImageWriter,
    pub frame_seq: u64,
}

/// The latest disturbance applied, stamped into everything published after it.
#[derive(Default, Clone, Copy)]
pub struct Applied {
    pub id: u64,
    pub at_ns: u64,
}

pub struct Sim {
    pub scene: KitchenConfig,
    pub world: World,
    pub renderer: Renderer,
    pub physics_hz: u32,
    pub applied: Applied,
    pub last_frame: (u64, u64),
    pub running: bool,
    /// The current episode's number (0: the one started from `--seed`).
    pub episode: u64,
    /// The tick the current episode began at.
    pub episode_first_tick: u64,
}

impl Sim {
    /// The world of scene `seed` stepped at `physics_hz`, and its camera.
    pub fn new(
        scene: KitchenConfig,
        seed: u64,
        physics_hz: u32,
        camera: (u32, u32),
    ) -> Result<Self> {
        let world = World::new(&scene, &scene.sample(seed), physics_hz as f64)?;
        let renderer = Renderer::new(&scene, camera.0, camera.1)?;
        Ok(Sim {
            scene,
            world,
            renderer,
            physics_hz,
            applied: Applied::default(),
            last_frame: (shm_types::NO_FRAME, 0),
            running: true,
            episode: 0,
            episode_first_tick: 0,
        })
    }

    pub fn sim_time_ns(&self) -> u64 {
        (self.world.steps() as f64 * self.world.dt() * 1e9) as u64
    }

    pub fn trace(&self, tick: u64) -> Trace {
        Trace {
            frame_seq: self.last_frame.0,
            frame_capture_ns: self.last_frame.1,
            disturbance_id: self.applied.id,
            disturbance_applied_ns: self.applied.at_ns,
            sim_tick: tick,
        }
    }

    pub fn publish_state(&self, out: &Outputs, tick: u64) -> Result<()> {
        let header = shm_types::Header {
            sim_time_ns: self.sim_time_ns(),
            trace: self.trace(tick),
            ..Default::default()
        };
        let (js, wt) = self.world.truth().to_wire(header);
        out.joint_state.publish(&js)?;
        out.truth.publish(&wt)?;
        Ok(())
    }

    pub fn publish_frame(&mut self, out: &mut Outputs, tick: u64) -> Result<()> {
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

    /// Follows the episode controls and disturbances that arrived before `tick`.
    pub fn take_controls(
        &mut self,
        inputs: &Inputs,
        refused: &mut Refused,
        tick: u64,
    ) -> Result<()> {
        let mut eps = Vec::new();
        inputs.episodes.drain(|e| eps.push(*e))?;
        for e in eps {
            match self.episode(&e) {
                Ok(()) if e.command() == Some(EpisodeCommand::Reset) => {
                    self.episode_first_tick = tick
                }
                Ok(()) => {}
                Err(why) => refused.episodes.log(why),
            }
        }
        let mut ds = Vec::new();
        inputs.disturbances.drain(|d| ds.push(*d))?;
        for d in ds {
            if let Err(why) = self.apply(&d) {
                refused.disturbances.log(why);
            }
        }
        Ok(())
    }

    /// Applies a disturbance from the wire, or says why not (any process may send one: an
    /// unknown kind, object slot, a pose that is no pose or is off the counter, a drawer
    /// opening outside its travel are refused and nothing changes).
    pub fn apply(&mut self, d: &Disturbance) -> Result<(), String> {
        let resolved = dpdl_disturb::wire::decode(d)?;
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
    pub fn episode(&mut self, e: &EpisodeControl) -> Result<(), String> {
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

/// The services the sim reads. Any process may write to them.
pub struct Inputs {
    pub commands: dpdl_rt::Reader<JointCommand>,
    pub disturbances: dpdl_rt::Reader<Disturbance>,
    pub episodes: dpdl_rt::Reader<EpisodeControl>,
}

/// What cannot be followed is refused whole, counted, and logged at a falling rate.
pub struct Refused {
    pub commands: Refusals,
    pub disturbances: Refusals,
    pub episodes: Refusals,
    /// Commands answering a tick of an earlier episode, dropped.
    pub stale_commands: u64,
}

impl Default for Refused {
    fn default() -> Self {
        Self {
            commands: Refusals::new("dpdl-sim", "a joint command"),
            disturbances: Refusals::new("dpdl-sim", "a disturbance"),
            episodes: Refusals::new("dpdl-sim", "an episode control"),
            stale_commands: 0,
        }
    }
}

impl Outputs {
    /// The sim's writers, images of `camera` (width, height) px at most.
    pub fn open(pipeline: &dpdl_rt::Pipeline, camera: (u32, u32)) -> Result<Self> {
        let frame_bytes = (camera.0 * camera.1 * 4) as usize;
        Ok(Self {
            joint_state: pipeline.writer(topic::JOINT_STATE)?,
            truth: pipeline.writer(topic::WORLD_TRUTH)?,
            rgb: pipeline.image_writer(topic::CAMERA_RGB, frame_bytes)?,
            depth: pipeline.image_writer(topic::CAMERA_DEPTH, frame_bytes)?,
            seg: pipeline.image_writer(topic::CAMERA_SEG, frame_bytes)?,
            frame_seq: 0,
        })
    }
}

impl Inputs {
    /// The sim's readers.
    pub fn open(pipeline: &dpdl_rt::Pipeline) -> Result<Self> {
        Ok(Self {
            commands: pipeline.reader(topic::JOINT_COMMAND, StreamKind::Queue(8))?,
            disturbances: pipeline.reader(topic::DISTURBANCE, StreamKind::Queue(16))?,
            episodes: pipeline.reader(topic::EPISODE, StreamKind::Queue(8))?,
        })
    }

    /// Lockstep: the command answering `tick`, waited for up to `timeout` (`None` when a
    /// shutdown is asked for meanwhile); none in time is an error that names the tick.
    pub fn answer(
        &self,
        waitset: &WaitSet<Ipc>,
        tick: u64,
        timeout: Duration,
    ) -> Result<Option<JointCommand>> {
        let answer = dpdl_rt::wait_until(waitset, Instant::now() + timeout, || {
            let mut answer = None;
            self.commands.drain(|c| {
                if c.header.trace.sim_tick == tick {
                    answer = Some(*c);
                }
            })?;
            anyhow::Ok(answer)
        })?;
        if answer.is_none() && !shutdown::requested() {
            bail!(
                "lockstep: no joint command answered tick {tick} within {} s",
                timeout.as_secs_f64()
            );
        }
        Ok(answer)
    }

    /// Realtime: the newest command. The tick goes on across resets: a command that
    /// answers a tick before the current episode began was decided on the previous
    /// episode's world (motion has not seen the reset yet), so it is stale, dropped and
    /// counted, never applied or taken for a jump.
    pub fn newest(
        &self,
        episode_first_tick: u64,
        refused: &mut Refused,
    ) -> Result<Option<JointCommand>> {
        let mut newest = None;
        self.commands.drain(|c| {
            if c.header.trace.sim_tick >= episode_first_tick {
                newest = Some(*c);
            } else {
                refused.stale_commands += 1;
            }
        })?;
        Ok(newest)
    }
}
