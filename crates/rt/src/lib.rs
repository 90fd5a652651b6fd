//! DPDL-RT runtime kit: what every process of the pipeline uses.
//!
//! - [`Pipeline`]: an iceoryx2 node whose services are all named under one prefix, with
//!   one family of typed ports, [`Writer`]/[`Reader`] generic over what a topic carries
//!   (`shm_types::Carried`: a fixed-size message, or a camera image as `[u8]` pixels with
//!   an `ImageHeader`; [`ImageWriter`]/[`ImageReader`] name the image ones), with one
//!   checked `receive` and sequence-gap counting for both; each publish-subscribe service
//!   is paired with an event service of the same name, so readers block on a WaitSet
//!   instead of polling;
//! - [`RateLoop`] on a [`Clock`] ([`MonotonicClock`] for realtime, [`SimClock`] for
//!   lockstep): absolute deadlines, overruns counted, late ticks skipped;
//! - [`Anticipator`]: rate-aware waiting (sleep until an input is due, then poll);
//! - [`LatencyHistogram`]: p50/p99/p99.9/max, printed and as JSON;
//! - [`PipelineConfig`]: `config/pipeline.toml`, with errors that name file, key and
//!   expectation;
//! - [`Refusals`]: untrusted input refused whole, counted, logged at a falling rate;
//! - [`exit`]: one exit-status convention (0 done, 1 failed, 2 [`Refused`] input);
//! - [`shutdown`]: SIGINT/SIGTERM end loops cleanly, so ports are dropped and their shared
//!   memory released.

pub mod anticipate;
pub mod cli;
pub mod clock;
pub mod config;
mod error;
pub mod exit;
pub mod graph;
pub mod images;
pub mod ports;
pub mod rate;
pub mod refusals;
pub mod sched;
pub mod shutdown;
pub mod stats;

pub use anticipate::{
    AnticipateStats, Anticipator, Next, WakeLateness, wait_for_input, wait_until,
};
pub use cli::PipelineArgs;
pub use clock::{Clock, MonotonicClock, SimClock, Wake, monotonic_ns};
pub use config::{ConfigError, Mode, PipelineConfig, RealtimeConfig, WaitStrategy};
pub use error::RtError;
pub use exit::Refused;
pub use graph::{RoleSpec, RolesConfig};
pub use images::ExpectedImage;
pub use ports::{
    ImageReader, ImageSample, ImageWriter, Pipeline, PortPids, Reader, Received, Slot, StreamKind,
    Writer,
};
pub use rate::{RateLoop, RateStats, Tick};
pub use refusals::Refusals;
pub use stats::{LatencyHistogram, LatencySummary};
