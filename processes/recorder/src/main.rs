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

mod writer;

use anyhow::{Context, Result, bail};
use clap::Parser;
use dpdl_dataset::{EpisodeWriter, FrameDecimator};
use dpdl_recorder::info;
use dpdl_recorder::ports::Streams;
use dpdl_rt::{Pipeline, PipelineArgs, PipelineConfig, shutdown};
use iceoryx2::prelude::*;
use shm_types::topic;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::mpsc::sync_channel;
use std::time::Duration;
use writer::{Written, offer};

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
    #[command(flatten)]
    run: info::RunNames,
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

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Some(Command::Info { file }) => info::print(file),
        None => run(&cli),
    };
    dpdl_rt::exit::finish("dpdl-record", result.map(|()| true))
}

fn run(cli: &Cli) -> Result<()> {
    let out = cli.out.clone().context("--out is required")?;
    // A file size limit (RLIMIT_FSIZE) reached is then an EFBIG write error, handled like
    // a full disk, instead of SIGXFSZ killing the process.
    // SAFETY: setting a signal's disposition to SIG_IGN, before any thread is started.
    unsafe { libc::signal(libc::SIGXFSZ, libc::SIG_IGN) };
    if !(cli.rate >= 0.0 && cli.rate.is_finite()) {
        bail!("--rate must be 0 (every frame) or a positive number of frames per second");
    }
    // The mode is written into the file; the recorder works the same in both.
    let (config, scene, mut info) = cli.run.load(&cli.pipeline)?;
    check_recordable(&config, &cli.pipeline.config)?;
    let task = cli.run.task.as_deref();
    info.attachments = info::attachments(&config, &cli.pipeline.config, &scene, task)?;
    (info.run).insert("image_rate_hz".into(), cli.rate.to_string());
    let file =
        std::fs::File::create(&out).with_context(|| format!("creating {}", out.display()))?;
    let writer = EpisodeWriter::create(std::io::BufWriter::new(file), &out, info)?;
    let (tx, rx) = sync_channel(cli.queue.max(1));
    let writer_thread = writer::spawn(writer, rx, out.clone())?;

    // What it records is what the graph says it reads (`[roles.record] reads`).
    let pipeline = Pipeline::from_config(&config, "record")?;
    let recorded = Streams::open(&pipeline, &config.roles.record.reads)?;
    let waitset = pipeline.waitset()?;
    let _guards = recorded.attach(&waitset)?;
    let images = if cli.rate > 0.0 {
        format!("at {} Hz of sim time", cli.rate)
    } else {
        "every frame".to_string()
    };
    eprintln!(
        "dpdl-record: recording prefix {} into {} (images {images})",
        pipeline.prefix(),
        out.display(),
    );
    let mut frames = FrameDecimator::new(cli.rate);
    let mut refused = dpdl_rt::Refusals::new("dpdl-record", "a camera image");
    let mut drops: BTreeMap<String, u64> = BTreeMap::new();
    loop {
        // After the signal, one last drain of what arrived before it, then close.
        let stopping = shutdown::requested();
        if !stopping {
            waitset
                .wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Continue,
                    Duration::from_millis(200),
                )
                .map_err(|e| anyhow::anyhow!("WaitSet: {e:?}"))?;
        }
        recorded.drain(
            |_, h| frames.keep(h.header.seq, h.header.sim_time_ns),
            &mut refused,
            |r| offer(&tx, &mut drops, r),
        )?;
        if stopping {
            break;
        }
    }
    drop(tx);
    let written = writer_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the writer thread panicked"))?;
    for (topic, gaps) in recorded.gaps() {
        *drops.entry(topic.to_string()).or_default() += gaps;
    }
    drops.retain(|_, n| *n > 0);
    close(written, &drops, refused.count(), &out)
}

/// Closes the file with its counts and drops, and says what it holds; a recording the
/// writer cut short is an error that says what was lost.
fn close<W: std::io::Write + std::io::Seek>(
    written: Written<EpisodeWriter<W>>,
    drops: &BTreeMap<String, u64>,
    refused: u64,
    out: &std::path::Path,
) -> Result<()> {
    let writer = match written {
        Written::All(writer) => writer,
        Written::Cut { error, lost } => {
            let lost_total: u64 = lost.values().sum();
            bail!(
                "{}: recording cut short ({error:#}); {lost_total} messages lost after the cut ({lost:?}), {} dropped before it ({drops:?}), {} images refused; the file is readable up to the cut (dpdl-record info)",
                out.display(),
                drops.values().sum::<u64>(),
                refused
            );
        }
    };
    let counts = writer.finish(drops)?;
    let total: u64 = counts.values().sum();
    let bytes = std::fs::metadata(out).map(|m| m.len()).unwrap_or(0);
    let dropped = if drops.is_empty() {
        "none".to_string()
    } else {
        format!("{drops:?}")
    };
    eprintln!(
        "dpdl-record: wrote {total} messages, {:.1} MB, to {}; {} images refused; dropped: {dropped}",
        bytes as f64 / 1e6,
        out.display(),
        refused,
    );
    Ok(())
}

/// Refuses a `[roles.record] reads` entry the recorder has no channel for: every service
/// but the commands and controls sent to the sim has one.
fn check_recordable(config: &PipelineConfig, file: &std::path::Path) -> Result<()> {
    let unrecordable = [
        topic::JOINT_COMMAND.name(),
        topic::DISTURBANCE.name(),
        topic::EPISODE.name(),
    ];
    let recordable: Vec<&str> = (shm_types::service::ALL.into_iter())
        .filter(|s| !unrecordable.contains(s))
        .collect();
    let reads = &config.roles.record.reads;
    if let Some(s) = reads.iter().find(|s| !recordable.contains(&s.as_str())) {
        bail!(
            "{}: roles.record.reads lists {s:?}, which dpdl-record cannot record (it records {})",
            file.display(),
            recordable.join(", ")
        );
    }
    Ok(())
}
