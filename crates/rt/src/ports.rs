//! Typed iceoryx2 ports under a pipeline prefix.
//!
//! Each publish-subscribe service has an event service of the same name beside it:
//! writers notify [`event::SAMPLE_SENT`] after each send, readers attach their listener to
//! a WaitSet and drain on wake-up. State services ([`StreamKind::State`]) keep the last
//! sample: a reader that connects notifies [`event::SUBSCRIBER_CONNECTED`] and the writer
//! hands it that sample at once ([`Writer::serve_late_joiners`]).
//!
//! Every participant must open a service with the same settings (iceoryx2 refuses a
//! service whose limits are below what the opener asks for); they are the constants below.

use crate::clock::monotonic_ns;
use crate::error::RtError;
use crate::shutdown;
use core::cell::Cell;
use iceoryx2::node::NodeView;
use iceoryx2::port::ReceiveError;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use shm_types::{
    Carried, Delivery, Header, Image, ImageEncoding, ImageHeader, Message, Topic, event, service,
};

/// The iceoryx2 service variant of the pipeline: inter-process.
pub type Ipc = ipc::Service;

type FixedService<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>;
type ImageService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], ImageHeader>;

/// Most samples a reader can queue (a service's `subscriber_max_buffer_size`).
pub const MAX_QUEUE: usize = 16;
/// Publishers a service that several tools may write accepts ([`service::sole_writer`]
/// services accept one).
pub const MAX_PUBLISHERS: usize = 4;
/// Subscribers a service accepts.
pub const MAX_SUBSCRIBERS: usize = 16;
/// Nodes a service accepts.
pub const MAX_NODES: usize = 32;
/// Samples a reader may hold at once.
pub const MAX_BORROWED: usize = 4;
/// Notifiers and listeners an event service accepts.
pub const MAX_EVENT_PORTS: usize = 32;
/// History every fixed-size service keeps, whatever kind of port opened it first: a state
/// writer needs 1 for late joiners, and iceoryx2 refuses a port that asks for more history
/// than the service was created with.
pub const SERVICE_HISTORY: usize = 1;

/// Publishers `service` (a name from [`shm_types::service`]) admits; a service outside the
/// wire contract (a benchmark's) admits several.
fn max_publishers(service: &str) -> usize {
    if service::ALL.contains(&service) && service::sole_writer(service) {
        1
    } else {
        MAX_PUBLISHERS
    }
}

/// A publisher that could not be created: when the service already has all the writers
/// it admits, says so plainly (a second writer on a one-writer service is refused).
fn publisher_refused(
    service: &str,
    full: &str,
    publishers: usize,
    e: impl core::fmt::Debug,
) -> RtError {
    let max = max_publishers(service);
    if publishers >= max {
        RtError::Port {
            service: full.to_string(),
            action: "create a publisher".into(),
            reason: format!("it admits {max} writer(s) and has {publishers} already ({e:?})"),
            hint: " (one role writes this service: stop the process that writes it first; a \
                   restart or a swap connects once the old writer is gone)",
        }
    } else {
        RtError::port(full, "create a publisher", e)
    }
}

/// How a service's samples are kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamKind {
    /// Only the latest value matters (joint state, world truth, predicates, operator): the
    /// reader keeps one sample, a newer one replaces it, and late joiners get the last.
    State,
    /// Every sample matters: the reader queues up to `n` (<= [`MAX_QUEUE`]); when full,
    /// the oldest is overwritten (and shows as a gap in `Header::seq`).
    Queue(usize),
}

impl StreamKind {
    fn history(self) -> usize {
        match self {
            StreamKind::State => 1,
            StreamKind::Queue(_) => 0,
        }
    }

    fn buffer(self) -> usize {
        match self {
            StreamKind::State => 1,
            StreamKind::Queue(n) => n.clamp(1, MAX_QUEUE),
        }
    }
}

type PubSubConfig = iceoryx2::service::dynamic_config::publish_subscribe::DynamicConfig<
    <Ipc as iceoryx2::service::Service>::Bag,
>;

/// The process ids behind the ports of one service ([`Pipeline::port_pids`]).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PortPids {
    /// One entry per publisher.
    pub publishers: Vec<i32>,
    /// One entry per subscriber.
    pub subscribers: Vec<i32>,
}

impl PortPids {
    fn of(cfg: &PubSubConfig) -> Self {
        let mut out = Self::default();
        // A node id whose process cannot be told (it went away meanwhile) counts as none.
        cfg.list_publishers(|d| {
            out.publishers
                .extend(d.node_id.pid::<Ipc>().ok().map(|p| p.value()));
            CallbackProgression::Continue
        });
        cfg.list_subscribers(|d| {
            out.subscribers
                .extend(d.node_id.pid::<Ipc>().ok().map(|p| p.value()));
            CallbackProgression::Continue
        });
        out
    }
}

/// One process's membership in a pipeline: an iceoryx2 node plus the service prefix.
pub struct Pipeline {
    node: Node<Ipc>,
    prefix: String,
}

impl Pipeline {
    /// Creates the node `node_name` in the pipeline `prefix`, installs the SIGINT/SIGTERM
    /// handlers of [`shutdown`] and minimizes the calling thread's timer slack (see
    /// [`crate::clock::minimize_timer_slack`]). iceoryx2 logs errors only, unless
    /// `IOX2_LOG_LEVEL` says otherwise.
    pub fn new(prefix: &str, node_name: &str) -> Result<Self, RtError> {
        set_log_level_from_env_or(LogLevel::Error);
        crate::clock::minimize_timer_slack();
        shutdown::install().map_err(|e| RtError::port(node_name, "install signal handlers", e))?;
        let prefix = prefix.trim_end_matches('/');
        // Named `<prefix>/<node>`, so a supervisor can find (and clean up after) the nodes
        // of one pipeline: `nodes_of`, `remove_dead_nodes`.
        let full = format!("{prefix}/{node_name}");
        let name =
            NodeName::new(&full).map_err(|e| RtError::port(&full, "use this as a node name", e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| RtError::port(node_name, "create node", e))?;
        Ok(Self {
            node,
            prefix: prefix.to_string(),
        })
    }

    /// The nodes of pipeline `prefix` in iceoryx2's registry: `(alive, dead)` node names.
    pub fn nodes_of(prefix: &str) -> Result<(Vec<String>, Vec<String>), RtError> {
        set_log_level_from_env_or(LogLevel::Error);
        let mine = format!("{}/", prefix.trim_end_matches('/'));
        let (mut alive, mut dead) = (Vec::new(), Vec::new());
        Node::<Ipc>::list(iceoryx2::config::Config::global_config(), |state| {
            let name = |d: &Option<iceoryx2::node::NodeDetails>| {
                d.as_ref()
                    .map(|d| d.name().to_string())
                    .filter(|n| n.starts_with(&mine))
            };
            match &state {
                NodeState::Alive(v) => alive.extend(name(v.details())),
                NodeState::Dead(v) => dead.extend(name(v.details())),
                _ => {}
            }
            CallbackProgression::Continue
        })
        .map_err(|e| RtError::port(prefix, "list nodes", e))?;
        Ok((alive, dead))
    }

    /// Removes what dead nodes of pipeline `prefix` left in shared memory (a process that
    /// was killed cannot remove its own); returns how many nodes were cleaned.
    pub fn remove_dead_nodes(prefix: &str) -> Result<usize, RtError> {
        set_log_level_from_env_or(LogLevel::Error);
        let mine = format!("{}/", prefix.trim_end_matches('/'));
        let mut dead = Vec::new();
        Node::<Ipc>::list(iceoryx2::config::Config::global_config(), |state| {
            if let NodeState::Dead(v) = state
                && v.details()
                    .as_ref()
                    .is_some_and(|d| d.name().to_string().starts_with(&mine))
            {
                dead.push(v);
            }
            CallbackProgression::Continue
        })
        .map_err(|e| RtError::port(prefix, "list nodes", e))?;
        let n = dead.len();
        for v in dead {
            v.blocking_remove_stale_resources(std::time::Duration::from_secs(2))
                .map_err(|e| RtError::port(prefix, "remove a dead node's resources", e))?;
        }
        Ok(n)
    }

    /// [`Pipeline::new`] with the prefix from the configuration.
    pub fn from_config(config: &crate::PipelineConfig, node_name: &str) -> Result<Self, RtError> {
        Self::new(&config.prefix, node_name)
    }

    /// The service prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The full name of a service of this pipeline (`<prefix>/<service>`).
    pub fn service_name(&self, service: &str) -> String {
        service::name(&self.prefix, service)
    }

    /// The underlying iceoryx2 node.
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    /// A WaitSet that leaves signals to [`shutdown`] (it returns early when one arrives).
    pub fn waitset(&self) -> Result<WaitSet<Ipc>, RtError> {
        WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| RtError::port(&self.prefix, "create a WaitSet", e))
    }

    fn iox_name(&self, full: &str) -> Result<ServiceName, RtError> {
        ServiceName::new(full).map_err(|e| RtError::port(full, "use this as a service name", e))
    }

    fn events(&self, full: &str) -> Result<EventService, RtError> {
        self.node
            .service_builder(&self.iox_name(full)?)
            .event()
            .max_notifiers(MAX_EVENT_PORTS)
            .max_listeners(MAX_EVENT_PORTS)
            .max_nodes(MAX_NODES)
            .event_id_max_value(event::MAX_EVENT_ID)
            .open_or_create()
            .map_err(|e| RtError::port(full, "open its event service", e))
    }

    /// The publish-subscribe service of fixed-size messages `full`, with the settings every
    /// participant uses.
    fn fixed_service<T: Message>(&self, service: &str) -> Result<FixedService<T>, RtError> {
        let full = &self.service_name(service);
        let publishers = max_publishers(service);
        self.node
            .service_builder(&self.iox_name(full)?)
            .publish_subscribe::<T>()
            .history_size(SERVICE_HISTORY)
            .subscriber_max_buffer_size(MAX_QUEUE)
            .subscriber_max_borrowed_samples(MAX_BORROWED)
            .max_publishers(publishers)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| RtError::port(full, open_action::<T>(), e))
    }

    /// The image service `full` (`[u8]` slices with an [`ImageHeader`]; no history: frames
    /// are large and only the next one matters).
    fn image_service(&self, service: &str) -> Result<ImageService, RtError> {
        let full = &self.service_name(service);
        let publishers = max_publishers(service);
        self.node
            .service_builder(&self.iox_name(full)?)
            .publish_subscribe::<[u8]>()
            .user_header::<ImageHeader>()
            .history_size(0)
            .subscriber_max_buffer_size(MAX_QUEUE)
            .subscriber_max_borrowed_samples(MAX_BORROWED)
            .max_publishers(publishers)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| {
                RtError::port(
                    full,
                    "open as an image service ([u8] + dpdl::v1::ImageHeader)",
                    e,
                )
            })
    }

    /// A writer of `topic`'s messages (one of [`shm_types::topic`], or a tool's own); a
    /// state topic's writer hands its last message to readers that join late.
    pub fn writer<T: Message>(&self, topic: Topic<T>) -> Result<Writer<T>, RtError> {
        let service = topic.name();
        let full = self.service_name(service);
        let pubsub = self.fixed_service::<T>(service)?;
        let publisher = pubsub
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(|e| {
                publisher_refused(
                    service,
                    &full,
                    pubsub.dynamic_config().number_of_publishers(),
                    e,
                )
            })?;
        let events = self.events(&full)?;
        let notifier = notifier(&events, &full)?;
        let connect_listener = match topic.delivery() {
            Delivery::State => Some(listener(&events, &full)?),
            Delivery::Stream => None,
        };
        Ok(Writer::new(full, publisher, notifier, connect_listener))
    }

    /// How many publishers `topic` has now: whether the process that writes it has its
    /// output port yet (a supervisor's readiness check).
    pub fn publishers<T: Message>(&self, topic: Topic<T>) -> Result<usize, RtError> {
        Ok(self
            .fixed_service::<T>(topic.name())?
            .dynamic_config()
            .number_of_publishers())
    }

    /// How many subscribers `topic` has now.
    pub fn subscribers<T: Message>(&self, topic: Topic<T>) -> Result<usize, RtError> {
        Ok(self
            .fixed_service::<T>(topic.name())?
            .dynamic_config()
            .number_of_subscribers())
    }

    /// How many subscribers the image topic has now (a supervisor's check that a reader is
    /// listening before anything is published).
    pub fn image_subscribers(&self, topic: Topic<Image>) -> Result<usize, RtError> {
        Ok(self
            .image_service(topic.name())?
            .dynamic_config()
            .number_of_subscribers())
    }

    /// The processes that have publishers and subscribers on `service` now (a name of
    /// [`shm_types::service`]): a supervisor's check that a role it started opened the
    /// ports the pipeline's graph declares for it.
    pub fn port_pids(&self, service: &str) -> Result<PortPids, RtError> {
        use shm_types::topic as t;
        let is = |name: &str| service == name;
        let images = [t::CAMERA_RGB, t::CAMERA_DEPTH, t::CAMERA_SEG];
        if images.iter().any(|i| is(i.name())) {
            return Ok(PortPids::of(self.image_service(service)?.dynamic_config()));
        }
        if is(t::JOINT_STATE.name()) {
            self.message_pids(t::JOINT_STATE)
        } else if is(t::JOINT_COMMAND.name()) {
            self.message_pids(t::JOINT_COMMAND)
        } else if is(t::WORLD_TRUTH.name()) {
            self.message_pids(t::WORLD_TRUTH)
        } else if is(t::PREDICATES.name()) {
            self.message_pids(t::PREDICATES)
        } else if is(t::OPERATOR.name()) {
            self.message_pids(t::OPERATOR)
        } else if is(t::DISTURBANCE.name()) {
            self.message_pids(t::DISTURBANCE)
        } else if is(t::EPISODE.name()) {
            self.message_pids(t::EPISODE)
        } else {
            Err(RtError::port(
                service,
                "look up its ports",
                "not a service of the wire contract",
            ))
        }
    }

    fn message_pids<T: Message>(&self, topic: Topic<T>) -> Result<PortPids, RtError> {
        Ok(PortPids::of(
            self.fixed_service::<T>(topic.name())?.dynamic_config(),
        ))
    }

    /// A reader of `topic`'s messages, keeping the latest (`State`) or a queue of them.
    pub fn reader<T: Message>(
        &self,
        topic: Topic<T>,
        kind: StreamKind,
    ) -> Result<Reader<T>, RtError> {
        let service = topic.name();
        let full = self.service_name(service);
        let pubsub = self.fixed_service::<T>(service)?;
        let subscriber = pubsub
            .subscriber_builder()
            .buffer_size(kind.buffer())
            .history_request(kind.history())
            .create()
            .map_err(|e| RtError::port(&full, "create a subscriber", e))?;
        let events = self.events(&full)?;
        let listener = listener(&events, &full)?;
        if kind == StreamKind::State {
            announce_connection(&events, &full)?;
        }
        Ok(Reader::new(full, subscriber, listener))
    }

    /// A writer of an image topic, sized for `max_bytes` a frame (larger frames are still
    /// accepted: the writer grows its memory).
    pub fn image_writer(
        &self,
        topic: Topic<Image>,
        max_bytes: usize,
    ) -> Result<ImageWriter, RtError> {
        let service = topic.name();
        let full = self.service_name(service);
        let pubsub = self.image_service(service)?;
        let publisher = pubsub
            .publisher_builder()
            .initial_max_slice_len(max_bytes.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| {
                publisher_refused(
                    service,
                    &full,
                    pubsub.dynamic_config().number_of_publishers(),
                    e,
                )
            })?;
        let notifier = notifier(&self.events(&full)?, &full)?;
        Ok(Writer::new(full, publisher, notifier, None))
    }

    /// A reader of an image topic that queues up to `depth` frames.
    pub fn image_reader(&self, topic: Topic<Image>, depth: usize) -> Result<ImageReader, RtError> {
        let service = topic.name();
        let full = self.service_name(service);
        let pubsub = self.image_service(service)?;
        let subscriber = pubsub
            .subscriber_builder()
            .buffer_size(depth.clamp(1, MAX_QUEUE))
            .create()
            .map_err(|e| RtError::port(&full, "create an image subscriber", e))?;
        let listener = listener(&self.events(&full)?, &full)?;
        Ok(Reader::new(full, subscriber, listener))
    }
}

fn open_action<T: Message>() -> String {
    // SAFETY: type_name() only returns the derive's constant string.
    format!("open as publish-subscribe of `{}`", unsafe {
        <T as ZeroCopySend>::type_name()
    })
}

type EventService = iceoryx2::service::port_factory::event::PortFactory<Ipc>;

fn notifier(events: &EventService, full: &str) -> Result<Notifier<Ipc>, RtError> {
    events
        .notifier_builder()
        .create()
        .map_err(|e| RtError::port(full, "create a notifier", e))
}

fn listener(events: &EventService, full: &str) -> Result<Listener<Ipc>, RtError> {
    events
        .listener_builder()
        .create()
        .map_err(|e| RtError::port(full, "create a listener", e))
}

fn announce_connection(events: &EventService, full: &str) -> Result<(), RtError> {
    notifier(events, full)?
        .notify_with_custom_event_id(EventId::new(event::SUBSCRIBER_CONNECTED))
        .map_err(|e| RtError::io(full, "notify", e))?;
    Ok(())
}

/// Drains a listener; true if any event had the id `wanted`.
fn drain_events(listener: &Listener<Ipc>, name: &str, wanted: usize) -> Result<bool, RtError> {
    let mut seen = false;
    listener
        .try_wait(|e| seen |= e.id == EventId::new(wanted))
        .map_err(|e| RtError::io(name, "wait on events", e))?;
    Ok(seen)
}

/// A payload as iceoryx2 receives it: its ports and samples have one set of methods for
/// fixed-size payloads and another for slices, so the one [`Reader`] reaches them through
/// this (implemented for every fixed-size payload and for `[u8]`, the images' pixels).
pub trait Slot: IceoryxSend + core::fmt::Debug + 'static {
    /// The next sample of `subscriber`, if any.
    fn receive<H: core::fmt::Debug + ZeroCopySend>(
        subscriber: &Subscriber<Ipc, Self, H>,
    ) -> Result<Option<Sample<Ipc, Self, H>>, ReceiveError>;
    /// The payload of `sample`.
    fn of<H: ZeroCopySend>(sample: &Sample<Ipc, Self, H>) -> &Self;
}

impl<T: ZeroCopySend + core::fmt::Debug + 'static> Slot for T {
    fn receive<H: core::fmt::Debug + ZeroCopySend>(
        subscriber: &Subscriber<Ipc, T, H>,
    ) -> Result<Option<Sample<Ipc, T, H>>, ReceiveError> {
        subscriber.receive()
    }
    fn of<H: ZeroCopySend>(sample: &Sample<Ipc, T, H>) -> &T {
        sample.payload()
    }
}

impl Slot for [u8] {
    fn receive<H: core::fmt::Debug + ZeroCopySend>(
        subscriber: &Subscriber<Ipc, [u8], H>,
    ) -> Result<Option<Sample<Ipc, [u8], H>>, ReceiveError> {
        subscriber.receive()
    }
    fn of<H: ZeroCopySend>(sample: &Sample<Ipc, [u8], H>) -> &[u8] {
        sample.payload()
    }
}

/// Publishes one topic's samples and wakes their readers: fixed-size messages
/// ([`Writer::publish`]) or camera images ([`ImageWriter`], written straight into the loaned
/// shared-memory sample). The writer stamps `seq` and `publish_ns` in the sample's header
/// just before the send.
pub struct Writer<C: Carried> {
    name: String,
    publisher: Publisher<Ipc, C::Payload, C::UserHeader>,
    notifier: Notifier<Ipc>,
    connect_listener: Option<Listener<Ipc>>,
    // A Cell so that publishing needs only `&self` while the writer's listener is attached
    // to a WaitSet.
    seq: Cell<u64>,
}

/// The writer of an image topic.
pub type ImageWriter = Writer<Image>;

impl<C: Carried> Writer<C> {
    fn new(
        name: String,
        publisher: Publisher<Ipc, C::Payload, C::UserHeader>,
        notifier: Notifier<Ipc>,
        connect_listener: Option<Listener<Ipc>>,
    ) -> Self {
        Self {
            name,
            publisher,
            notifier,
            connect_listener,
            seq: Cell::new(0),
        }
    }

    /// Sends a sample whose payload is written, stamping its header with `stamp` (which
    /// finds the header in the payload or the user header); returns the sequence number.
    fn send(
        &self,
        mut sample: SampleMut<Ipc, C::Payload, C::UserHeader>,
        stamp: impl FnOnce(&mut SampleMut<Ipc, C::Payload, C::UserHeader>) -> &mut Header,
    ) -> Result<u64, RtError> {
        let seq = self.seq.get();
        let header = stamp(&mut sample);
        header.seq = seq;
        header.publish_ns = monotonic_ns();
        self.deliver(sample)?;
        self.seq.set(seq + 1);
        Ok(seq)
    }

    /// Sends a written sample as it is and wakes the readers.
    fn deliver(&self, sample: SampleMut<Ipc, C::Payload, C::UserHeader>) -> Result<(), RtError> {
        sample
            .send()
            .map_err(|e| RtError::io(&self.name, "send", e))?;
        self.notifier
            .notify_with_custom_event_id(EventId::new(event::SAMPLE_SENT))
            .map_err(|e| RtError::io(&self.name, "notify", e))?;
        Ok(())
    }

    /// For state services: if a reader announced itself since the last call, hands it the
    /// last sample now (instead of at the next publish). Call it on every loop iteration, or
    /// attach [`Writer::connect_listener`] to the process's WaitSet and call it on wake-up.
    /// Returns whether a reader was served.
    pub fn serve_late_joiners(&self) -> Result<bool, RtError> {
        let Some(listener) = &self.connect_listener else {
            return Ok(false);
        };
        if !drain_events(listener, &self.name, event::SUBSCRIBER_CONNECTED)? {
            return Ok(false);
        }
        self.publisher
            .update_connections()
            .map_err(|e| RtError::io(&self.name, "update connections", e))?;
        Ok(true)
    }

    /// The listener that hears readers connect (state services only). It also wakes on
    /// this service's own sends, which [`Writer::serve_late_joiners`] drains.
    pub fn connect_listener(&self) -> Option<&Listener<Ipc>> {
        self.connect_listener.as_ref()
    }

    /// Full service name.
    pub fn service_name(&self) -> &str {
        &self.name
    }

    /// Sequence number the next sample will carry.
    pub fn next_seq(&self) -> u64 {
        self.seq.get()
    }
}

impl<T: Message> Writer<T> {
    /// Sends `msg`; returns the sequence number used.
    pub fn publish(&self, msg: &T) -> Result<u64, RtError> {
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| RtError::io(&self.name, "loan", e))?;
        sample.payload_mut().write(*msg);
        // SAFETY: the payload was fully written on the line above.
        let sample = unsafe { sample.assume_init() };
        self.send(sample, |s| s.payload_mut().header_mut())
    }

    /// Sends `msg` with its header as it is: the sequence number, publish stamp and trace
    /// of the writer that first published it (a bridge forwarding another prefix's
    /// samples, so that readers count the link's losses and latency end to end).
    pub fn forward(&self, msg: &T) -> Result<(), RtError> {
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| RtError::io(&self.name, "loan", e))?;
        sample.payload_mut().write(*msg);
        // SAFETY: the payload was fully written on the line above.
        self.deliver(unsafe { sample.assume_init() })
    }
}

impl Writer<Image> {
    /// Sends an image whose pixels are copied once, from `pixels` into shared memory (e.g.
    /// from a mapped GPU read-back buffer). `meta` gives size, encoding, stride and trace.
    /// Returns the sequence number used.
    pub fn publish_from_slice(&self, meta: &ImageHeader, pixels: &[u8]) -> Result<u64, RtError> {
        self.check(meta, pixels.len())?;
        let mut sample = self
            .publisher
            .loan_slice_uninit(pixels.len())
            .map_err(|e| RtError::io(&self.name, "loan", e))?;
        *sample.user_header_mut() = *meta;
        let sample = sample.write_from_slice(pixels);
        self.send(sample, |s| &mut s.user_header_mut().header)
    }

    /// [`Writer::publish_from_slice`] with the header as it is (see [`Writer::forward`]).
    pub fn forward_from_slice(&self, meta: &ImageHeader, pixels: &[u8]) -> Result<(), RtError> {
        self.check(meta, pixels.len())?;
        let mut sample = self
            .publisher
            .loan_slice_uninit(pixels.len())
            .map_err(|e| RtError::io(&self.name, "loan", e))?;
        *sample.user_header_mut() = *meta;
        self.deliver(sample.write_from_slice(pixels))
    }

    /// Sends an image whose byte `i` is `pixel(i)`, generated in place in shared memory.
    pub fn publish_from_fn(
        &self,
        meta: &ImageHeader,
        pixel: impl FnMut(usize) -> u8,
    ) -> Result<u64, RtError> {
        let len = meta.payload_len();
        self.check(meta, len)?;
        let mut sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(|e| RtError::io(&self.name, "loan", e))?;
        *sample.user_header_mut() = *meta;
        let sample = sample.write_from_fn(pixel);
        self.send(sample, |s| &mut s.user_header_mut().header)
    }

    fn check(&self, meta: &ImageHeader, len: usize) -> Result<(), RtError> {
        match meta.mismatch(len) {
            Some(reason) => Err(RtError::BadImage {
                service: self.name.clone(),
                reason,
            }),
            None => Ok(()),
        }
    }
}

/// A received sample, still in shared memory (no copy was made), checked against its own
/// description ([`Carried::mismatch`]).
pub struct Received<C: Carried> {
    sample: Sample<Ipc, C::Payload, C::UserHeader>,
}

/// A received camera image.
pub type ImageSample = Received<Image>;

impl<C: Carried> Received<C>
where
    C::Payload: Slot,
{
    /// The payload: a message, or an image's pixel bytes.
    pub fn payload(&self) -> &C::Payload {
        Slot::of(&self.sample)
    }

    /// The writer's header (sequence number, publish time, trace).
    pub fn wire_header(&self) -> &Header {
        C::header(self.payload(), self.sample.user_header())
    }
}

impl Received<Image> {
    /// Size, encoding, stride and trace.
    pub fn header(&self) -> &ImageHeader {
        self.sample.user_header()
    }

    /// The encoding (checked when the sample was received).
    pub fn encoding(&self) -> ImageEncoding {
        self.header().encoding().unwrap_or(ImageEncoding::Rgb8)
    }

    /// The pixel bytes, `height * row_stride_bytes` of them.
    pub fn pixels(&self) -> &[u8] {
        self.sample.payload()
    }
}

/// Receives one topic's samples (messages or images) and counts the ones it never saw;
/// attach it to a WaitSet to block until one arrives.
pub struct Reader<C: Carried> {
    name: String,
    subscriber: Subscriber<Ipc, C::Payload, C::UserHeader>,
    listener: Listener<Ipc>,
    gaps: SeqGaps,
}

/// The reader of an image topic.
pub type ImageReader = Reader<Image>;

/// Messages a reader never saw, counted from the writer's `Header::seq`. Cells, so that
/// receiving needs only `&self` while the reader is attached to a WaitSet.
#[derive(Debug, Default)]
struct SeqGaps {
    last: Cell<Option<u64>>,
    gaps: Cell<u64>,
}

impl SeqGaps {
    fn note(&self, seq: u64) {
        if let Some(prev) = self.last.get() {
            // A smaller seq is a restarted publisher, not a loss.
            // Saturating: a writer's sequence numbers are wire input like the rest.
            if let Some(next) = prev.checked_add(1)
                && seq > next
            {
                self.gaps.set(self.gaps.get().saturating_add(seq - next));
            }
        }
        self.last.set(Some(seq));
    }

    fn count(&self) -> u64 {
        self.gaps.get()
    }
}

impl<C: Carried> Reader<C>
where
    C::Payload: Slot,
{
    fn new(
        name: String,
        subscriber: Subscriber<Ipc, C::Payload, C::UserHeader>,
        listener: Listener<Ipc>,
    ) -> Self {
        Self {
            name,
            subscriber,
            listener,
            gaps: SeqGaps::default(),
        }
    }

    /// The next queued sample, if any, after checking that it matches its own description
    /// (an image: a known encoding, a row stride that holds a row, the payload as long as
    /// its header says). A mismatch is an [`RtError::BadImage`] and the sample is dropped:
    /// the caller may count it and go on receiving. Never blocks; leaves the wake-ups to
    /// [`Reader::clear_events`].
    pub fn receive(&self) -> Result<Option<Received<C>>, RtError> {
        let Some(sample) =
            Slot::receive(&self.subscriber).map_err(|e| RtError::io(&self.name, "receive", e))?
        else {
            return Ok(None);
        };
        let payload = Slot::of(&sample);
        // Counted before the checks: a refused sample was not lost.
        self.gaps.note(C::header(payload, sample.user_header()).seq);
        match C::mismatch(payload, sample.user_header()) {
            Some(reason) => Err(RtError::BadImage {
                service: self.name.clone(),
                reason,
            }),
            None => Ok(Some(Received { sample })),
        }
    }

    /// Clears pending wake-ups; call before draining with [`Reader::receive`].
    pub fn clear_events(&self) -> Result<(), RtError> {
        drain_events(&self.listener, &self.name, event::SAMPLE_SENT).map(|_| ())
    }

    /// Whether a sample is waiting (for polling; does not consume it or its event).
    pub fn has_samples(&self) -> Result<bool, RtError> {
        self.subscriber
            .has_samples()
            .map_err(|e| RtError::io(&self.name, "check for samples", e))
    }

    /// Samples never received according to the writer's `Header::seq`: sent while the
    /// reader's queue was full, or before it connected mid-stream (expected for state
    /// services, where a newer value replaces an unread one).
    pub fn seq_gaps(&self) -> u64 {
        self.gaps.count()
    }

    /// The listener to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// Full service name.
    pub fn service_name(&self) -> &str {
        &self.name
    }
}

impl<T: Message> Reader<T> {
    /// Clears the wake-ups and calls `f` with every message received since the last call,
    /// oldest first; returns how many there were. Never blocks.
    pub fn drain(&self, mut f: impl FnMut(&T)) -> Result<usize, RtError> {
        self.clear_events()?;
        let mut n = 0;
        while let Some(sample) = self.receive()? {
            f(sample.payload());
            n += 1;
        }
        Ok(n)
    }

    /// The newest message received since the last call, if any. Never blocks.
    pub fn latest(&self) -> Result<Option<T>, RtError> {
        let mut last = None;
        self.drain(|m| last = Some(*m))?;
        Ok(last)
    }
}

impl<C: Carried> FileDescriptorBased for Reader<C> {
    fn file_descriptor(&self) -> &FileDescriptor {
        self.listener.file_descriptor()
    }
}

impl<C: Carried> SynchronousMultiplexing for Reader<C> {}

impl<C: Carried> core::fmt::Debug for Reader<C> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "Reader({})", self.name)
    }
}

#[cfg(test)]
mod tests {
    use super::SeqGaps;

    #[test]
    fn sequence_gaps_count_what_was_skipped_not_restarts_and_never_overflow() {
        let g = SeqGaps::default();
        for seq in [0, 1, 2, 5, 6] {
            g.note(seq);
        }
        assert_eq!(g.count(), 2, "3 and 4 were skipped");
        g.note(0); // a restarted writer counts from 0 again: nothing lost
        g.note(1);
        assert_eq!(g.count(), 2);
        g.note(u64::MAX); // a hostile writer's absurd seq saturates
        g.note(u64::MAX);
        g.note(2);
        g.note(u64::MAX);
        assert_eq!(g.count(), u64::MAX);
    }

    #[test]
    fn port_pids_name_the_process_behind_each_port() {
        use shm_types::topic;
        let prefix = format!("dpdl-test-pids-{}", std::process::id());
        let p = super::Pipeline::new(&prefix, "t").unwrap();
        let me = std::process::id() as i32;
        assert_eq!(
            p.port_pids(topic::OPERATOR.name()).unwrap(),
            super::PortPids::default()
        );
        let _w = p.writer(topic::OPERATOR).unwrap();
        let _r = p.image_reader(topic::CAMERA_RGB, 2).unwrap();
        assert_eq!(
            p.port_pids(topic::OPERATOR.name()).unwrap().publishers,
            vec![me]
        );
        assert_eq!(
            p.port_pids(topic::CAMERA_RGB.name()).unwrap().subscribers,
            vec![me]
        );
        assert!(p.port_pids("camera/rgbx").is_err());
    }

    #[test]
    fn a_forwarded_sample_keeps_the_header_it_was_first_published_with() {
        use shm_types::{ImageEncoding, ImageHeader, JointState, topic};
        let prefix = format!("dpdl-test-forward-{}", std::process::id());
        let p = super::Pipeline::new(&prefix, "t").unwrap();
        let joints = p.writer(topic::JOINT_STATE).unwrap();
        let reader = p
            .reader(topic::JOINT_STATE, super::StreamKind::Queue(8))
            .unwrap();
        let images = p.image_writer(topic::CAMERA_RGB, 12).unwrap();
        let image_reader = p.image_reader(topic::CAMERA_RGB, 8).unwrap();
        // As another prefix's writer stamped it: seq 41, published at 1234 ns, tick 7.
        let mut js = JointState::default();
        js.header.seq = 41;
        js.header.publish_ns = 1234;
        js.header.trace.sim_tick = 7;
        joints.forward(&js).unwrap();
        let mut meta = ImageHeader::packed(2, 2, ImageEncoding::Rgb8);
        meta.header = js.header;
        images.forward_from_slice(&meta, &[9; 12]).unwrap();
        assert_eq!(*reader.receive().unwrap().unwrap().wire_header(), js.header);
        let image = image_reader.receive().unwrap().unwrap();
        assert_eq!(
            (*image.wire_header(), image.pixels()),
            (js.header, &[9u8; 12][..])
        );
        // The writer's own numbering is untouched: its next publish is seq 0.
        joints.publish(&JointState::default()).unwrap();
        assert_eq!(reader.receive().unwrap().unwrap().wire_header().seq, 0);
        // An image unlike its header is refused when forwarded too.
        assert!(images.forward_from_slice(&meta, &[0; 11]).is_err());
    }

    #[test]
    fn messages_and_images_are_received_the_same_way_gaps_counted_bad_images_refused() {
        use shm_types::{ImageEncoding, ImageHeader, JointState, topic};
        let prefix = format!("dpdl-test-family-{}", std::process::id());
        let p = super::Pipeline::new(&prefix, "t").unwrap();
        let joints = p.writer(topic::JOINT_STATE).unwrap();
        let joint_reader = p
            .reader(topic::JOINT_STATE, super::StreamKind::Queue(8))
            .unwrap();
        let images = p.image_writer(topic::CAMERA_RGB, 12).unwrap();
        let image_reader = p.image_reader(topic::CAMERA_RGB, 8).unwrap();
        let meta = ImageHeader::packed(2, 2, ImageEncoding::Rgb8);
        for k in 0..4u8 {
            joints.publish(&JointState::default()).unwrap();
            images.publish_from_slice(&meta, &[k; 12]).unwrap();
        }
        // The one receive: a checked sample with the writer's header, for both kinds.
        let first = joint_reader.receive().unwrap().expect("a joint state");
        assert_eq!(first.wire_header().seq, 0);
        let image = image_reader.receive().unwrap().expect("an image");
        assert_eq!(
            (image.wire_header().seq, image.pixels()),
            (0, &[0u8; 12][..])
        );
        // Skipping two of each counts two gaps for both.
        for _ in 0..2 {
            let _ = joint_reader.subscriber.receive().unwrap();
            let _ = image_reader.subscriber.receive().unwrap();
        }
        assert_eq!(
            joint_reader.receive().unwrap().unwrap().wire_header().seq,
            3
        );
        assert_eq!(
            image_reader.receive().unwrap().unwrap().wire_header().seq,
            3
        );
        assert_eq!((joint_reader.seq_gaps(), image_reader.seq_gaps()), (2, 2));
        // An image unlike its header is refused by the writer, nothing sent.
        let refused = images.publish_from_slice(&meta, &[0; 11]).unwrap_err();
        assert!(
            refused.to_string().contains("11 bytes, header says 12"),
            "{refused}"
        );
        assert!(image_reader.receive().unwrap().is_none());
    }
}
