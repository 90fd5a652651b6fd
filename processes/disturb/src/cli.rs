//! `dpdl-disturb`'s command line: one-shot disturbances and scenarios.

use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "DPDL-RT disturbance injection", version)]
pub struct Cli {
    /// Pipeline configuration.
    #[arg(long, default_value = "config/pipeline.toml", global = true)]
    pub config: PathBuf,
    /// Override the configured service prefix.
    #[arg(long, global = true)]
    pub prefix: Option<String>,
    /// Seed for random places.
    #[arg(long, default_value_t = 0, global = true)]
    pub seed: u64,
    /// How long to wait for the sim (its first world truth, then the confirmation), s.
    #[arg(long, default_value_t = 5.0, global = true)]
    pub wait_s: f64,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Move an object at once (released if held).
    Teleport {
        /// Object name, as in the scene (`sugar_box`).
        #[arg(long)]
        object: String,
        /// Centre and optional yaw: X,Y,Z[,YAW] (m, rad).
        #[arg(
            long,
            conflicts_with = "random",
            value_delimiter = ',',
            allow_negative_numbers = true
        )]
        to: Option<Vec<f64>>,
        /// A random free place on the counter.
        #[arg(long)]
        random: bool,
    },
    /// Shut the drawer at once.
    CloseDrawer,
    /// Open the drawer at once.
    OpenDrawer {
        /// Opening, m (default: its full travel).
        #[arg(long)]
        opening: Option<f64>,
    },
    /// Release whatever the gripper holds.
    Drop,
    /// Run a scripted scenario (config/scenarios/*.toml) until every event has fired.
    Scenario {
        /// The scenario file.
        file: PathBuf,
        /// Where an operator trigger (`when = "cage-obj ..."`) looks: `arbiter`, its
        /// choice on `arbiter/operator`; `truth`, for a system with no arbiter: the
        /// operator's precondition holding in the world truth (the moment the Oracle's
        /// arbiter could enter it).
        #[arg(long, value_enum, default_value_t = OperatorSource::Arbiter)]
        operators: OperatorSource,
    },
}

/// Where a scenario's operator triggers look.
#[derive(clap::ValueEnum, Clone, Copy, PartialEq, Eq, Debug)]
pub enum OperatorSource {
    /// The arbiter's decisions.
    Arbiter,
    /// The operator's precondition on the ground-truth predicates.
    Truth,
}
