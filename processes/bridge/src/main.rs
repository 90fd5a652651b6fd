//! `dpdl-bridge --send S,.. --receive S,.. [--listen EP | --connect EP]`: a pipeline's
//! services across hosts over Zenoh.
//!
//! What this prefix publishes on the `--send` services goes onto the link as it lies in
//! shared memory (a message's `#[repr(C)]` bytes; an image's header and pixels, not
//! re-encoded); what the link brings on the `--receive` services is published into this
//! prefix with its header as it was (sequence number, stamps and trace of the first
//! writer), so a lockstep answer still names its tick and a reader counts the link's
//! losses as gaps. Two bridges, one per host, each the other's mirror image, let e.g.
//! perception run on host B for a pipeline on host A (`docs/multi-host.md`).
//!
//! Each bridge announces itself with a Zenoh liveliness token. It opens its writers only
//! once it sees a peer's token, so a supervisor that takes this process for the remote
//! role finds it ready only when the link is up. It says when a peer comes and goes;
//! Zenoh reconnects (`--connect` endpoints are retried), and on a peer's arrival the last
//! sample of each state service sent is sent again (a late joiner's sample, across the
//! link). The link stalling only starves the remote readers: motion's watchdog then holds
//! the arm, as for any stale stream.

mod link;
mod services;

use anyhow::{Context, Result, bail};
use clap::Parser;
use dpdl_rt::{Pipeline, PipelineArgs, shutdown};
use iceoryx2::prelude::*;
use link::{Link, LinkArgs, LinkPublisher, PeerEvent};
use std::collections::BTreeMap;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    about = "DPDL-RT bridge: chosen services of a prefix over Zenoh to another host, and back",
    version
)]
struct Cli {
    /// Services read here and sent over the link (`camera/rgb,robot/joint_state`).
    #[arg(long, value_delimiter = ',')]
    send: Vec<String>,
    /// Services received from the link and published here.
    #[arg(long, value_delimiter = ',')]
    receive: Vec<String>,
    #[command(flatten)]
    link: LinkArgs,
    /// Seconds between the status lines on stderr.
    #[arg(long, default_value_t = 10.0)]
    status_every_s: f64,
    #[command(flatten)]
    pipeline: PipelineArgs,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    dpdl_rt::exit::finish("dpdl-bridge", run(&cli).map(|()| true))
}

fn run(cli: &Cli) -> Result<()> {
    if cli.send.is_empty() && cli.receive.is_empty() {
        bail!("nothing to bridge: give --send and/or --receive services");
    }
    if let Some(s) = cli.send.iter().find(|s| cli.receive.contains(s)) {
        bail!("{s} is both sent and received: a bridge would echo it back");
    }
    let config = cli.pipeline.load()?;
    let pipeline = Pipeline::from_config(&config, "bridge")?;
    // Check every name before anything is opened on the link.
    let outgoing = (cli.send.iter())
        .map(|s| services::outgoing(&pipeline, s))
        .collect::<Result<Vec<_>>>()?;
    for s in &cli.receive {
        services::check(s)?;
    }
    let lockstep = config.mode == dpdl_rt::Mode::Lockstep;
    let mut link = Link::open(&cli.link, pipeline.prefix(), lockstep)?;
    let max_image_bytes = (config.camera.width * config.camera.height * 4) as usize;
    let receiving = {
        let (prefix, receive) = (pipeline.prefix().to_string(), cli.receive.clone());
        let samples = link.subscribe(&receive)?;
        let peers = link.peers.clone();
        std::thread::Builder::new()
            .name("bridge-receive".into())
            .spawn(move || receive_loop(&prefix, &receive, max_image_bytes, &samples, &peers))?
    };
    let publishers = (cli.send.iter())
        .map(|s| link.publisher(s))
        .collect::<Result<Vec<_>>>()?;
    eprintln!(
        "dpdl-bridge: prefix {}: sending {:?}, receiving {:?}, link {}",
        pipeline.prefix(),
        cli.send,
        cli.receive,
        link.describe()
    );
    let waitset = pipeline.waitset()?;
    let _guards = (outgoing.iter())
        .map(|o| waitset.attach_notification(o.listener()))
        .collect::<Result<Vec<_>, _>>()?;
    let mut sending = Sending::new(publishers, &outgoing);
    let mut status = Instant::now();
    while !shutdown::requested() {
        if outgoing.is_empty() {
            // A bridge that only receives waits here for peers and the signal alone.
            std::thread::sleep(Duration::from_millis(200));
        } else {
            waitset
                .wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Continue,
                    Duration::from_millis(200),
                )
                .map_err(|e| anyhow::anyhow!("WaitSet: {e:?}"))?;
        }
        for event in link.events() {
            sending.peer(event)?;
        }
        sending.send_all(&outgoing)?;
        if status.elapsed().as_secs_f64() >= cli.status_every_s {
            eprintln!(
                "dpdl-bridge: {} peer(s); sent: {}",
                link.peer_count(),
                sending.counts(&outgoing)
            );
            status = Instant::now();
        }
    }
    drop(_guards);
    receiving
        .join()
        .map_err(|_| anyhow::anyhow!("the receiving thread panicked"))?
}

/// The sending side: what arrived here on the `--send` services (the readers, in the
/// order of `publishers`) goes onto the link.
struct Sending {
    publishers: Vec<LinkPublisher>,
    /// Which services keep their last sample for late joiners.
    state: Vec<bool>,
    /// The last sample of each state service, for a peer that arrives later.
    last: BTreeMap<usize, Vec<u8>>,
    sent: Vec<u64>,
}

impl Sending {
    fn new(publishers: Vec<LinkPublisher>, outgoing: &[Box<dyn services::Outgoing>]) -> Self {
        let sent = vec![0; publishers.len()];
        Self {
            state: (outgoing.iter())
                .map(|o| services::is_state(o.service()))
                .collect(),
            publishers,
            last: BTreeMap::new(),
            sent,
        }
    }

    /// Says who came or went; a peer that came gets the last state samples.
    fn peer(&self, event: PeerEvent) -> Result<()> {
        match event {
            PeerEvent::Joined(name) => {
                eprintln!("dpdl-bridge: peer {name} is connected");
                for (&i, bytes) in &self.last {
                    self.publishers[i].put(bytes.clone())?;
                }
            }
            PeerEvent::Left(name) => eprintln!(
                "dpdl-bridge: lost peer {name}; its readers get nothing until it is back (Zenoh reconnects)"
            ),
        }
        Ok(())
    }

    /// Every sample that arrived, onto the link.
    fn send_all(&mut self, outgoing: &[Box<dyn services::Outgoing>]) -> Result<()> {
        for (i, o) in outgoing.iter().enumerate() {
            let state = self.state[i];
            let (publisher, sent, last) = (&self.publishers[i], &mut self.sent[i], &mut self.last);
            let mut result = Ok(());
            o.drain(&mut |bytes| {
                *sent += 1;
                if state {
                    last.insert(i, bytes.clone());
                }
                if result.is_ok() {
                    result = publisher.put(bytes);
                }
            })?;
            result.with_context(|| format!("sending {}", o.service()))?;
        }
        Ok(())
    }

    /// Sent and lost before read, per service.
    fn counts(&self, outgoing: &[Box<dyn services::Outgoing>]) -> String {
        let lines: Vec<String> = (outgoing.iter().zip(&self.sent))
            .map(|(o, n)| format!("{} {n} (lost before read {})", o.service(), o.gaps()))
            .collect();
        lines.join(", ")
    }
}

/// Publishes what the link brings into `prefix`, on writers opened once a peer is seen
/// (or its first sample arrives).
fn receive_loop(
    prefix: &str,
    receive: &[String],
    max_image_bytes: usize,
    samples: &Receiver<(usize, zenoh::bytes::ZBytes)>,
    peers: &link::Peers,
) -> Result<()> {
    if receive.is_empty() {
        return Ok(());
    }
    let pipeline = Pipeline::new(prefix, "bridge-in")?;
    let mut writers: Option<Vec<Box<dyn services::Incoming>>> = None;
    let mut received = vec![0u64; receive.len()];
    let mut refused = dpdl_rt::Refusals::new("dpdl-bridge", "a sample from the link");
    while !shutdown::requested() {
        let next = samples.recv_timeout(Duration::from_millis(100));
        if writers.is_none() && (peers.count() > 0 || next.is_ok()) {
            let opened = (receive.iter())
                .map(|s| services::incoming(&pipeline, s, max_image_bytes))
                .collect::<Result<Vec<_>>>()?;
            eprintln!("dpdl-bridge: publishing {receive:?} into {prefix}");
            writers = Some(opened);
        }
        let Some(w) = &writers else { continue };
        match next {
            Ok((i, bytes)) => {
                received[i] += 1;
                if let Err(e) = w[i].publish(&bytes.to_bytes()) {
                    refused.log(e);
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        for writer in w {
            writer.serve_late_joiners()?;
        }
    }
    let counts: Vec<String> = (receive.iter().zip(&received))
        .map(|(s, n)| format!("{s} {n}"))
        .collect();
    eprintln!(
        "dpdl-bridge: received {}; dropped (queue full) {}; refused {}",
        counts.join(", "),
        peers.dropped(),
        refused.count()
    );
    Ok(())
}
