"""The DPDL-RT wire contract (shm-types) for Python nodes on the iceoryx2 package.

Every class mirrors a `#[repr(C)]` type of `shm-types/src/lib.rs` field by field, and its
`type_name()` is the Rust type's iceoryx2 type name: iceoryx2 compares that name, the size
and the alignment when a port opens a service, so a layout that drifts from the Rust one is
refused instead of read as garbage. `shm-types/README.md` tables every offset.

`Ports` opens services with exactly the settings `crates/rt/src/ports.rs` uses (iceoryx2
refuses an opener that asks for more than the service was created with) and speaks the
event protocol beside every service: SAMPLE_SENT after each send, SUBSCRIBER_CONNECTED
from a reader that joins a state service, which the writer answers with its last sample.
"""

import ctypes
import time

import iceoryx2 as iox2

# Sizes of the contract (shm_types constants).
JOINTS = 9
MAX_OBJECTS = 4
MAX_PREDICATES = 128
NO_OBJECT = 0xFFFFFFFF

# Services (shm_types::service).
CAMERA_RGB = "camera/rgb"
CAMERA_SEG = "camera/seg"
JOINT_STATE = "robot/joint_state"
WORLD_TRUTH = "world/truth"
PREDICATES = "perception/predicates"
DISTURBANCE = "sim/disturbance"
EPISODE = "sim/episode"

# Event ids (shm_types::event).
SAMPLE_SENT = 1
SUBSCRIBER_CONNECTED = 2
MAX_EVENT_ID = 7

# Service limits every participant uses (crates/rt/src/ports.rs).
MAX_QUEUE = 16
MAX_PUBLISHERS = 4
# Services one role writes admit one publisher (shm_types::service::sole_writer); opening
# one with a larger limit is refused by iceoryx2, so ask for what the pipeline created.
SOLE_WRITER_MAX_PUBLISHERS = 1
MAX_SUBSCRIBERS = 16
MAX_NODES = 32
MAX_BORROWED = 4
MAX_EVENT_PORTS = 32
SERVICE_HISTORY = 1

# ImageEncoding::Rgb8, ImageEncoding::SegU8
RGB8 = 1
SEG_U8 = 3


def sole_writer(service):
    """Whether one role writes `service` by the contract (shm_types::service::sole_writer)."""
    return service not in (DISTURBANCE, EPISODE)


def monotonic_ns():
    """CLOCK_MONOTONIC, the one clock of every process on the host."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


class Trace(ctypes.Structure):
    _fields_ = [
        ("frame_seq", ctypes.c_uint64),
        ("frame_capture_ns", ctypes.c_uint64),
        ("disturbance_id", ctypes.c_uint64),
        ("disturbance_applied_ns", ctypes.c_uint64),
        ("sim_tick", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name():
        return "dpdl::v1::Trace"


class Header(ctypes.Structure):
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("publish_ns", ctypes.c_uint64),
        ("sim_time_ns", ctypes.c_uint64),
        ("trace", Trace),
    ]

    @staticmethod
    def type_name():
        return "dpdl::v1::Header"


class Pose(ctypes.Structure):
    _fields_ = [
        ("position_m", ctypes.c_double * 3),
        ("orientation_xyzw", ctypes.c_double * 4),
    ]

    @staticmethod
    def type_name():
        return "dpdl::v1::Pose"


class ImageHeader(ctypes.Structure):
    _fields_ = [
        ("header", Header),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("encoding", ctypes.c_uint32),
        ("row_stride_bytes", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name():
        return "dpdl::v1::ImageHeader"


class JointState(ctypes.Structure):
    _fields_ = [
        ("header", Header),
        ("position", ctypes.c_double * JOINTS),
        ("velocity", ctypes.c_double * JOINTS),
        ("effort", ctypes.c_double * JOINTS),
    ]

    @staticmethod
    def type_name():
        return "dpdl::v1::JointState"


class WorldTruth(ctypes.Structure):
    _fields_ = [
        ("header", Header),
        ("object_pose", Pose * MAX_OBJECTS),
        ("handle_pose", Pose),
        ("tcp_pose", Pose),
        ("drawer_opening_m", ctypes.c_double),
        ("gripper_opening_m", ctypes.c_double),
        ("object_count", ctypes.c_uint32),
        ("attached_object", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name():
        return "dpdl::v1::WorldTruth"


class PredicateState(ctypes.Structure):
    _fields_ = [
        ("header", Header),
        ("domain_hash", ctypes.c_uint64),
        ("truth", ctypes.c_uint64 * (MAX_PREDICATES // 64)),
        ("probability", ctypes.c_float * MAX_PREDICATES),
        ("count", ctypes.c_uint32),
        ("compute_us", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name():
        return "dpdl::v1::PredicateState"


# The Rust sizes (shm-types/README.md); a mismatch here would be refused by iceoryx2 anyway,
# this says which type is wrong.
for _t, _size in [
    (Trace, 40),
    (Header, 64),
    (Pose, 56),
    (ImageHeader, 80),
    (JointState, 280),
    (WorldTruth, 424),
    (PredicateState, 608),
]:
    assert ctypes.sizeof(_t) == _size, f"{_t.type_name()}: {ctypes.sizeof(_t)} bytes, Rust has {_size}"


class Ports:
    """The iceoryx2 node `<prefix>/<role>` and its ports under the pipeline prefix."""

    def __init__(self, prefix, role):
        iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
        self.prefix = prefix.rstrip("/")
        # SIGINT/SIGTERM end the WaitSet's wait with a termination request.
        self.node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(f"{self.prefix}/{role}"))
            .signal_handling_mode(iox2.SignalHandlingMode.HandleTerminationRequests)
            .create(iox2.ServiceType.Ipc)
        )

    def _name(self, service):
        return iox2.ServiceName.new(f"{self.prefix}/{service}")

    def _pubsub(self, service, payload, user_header=None, history=SERVICE_HISTORY):
        max_publishers = MAX_PUBLISHERS if not sole_writer(service) else SOLE_WRITER_MAX_PUBLISHERS
        builder = self.node.service_builder(self._name(service)).publish_subscribe(payload)
        if user_header is not None:
            builder = builder.user_header(user_header)
        return (
            builder.history_size(history)
            .subscriber_max_buffer_size(MAX_QUEUE)
            .subscriber_max_borrowed_samples(MAX_BORROWED)
            .max_publishers(max_publishers)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
        )

    def _events(self, service):
        return (
            self.node.service_builder(self._name(service))
            .event()
            .max_notifiers(MAX_EVENT_PORTS)
            .max_listeners(MAX_EVENT_PORTS)
            .max_nodes(MAX_NODES)
            .event_id_max_value(MAX_EVENT_ID)
            .open_or_create()
        )

    def image_reader(self, service, depth):
        """A queue of camera images (`[u8]` slices with an `ImageHeader`)."""
        pubsub = self._pubsub(
            service, iox2.Slice[ctypes.c_uint8], user_header=ImageHeader, history=0
        )
        subscriber = pubsub.subscriber_builder().buffer_size(depth).create()
        return Reader(service, subscriber, self._events(service).listener_builder().create())

    def queue_reader(self, service, payload, depth=MAX_QUEUE):
        """A reader that keeps every message, up to `depth` unread."""
        pubsub = self._pubsub(service, payload)
        subscriber = pubsub.subscriber_builder().buffer_size(depth).history_request(0).create()
        return Reader(service, subscriber, self._events(service).listener_builder().create())

    def state_writer(self, service, payload):
        """A writer of a state service: late joiners get its last sample at once."""
        pubsub = self._pubsub(service, payload)
        publisher = pubsub.publisher_builder().max_loaned_samples(2).create()
        events = self._events(service)
        return StateWriter(
            service,
            publisher,
            events.notifier_builder().create(),
            events.listener_builder().create(),
        )

    def waitset(self):
        return (
            iox2.WaitSetBuilder.new()
            .signal_handling_mode(iox2.SignalHandlingMode.HandleTerminationRequests)
            .create(iox2.ServiceType.Ipc)
        )


class Reader:
    """A subscriber and the listener that wakes on its service's SAMPLE_SENT."""

    def __init__(self, service, subscriber, listener):
        self.service = service
        self.subscriber = subscriber
        self.listener = listener

    def receive(self):
        """Yields every sample received since the last call, oldest first (never blocks).

        A sample stays borrowed from shared memory while it is referenced, and a reader may
        borrow only MAX_BORROWED at once: drop each before taking many more.
        """
        self.listener.try_wait()
        while True:
            sample = self.subscriber.receive()
            if sample is None:
                return
            yield sample


class StateWriter:
    """Publishes fixed-size messages, notifies SAMPLE_SENT, answers late joiners."""

    def __init__(self, service, publisher, notifier, connect_listener):
        self.service = service
        self.publisher = publisher
        self.notifier = notifier
        self.connect_listener = connect_listener
        self.seq = 0

    def publish(self, msg):
        msg.header.seq = self.seq
        msg.header.publish_ns = monotonic_ns()
        self.publisher.loan_uninit().write_payload(msg).send()
        self.notifier.notify_with_custom_event_id(iox2.EventId.new(SAMPLE_SENT))
        self.seq += 1

    def serve_late_joiners(self):
        """Hands the last sample to readers that announced themselves since the last call."""
        ids = [e.id.as_value for e in self.connect_listener.try_wait()]
        if SUBSCRIBER_CONNECTED in ids:
            self.publisher.update_connections()
