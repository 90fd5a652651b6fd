//! DPDL-RT symbolic layer (pure: no IPC, no threads).
//!
//! - [`pddl`]: the STRIPS subset of PDDL (`:typing`, `:negative-preconditions`, constants)
//!   plus `:run-condition`, with errors that name file, line and column;
//! - [`ground`]: facts and operators numbered over bitsets; the fact order is the order of
//!   `PredicateState` bits on the wire;
//! - [`search`]: A* with h_max (optimal) and greedy best-first with h_FF;
//! - [`rlds`]: the RLDS chain (entry and run conditions by goal regression);
//! - [`choose`]: operator choice per the paper's Algorithm 1, with hysteresis;
//! - [`task`]: task files, and [`TaskWorld`] (domain + task + grounding, loaded at once);
//! - [`dwell`]: demonstration pacing (a change of decision held back a random time), and
//!   the run-time debounce of decisions ([`Confirm`]);
//! - [`settings`]: the `[arbiter]` table of the pipeline configuration;
//! - [`step`]: the arbiter process's step (decide, pace, whether to publish), transport-free.

pub mod bitset;
pub mod choose;
pub mod dwell;
mod error;
pub mod ground;
pub mod pddl;
pub mod rlds;
pub mod search;
pub mod settings;
mod sexpr;
pub mod step;
pub mod task;

pub use bitset::BitSet;
pub use choose::{Arbiter, Decision, Thresholds, cond_holds, crisp};
pub use dwell::{Confirm, Dwell, Pace};
pub use error::{ParseError, Pos, SymbolicError};
pub use ground::{Cond, GroundOp, GroundTask};
pub use pddl::{Domain, Problem};
pub use rlds::{ChainStep, RldsChain};
pub use search::{Limits, Plan, SearchKind, plan};
pub use settings::ArbiterSettings;
pub use step::{ArbiterStep, Choice, ChoiceKind, Frame, Step};
pub use task::{Task, TaskWorld};
