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
MAX_OPERATOR_ARGS = 4
NO_OBJECT = 0xFFFFFFFF
NO_OPERATOR = 0xFFFFFFFF
NO_FRAME = 0xFFFFFFFFFFFFFFFF

# OperatorStatus (shm_types).
IDLE, RUNNING, GOAL_REACHED, NO_PLAN = 0, 1, 2, 3
# DisturbanceKind (shm_types).
TELEPORT, SET_DRAWER, DROP_HELD = 1, 2, 3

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

    def __init__(self, *args, **kwargs):
        # Trace::EMPTY, as Rust's Default: derived from no frame yet.
        super().__init__(*args, **kwargs)
        if not args and "frame_seq" not in kwargs:
            self.frame_seq = NO_FRAME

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

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        if not args and "trace" not in kwargs:
            self.trace.frame_seq = NO_FRAME

    @staticmethod
    def type_name():
        return "dpdl::v1::Header"


class Message(ctypes.Structure):
    """A wire message: starts with a `Header`. Built empty, its trace derives from no frame
    (`Trace::EMPTY`, as Rust's `Default`): ctypes zeroes nested structures without calling
    their `__init__`, so the message sets it."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        if not args and "header" not in kwargs:
            self.header.trace.frame_seq = NO_FRAME


class Pose(ctypes.Structure):
    _fields_ = [
        ("position_m", ctypes.c_double * 3),
        ("orientation_xyzw", ctypes.c_double * 4),
    ]

    def __init__(self, *args, **kwargs):
        # Rust's Default: the identity orientation.
        super().__init__(*args, **kwargs)
        if not args and "orientation_xyzw" not in kwargs:
            self.orientation_xyzw[3] = 1.0

    @staticmethod
    def type_name():
        return "dpdl::v1::Pose"


class ImageHeader(Message):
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


class JointState(Message):
    _fields_ = [
        ("header", Header),
        ("position", ctypes.c_double * JOINTS),
        ("velocity", ctypes.c_double * JOINTS),
        ("effort", ctypes.c_double * JOINTS),
    ]

    @staticmethod
    def type_name():
        return "dpdl::v1::JointState"


class WorldTruth(Message):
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


class PredicateState(Message):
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


class OperatorCommand(Message):
    _fields_ = [
        ("header", Header),
        ("domain_hash", ctypes.c_uint64),
        ("plan_epoch", ctypes.c_uint64),
        ("operator_index", ctypes.c_uint32),
        ("status", ctypes.c_uint32),
        ("args", ctypes.c_uint32 * MAX_OPERATOR_ARGS),
        ("arg_count", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name():
        return "dpdl::v1::OperatorCommand"


class Disturbance(Message):
    _fields_ = [
        ("header", Header),
        ("id", ctypes.c_uint64),
        ("kind", ctypes.c_uint32),
        ("object", ctypes.c_uint32),
        ("pose", Pose),
        ("drawer_opening_m", ctypes.c_double),
    ]

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        if not args and "pose" not in kwargs:
            self.pose.orientation_xyzw[3] = 1.0  # nested: ctypes skips Pose.__init__

    @staticmethod
    def type_name():
        return "dpdl::v1::Disturbance"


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
    (OperatorCommand, 112),
    (Disturbance, 144),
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


# --- Codecs: the same layer as crates/codec and dpdl_disturb::wire ------------------------


def predicate_state(table_hash, probs, compute_us, frame):
    """The `PredicateState` answering the camera frame `frame` (an `ImageHeader`): one
    probability per ground fact of the table `table_hash` (at most MAX_PREDICATES, the rest
    cut), each bit set where p >= 0.5, the frame's sim time and trace, and its sequence
    number as `trace.frame_seq` (dpdl_codec::predicate_state)."""
    msg = PredicateState()
    probs = list(probs)[:MAX_PREDICATES]
    msg.domain_hash = table_hash
    msg.count = len(probs)
    msg.compute_us = min(int(compute_us), 0xFFFFFFFF)
    for i, p in enumerate(probs):
        msg.probability[i] = p
        if p >= 0.5:
            msg.truth[i // 64] |= 1 << (i % 64)
    msg.header.sim_time_ns = frame.header.sim_time_ns
    msg.header.trace = frame.header.trace  # ctypes copies the structure
    msg.header.trace.frame_seq = frame.header.seq
    return msg


class Refused(ValueError):
    """A received message that must be refused, and why (any process may write one)."""


class OperatorTable:
    """A ground task's operators as `OperatorCommand`s number them (dpdl_codec::OperatorTable),
    from the JSON of `dpdl-arbiter facts --task TASK`."""

    def __init__(self, table):
        self.hash = table["table_hash"]
        self.ops = table["operators"]

    def encode(self, status, index=None, epoch=0, header=None):
        """The command for `status` (RUNNING with the operator `index`) decided at plan
        `epoch` on the predicates whose header is `header`."""
        cmd = OperatorCommand()
        if header is not None:
            cmd.header = header
        cmd.domain_hash = self.hash
        cmd.plan_epoch = epoch
        cmd.status = status
        cmd.operator_index = NO_OPERATOR if index is None else index
        for i in range(MAX_OPERATOR_ARGS):
            cmd.args[i] = NO_OBJECT
        if index is not None:
            args = self.ops[index]["arg_objects"][:MAX_OPERATOR_ARGS]
            for i, a in enumerate(args):
                cmd.args[i] = a
            cmd.arg_count = len(args)
        return cmd

    def decode(self, cmd):
        """`(status, operator or None, index or None)` of a received command, where an
        operator is the JSON's `{"name", "args", "arg_objects"}`; raises `Refused` as
        `OperatorCommand::checked` refuses (another table, an unknown status, too many
        arguments, an index outside the table)."""
        if cmd.domain_hash != self.hash:
            raise Refused(f"decided on another operator table (hash {cmd.domain_hash:#018x})")
        if cmd.status not in (IDLE, RUNNING, GOAL_REACHED, NO_PLAN):
            raise Refused(f"unknown status {cmd.status}")
        if cmd.arg_count > MAX_OPERATOR_ARGS:
            raise Refused(f"{cmd.arg_count} arguments, at most {MAX_OPERATOR_ARGS}")
        if cmd.status != RUNNING:
            return cmd.status, None, None
        if cmd.operator_index >= len(self.ops):
            raise Refused(f"operator {cmd.operator_index} of a table of {len(self.ops)}")
        return cmd.status, self.ops[cmd.operator_index], cmd.operator_index


def encode_disturbance(id, teleport=None, set_drawer_m=None, drop=False):
    """The `Disturbance` numbered `id` that asks for one of: `teleport=(object index,
    (x, y, z) m, (x, y, z, w) quaternion)`, `set_drawer_m=opening`, `drop=True`
    (dpdl_disturb::wire::encode)."""
    d = Disturbance()
    d.id = id
    d.object = NO_OBJECT
    if teleport is not None:
        obj, position, orientation = teleport
        d.kind, d.object = TELEPORT, obj
        d.pose.position_m[:] = list(position)
        d.pose.orientation_xyzw[:] = list(orientation)
    elif set_drawer_m is not None:
        d.kind, d.drawer_opening_m = SET_DRAWER, set_drawer_m
    elif drop:
        d.kind = DROP_HELD
    else:
        raise ValueError("a disturbance is a teleport, a drawer opening or a drop")
    return d


def decode_disturbance(d):
    """What a received `Disturbance` asks for: `("teleport", object, position, orientation)`,
    `("set-drawer", opening_m)` or `("drop",)`; raises `Refused` for an unknown kind or a
    teleport whose orientation is no unit quaternion (dpdl_disturb::wire::decode)."""
    if d.kind == TELEPORT:
        q = list(d.pose.orientation_xyzw)
        norm = sum(c * c for c in q) ** 0.5
        if not all(c == c and abs(c) != float("inf") for c in q) or abs(norm - 1.0) >= 0.1:
            raise Refused(f"disturbance {d.id}: orientation {q} is not a unit quaternion")
        return ("teleport", d.object, tuple(d.pose.position_m), tuple(c / norm for c in q))
    if d.kind == SET_DRAWER:
        return ("set-drawer", d.drawer_opening_m)
    if d.kind == DROP_HELD:
        return ("drop",)
    raise Refused(f"disturbance {d.id}: unknown kind {d.kind}")
