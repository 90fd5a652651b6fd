//! `dpdl-record --out FILE.mcap [--rate HZ]`: one episode of a running pipeline into MCAP.
//!
//! The receiving loop only copies messages out of shared memory and hands them to a
//! writer thread through a bounded queue; when the queue is full (a slow disk) the message
//! is dropped and counted, so the recorder never holds the pipeline up. Messages lost
//! before the recorder read them (a reader's queue overwritten) are counted from the
//! sequence numbers. Both counts go into the file's `dpdl.drops` metadata. SIGINT/SIGTERM
//! drain what is queued and close the file properly.
//!
//! Images are recorded at `--rate` (sim time; default: every frame), the small state
//! streams (joint states, truth, predicates, operator) at their full rate: the data set's
//! low-level targets are the joint positions at the instant an operator ends.

use anyhow::{Context, Result, bail};
use clap::Parser;
use dpdl_dataset::{Camera, EpisodeInfo, EpisodeWriter, ImageKind, topics};
use dpdl_kitchen::KitchenConfig;
use dpdl_rt::{Pipeline, PipelineArgs, PipelineConfig, StreamKind, shutdown};
use dpdl_symbolic::{ArbiterSettings, TaskWorld};
use iceoryx2::prelude::*;
use shm_types::{ImageHeader, JointState, OperatorCommand, PredicateState, WorldTruth, topic};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::mpsc::{SyncSender, TrySendError, sync_channel};
use std::time::Duration;

#[derive(Parser)]
#[command(
    about = "DPDL-RT recorder: the pipeline's streams into an MCAP episode",
    version
)]
#[command(args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// The MCAP file to write (its directory must exist).
    #[arg(long, required = true)]
    out: Option<PathBuf>,
    /// Camera frames recorded per second of sim time (0: every frame).
    #[arg(long, default_value_t = 0.0)]
    rate: f64,
    #[command(flatten)]
    pipeline: PipelineArgs,
    /// Kitchen scene; default: the configuration's `scene`.
    #[arg(long)]
    scene: Option<PathBuf>,
    /// The run's task (names the ground operators; default: the configuration's).
    #[arg(long)]
    task: Option<String>,
    /// The run's scene seed (places the robot base in the file's static frames).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Messages the writer thread may have queued before new ones are dropped.
    #[arg(long, default_value_t = 256)]
    queue: usize,
}

#[derive(clap::Subcommand)]
enum Command {
    /// Read an episode file back and summarize it: messages and drops per topic, frames,
    /// the operator sequence, the training samples it yields.
    Info {
        /// The MCAP file.
        file: PathBuf,
    },
}

/// What the receiving loop hands the writer thread.
enum Record {
    Joint(JointState),
    Truth(WorldTruth),
    Predicates(PredicateState),
    Operator(OperatorCommand),
    Image(ImageKind, ImageHeader, Vec<u8>),
}

impl Record {
    fn topic(&self) -> &'static str {
        match self {
            Record::Joint(_) => topics::JOINT_STATES,
            Record::Truth(_) => topics::TF,
            Record::Predicates(_) => topics::PREDICATES,
            Record::Operator(_) => topics::OPERATOR,
            Record::Image(k, ..) => k.topic(),
        }
    }
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Some(Command::Info { file }) => info(file),
        None => run(&cli),
    };
    dpdl_rt::exit::finish("dpdl-record", result.map(|()| true))
}

/// What the file says about the run: tables, names, camera, static frames, attachments.
fn episode_info(cli: &Cli, config: &PipelineConfig, scene: &KitchenConfig) -> Result<EpisodeInfo> {
    let arbiter: ArbiterSettings = config.section()?;
    let domain_path = arbiter.domain_file(&config.dir);
    let task_name = cli.task.clone().unwrap_or_else(|| arbiter.task.clone());
    let TaskWorld { ground, .. } = arbiter.task_world(&config.dir, &task_name)?;
    let task_path = arbiter
        .tasks_dir(&config.dir)
        .join(format!("{task_name}.toml"));
    let base = scene.sample(cli.seed).base;
    let (_, q, p) = base.to_scale_rotation_translation();
    let c = &scene.camera;
    let read = |p: &PathBuf| std::fs::read(p).with_context(|| format!("reading {}", p.display()));
    let mut attachments = vec![
        (
            "pipeline.toml".to_string(),
            "application/toml".to_string(),
            read(&cli.pipeline.config)?,
        ),
        (
            "kitchen.toml".to_string(),
            "application/toml".to_string(),
            read(&config.scene_file())?,
        ),
        (
            "task.toml".to_string(),
            "application/toml".to_string(),
            read(&task_path)?,
        ),
        (
            "domain.pddl".to_string(),
            "text/plain".to_string(),
            read(&domain_path)?,
        ),
    ];
    attachments.push((
        "panda.urdf".to_string(),
        "application/xml".to_string(),
        read(&scene.urdf_path())?,
    ));
    Ok(EpisodeInfo {
        facts: ground.facts.iter().map(|f| f.to_string()).collect(),
        operators: ground.ops.iter().map(|o| o.to_string()).collect(),
        objects: ground.objects.iter().map(|o| o.name.clone()).collect(),
        joint_names: dpdl_kitchen::panda::ARM_JOINTS
            .iter()
            .chain(&dpdl_kitchen::panda::FINGER_JOINTS)
            .map(|s| s.to_string())
            .collect(),
        scene_objects: scene.objects.iter().map(|o| o.name.clone()).collect(),
        camera: Camera {
            width: config.camera.width,
            height: config.camera.height,
            fov_y_rad: c.fov_y_rad,
            eye_m: c.eye_m,
            target_m: c.target_m,
        },
        robot_base: (p.to_array(), q.to_array()),
        run: BTreeMap::from([
            ("task".to_string(), task_name),
            ("seed".to_string(), cli.seed.to_string()),
            (
                "mode".to_string(),
                format!("{:?}", config.mode).to_lowercase(),
            ),
            ("prefix".to_string(), config.prefix.clone()),
            ("image_rate_hz".to_string(), cli.rate.to_string()),
            (
                "domain_hash".to_string(),
                format!("{:#018x}", ground.table_hash()),
            ),
        ]),
        attachments,
    })
}

/// What the writer thread did: wrote everything (the writer, to finish), or stopped at a
/// write error and counted what came after it.
enum Written<W> {
    All(W),
    Cut {
        error: anyhow::Error,
        lost: BTreeMap<String, u64>,
    },
}

/// Hands a record to the writer thread, or counts it as dropped when the queue is full.
fn offer(tx: &SyncSender<Record>, drops: &mut BTreeMap<String, u64>, r: Record) -> Result<()> {
    let topic = r.topic();
    match tx.try_send(r) {
        Ok(()) => Ok(()),
        Err(TrySendError::Full(_)) => {
            *drops.entry(topic.to_string()).or_default() += 1;
            Ok(())
        }
        Err(TrySendError::Disconnected(_)) => bail!("the writer thread stopped"),
    }
}

fn info(file: &std::path::Path) -> Result<()> {
    let ep = dpdl_dataset::Episode::open(file)?;
    let bytes = std::fs::metadata(file).map(|m| m.len()).unwrap_or(0);
    println!("{}: {:.1} MB", file.display(), bytes as f64 / 1e6);
    for key in ["task", "seed", "mode", "image_rate_hz", "prefix"] {
        if let Some(v) = ep.info.get(key) {
            println!("  {key}: {v}");
        }
    }
    println!("  messages per topic:");
    for (topic, n) in &ep.counts {
        let dropped = ep.drops.get(topic).copied().unwrap_or(0);
        println!("    {topic:<34} {n:>6}  dropped {dropped}");
    }
    let span_s = match (ep.frames.first(), ep.frames.last()) {
        (Some(a), Some(b)) => {
            b.header
                .header
                .sim_time_ns
                .saturating_sub(a.header.header.sim_time_ns) as f64
                * 1e-9
        }
        _ => 0.0,
    };
    println!(
        "  frames: {} over {span_s:.2} s of sim time",
        ep.frames.len()
    );
    println!("  operators: {}", ep.operator_sequence().join(" "));
    println!(
        "  training samples (3 frames each): {}",
        ep.samples(3).len()
    );
    Ok(())
}

fn run(cli: &Cli) -> Result<()> {
    let out_path = cli.out.clone().context("--out is required")?;
    // A file size limit (RLIMIT_FSIZE) reached is then an EFBIG write error, handled like
    // a full disk, instead of SIGXFSZ killing the process.
    // SAFETY: setting a signal's disposition to SIG_IGN, before any thread is started.
    unsafe { libc::signal(libc::SIGXFSZ, libc::SIG_IGN) };
    if !(cli.rate >= 0.0 && cli.rate.is_finite()) {
        bail!("--rate must be 0 (every frame) or a positive number of frames per second");
    }
    // The mode is written into the file; the recorder works the same in both.
    let config = cli.pipeline.load_with_scene(cli.scene.as_deref())?;
    // Every service but the commands and controls sent to the sim has a channel.
    let unrecordable = [
        topic::JOINT_COMMAND.name(),
        topic::DISTURBANCE.name(),
        topic::EPISODE.name(),
    ];
    let recordable: Vec<&str> = shm_types::service::ALL
        .into_iter()
        .filter(|s| !unrecordable.contains(s))
        .collect();
    if let Some(s) = config
        .roles
        .record
        .reads
        .iter()
        .find(|s| !recordable.contains(&s.as_str()))
    {
        bail!(
            "{}: roles.record.reads lists {s:?}, which dpdl-record cannot record (it records {})",
            cli.pipeline.config.display(),
            recordable.join(", ")
        );
    }
    let scene = KitchenConfig::load(config.scene_file())?;
    let info = episode_info(cli, &config, &scene)?;
    let file = std::fs::File::create(&out_path)
        .with_context(|| format!("creating {}", out_path.display()))?;
    let mut writer = EpisodeWriter::create(std::io::BufWriter::new(file), &out_path, info)?;

    let (tx, rx) = sync_channel::<Record>(cli.queue.max(1));
    let out = out_path.clone();
    let file_of_writer = out_path.clone();
    // A write that fails (the disk is full, the file size limit is reached) ends the file
    // where it is: what was written stays readable up to the cut, and the recorder goes on
    // draining the pipeline's streams, counting what it could not write, so the episode
    // is not held up.
    let writer_thread = std::thread::Builder::new()
        .name("mcap-writer".into())
        .spawn(move || -> Written<_> {
            let mut failed: Option<(anyhow::Error, BTreeMap<String, u64>)> = None;
            for r in rx {
                if let Some((_, lost)) = failed.as_mut() {
                    *lost.entry(r.topic().to_string()).or_default() += 1;
                    continue;
                }
                let topic = r.topic();
                let written = match r {
                    Record::Joint(m) => writer.joint_state(&m),
                    Record::Truth(m) => writer.world_truth(&m),
                    Record::Predicates(m) => writer.predicates(&m),
                    Record::Operator(m) => writer.operator(&m),
                    Record::Image(kind, h, pixels) => writer.image(kind, &h, &pixels),
                };
                if let Err(e) = written {
                    eprintln!(
                        "dpdl-record: cannot write to {}: {e}; the file ends here, the rest of the episode is counted as lost",
                        file_of_writer.display()
                    );
                    failed = Some((e.into(), BTreeMap::from([(topic.to_string(), 1)])));
                }
            }
            match failed {
                None => Written::All(writer),
                Some((error, lost)) => Written::Cut { error, lost },
            }
        })
        .context("starting the writer thread")?;

    // What it records is what the graph says it reads (`[roles.record] reads`).
    let records = |t: &str| config.roles.record.reads.iter().any(|s| s == t);
    let pipeline = Pipeline::from_config(&config, "record")?;
    fn queue<T: shm_types::Message>(
        pipeline: &Pipeline,
        records: bool,
        t: shm_types::Topic<T>,
    ) -> Result<Option<dpdl_rt::Reader<T>>> {
        Ok(records
            .then(|| pipeline.reader(t, StreamKind::Queue(16)))
            .transpose()?)
    }
    let joints = queue(
        &pipeline,
        records(topic::JOINT_STATE.name()),
        topic::JOINT_STATE,
    )?;
    let truths = queue(
        &pipeline,
        records(topic::WORLD_TRUTH.name()),
        topic::WORLD_TRUTH,
    )?;
    let predicates = queue(
        &pipeline,
        records(topic::PREDICATES.name()),
        topic::PREDICATES,
    )?;
    let operators = queue(&pipeline, records(topic::OPERATOR.name()), topic::OPERATOR)?;
    let images = [
        (ImageKind::Seg, topic::CAMERA_SEG),
        (ImageKind::Depth, topic::CAMERA_DEPTH),
        (ImageKind::Rgb, topic::CAMERA_RGB),
    ]
    .into_iter()
    .filter(|(_, t)| records(t.name()))
    .map(|(kind, t)| Ok((kind, pipeline.image_reader(t, 8)?)))
    .collect::<Result<Vec<_>>>()?;
    let waitset = pipeline.waitset()?;
    let mut guards = Vec::new();
    for listener in [
        joints.as_ref().map(|r| r.listener()),
        truths.as_ref().map(|r| r.listener()),
        predicates.as_ref().map(|r| r.listener()),
        operators.as_ref().map(|r| r.listener()),
    ]
    .into_iter()
    .flatten()
    .chain(images.iter().map(|(_, r)| r.listener()))
    {
        guards.push(waitset.attach_notification(listener)?);
    }
    eprintln!(
        "dpdl-record: recording prefix {} into {} (images {})",
        pipeline.prefix(),
        out_path.display(),
        if cli.rate > 0.0 {
            format!("at {} Hz of sim time", cli.rate)
        } else {
            "every frame".into()
        }
    );

    let period_ns = if cli.rate > 0.0 {
        (1e9 / cli.rate) as u64
    } else {
        0
    };
    let mut next_due_ns: Option<u64> = None;
    // Frame seq -> recorded or not, decided once per frame for all three images.
    let mut decided: BTreeMap<u64, bool> = BTreeMap::new();
    let mut images_refused = dpdl_rt::Refusals::new("dpdl-record", "a camera image");
    let mut drops: BTreeMap<String, u64> = BTreeMap::new();
    let mut stopping = false;
    loop {
        if shutdown::requested() {
            // One last drain of what arrived before the signal, then close.
            stopping = true;
        } else {
            waitset
                .wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Continue,
                    Duration::from_millis(200),
                )
                .map_err(|e| anyhow::anyhow!("WaitSet: {e:?}"))?;
        }
        let mut batch = Vec::new();
        if let Some(r) = &joints {
            r.drain(|m| batch.push(Record::Joint(*m)))?;
        }
        if let Some(r) = &truths {
            r.drain(|m| batch.push(Record::Truth(*m)))?;
        }
        if let Some(r) = &predicates {
            r.drain(|m| batch.push(Record::Predicates(*m)))?;
        }
        if let Some(r) = &operators {
            r.drain(|m| batch.push(Record::Operator(*m)))?;
        }
        for r in batch {
            offer(&tx, &mut drops, r)?;
        }
        for (kind, reader) in &images {
            reader.clear_events()?;
            loop {
                // Any process may publish images: one that does not match its own header
                // is refused and counted (the recording says so at the end).
                let f = match reader.receive() {
                    Ok(Some(f)) => f,
                    Ok(None) => break,
                    Err(e @ dpdl_rt::RtError::BadImage { .. }) => {
                        images_refused.log(e);
                        continue;
                    }
                    Err(e) => return Err(e.into()),
                };
                let h = *f.header();
                let seq = h.header.seq;
                let t = h.header.sim_time_ns;
                let record = *decided.entry(seq).or_insert_with(|| {
                    let due = period_ns == 0 || next_due_ns.is_none_or(|d| t >= d);
                    if due && period_ns > 0 {
                        // The first due time after t on the grid of next_due_ns (no loop:
                        // a time stamp from far in the future costs nothing).
                        let d = next_due_ns.unwrap_or(t);
                        let steps = (t - d) / period_ns + 1;
                        next_due_ns = Some(d.saturating_add(steps.saturating_mul(period_ns)));
                    }
                    due
                });
                if record {
                    offer(
                        &tx,
                        &mut drops,
                        Record::Image(*kind, h, f.pixels().to_vec()),
                    )?;
                }
            }
        }
        while decided.len() > 64 {
            decided.pop_first();
        }
        if stopping {
            break;
        }
    }
    drop(tx);
    let written = writer_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the writer thread panicked"))?;
    // Lost before they were read: the state streams' sequence gaps, the images' own.
    for (topic, gaps) in [
        (
            topics::JOINT_STATES,
            joints.as_ref().map_or(0, |r| r.seq_gaps()),
        ),
        (topics::TF, truths.as_ref().map_or(0, |r| r.seq_gaps())),
        (
            topics::PREDICATES,
            predicates.as_ref().map_or(0, |r| r.seq_gaps()),
        ),
        (
            topics::OPERATOR,
            operators.as_ref().map_or(0, |r| r.seq_gaps()),
        ),
    ] {
        *drops.entry(topic.to_string()).or_default() += gaps;
    }
    for (kind, reader) in &images {
        *drops.entry(kind.topic().to_string()).or_default() += reader.seq_gaps();
    }
    drops.retain(|_, n| *n > 0);
    let writer = match written {
        Written::All(writer) => writer,
        Written::Cut { error, lost } => {
            let lost_total: u64 = lost.values().sum();
            bail!(
                "{}: recording cut short ({error:#}); {lost_total} messages lost after the cut ({lost:?}), {} dropped before it ({drops:?}), {} images refused; the file is readable up to the cut (dpdl-record info)",
                out.display(),
                drops.values().sum::<u64>(),
                images_refused.count()
            );
        }
    };
    let counts = writer.finish(&drops)?;
    let total: u64 = counts.values().sum();
    let bytes = std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
    eprintln!(
        "dpdl-record: wrote {total} messages, {:.1} MB, to {}; {} images refused; dropped: {}",
        bytes as f64 / 1e6,
        out.display(),
        images_refused.count(),
        if drops.is_empty() {
            "none".to_string()
        } else {
            format!("{drops:?}")
        }
    );
    Ok(())
}
