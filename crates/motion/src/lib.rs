//! DPDL-RT motion execution, pure: no IPC. `processes/motion` wires it to the wire.
//!
//! - [`trajectory`]: joint trajectories within position, velocity and acceleration limits;
//! - [`Executor`]: operator in, joint command out, over a [`Policy`];
//! - [`policy`]: the policy seam and the [`Expert`];
//! - [`detour`]: demonstrations that miss an operator's end on purpose and correct (DART);
//! - [`Watchdog`]: which input stream is too old to act on;
//! - [`MotionSettings`]: the `[motion]` table of the pipeline configuration;
//! - [`Controller`]: the motion process's per-tick step (resets, holds, refusals, what to log).

pub mod controller;
pub mod detour;
pub mod executor;
pub mod policy;
pub mod settings;
pub mod trajectory;
pub mod watchdog;

pub use controller::{Ask, Controller, TickInput, TickOutput};
pub use detour::{DETOUR_OPERATORS, DETOUR_WHAT, DetourError, Detours};
pub use executor::{Command, ExecError, Executor, OperatorKey, Status};
pub use policy::{CameraFrame, Expert, Policy, PolicyInput};
pub use settings::{MotionSettings, PolicyKind};
pub use trajectory::{JointLimits, TargetError, Trajectory};
pub use watchdog::{Stream, Watchdog};
