//! The Zenoh side of a bridge: one session (peer or client mode, TCP endpoints, no
//! multicast scouting: the hosts are named), a key per service under `<link>/data/`, and
//! the bridges on the link known by their liveliness tokens under `<link>/bridge/`.

use anyhow::{Context, Result, anyhow};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::sample::SampleKind;

/// `--listen`, `--connect` and the rest of the link's settings.
#[derive(Debug, clap::Args)]
pub struct LinkArgs {
    /// Zenoh endpoints to listen on (`tcp/0.0.0.0:7447`), repeatable.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to (`tcp/hostA:7447`), repeatable; retried until they
    /// answer, and after a loss.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Zenoh mode: `peer`, or `client` (through a Zenoh router).
    #[arg(long, default_value = "peer")]
    pub zenoh_mode: String,
    /// The link's name: the key prefix both sides use (several pipelines can share a
    /// Zenoh network under different names).
    #[arg(long, default_value = "dpdl")]
    pub link: String,
    /// Lossless compression on the link (Zenoh's transport compression, LZ4).
    #[arg(long)]
    pub compress: bool,
    /// Samples received and not yet published that may wait before new ones are dropped.
    #[arg(long, default_value_t = 64)]
    pub queue: usize,
    /// When the link cannot take a sample at once: `drop` it (the remote reader counts a
    /// gap) or `block` the bridge until it can. Default: `block` in lockstep, where a
    /// lost frame would stop the episode, `drop` in realtime, where the next one is
    /// worth more.
    #[arg(long)]
    pub congestion: Option<Congestion>,
}

/// What a full link does to a sample (`--congestion`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Congestion {
    Drop,
    Block,
}

/// A peer bridge arriving or leaving.
pub enum PeerEvent {
    Joined(String),
    Left(String),
}

/// The bridges seen on the link, and what the receiving side dropped.
#[derive(Clone, Default)]
pub struct Peers {
    count: Arc<AtomicUsize>,
    dropped: Arc<AtomicU64>,
}

impl Peers {
    /// Peer bridges connected now.
    pub fn count(&self) -> usize {
        self.count.load(Ordering::Relaxed)
    }

    /// Samples dropped because the receiving queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// One service's publisher on the link.
pub struct LinkPublisher {
    publisher: zenoh::pubsub::Publisher<'static>,
}

impl LinkPublisher {
    /// Sends one sample's bytes, taking them (a congested link drops it or waits,
    /// `--congestion`).
    pub fn put(&self, bytes: Vec<u8>) -> Result<()> {
        (self.publisher.put(bytes))
            .wait()
            .map_err(|e| anyhow!("{}: {e}", self.publisher.key_expr()))
    }
}

/// The open session.
pub struct Link {
    session: zenoh::Session,
    name: String,
    me: String,
    describe: String,
    queue: usize,
    pub peers: Peers,
    events: Mutex<Receiver<PeerEvent>>,
    _token: zenoh::liveliness::LivelinessToken,
    _watch: zenoh::pubsub::Subscriber<()>,
    _samples: Vec<zenoh::pubsub::Subscriber<()>>,
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

impl Link {
    /// Opens the session and announces this bridge (`prefix` and the pid name it);
    /// `lockstep` chooses the default congestion control.
    pub fn open(args: &LinkArgs, prefix: &str, lockstep: bool) -> Result<Self> {
        let congestion = args.congestion.unwrap_or(if lockstep {
            Congestion::Block
        } else {
            Congestion::Drop
        });
        let mut config = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value)
                .map_err(|e| anyhow!("zenoh setting {key} = {value}: {e}"))
        };
        set(&mut config, "mode", format!("{:?}", args.zenoh_mode))?;
        set(&mut config, "listen/endpoints", json_list(&args.listen))?;
        set(&mut config, "connect/endpoints", json_list(&args.connect))?;
        set(&mut config, "scouting/multicast/enabled", "false".into())?;
        // Samples go out at once (no batching); a full link drops or blocks (above).
        set(
            &mut config,
            "qos/publication",
            format!(
                r#"[{{key_exprs: ["{}/data/**"], config: {{congestion_control: "{}", express: true}}}}]"#,
                args.link,
                if congestion == Congestion::Block {
                    "block"
                } else {
                    "drop"
                },
            ),
        )?;
        if args.compress {
            set(
                &mut config,
                "transport/unicast/compression/enabled",
                "true".into(),
            )?;
        }
        let session = zenoh::open(config)
            .wait()
            .map_err(|e| anyhow!("opening the Zenoh session: {e}"))?;
        let me = format!("{prefix}-{}", std::process::id());
        let token = session
            .liveliness()
            .declare_token(format!("{}/bridge/{me}", args.link))
            .wait()
            .map_err(|e| anyhow!("announcing the bridge: {e}"))?;
        let peers = Peers::default();
        let (tx, rx) = sync_channel::<PeerEvent>(64);
        let (count, own) = (peers.count.clone(), me.clone());
        let watch = session
            .liveliness()
            .declare_subscriber(format!("{}/bridge/*", args.link))
            .history(true)
            .callback(move |sample| {
                let name = sample.key_expr().as_str().rsplit('/').next().unwrap_or("");
                if name == own {
                    return;
                }
                let event = match sample.kind() {
                    SampleKind::Put => {
                        count.fetch_add(1, Ordering::Relaxed);
                        PeerEvent::Joined(name.to_string())
                    }
                    SampleKind::Delete => {
                        count.fetch_sub(1, Ordering::Relaxed);
                        PeerEvent::Left(name.to_string())
                    }
                };
                let _ = tx.try_send(event);
            })
            .wait()
            .map_err(|e| anyhow!("watching for peer bridges: {e}"))?;
        let describe = format!(
            "{} (Zenoh {}, {congestion:?} when congested, listen {:?}, connect {:?}{})",
            args.link,
            args.zenoh_mode,
            args.listen,
            args.connect,
            if args.compress { ", compressed" } else { "" }
        );
        Ok(Self {
            session,
            name: args.link.clone(),
            me,
            describe,
            queue: args.queue.max(1),
            peers,
            events: Mutex::new(rx),
            _token: token,
            _watch: watch,
            _samples: Vec::new(),
        })
    }

    /// What the link is, for the log.
    pub fn describe(&self) -> String {
        format!("{} as {}", self.describe, self.me)
    }

    fn key(&self, service: &str) -> String {
        format!("{}/data/{service}", self.name)
    }

    /// A publisher of `service`'s samples.
    pub fn publisher(&self, service: &str) -> Result<LinkPublisher> {
        let publisher = self
            .session
            .declare_publisher(self.key(service))
            .wait()
            .map_err(|e| anyhow!("declaring a publisher of {service}: {e}"))?;
        Ok(LinkPublisher { publisher })
    }

    /// Subscribes to each service of `services`; their samples arrive on the returned
    /// channel as (index in `services`, payload), the newest dropped when it is full.
    pub fn subscribe(&mut self, services: &[String]) -> Result<Receiver<(usize, ZBytes)>> {
        let (tx, rx): (SyncSender<(usize, ZBytes)>, _) = sync_channel(self.queue);
        for (i, s) in services.iter().enumerate() {
            let (tx, dropped) = (tx.clone(), self.peers.dropped.clone());
            let sub = self
                .session
                .declare_subscriber(self.key(s))
                .callback(move |sample| {
                    // The payload itself travels on: copied once, into shared memory.
                    if let Err(TrySendError::Full(_)) = tx.try_send((i, sample.payload().clone())) {
                        dropped.fetch_add(1, Ordering::Relaxed);
                    }
                })
                .wait()
                .map_err(|e| anyhow!("subscribing to {s}: {e}"))
                .with_context(|| format!("on link {}", self.name))?;
            self._samples.push(sub);
        }
        Ok(rx)
    }

    /// Peers that came or went since the last call.
    pub fn events(&self) -> Vec<PeerEvent> {
        let Ok(rx) = self.events.lock() else {
            return Vec::new();
        };
        let mut out = Vec::new();
        loop {
            match rx.try_recv() {
                Ok(e) => out.push(e),
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => return out,
            }
        }
    }

    /// Peer bridges connected now.
    pub fn peer_count(&self) -> usize {
        self.peers.count()
    }
}
