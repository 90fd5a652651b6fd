//! The DPDL-RT wire contract.
//!
//! Every payload that crosses a process boundary is defined here, as a `#[repr(C)]`,
//! heap-free, pointer-free type that iceoryx2 can place in shared memory
//! ([`ZeroCopySend`]). The explicit `type_name` of each type is what iceoryx2 compares when
//! a port opens a service: a reader with another layout or name gets `IncompatibleTypes`
//! instead of garbage. Field offsets are pinned by tests and tabled in `README.md`, so a C
//! or Python node can read the same bytes.
//!
//! Conventions, for every type:
//! - times are CLOCK_MONOTONIC nanoseconds (`_ns`), one clock for all processes of a host;
//! - lengths are metres (`_m`), angles radians (`_rad`), poses are in the world frame
//!   (z up, origin at the robot base's nominal position on the floor) unless a field says
//!   otherwise; quaternions are `[x, y, z, w]`;
//! - "none" is spelled out by a named constant ([`NO_OBJECT`], [`NO_OPERATOR`], ...), never by
//!   an invalid discriminant: enums travel as `u32` with a typed accessor, so a foreign
//!   writer cannot put an undefined value into a Rust enum.
//!
//! This crate depends on iceoryx2 alone.

use iceoryx2::prelude::{IceoryxSend, ZeroCopySend};

/// Version of this contract. Bumped on any layout change; part of every type name.
pub const CONTRACT_VERSION: u32 = 1;

/// Arm joints of the Franka Panda.
pub const ARM_JOINTS: usize = 7;
/// Finger joints of the Panda hand (each 0..0.04 m).
pub const FINGER_JOINTS: usize = 2;
/// All joints on the wire: indices 0..7 are the arm (rad), 7..9 the fingers (m).
pub const JOINTS: usize = ARM_JOINTS + FINGER_JOINTS;
/// Object slots in [`WorldTruth`].
pub const MAX_OBJECTS: usize = 4;
/// Ground predicates a [`PredicateState`] can carry (the kitchen domain uses 42).
pub const MAX_PREDICATES: usize = 128;
/// Arguments an [`OperatorCommand`] can carry.
pub const MAX_OPERATOR_ARGS: usize = 4;
/// Bytes of a task name in [`EpisodeControl`] (UTF-8, NUL padded).
pub const TASK_NAME_LEN: usize = 64;

/// "No object" in object index fields.
pub const NO_OBJECT: u32 = u32::MAX;
/// "No operator" in [`OperatorCommand::operator_index`].
pub const NO_OPERATOR: u32 = u32::MAX;
/// "No camera frame yet" in [`Trace::frame_seq`].
pub const NO_FRAME: u64 = u64::MAX;
/// "No disturbance yet" in [`Trace::disturbance_id`]; real ids start at 1.
pub const NO_DISTURBANCE: u64 = 0;

/// Event ids on the event service that accompanies every publish-subscribe service.
pub mod event {
    /// A publisher sent a sample: readers drain their subscriber.
    pub const SAMPLE_SENT: usize = 1;
    /// A subscriber connected: state publishers deliver their last sample to it at once.
    pub const SUBSCRIBER_CONNECTED: usize = 2;
    /// Largest event id in use; event services are created with this maximum.
    pub const MAX_EVENT_ID: usize = 7;
}

/// Where a message comes from in the causal chain camera frame -> predicates -> operator ->
/// joint command, and which disturbance it has seen. Copied forward by every stage, so any
/// tool can compute per-stage latency and disturbance-to-reaction time from one clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("dpdl::v1::Trace")]
#[repr(C)]
pub struct Trace {
    /// Sequence number of the camera frame this message derives from ([`NO_FRAME`] if none).
    pub frame_seq: u64,
    /// CLOCK_MONOTONIC ns at which the sim captured (rendered the world state of) that frame.
    pub frame_capture_ns: u64,
    /// Id of the latest disturbance applied by the sim that this message has seen
    /// ([`NO_DISTURBANCE`] if none).
    pub disturbance_id: u64,
    /// CLOCK_MONOTONIC ns at which the sim applied that disturbance (0 if none).
    pub disturbance_applied_ns: u64,
    /// Sim control tick this message derives from or, for a joint command, answers
    /// (lockstep mode matches answers by this number, never by timing).
    pub sim_tick: u64,
}

impl Trace {
    /// A trace that derives from nothing yet.
    pub const EMPTY: Trace = Trace {
        frame_seq: NO_FRAME,
        frame_capture_ns: 0,
        disturbance_id: NO_DISTURBANCE,
        disturbance_applied_ns: 0,
        sim_tick: 0,
    };
}

impl Default for Trace {
    fn default() -> Self {
        Self::EMPTY
    }
}

/// Common header at the start of every message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("dpdl::v1::Header")]
#[repr(C)]
pub struct Header {
    /// Per-publisher sequence number, starting at 0, +1 per message (gaps = lost messages).
    pub seq: u64,
    /// CLOCK_MONOTONIC ns, taken just before the message was sent.
    pub publish_ns: u64,
    /// Simulated time of the world state this message describes or answers, ns since the
    /// episode's reset (0 outside an episode).
    pub sim_time_ns: u64,
    /// Causal trace (see [`Trace`]).
    pub trace: Trace,
}

/// A rigid pose in the world frame.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dpdl::v1::Pose")]
#[repr(C)]
pub struct Pose {
    /// Position, m, world frame.
    pub position_m: [f64; 3],
    /// Orientation as a unit quaternion `[x, y, z, w]`, world frame.
    pub orientation_xyzw: [f64; 4],
}

impl Pose {
    /// The identity pose (origin, no rotation).
    pub const IDENTITY: Pose = Pose {
        position_m: [0.0; 3],
        orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
    };
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// Pixel encodings of camera slices ([`ImageHeader::encoding`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ImageEncoding {
    /// 3 bytes a pixel: red, green, blue.
    Rgb8 = 1,
    /// One little-endian `f32` a pixel: depth along the optical axis, m (0 = no hit).
    DepthF32M = 2,
    /// One byte a pixel: segmentation id (0 = background).
    SegU8 = 3,
    /// One little-endian `u16` a pixel: segmentation id (0 = background).
    SegU16 = 4,
}

impl ImageEncoding {
    /// Bytes one pixel takes.
    pub const fn bytes_per_pixel(self) -> usize {
        match self {
            ImageEncoding::Rgb8 => 3,
            ImageEncoding::DepthF32M => 4,
            ImageEncoding::SegU8 => 1,
            ImageEncoding::SegU16 => 2,
        }
    }

    /// The encoding a wire value names, or `None` for an unknown value.
    pub const fn from_wire(value: u32) -> Option<Self> {
        match value {
            1 => Some(ImageEncoding::Rgb8),
            2 => Some(ImageEncoding::DepthF32M),
            3 => Some(ImageEncoding::SegU8),
            4 => Some(ImageEncoding::SegU16),
            _ => None,
        }
    }
}

/// User header of camera image slices (`[u8]` payloads): the payload holds
/// `height * row_stride_bytes` bytes, rows top to bottom.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("dpdl::v1::ImageHeader")]
#[repr(C)]
pub struct ImageHeader {
    /// Common header; `seq` is the camera frame sequence number.
    pub header: Header,
    /// Pixels a row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Pixel encoding, an [`ImageEncoding`] as `u32`.
    pub encoding: u32,
    /// Bytes from the start of one row to the next (>= width * bytes per pixel).
    pub row_stride_bytes: u32,
}

impl ImageHeader {
    /// A tightly packed image header.
    pub fn packed(width: u32, height: u32, encoding: ImageEncoding) -> Self {
        Self {
            header: Header::default(),
            width,
            height,
            encoding: encoding as u32,
            row_stride_bytes: width * encoding.bytes_per_pixel() as u32,
        }
    }

    /// Payload bytes this header describes.
    pub fn payload_len(&self) -> usize {
        self.height as usize * self.row_stride_bytes as usize
    }

    /// The encoding, or `None` if the writer put an unknown value there.
    pub fn encoding(&self) -> Option<ImageEncoding> {
        ImageEncoding::from_wire(self.encoding)
    }

    /// Why `len` payload bytes under this header are not an image, if they are not: an
    /// unknown encoding, a row stride that does not hold a row, or another length than the
    /// header describes. Writers refuse such an image and readers drop it.
    pub fn mismatch(&self, len: usize) -> Option<String> {
        let Some(encoding) = self.encoding() else {
            return Some(format!("unknown encoding {}", self.encoding));
        };
        let row = self.width as usize * encoding.bytes_per_pixel();
        if (self.row_stride_bytes as usize) < row {
            return Some(format!(
                "row stride {} bytes is less than {} px x {} bytes",
                self.row_stride_bytes,
                self.width,
                encoding.bytes_per_pixel()
            ));
        }
        (len != self.payload_len())
            .then(|| format!("{len} bytes, header says {}", self.payload_len()))
    }
}

impl Default for ImageHeader {
    fn default() -> Self {
        Self::packed(0, 0, ImageEncoding::Rgb8)
    }
}

/// Measured joint state of the Panda, published by the sim at the joint-state rate.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("dpdl::v1::JointState")]
#[repr(C)]
pub struct JointState {
    /// Common header.
    pub header: Header,
    /// Positions: arm joints 0..7 in rad, fingers 7..9 in m (each finger 0..0.04).
    pub position: [f64; JOINTS],
    /// Velocities: arm in rad/s, fingers in m/s.
    pub velocity: [f64; JOINTS],
    /// Efforts: arm in N·m, fingers in N.
    pub effort: [f64; JOINTS],
}

/// Joint target for the sim, published by motion at the control rate.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("dpdl::v1::JointCommand")]
#[repr(C)]
pub struct JointCommand {
    /// Common header; `trace` is that of the operator decision this command follows.
    pub header: Header,
    /// Target positions: arm in rad, fingers in m. Never NaN, always within limits.
    pub position: [f64; JOINTS],
    /// Feed-forward velocities at the target: arm in rad/s, fingers in m/s.
    pub velocity: [f64; JOINTS],
}

/// Privileged world state (for oracle perception, expert policies and evaluation only).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("dpdl::v1::WorldTruth")]
#[repr(C)]
pub struct WorldTruth {
    /// Common header.
    pub header: Header,
    /// Poses of the objects, world frame; slot i is object i of the kitchen scene's list.
    pub object_pose: [Pose; MAX_OBJECTS],
    /// Pose of the drawer handle, world frame.
    pub handle_pose: Pose,
    /// Pose of the hand's tool centre point (`panda_hand_tcp`), world frame.
    pub tcp_pose: Pose,
    /// How far the drawer is pulled out, m (0 = shut).
    pub drawer_opening_m: f64,
    /// Distance between the finger pads, m (0 = closed, 0.08 = fully open).
    pub gripper_opening_m: f64,
    /// Object slots in use (<= [`MAX_OBJECTS`]).
    pub object_count: u32,
    /// Index of the object welded to the hand, or [`NO_OBJECT`].
    pub attached_object: u32,
}

/// Truth values of the domain's ground predicates for one camera frame.
///
/// Bit `i` of `truth` is ground predicate `i` in the order that the symbolic layer's
/// grounding prints; `domain_hash` identifies that order, so a reader can refuse
/// predicates grounded from another domain.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dpdl::v1::PredicateState")]
#[repr(C)]
pub struct PredicateState {
    /// Common header; `trace.frame_seq` is the frame these predicates were computed from.
    pub header: Header,
    /// Hash of the ground predicate table these bits follow.
    pub domain_hash: u64,
    /// Truth bits: predicate i is bit `i % 64` of word `i / 64`.
    pub truth: [u64; MAX_PREDICATES / 64],
    /// Probability that each predicate holds, 0..1 (an oracle writes 0 or 1).
    pub probability: [f32; MAX_PREDICATES],
    /// Predicates in use (<= [`MAX_PREDICATES`]).
    pub count: u32,
    /// How long the perception backend computed these predicates, us (0 if unknown): what
    /// the reaction benchmark subtracts to find the pipeline's own overhead.
    pub compute_us: u32,
}

impl PredicateState {
    /// Whether predicate `i` is true (false beyond `count`).
    pub fn get(&self, i: usize) -> bool {
        i < self.count as usize && self.truth[i / 64] & (1 << (i % 64)) != 0
    }

    /// Sets predicate `i`'s truth bit. Panics if `i >= MAX_PREDICATES` (a programming error).
    pub fn set(&mut self, i: usize, value: bool) {
        let (word, bit) = (i / 64, 1u64 << (i % 64));
        if value {
            self.truth[word] |= bit;
        } else {
            self.truth[word] &= !bit;
        }
    }

    /// The probabilities of this state if it is one a reader grounded with table `hash`
    /// of `facts` facts may act on: the same table, and every probability a number in
    /// [0, 1]. Any process may publish predicates, so a reader takes the whole message or
    /// none of it.
    pub fn checked(&self, hash: u64, facts: usize) -> Result<&[f32], PredicateRefusal> {
        if self.domain_hash != hash || self.count as usize != facts || facts > MAX_PREDICATES {
            return Err(PredicateRefusal::OtherTable {
                hash: self.domain_hash,
                count: self.count,
            });
        }
        let probs = &self.probability[..facts];
        match probs.iter().position(|p| !(0.0..=1.0).contains(p)) {
            Some(index) => Err(PredicateRefusal::BadProbability {
                index,
                value: probs[index],
            }),
            None => Ok(probs),
        }
    }
}

/// Why a reader refuses a [`PredicateState`] ([`PredicateState::checked`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PredicateRefusal {
    /// Grounded from another table (another domain or task), or a count that does not fit.
    OtherTable { hash: u64, count: u32 },
    /// Probability `index` is NaN or outside [0, 1].
    BadProbability { index: usize, value: f32 },
}

impl std::fmt::Display for PredicateRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::OtherTable { hash, count } => write!(
                f,
                "predicates grounded from another table (hash {hash:#018x}, {count} facts)"
            ),
            Self::BadProbability { index, value } => write!(
                f,
                "predicate {index} has probability {value}, not a number in [0, 1]"
            ),
        }
    }
}

impl std::error::Error for PredicateRefusal {}

impl Default for PredicateState {
    fn default() -> Self {
        Self {
            header: Header::default(),
            domain_hash: 0,
            truth: [0; MAX_PREDICATES / 64],
            probability: [0.0; MAX_PREDICATES],
            count: 0,
            compute_us: 0,
        }
    }
}

/// What the arbiter's operator choice says ([`OperatorCommand::status`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum OperatorStatus {
    /// No decision yet (no predicates seen).
    Idle = 0,
    /// `operator_index` is the operator to execute.
    Running = 1,
    /// The goal holds: nothing to do.
    GoalReached = 2,
    /// No operator is enterable and replanning found no plan.
    NoPlan = 3,
}

impl OperatorStatus {
    /// The status a wire value names, or `None` for an unknown value.
    pub const fn from_wire(value: u32) -> Option<Self> {
        match value {
            0 => Some(OperatorStatus::Idle),
            1 => Some(OperatorStatus::Running),
            2 => Some(OperatorStatus::GoalReached),
            3 => Some(OperatorStatus::NoPlan),
            _ => None,
        }
    }
}

/// The arbiter's choice: which ground operator motion should execute.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("dpdl::v1::OperatorCommand")]
#[repr(C)]
pub struct OperatorCommand {
    /// Common header; `trace` is that of the predicates decided on.
    pub header: Header,
    /// Hash of the ground operator table `operator_index` refers to.
    pub domain_hash: u64,
    /// Grows by one at every replan; a new epoch means a new plan.
    pub plan_epoch: u64,
    /// Index of the ground operator, or [`NO_OPERATOR`].
    pub operator_index: u32,
    /// An [`OperatorStatus`] as `u32`.
    pub status: u32,
    /// The operator's arguments, as indices into the planning domain's object table
    /// (domain constants in declaration order, then problem objects; for the kitchen:
    /// 0 = sugar_box, 1 = potted_meat_can, 2 = drawer_handle). Unused slots: [`NO_OBJECT`].
    pub args: [u32; MAX_OPERATOR_ARGS],
    /// Arguments in use.
    pub arg_count: u32,
    /// Explicit padding (keep 0).
    pub reserved: u32,
}

impl OperatorCommand {
    /// The status, or `None` if the writer put an unknown value there.
    pub fn status(&self) -> Option<OperatorStatus> {
        OperatorStatus::from_wire(self.status)
    }

    /// The status and, when running, the operator's index, if this command was decided on
    /// the operator table with `hash` and `ops` operators; otherwise why a reader must
    /// refuse it (any process may write commands). `plan_epoch` is not checked: it only
    /// counts replans.
    pub fn checked(
        &self,
        hash: u64,
        ops: usize,
    ) -> Result<(OperatorStatus, Option<usize>), OperatorRefusal> {
        if self.domain_hash != hash {
            return Err(OperatorRefusal::OtherTable {
                hash: self.domain_hash,
            });
        }
        let Some(status) = self.status() else {
            return Err(OperatorRefusal::UnknownStatus(self.status));
        };
        if self.arg_count as usize > MAX_OPERATOR_ARGS {
            return Err(OperatorRefusal::TooManyArgs(self.arg_count));
        }
        if status != OperatorStatus::Running {
            return Ok((status, None));
        }
        let index = self.operator_index as usize;
        if index >= ops {
            return Err(OperatorRefusal::NoSuchOperator {
                index: self.operator_index,
                ops,
            });
        }
        Ok((status, Some(index)))
    }
}

/// Why a reader refuses an [`OperatorCommand`] ([`OperatorCommand::checked`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OperatorRefusal {
    /// Decided on another operator table (another domain).
    OtherTable { hash: u64 },
    /// A status value no [`OperatorStatus`] has.
    UnknownStatus(u32),
    /// More arguments than [`MAX_OPERATOR_ARGS`].
    TooManyArgs(u32),
    /// A running operator beyond the table.
    NoSuchOperator { index: u32, ops: usize },
}

impl std::fmt::Display for OperatorRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::OtherTable { hash } => {
                write!(f, "operator command from another table (hash {hash:#018x})")
            }
            Self::UnknownStatus(s) => write!(f, "unknown operator status {s}"),
            Self::TooManyArgs(n) => {
                write!(f, "{n} operator arguments (at most {MAX_OPERATOR_ARGS})")
            }
            Self::NoSuchOperator { index, ops } => {
                write!(f, "operator {index} is beyond the table's {ops}")
            }
        }
    }
}

impl std::error::Error for OperatorRefusal {}

impl Default for OperatorCommand {
    fn default() -> Self {
        Self {
            header: Header::default(),
            domain_hash: 0,
            plan_epoch: 0,
            operator_index: NO_OPERATOR,
            status: OperatorStatus::Idle as u32,
            args: [NO_OBJECT; MAX_OPERATOR_ARGS],
            arg_count: 0,
            reserved: 0,
        }
    }
}

/// Kinds of disturbance ([`Disturbance::kind`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum DisturbanceKind {
    /// Move `object` to `pose` at once (velocities zeroed; released if held).
    Teleport = 1,
    /// Set the drawer opening to `drawer_opening_m` (0 shuts it).
    SetDrawer = 2,
    /// Release whatever the gripper holds.
    DropHeld = 3,
}

impl DisturbanceKind {
    /// The kind a wire value names, or `None` for an unknown value.
    pub const fn from_wire(value: u32) -> Option<Self> {
        match value {
            1 => Some(DisturbanceKind::Teleport),
            2 => Some(DisturbanceKind::SetDrawer),
            3 => Some(DisturbanceKind::DropHeld),
            _ => None,
        }
    }
}

/// A request to the sim to disturb the world. The sim stamps the id and the time it
/// applied it into the [`Trace`] of everything it publishes afterwards.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dpdl::v1::Disturbance")]
#[repr(C)]
pub struct Disturbance {
    /// Common header.
    pub header: Header,
    /// Unique, increasing id chosen by the sender (>= 1).
    pub id: u64,
    /// A [`DisturbanceKind`] as `u32`.
    pub kind: u32,
    /// Object index for `Teleport` ([`NO_OBJECT`] otherwise).
    pub object: u32,
    /// Target pose for `Teleport`, world frame.
    pub pose: Pose,
    /// Target opening for `SetDrawer`, m.
    pub drawer_opening_m: f64,
}

impl Disturbance {
    /// The kind, or `None` if the writer put an unknown value there.
    pub fn kind(&self) -> Option<DisturbanceKind> {
        DisturbanceKind::from_wire(self.kind)
    }
}

/// Episode commands ([`EpisodeControl::command`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum EpisodeCommand {
    /// Rebuild the scene from `seed` for `task`; the world waits until `Start`.
    Reset = 1,
    /// Start (or resume) stepping.
    Start = 2,
    /// Stop stepping; the episode is over.
    Stop = 3,
}

impl EpisodeCommand {
    /// The command a wire value names, or `None` for an unknown value.
    pub const fn from_wire(value: u32) -> Option<Self> {
        match value {
            1 => Some(EpisodeCommand::Reset),
            2 => Some(EpisodeCommand::Start),
            3 => Some(EpisodeCommand::Stop),
            _ => None,
        }
    }
}

/// Episode control, from the pipeline's runner to the sim (and observed by everyone).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("dpdl::v1::EpisodeControl")]
#[repr(C)]
pub struct EpisodeControl {
    /// Common header.
    pub header: Header,
    /// Episode number, +1 at every reset.
    pub episode: u64,
    /// Seed of the scene randomization.
    pub seed: u64,
    /// An [`EpisodeCommand`] as `u32`.
    pub command: u32,
    /// Bytes of `task` in use.
    pub task_len: u32,
    /// Task name (e.g. `put-away-sugar`), UTF-8, NUL padded.
    pub task: [u8; TASK_NAME_LEN],
}

impl EpisodeControl {
    /// A control message; `None` if `task` is longer than [`TASK_NAME_LEN`] bytes.
    pub fn new(command: EpisodeCommand, episode: u64, seed: u64, task: &str) -> Option<Self> {
        let bytes = task.as_bytes();
        if bytes.len() > TASK_NAME_LEN {
            return None;
        }
        let mut buf = [0u8; TASK_NAME_LEN];
        buf[..bytes.len()].copy_from_slice(bytes);
        Some(Self {
            header: Header::default(),
            episode,
            seed,
            command: command as u32,
            task_len: bytes.len() as u32,
            task: buf,
        })
    }

    /// The command, or `None` if the writer put an unknown value there.
    pub fn command(&self) -> Option<EpisodeCommand> {
        EpisodeCommand::from_wire(self.command)
    }

    /// The task name, or `None` if the bytes are not valid UTF-8 or `task_len` is too long.
    pub fn task(&self) -> Option<&str> {
        let bytes = self.task.get(..self.task_len as usize)?;
        core::str::from_utf8(bytes).ok()
    }
}

/// Longest role name a [`SwapRequest`] carries, bytes.
pub const ROLE_NAME_LEN: usize = 16;
/// Room for a [`SwapRequest`]'s command line (its words, each followed by a NUL), bytes.
pub const SWAP_COMMAND_LEN: usize = 4096;
/// Room for a [`SwapAnswer`]'s message, bytes.
pub const SWAP_MESSAGE_LEN: usize = 512;

/// A live swap asked of a running supervisor (`dpdl-run swap`, request-response service
/// [`service::SWAP`]): stop `role`'s process and play the role with `command` instead.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("dpdl::v1::SwapRequest")]
#[repr(C)]
pub struct SwapRequest {
    /// Bytes of `role` in use.
    pub role_len: u32,
    /// Bytes of `command` in use.
    pub command_len: u32,
    /// The role (`perception`), UTF-8, NUL padded.
    pub role: [u8; ROLE_NAME_LEN],
    /// The command's words, UTF-8, each followed by one NUL (placeholders such as
    /// `{prefix}` are filled in by the supervisor).
    pub command: [u8; SWAP_COMMAND_LEN],
}

impl SwapRequest {
    /// A request; `None` when the role or the words do not fit, or a word holds a NUL.
    pub fn new(role: &str, words: &[String]) -> Option<Self> {
        let mut out = Self {
            role_len: 0,
            command_len: 0,
            role: [0; ROLE_NAME_LEN],
            command: [0; SWAP_COMMAND_LEN],
        };
        let r = role.as_bytes();
        out.role.get_mut(..r.len())?.copy_from_slice(r);
        out.role_len = r.len() as u32;
        let mut at = 0;
        for w in words {
            let b = w.as_bytes();
            if b.contains(&0) {
                return None;
            }
            out.command.get_mut(at..at + b.len() + 1)?[..b.len()].copy_from_slice(b);
            at += b.len() + 1;
        }
        out.command_len = at as u32;
        Some(out)
    }

    /// The role, or `None` if the bytes are not valid UTF-8 or `role_len` is too long.
    pub fn role(&self) -> Option<&str> {
        core::str::from_utf8(self.role.get(..self.role_len as usize)?).ok()
    }

    /// The command's words, or `None` if the bytes are not valid UTF-8, `command_len` is
    /// too long or the last word has no NUL after it.
    pub fn words(&self) -> Option<Vec<String>> {
        let bytes = self.command.get(..self.command_len as usize)?;
        let body = bytes.strip_suffix(&[0])?;
        core::str::from_utf8(body)
            .ok()
            .map(|s| s.split('\0').map(str::to_string).collect())
    }
}

/// The supervisor's answer to a [`SwapRequest`], once the swap is done or refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("dpdl::v1::SwapAnswer")]
#[repr(C)]
pub struct SwapAnswer {
    /// 1: the new command plays the role and is ready; 0: refused, the old one goes on.
    pub accepted: u32,
    /// Bytes of `message` in use.
    pub message_len: u32,
    /// What was done or why not, UTF-8, NUL padded (cut at a character boundary).
    pub message: [u8; SWAP_MESSAGE_LEN],
}

impl SwapAnswer {
    /// An answer; a longer message is cut to fit.
    pub fn new(accepted: bool, message: &str) -> Self {
        let mut n = message.len().min(SWAP_MESSAGE_LEN);
        while !message.is_char_boundary(n) {
            n -= 1;
        }
        let mut buf = [0u8; SWAP_MESSAGE_LEN];
        buf[..n].copy_from_slice(&message.as_bytes()[..n]);
        Self {
            accepted: accepted as u32,
            message_len: n as u32,
            message: buf,
        }
    }

    /// The message (invalid bytes replaced).
    pub fn message(&self) -> String {
        let n = (self.message_len as usize).min(SWAP_MESSAGE_LEN);
        String::from_utf8_lossy(&self.message[..n]).into_owned()
    }
}

/// A wire message: anything that starts with a [`Header`]. Publishers stamp `seq` and
/// `publish_ns` through this just before sending.
pub trait Message: ZeroCopySend + Copy + core::fmt::Debug + 'static {
    /// The message's header.
    fn header(&self) -> &Header;
    /// The message's header, for stamping.
    fn header_mut(&mut self) -> &mut Header;
}

/// The `#[repr(C)]` bytes of a wire message, as they lie in shared memory (what a
/// recording's wire channel and a bridge carry). The payloads are plain data with no
/// implicit padding (their layout is pinned by this crate's tests), so every byte is
/// initialized.
pub fn wire_bytes<T: Message>(msg: &T) -> &[u8] {
    // SAFETY: `T` is a `#[repr(C)]`, `Copy`, padding-free payload of this crate; reading
    // its bytes reads initialized memory of exactly `size_of::<T>()` bytes.
    unsafe { core::slice::from_raw_parts((msg as *const T).cast::<u8>(), size_of::<T>()) }
}

/// A wire message from its bytes, or `None` when the length is not the type's.
pub fn from_wire_bytes<T: Message>(bytes: &[u8]) -> Option<T> {
    (bytes.len() == size_of::<T>()).then(|| {
        // SAFETY: the length matches, the read is unaligned-safe, and every payload of
        // this crate is plain integers and floats, for which any bit pattern is a value.
        unsafe { core::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) }
    })
}

macro_rules! impl_message {
    ($($t:ty),* $(,)?) => {$(
        impl Message for $t {
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        }
    )*};
}

impl_message!(
    ImageHeader,
    JointState,
    JointCommand,
    WorldTruth,
    PredicateState,
    OperatorCommand,
    Disturbance,
    EpisodeControl,
);

/// Service names, as functions of a pipeline prefix (`<prefix>/camera/rgb`, ...).
///
/// Every publish-subscribe service has an event service of the same name beside it, on
/// which publishers notify [`event::SAMPLE_SENT`].
pub mod service {
    /// Camera RGB image, `[u8]` with [`crate::ImageHeader`], encoding `Rgb8`.
    pub const CAMERA_RGB: &str = "camera/rgb";
    /// Camera depth image, `[u8]` with [`crate::ImageHeader`], encoding `DepthF32M`.
    pub const CAMERA_DEPTH: &str = "camera/depth";
    /// Camera segmentation image, `[u8]` with [`crate::ImageHeader`], `SegU8`/`SegU16`.
    pub const CAMERA_SEG: &str = "camera/seg";
    /// [`crate::JointState`].
    pub const JOINT_STATE: &str = "robot/joint_state";
    /// [`crate::JointCommand`].
    pub const JOINT_COMMAND: &str = "robot/joint_command";
    /// [`crate::WorldTruth`].
    pub const WORLD_TRUTH: &str = "world/truth";
    /// [`crate::PredicateState`].
    pub const PREDICATES: &str = "perception/predicates";
    /// [`crate::OperatorCommand`].
    pub const OPERATOR: &str = "arbiter/operator";
    /// [`crate::Disturbance`].
    pub const DISTURBANCE: &str = "sim/disturbance";
    /// [`crate::EpisodeControl`].
    pub const EPISODE: &str = "sim/episode";

    /// Every service of the pipeline, in the order shm-types/README.md lists them.
    pub const ALL: [&str; 10] = [
        CAMERA_RGB,
        CAMERA_DEPTH,
        CAMERA_SEG,
        JOINT_STATE,
        JOINT_COMMAND,
        WORLD_TRUTH,
        PREDICATES,
        OPERATOR,
        DISTURBANCE,
        EPISODE,
    ];

    /// The supervisor's live-swap service (request-response: [`crate::SwapRequest`] in,
    /// [`crate::SwapAnswer`] out). Not part of the role graph ([`ALL`]): only `dpdl-run`
    /// serves it, and only its own user can reach it (owner-only shared memory).
    pub const SWAP: &str = "run/swap";

    /// Whether one role writes `service` by the contract: such a service admits a single
    /// publisher, so a stray second writer is refused when it opens its port (a restart or
    /// a swap connects once the old writer is gone). Disturbances and episode controls
    /// may come from several tools at once.
    pub fn sole_writer(service: &str) -> bool {
        !matches!(service, DISTURBANCE | EPISODE)
    }

    /// The full name of `service` in the pipeline `prefix`: `"<prefix>/<service>"`.
    pub fn name(prefix: &str, service: &str) -> String {
        format!("{}/{}", prefix.trim_end_matches('/'), service)
    }
}

/// How a topic's writer treats readers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Only the latest value matters: a reader that joins late is handed the last one.
    State,
    /// Every message matters: readers queue them, and a late reader starts with the next.
    Stream,
}

/// The payload of an image topic: `[u8]` pixels with an [`ImageHeader`] user header.
#[derive(Debug, Clone, Copy)]
pub enum Image {}

/// How one topic's samples lie in shared memory: the payload and user header of its
/// iceoryx2 service, where the writer's [`Header`] is, and what a received sample must
/// satisfy. A [`Message`] is its own payload (no user header); an [`Image`] is `[u8]`
/// pixels behind an [`ImageHeader`]. One port family serves both (as iceoryx2's own ports
/// are generic over payload and user header).
pub trait Carried: 'static {
    /// The service's payload type.
    type Payload: ?Sized + IceoryxSend + core::fmt::Debug + 'static;
    /// The service's user header type.
    type UserHeader: ZeroCopySend + core::fmt::Debug + Copy + 'static;
    /// The writer's header of a sample.
    fn header<'a>(payload: &'a Self::Payload, user: &'a Self::UserHeader) -> &'a Header;
    /// Why a received sample does not match its own description, if it does not.
    fn mismatch(payload: &Self::Payload, user: &Self::UserHeader) -> Option<String>;
}

impl<T: Message> Carried for T {
    type Payload = T;
    type UserHeader = ();
    fn header<'a>(payload: &'a T, _: &'a ()) -> &'a Header {
        payload.header()
    }
    fn mismatch(_: &T, _: &()) -> Option<String> {
        // A fixed-size message is whole by construction; its values are the reader's to judge.
        None
    }
}

impl Carried for Image {
    type Payload = [u8];
    type UserHeader = ImageHeader;
    fn header<'a>(_: &'a [u8], user: &'a ImageHeader) -> &'a Header {
        &user.header
    }
    fn mismatch(pixels: &[u8], user: &ImageHeader) -> Option<String> {
        user.mismatch(pixels.len())
    }
}

/// A publish-subscribe service declared once: its name (under a pipeline prefix), the
/// payload it carries (`P`: a message type, or [`Image`]) and its [`Delivery`]. Ports are
/// opened from a topic, so a port cannot pair a service's name with another payload type.
#[derive(Debug)]
pub struct Topic<P> {
    name: &'static str,
    delivery: Delivery,
    payload: std::marker::PhantomData<fn() -> P>,
}

// By hand: a derive would ask `P: Clone`, and `Image` is never a value.
impl<P> Clone for Topic<P> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<P> Copy for Topic<P> {}

impl<P> Topic<P> {
    /// A state topic: the latest value matters.
    pub const fn state(name: &'static str) -> Self {
        Self {
            name,
            delivery: Delivery::State,
            payload: std::marker::PhantomData,
        }
    }

    /// A stream topic: every message matters.
    pub const fn stream(name: &'static str) -> Self {
        Self {
            name,
            delivery: Delivery::Stream,
            payload: std::marker::PhantomData,
        }
    }

    /// The service name, without the prefix (`robot/joint_state`).
    pub const fn name(self) -> &'static str {
        self.name
    }

    /// How its writer treats readers.
    pub const fn delivery(self) -> Delivery {
        self.delivery
    }
}

/// The pipeline's topics: every service of [`service`] with its payload and delivery.
pub mod topic {
    use super::{
        Disturbance, EpisodeControl, Image, JointCommand, JointState, OperatorCommand,
        PredicateState, Topic, WorldTruth, service,
    };

    /// The camera's RGB image, encoding `Rgb8`, at the camera rate.
    pub const CAMERA_RGB: Topic<Image> = Topic::stream(service::CAMERA_RGB);
    /// The camera's depth image, encoding `DepthF32M`.
    pub const CAMERA_DEPTH: Topic<Image> = Topic::stream(service::CAMERA_DEPTH);
    /// The camera's segmentation image, `SegU8`/`SegU16`.
    pub const CAMERA_SEG: Topic<Image> = Topic::stream(service::CAMERA_SEG);
    /// The robot's joint state, at the joint-state rate.
    pub const JOINT_STATE: Topic<JointState> = Topic::state(service::JOINT_STATE);
    /// Joint commands to the sim, one per control tick.
    pub const JOINT_COMMAND: Topic<JointCommand> = Topic::stream(service::JOINT_COMMAND);
    /// The sim's privileged world state.
    pub const WORLD_TRUTH: Topic<WorldTruth> = Topic::state(service::WORLD_TRUTH);
    /// Predicate probabilities, one per camera frame.
    pub const PREDICATES: Topic<PredicateState> = Topic::state(service::PREDICATES);
    /// The arbiter's decision.
    pub const OPERATOR: Topic<OperatorCommand> = Topic::state(service::OPERATOR);
    /// Disturbances for the sim (from any tool).
    pub const DISTURBANCE: Topic<Disturbance> = Topic::stream(service::DISTURBANCE);
    /// Episode controls for the sim (from any tool).
    pub const EPISODE: Topic<EpisodeControl> = Topic::stream(service::EPISODE);

    /// The delivery of every service of [`service::ALL`], for code that knows a service by
    /// its name only (a supervisor ordering the roles of a declared graph).
    pub const DELIVERIES: [(&str, super::Delivery); 10] = [
        (CAMERA_RGB.name(), CAMERA_RGB.delivery()),
        (CAMERA_DEPTH.name(), CAMERA_DEPTH.delivery()),
        (CAMERA_SEG.name(), CAMERA_SEG.delivery()),
        (JOINT_STATE.name(), JOINT_STATE.delivery()),
        (JOINT_COMMAND.name(), JOINT_COMMAND.delivery()),
        (WORLD_TRUTH.name(), WORLD_TRUTH.delivery()),
        (PREDICATES.name(), PREDICATES.delivery()),
        (OPERATOR.name(), OPERATOR.delivery()),
        (DISTURBANCE.name(), DISTURBANCE.delivery()),
        (EPISODE.name(), EPISODE.delivery()),
    ];

    /// The delivery of the service named `name`; `None` for a name not in the contract.
    pub fn delivery_of(name: &str) -> Option<super::Delivery> {
        DELIVERIES.iter().find(|(n, _)| *n == name).map(|(_, d)| *d)
    }
}

#[cfg(test)]
mod tests;
