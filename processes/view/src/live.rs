//! The Foxglove WebSocket side: one channel per viewer topic (`dpdl_dataset::view`), fed
//! with what the pipeline published, encoded only for topics a client subscribes to.
//!
//! Logging never blocks: foxglove queues each client's messages (at most `backlog`) and,
//! when a client falls behind, drops its oldest ones and logs that it did (at most every
//! 30 s, shown on stderr by `main`). What the view itself sent is counted per topic.

use anyhow::{Context, Result};
use dpdl_dataset::view::{ViewChannel, raw_image};
use dpdl_dataset::{EpisodeInfo, ImageKind, topics};
use dpdl_recorder::ports::Record;
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Context as FoxContext, Encode, RawChannel, Schema, SinkId, WebSocketServer};
use foxglove::{PartialMetadata, WebSocketServerHandle};
use shm_types::ImageHeader;
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

/// What clients asked for that the loop answers: `/tf_static` is published once per
/// subscriber (foxglove does not latch), to the client that subscribed.
#[derive(Default)]
struct Requests {
    tf_static: Mutex<Vec<SinkId>>,
}

impl ServerListener for Requests {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        if channel.topic() == topics::TF_STATIC
            && let (Some(sink), Ok(mut pending)) = (client.sink_id(), self.tf_static.lock())
        {
            pending.push(sink);
        }
    }
}

/// The live view's server and channels.
pub struct Live {
    /// Channels and server hold only weak references to their context.
    _ctx: Arc<FoxContext>,
    info: EpisodeInfo,
    server: WebSocketServerHandle,
    channels: BTreeMap<&'static str, Arc<RawChannel>>,
    requests: Arc<Requests>,
    /// Messages handed to foxglove per topic (each once, whatever the number of clients).
    pub sent: BTreeMap<&'static str, u64>,
    buf: Vec<u8>,
}

impl Live {
    /// Serves the viewer channels on `bind`, each client's queue at most `backlog`
    /// messages.
    pub fn start(info: EpisodeInfo, bind: SocketAddr, backlog: usize) -> Result<Self> {
        let ctx = FoxContext::new();
        let mut channels = BTreeMap::new();
        for c in ViewChannel::all() {
            let raw = ctx
                .channel_builder(c.topic)
                .message_encoding(c.message_encoding)
                .schema(Schema::new(c.schema_name, c.schema_encoding, c.schema))
                .build_raw()
                .with_context(|| format!("the {} channel", c.topic))?;
            channels.insert(c.topic, raw);
        }
        let requests = Arc::new(Requests::default());
        let server = WebSocketServer::new()
            .context(&ctx)
            .name("dpdl-view")
            .bind(bind.ip().to_string(), bind.port())
            .message_backlog_size(backlog.max(1))
            .capabilities([foxglove::websocket::Capability::Time])
            .listener(requests.clone())
            .start_blocking()
            .with_context(|| format!("serving a Foxglove WebSocket on {bind}"))?;
        Ok(Self {
            _ctx: ctx,
            info,
            server,
            channels,
            requests,
            sent: BTreeMap::new(),
            buf: Vec::new(),
        })
    }

    /// The port it listens on (the one chosen when `--bind` asked for port 0).
    pub fn port(&self) -> u16 {
        self.server.port()
    }

    /// Clients connected now.
    pub fn clients(&self) -> usize {
        self.server.client_count()
    }

    /// Whether a client is subscribed to `kind`'s images (only then are they copied out).
    /// Foxglove counts a sink only once a client subscribed, so no client, no copy.
    pub fn wants(&self, kind: ImageKind) -> bool {
        self.channels[kind.topic()].has_sinks()
    }

    fn log(&mut self, topic: &'static str, sim_time_ns: u64, bytes: &[u8]) {
        let meta = PartialMetadata::with_log_time(sim_time_ns);
        self.channels[topic].log_with_meta(bytes, meta);
        *self.sent.entry(topic).or_default() += 1;
    }

    fn log_proto<M: Encode>(&mut self, topic: &'static str, sim_time_ns: u64, msg: &M) {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        // Encoding into a Vec cannot run out of room.
        if msg.encode(&mut buf).is_ok() {
            self.log(topic, sim_time_ns, &buf);
        }
        self.buf = buf;
    }

    /// A camera frame (its RGB header) moves the clients' clock (sim time, the time of
    /// every message) and brings the calibration.
    pub fn frame(&mut self, h: &ImageHeader) {
        if self.clients() == 0 {
            return;
        }
        self.server.broadcast_time(h.header.sim_time_ns);
        if self.channels[topics::CALIBRATION].has_sinks() {
            let cal = self.info.calibration(h);
            self.log_proto(topics::CALIBRATION, h.header.sim_time_ns, &cal);
        }
    }

    /// Shows one message on its topic, if anyone is subscribed to it.
    pub fn show(&mut self, r: Record) {
        if !self.channels[r.topic()].has_sinks() {
            return;
        }
        match r {
            Record::Joint(js) => {
                let msg = self.info.joint_states(&js);
                self.log_proto(topics::JOINT_STATES, js.header.sim_time_ns, &msg);
            }
            Record::Truth(wt) => {
                let msg = self.info.transforms(&wt);
                self.log_proto(topics::TF, wt.header.sim_time_ns, &msg);
            }
            Record::Predicates(p) => {
                let bytes = self.info.predicates_json(&p);
                self.log(topics::PREDICATES, p.header.sim_time_ns, &bytes);
            }
            Record::Operator(o) => {
                let bytes = self.info.operator_json(&o);
                self.log(topics::OPERATOR, o.header.sim_time_ns, &bytes);
            }
            Record::Image(kind, h, pixels) => {
                let msg = raw_image(kind, &h, pixels.into());
                self.log_proto(kind.topic(), h.header.sim_time_ns, &msg);
            }
        }
    }

    /// `/tf_static` to each client that subscribed to it since the last call.
    pub fn answer_requests(&mut self) {
        let pending: Vec<SinkId> = match self.requests.tf_static.lock() {
            Ok(mut p) => std::mem::take(&mut *p),
            Err(_) => return,
        };
        if pending.is_empty() {
            return;
        }
        let statics = self.info.static_transforms();
        let mut buf = Vec::new();
        if statics.encode(&mut buf).is_ok() {
            for sink in pending {
                (self.channels[topics::TF_STATIC]).log_to_sink(&buf, Some(sink));
                *self.sent.entry(topics::TF_STATIC).or_default() += 1;
            }
        }
    }
}
