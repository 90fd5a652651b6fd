//! A hostile peer: malformed messages on one service of a running pipeline, as a user's
//! buggy (or malicious) process would send them.
//!
//! Services one role writes admit one publisher (`shm_types::service::sole_writer`), so a
//! stray second writer is refused when it opens its port. On those the peer therefore
//! *stands in* for the role: started in the role's place (`--role ROLE=...`), it is the
//! service's only writer for the attack, then lets go of its ports and starts the real role
//! (the command after `--`), whose signals it forwards. During the attack only garbage
//! arrives, the harder case. Disturbances and episode controls admit several writers: there
//! the peer writes beside the real ones, with no command after `--`.

use anyhow::{Context, Result, bail};
use dpdl_rt::{Pipeline, PipelineConfig, RateLoop, StreamKind, shutdown};
use dpdl_symbolic::{Domain, GroundTask, Task};
use iceoryx2::prelude::*;
use shm_types::{
    Disturbance, DisturbanceKind, EpisodeCommand, EpisodeControl, ImageEncoding, ImageHeader,
    JointCommand, JointState, MAX_PREDICATES, NO_OBJECT, NO_OPERATOR, OperatorCommand,
    OperatorStatus, PredicateState, TASK_NAME_LEN, event, service, topic,
};
use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

/// The table the pipeline's messages are grounded from: its hash, facts and operators.
#[derive(Clone, Copy)]
struct Table {
    hash: u64,
    facts: usize,
    ops: usize,
}

impl Table {
    fn load(config_path: &Path) -> Result<Table> {
        let config = PipelineConfig::load(config_path)?;
        let arbiter: dpdl_symbolic::ArbiterSettings = config.section()?;
        let domain = Domain::load(arbiter.domain_file(&config.dir))?;
        let task_file = arbiter
            .tasks_dir(&config.dir)
            .join(format!("{}.toml", arbiter.task));
        let ground = GroundTask::new(&domain, &Task::load(&task_file, &domain)?.problem)?;
        Ok(Table {
            hash: ground.table_hash(),
            facts: ground.facts.len(),
            ops: ground.ops.len(),
        })
    }
}

/// Runs the attack on `service` for `attack_s` at `hz`, then (if `then` is not empty) the
/// real role's command. Prints what it sent.
pub fn run(
    pipeline: &Pipeline,
    config: &Path,
    target: &str,
    attack_s: f64,
    hz: f64,
    then: &[String],
) -> Result<()> {
    let table = Table::load(config)?;
    let sent = {
        let mut attack = Attack::open(pipeline, target, &table)?;
        let mut rate = RateLoop::new(dpdl_rt::MonotonicClock, hz)?;
        let t0 = Instant::now();
        let mut n = 0u64;
        while t0.elapsed().as_secs_f64() < attack_s && !shutdown::requested() {
            if rate.wait().is_some() {
                attack.send(n)?;
                n += 1;
            }
        }
        n
        // The attack's ports are dropped here, before the real role opens its own.
    };
    eprintln!("dpdl-test-peer: attack over: {sent} malformed messages on {target}");
    if then.is_empty() || shutdown::requested() {
        return Ok(());
    }
    let status = follow(spawn(then)?)?;
    match status.code() {
        Some(0) => Ok(()),
        Some(code) => std::process::exit(code),
        None => bail!("the real role ended by {status}"),
    }
}

/// Starts the real role; it dies with this process (PR_SET_PDEATHSIG), so a peer killed
/// by the supervisor leaves no orphan behind.
fn spawn(command: &[String]) -> Result<Child> {
    use std::os::unix::process::CommandExt;
    let mut c = Command::new(&command[0]);
    c.args(&command[1..]);
    // SAFETY: prctl(2) only, between fork and exec.
    unsafe {
        c.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    c.spawn()
        .with_context(|| format!("starting the real role: {command:?}"))
}

/// Waits for the real role, handing it SIGTERM when this process gets one.
fn follow(mut child: Child) -> Result<std::process::ExitStatus> {
    let mut forwarded = false;
    loop {
        if let Some(status) = child.try_wait()? {
            return Ok(status);
        }
        if shutdown::requested() && !forwarded {
            // SAFETY: kill(2) on our own child's pid.
            unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
            forwarded = true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// One service's port and its catalogue of malformed messages, sent in turn (one value
/// per run: the variants' sizes do not matter).
#[allow(clippy::large_enum_variant)]
enum Attack {
    JointCommand {
        writer: dpdl_rt::Writer<JointCommand>,
        joints: dpdl_rt::Reader<JointState>,
        last: [f64; 9],
    },
    Predicates(dpdl_rt::Writer<PredicateState>, Table),
    Operator(dpdl_rt::Writer<OperatorCommand>, Table),
    Disturbance(dpdl_rt::Writer<Disturbance>),
    Episode(dpdl_rt::Writer<EpisodeControl>),
    Image(RawImageWriter),
}

impl Attack {
    fn open(pipeline: &Pipeline, target: &str, table: &Table) -> Result<Attack> {
        let table = *table;
        Ok(match target {
            service::JOINT_COMMAND => Attack::JointCommand {
                writer: pipeline.writer(topic::JOINT_COMMAND)?,
                joints: pipeline.reader(topic::JOINT_STATE, StreamKind::State)?,
                last: [0.0; 9],
            },
            service::PREDICATES => Attack::Predicates(pipeline.writer(topic::PREDICATES)?, table),
            service::OPERATOR => Attack::Operator(pipeline.writer(topic::OPERATOR)?, table),
            service::DISTURBANCE => Attack::Disturbance(pipeline.writer(topic::DISTURBANCE)?),
            service::EPISODE => Attack::Episode(pipeline.writer(topic::EPISODE)?),
            service::CAMERA_RGB => Attack::Image(RawImageWriter::open(pipeline, target)?),
            other => bail!(
                "no attack on {other:?}: one of {}, {}, {}, {}, {}, {}",
                service::JOINT_COMMAND,
                service::PREDICATES,
                service::OPERATOR,
                service::DISTURBANCE,
                service::EPISODE,
                service::CAMERA_RGB
            ),
        })
    }

    /// Sends the `n`-th message of the catalogue (they repeat).
    fn send(&mut self, n: u64) -> Result<()> {
        match self {
            Attack::JointCommand {
                writer,
                joints,
                last,
            } => {
                if let Some(j) = joints.latest()? {
                    *last = j.position;
                }
                let mut c = JointCommand {
                    position: *last,
                    ..Default::default()
                };
                match n % 6 {
                    0 => c.position = [f64::NAN; 9],
                    1 => c.position[0] = f64::INFINITY,
                    2 => c.position = [-1e9; 9],
                    // Beyond every Panda joint's limit, the rest where the arm is.
                    3 => c.position[3] = 10.0,
                    // Within the limits but a jump no controller may follow.
                    4 => c.position[0] = last[0] + if last[0] > 0.0 { -1.0 } else { 1.0 },
                    // An absurd tick and time stamps, a NaN velocity, the position where
                    // the arm is: harmless if taken, the arm holds.
                    _ => {
                        c.velocity = [f64::NAN; 9];
                        c.header.trace.sim_tick = u64::MAX;
                        c.header.sim_time_ns = u64::MAX;
                        c.header.trace.frame_capture_ns = u64::MAX;
                    }
                }
                writer.publish(&c)?;
            }
            Attack::Predicates(writer, table) => {
                let mut p = PredicateState {
                    domain_hash: table.hash,
                    count: table.facts as u32,
                    ..Default::default()
                };
                for i in 0..table.facts {
                    p.probability[i] = 0.5;
                }
                let k = (n as usize / 6) % table.facts.max(1);
                match n % 6 {
                    0 => p.probability[k] = f32::NAN,
                    1 => p.probability[k] = -1.0,
                    2 => p.probability[k] = 5.0,
                    3 => p.count = MAX_PREDICATES as u32 + 1,
                    4 => p.domain_hash = table.hash ^ 0xDEAD_BEEF,
                    // From the far future, and one fact short of the table.
                    _ => {
                        p.count = table.facts as u32 - 1;
                        p.header.sim_time_ns = u64::MAX;
                        p.header.trace.frame_capture_ns = u64::MAX;
                    }
                }
                writer.publish(&p)?;
            }
            Attack::Operator(writer, table) => {
                let mut o = OperatorCommand {
                    domain_hash: table.hash,
                    status: OperatorStatus::Running as u32,
                    operator_index: 0,
                    ..Default::default()
                };
                match n % 5 {
                    0 => o.operator_index = (table.ops + 100) as u32,
                    1 => o.operator_index = NO_OPERATOR,
                    2 => o.status = 99,
                    3 => o.domain_hash = table.hash ^ 0xDEAD_BEEF,
                    _ => {
                        o.arg_count = 99;
                        o.plan_epoch = u64::MAX;
                        o.header.sim_time_ns = u64::MAX;
                    }
                }
                writer.publish(&o)?;
            }
            Attack::Disturbance(writer) => {
                let mut d = Disturbance {
                    header: Default::default(),
                    id: 1_000_000 + n,
                    kind: DisturbanceKind::Teleport as u32,
                    object: 0,
                    pose: shm_types::Pose {
                        position_m: [0.5, 0.0, 1.0],
                        orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
                    },
                    drawer_opening_m: 0.0,
                };
                match n % 8 {
                    0 => d.kind = 99,
                    1 => d.pose.position_m = [f64::NAN; 3],
                    2 => d.object = 7,
                    3 => d.object = NO_OBJECT,
                    // Far off the counter.
                    4 => d.pose.position_m = [1e3, -1e3, 1e3],
                    5 => d.pose.orientation_xyzw = [0.0; 4],
                    6 => {
                        d.kind = DisturbanceKind::SetDrawer as u32;
                        d.drawer_opening_m = f64::NAN;
                    }
                    _ => {
                        d.kind = DisturbanceKind::SetDrawer as u32;
                        d.drawer_opening_m = if n % 16 == 7 { 1e9 } else { -1.0 };
                    }
                }
                writer.publish(&d)?;
            }
            Attack::Episode(writer) => {
                let mut e = match n % 5 {
                    // A reset of the episode the sim is in, or of an earlier one: stale.
                    0 => EpisodeControl::new(EpisodeCommand::Reset, 0, 42, "pick-sugar"),
                    1 => EpisodeControl::new(EpisodeCommand::Stop, 7, 0, ""),
                    2 => EpisodeControl::new(EpisodeCommand::Start, 5, 0, ""),
                    3 => EpisodeControl::new(EpisodeCommand::Stop, 0, 0, "").map(|mut e| {
                        e.command = 99;
                        e
                    }),
                    // A later episode, but its task name claims more bytes than there are.
                    _ => EpisodeControl::new(EpisodeCommand::Reset, 1, 42, "x").map(|mut e| {
                        e.task_len = TASK_NAME_LEN as u32 + 100;
                        e
                    }),
                }
                .context("a task name within TASK_NAME_LEN")?;
                e.header.sim_time_ns = u64::MAX;
                writer.publish(&e)?;
            }
            Attack::Image(images) => images.send(n)?,
        }
        Ok(())
    }
}

/// Writes camera images straight through iceoryx2, past the runtime kit's own checks, so
/// that headers can disagree with their payloads.
struct RawImageWriter {
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, [u8], ImageHeader>,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    width: u32,
    height: u32,
}

/// The largest payload the attack loans (its images are 64x48 px, or claim more).
const RAW_MAX_BYTES: usize = 64 * 48 * 3 * 10;

impl RawImageWriter {
    fn open(pipeline: &Pipeline, target: &str) -> Result<RawImageWriter> {
        let name = ServiceName::new(&pipeline.service_name(target))
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let pubsub = pipeline
            .node()
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<ImageHeader>()
            .open()
            .map_err(|e| anyhow::anyhow!("opening {target} (perception creates it): {e:?}"))?;
        let publisher = pubsub
            .publisher_builder()
            .initial_max_slice_len(RAW_MAX_BYTES)
            .create()
            .map_err(|e| anyhow::anyhow!("publisher on {target}: {e:?}"))?;
        let notifier = pipeline
            .node()
            .service_builder(&name)
            .event()
            .open()
            .map_err(|e| anyhow::anyhow!("event service {target}: {e:?}"))?
            .notifier_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("notifier on {target}: {e:?}"))?;
        Ok(RawImageWriter {
            publisher,
            notifier,
            width: 64,
            height: 48,
        })
    }

    fn send(&mut self, n: u64) -> Result<()> {
        let (w, h) = (self.width, self.height);
        let mut header = ImageHeader::packed(w, h, ImageEncoding::Rgb8);
        header.header.seq = n;
        let mut len = header.payload_len();
        match n % 5 {
            0 => header.encoding = 99,
            // A row stride that does not hold a row (the payload agrees with it).
            1 => {
                header.row_stride_bytes = 1;
                len = h as usize;
            }
            // The header promises more than the payload holds.
            2 => header.height = 10 * h,
            // Well formed but not the camera's size, and from the far future.
            3 => {
                header.header.seq = u64::MAX - n;
                header.header.sim_time_ns = u64::MAX;
                header.header.trace.sim_tick = u64::MAX;
            }
            // A full camera image claimed, a small payload.
            _ => header = ImageHeader::packed(640, 480, ImageEncoding::Rgb8),
        }
        let sample = self
            .publisher
            .loan_slice_uninit(len.min(RAW_MAX_BYTES))
            .map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
        let mut sample = sample.write_from_fn(|i| i as u8);
        *sample.user_header_mut() = header;
        sample.send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
        self.notifier
            .notify_with_custom_event_id(EventId::new(event::SAMPLE_SENT))
            .map_err(|e| anyhow::anyhow!("notify: {e:?}"))?;
        Ok(())
    }
}
