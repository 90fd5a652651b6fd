//! Motion's input ports and what they last said: the newest joint state, truth and
//! operator command (each command checked against the operator table on arrival), and the
//! watchdog fed by their arrivals.

use anyhow::Result;
use dpdl_codec::OperatorTable;
use dpdl_motion::{Ask, OperatorKey, Stream, Watchdog};
use dpdl_rt::{
    Anticipator, ExpectedImage, ImageReader, ImageSample, Pipeline, Reader, Refusals, StreamKind,
    monotonic_ns,
};
use shm_types::{
    ImageEncoding, JointState, OperatorCommand, OperatorStatus, PredicateState, WorldTruth, topic,
};
use std::collections::VecDeque;

/// The services motion reads, opened where the graph says (`[roles.motion] reads`).
pub struct Ports {
    pub joint_states: Reader<JointState>,
    pub truths: Reader<WorldTruth>,
    pub operator_commands: Reader<OperatorCommand>,
    pub predicates: Reader<PredicateState>,
    /// The camera, for a learned policy only (the expert plans from the truth).
    pub camera: Option<ImageReader>,
}

impl Ports {
    pub fn open(pipeline: &Pipeline, camera: bool) -> Result<Self> {
        Ok(Self {
            joint_states: pipeline.reader(topic::JOINT_STATE, StreamKind::Queue(16))?,
            truths: pipeline.reader(topic::WORLD_TRUTH, StreamKind::Queue(16))?,
            operator_commands: pipeline.reader(topic::OPERATOR, StreamKind::Queue(16))?,
            predicates: pipeline.reader(topic::PREDICATES, StreamKind::State)?,
            camera: camera
                .then(|| pipeline.image_reader(topic::CAMERA_RGB, 4))
                .transpose()?,
        })
    }
}

/// Joint states kept for pairing frames with their tick's joints: 0.53 s at 120 Hz, far
/// beyond a frame's render latency.
const RECENT_JOINT_STATES: usize = 64;

/// A decision as motion tells one from the next (status, operator, plan epoch,
/// disturbance): a new one is acted on between ticks.
pub type DecisionKey = (u32, u32, u64, u64);

/// The newest input of each stream.
pub struct Inputs<'a> {
    pub ports: &'a Ports,
    operators: &'a OperatorTable,
    pub joints: Option<JointState>,
    /// The latest joint positions by sim tick, oldest first (`RECENT_JOINT_STATES` of
    /// them): a frame is shown to a learned policy beside the joints of its own tick.
    recent: VecDeque<(u64, [f64; 9])>,
    pub truth: Option<WorldTruth>,
    pub operator: Option<OperatorCommand>,
    /// The newest RGB frame of the camera's, still in shared memory (learned policies
    /// only; an older one is released when a newer arrives).
    pub frame: Option<ImageSample>,
    /// The camera's size (other images are refused).
    camera: ExpectedImage,
    /// What `operator` asks, decoded once when it arrived (control ticks run far more
    /// often than decisions change).
    asked: Ask,
    pub watchdog: Watchdog,
    /// Realtime with rate-aware waits: told when each decision was published.
    pub anticipate: Option<Anticipator>,
    pub refused: Refusals,
}

impl<'a> Inputs<'a> {
    pub fn new(
        ports: &'a Ports,
        operators: &'a OperatorTable,
        watchdog: Watchdog,
        anticipate: Option<Anticipator>,
        camera: ExpectedImage,
    ) -> Self {
        Self {
            ports,
            operators,
            joints: None,
            recent: VecDeque::with_capacity(RECENT_JOINT_STATES),
            truth: None,
            operator: None,
            frame: None,
            camera,
            asked: Ask::Hold,
            watchdog,
            anticipate,
            refused: Refusals::new("dpdl-motion", "an operator command"),
        }
    }

    /// Takes everything that arrived.
    pub fn drain(&mut self) -> Result<()> {
        let p = self.ports;
        let mut joints = None;
        // Only a policy that sees frames needs the states behind the newest.
        let mut recent = p.camera.is_some().then_some(&mut self.recent);
        let arrived = p.joint_states.drain(|j| {
            if let Some(r) = recent.as_deref_mut() {
                if r.len() == RECENT_JOINT_STATES {
                    r.pop_front();
                }
                r.push_back((j.header.trace.sim_tick, j.position));
            }
            joints = Some(*j);
        })?;
        if arrived > 0 {
            self.joints = joints;
            self.watchdog.fed(Stream::JointState, monotonic_ns());
        }
        p.truths.drain(|t| self.truth = Some(*t))?;
        if let Some(camera) = &p.camera {
            self.drain_camera(camera)?;
        }
        // Any process may write operator commands: one that names no operator of the
        // table (another domain, an index beyond it, an unknown status) is refused at
        // once, counted, and neither followed nor taken as the arbiter's heartbeat.
        let mut got = None;
        p.operator_commands
            .drain(|o| match self.operators.decode(o) {
                Ok(d) => got = Some((*o, asks(d))),
                Err(e) => self.refused.log(format_args!("{e}")),
            })?;
        if let Some((o, asked)) = got {
            self.operator = Some(o);
            self.asked = asked;
            self.watchdog.fed(Stream::Operator, monotonic_ns());
            if let Some(a) = self.anticipate.as_mut() {
                a.arrived(o.header.publish_ns);
            }
        }
        if p.predicates.latest()?.is_some() {
            self.watchdog.fed(Stream::Predicates, monotonic_ns());
        }
        Ok(())
    }

    /// The joint positions of sim tick `tick`, while it is among the latest states.
    pub fn joints_at(&self, tick: u64) -> Option<&[f64; 9]> {
        (self.recent.iter().rev())
            .find(|(k, _)| *k == tick)
            .map(|(_, q)| q)
    }

    /// Keeps the newest RGB frame of the camera's size; others are refused and counted.
    fn drain_camera(&mut self, camera: &ImageReader) -> Result<()> {
        while let Some(image) = self
            .camera
            .next(camera, ImageEncoding::Rgb8, &mut self.refused)?
        {
            self.frame = Some(image);
        }
        Ok(())
    }

    /// Realtime: why the arm must hold now (a stream too old, or not there yet).
    pub fn stale(&self, now_ns: u64) -> Option<String> {
        self.watchdog.stale(now_ns).map(|(s, age)| match age {
            Some(a) => format!("{s} stream is {:.0} ms old", a as f64 / 1e6),
            None => format!("no {s} yet"),
        })
    }

    /// Lockstep: the tick whose joint state and truth are both in and that `answered`
    /// is not (any other tick is new, so a restarted sim that counts from 0 is answered).
    pub fn unanswered_tick(&self, answered: Option<u64>) -> Option<u64> {
        let (j, t) = (self.joints?, self.truth?);
        let k = j.header.trace.sim_tick;
        (k == t.header.trace.sim_tick && answered != Some(k)).then_some(k)
    }

    /// The decision now in hand, as told from the next.
    pub fn decision(&self) -> Option<DecisionKey> {
        self.operator.map(|c| {
            (
                c.status,
                c.operator_index,
                c.plan_epoch,
                c.header.trace.disturbance_id,
            )
        })
    }

    /// What the newest command asks (hold without one). A command is checked when it
    /// arrives, and one that must be refused is never kept, so there is no refusal here.
    pub fn ask(&self) -> Ask {
        match self.operator {
            Some(_) => self.asked.clone(),
            None => Ask::Hold,
        }
    }
}

/// What a checked command asks of motion.
fn asks(d: dpdl_codec::Decoded<'_>) -> Ask {
    match (d.status, d.op) {
        (OperatorStatus::Running, Some(o)) => Ask::Run(OperatorKey {
            name: o.name.clone(),
            args: o.args.clone(),
        }),
        (OperatorStatus::GoalReached, _) => Ask::Finish,
        _ => Ask::Hold,
    }
}
