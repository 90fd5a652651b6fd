//! DPDL-RT episodes as MCAP files: what the recorder writes, what Foxglove opens, what the
//! learned parts train on and what replay plays back.
//!
//! One file is one episode. Two kinds of channel live side by side:
//! - **viewer channels** in Foxglove's schemas (protobuf): the camera's RGB, depth and
//!   segmentation as `foxglove.RawImage` with a `foxglove.CameraCalibration`, joint states as
//!   `foxglove.JointStates`, object, handle, hand, robot base and camera poses as
//!   `foxglove.FrameTransforms`, and the predicates and the operator, with their names, as
//!   JSON with a JSON schema;
//! - **wire channels** (`/dpdl/wire/<service>`): the `shm-types` messages byte for byte
//!   (message encoding [`topics::WIRE_ENCODING`], the schema names the type and tables its
//!   layout), so nothing is lost for replay and for the data set's labels.
//!
//! Log times are sim time (ns since the episode's reset), so Foxglove plays a lockstep
//! episode at its real pace; publish times are the wire's CLOCK_MONOTONIC stamps. Metadata
//! `dpdl.episode` says what ran (task, seed, the ground fact and operator tables, joint and
//! object names, the camera); `dpdl.counts` and `dpdl.drops` close the file with the
//! messages written and dropped per topic; the configuration files and the robot URDF are
//! attachments.

mod decimate;
mod reader;
pub mod view;
mod writer;

pub use decimate::FrameDecimator;

pub use reader::{Episode, Frame, Sample, split_by_episode, split_by_scene};
pub use writer::{Camera, EpisodeInfo, EpisodeWriter, ImageKind};

use std::path::PathBuf;

/// Topic names and encodings.
pub mod topics {
    /// RGB images (`foxglove.RawImage`, `rgb8`).
    pub const RGB: &str = "/camera/rgb";
    /// Depth images (`foxglove.RawImage`, `32FC1`, metres along the optical axis).
    pub const DEPTH: &str = "/camera/depth";
    /// Segmentation images (`foxglove.RawImage`, `mono8`, ids as in `config/kitchen.toml`).
    pub const SEG: &str = "/camera/seg";
    /// Camera calibration (`foxglove.CameraCalibration`), with every RGB frame.
    pub const CALIBRATION: &str = "/camera/calibration";
    /// Joint states (`foxglove.JointStates`).
    pub const JOINT_STATES: &str = "/joint_states";
    /// Objects, drawer handle and hand in the world frame (`foxglove.FrameTransforms`).
    pub const TF: &str = "/tf";
    /// Robot base and camera in the world frame, written once at the start.
    pub const TF_STATIC: &str = "/tf_static";
    /// Predicates with names (JSON).
    pub const PREDICATES: &str = "/dpdl/predicates";
    /// The arbiter's operator choice with names (JSON).
    pub const OPERATOR: &str = "/dpdl/operator";
    /// Prefix of the wire channels: `/dpdl/wire/robot/joint_state`, ...
    pub const WIRE_PREFIX: &str = "/dpdl/wire/";
    /// Message encoding of the wire channels: the `#[repr(C)]` bytes of the schema's type.
    pub const WIRE_ENCODING: &str = "dpdl-repr-c";
    /// Value of `format` in the `dpdl.episode` metadata.
    pub const FORMAT: &str = "dpdl-episode-v1";
}

/// What can go wrong writing or reading an episode.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The MCAP layer failed while writing.
    #[error("{path}: writing MCAP: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        source: mcap::McapError,
    },
    /// Reading the file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not an MCAP file, or not a DPDL-RT episode.
    #[error("{path}: not a DPDL-RT episode: {why}")]
    Foreign {
        /// The file.
        path: PathBuf,
        /// What is missing.
        why: String,
    },
    /// The file ends before its summary: the recorder was killed, or the copy is partial.
    #[error(
        "{path}: truncated MCAP file (it ends inside the data, {readable} messages readable before that): was the recorder killed, or its disk full?"
    )]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Messages that could be read before the end.
        readable: usize,
    },
    /// A record is there but its content is wrong.
    #[error("{path}: {what}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
}

pub use shm_types::{from_wire_bytes, wire_bytes};
