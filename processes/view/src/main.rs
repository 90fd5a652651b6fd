//! `dpdl-view [--bind HOST:PORT] [--image-rate HZ]`: a running pipeline, live in Foxglove.
//!
//! Serves the recorder's viewer channels (camera RGB/depth/segmentation with calibration,
//! `/tf`, `/tf_static`, joint states, predicates and operator by name) on a Foxglove
//! WebSocket, so a layout made for a recording works live (`docs/foxglove-layout.json`).
//! It only reads shared memory: its readers' queues overwrite when it falls behind (the
//! loss is counted from sequence numbers), and a slow client loses its oldest queued
//! messages inside foxglove, never holding the loop up. Images are copied out of shared
//! memory only for a topic a client subscribed to, at `--image-rate` (sim time; default:
//! every frame, the camera's rate).

mod live;

use anyhow::{Context, Result};
use clap::Parser;
use dpdl_dataset::{FrameDecimator, ImageKind};
use dpdl_recorder::info;
use dpdl_recorder::ports::Streams;
use dpdl_rt::{Pipeline, PipelineArgs, shutdown};
use iceoryx2::prelude::*;
use live::Live;
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    about = "DPDL-RT live view: a running pipeline on a Foxglove WebSocket",
    version
)]
struct Cli {
    /// Where to serve the WebSocket (plain ws://, no TLS); port 0 picks a free one.
    #[arg(long, default_value = "127.0.0.1:8765")]
    bind: SocketAddr,
    /// Camera frames sent per second of sim time (0: every frame).
    #[arg(long, default_value_t = 0.0)]
    image_rate: f64,
    /// Messages queued per client before its oldest are dropped (an image is ~200 kB).
    #[arg(long, default_value_t = 64)]
    backlog: usize,
    /// Seconds between the status lines on stderr (clients, messages sent, lost).
    #[arg(long, default_value_t = 10.0)]
    status_every_s: f64,
    #[command(flatten)]
    pipeline: PipelineArgs,
    #[command(flatten)]
    run: info::RunNames,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    dpdl_rt::exit::finish("dpdl-view", run(&cli).map(|()| true))
}

fn run(cli: &Cli) -> Result<()> {
    if !(cli.image_rate >= 0.0 && cli.image_rate.is_finite()) {
        anyhow::bail!("--image-rate must be 0 (every frame) or a positive number per second");
    }
    // foxglove reports through `tracing` (a client dropped, a client's queue full).
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .with_target(false)
        .init();
    let (config, _, info) = cli.run.load(&cli.pipeline)?;
    let pipeline = Pipeline::from_config(&config, "view")?;
    let streams = Streams::open(&pipeline, &config.roles.view.reads)?;
    let waitset = pipeline.waitset()?;
    let _guards = streams.attach(&waitset)?;
    let mut live = Live::start(info, cli.bind, cli.backlog)?;
    eprintln!(
        "dpdl-view: serving prefix {} on ws://{}:{} (Foxglove: Open connection, Foxglove WebSocket)",
        pipeline.prefix(),
        cli.bind.ip(),
        live.port()
    );
    let mut frames = FrameDecimator::new(cli.image_rate);
    let mut refused = dpdl_rt::Refusals::new("dpdl-view", "a camera image");
    let mut status = Status::new(cli.status_every_s);
    while !shutdown::requested() {
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(200),
            )
            .map_err(|e| anyhow::anyhow!("WaitSet: {e:?}"))?;
        live.answer_requests();
        // Both steps of the drain use the view, one call at a time: each RGB frame's
        // header moves the clients' clock before its images go out; pixels are copied
        // out only for a topic a client subscribed to.
        let shared = RefCell::new(&mut live);
        streams
            .drain(
                |kind, h| {
                    let mut live = shared.borrow_mut();
                    if kind == ImageKind::Rgb {
                        live.frame(h);
                    }
                    live.wants(kind) && frames.keep(h.header.seq, h.header.sim_time_ns)
                },
                &mut refused,
                |r| {
                    shared.borrow_mut().show(r);
                    Ok(())
                },
            )
            .context("reading the pipeline")?;
        status.maybe_print(&live, &streams);
    }
    status.print(&live, &streams);
    Ok(())
}

/// The status line: clients, what was sent since the last line, what was lost reading.
struct Status {
    every: Duration,
    last: Instant,
    sent_before: BTreeMap<&'static str, u64>,
}

impl Status {
    fn new(every_s: f64) -> Self {
        Self {
            every: Duration::from_secs_f64(every_s.max(0.1)),
            last: Instant::now(),
            sent_before: BTreeMap::new(),
        }
    }

    fn maybe_print(&mut self, live: &Live, streams: &Streams) {
        if self.last.elapsed() >= self.every {
            self.print(live, streams);
        }
    }

    fn print(&mut self, live: &Live, streams: &Streams) {
        let sent: Vec<String> = (live.sent.iter())
            .map(|(topic, n)| (topic, n - self.sent_before.get(topic).copied().unwrap_or(0)))
            .filter(|(_, n)| *n > 0)
            .map(|(topic, n)| format!("{topic} {n}"))
            .collect();
        let lost: Vec<String> = (streams.gaps().into_iter())
            .filter(|(_, n)| *n > 0)
            .map(|(topic, n)| format!("{topic} {n}"))
            .collect();
        eprintln!(
            "dpdl-view: {} clients; sent in {:.0} s: {}; lost before read (queue overwritten), all run: {}",
            live.clients(),
            self.last.elapsed().as_secs_f64(),
            if sent.is_empty() {
                "nothing".into()
            } else {
                sent.join(", ")
            },
            if lost.is_empty() {
                "none".into()
            } else {
                lost.join(", ")
            },
        );
        self.sent_before = live.sent.clone();
        self.last = Instant::now();
    }
}
