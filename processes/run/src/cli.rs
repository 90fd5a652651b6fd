//! `dpdl-run`'s command line: one episode (the default), or a subcommand.

use crate::matrix::Shard;
use crate::names::Perception;
use clap::{Args, Parser, Subcommand};
use dpdl_motion::PolicyKind;
use dpdl_rt::Mode;
use std::path::PathBuf;

/// The paper's six tasks, in its table's order.
pub const TASKS: [&str; 6] = [
    "open-drawer",
    "pick-sugar",
    "pick-spam",
    "put-away-sugar",
    "put-away-spam",
    "put-away-both",
];

#[derive(Parser)]
#[command(
    about = "DPDL-RT: run the pipeline on a task, or evaluate it over seeds",
    version
)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Cli {
    #[command(flatten)]
    pub run: RunArgs,
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Args, Clone)]
pub struct Common {
    /// Pipeline configuration (roles, rates, prefix).
    #[arg(long, default_value = "config/pipeline.toml")]
    pub config: PathBuf,
    /// Perception backend.
    #[arg(long, value_enum, default_value_t = Perception::Oracle)]
    pub perception: Perception,
    /// Motion policy.
    #[arg(long, default_value_t = PolicyKind::Expert)]
    pub motion: PolicyKind,
    /// A disturbance scenario: a name in config/scenarios or a file. Its task is the
    /// default task.
    #[arg(long)]
    pub scenario: Option<String>,
    /// Wall-time limit of one episode, s.
    #[arg(long, default_value_t = 300.0)]
    pub timeout: f64,
    /// Sim-time limit of one episode, s.
    #[arg(long, default_value_t = 180.0)]
    pub max_sim_s: f64,
    /// Play a role with this command instead of its `[roles.ROLE] command`: `ROLE=COMMAND` (placeholders
    /// as there), repeatable.
    #[arg(long = "role", value_name = "ROLE=COMMAND")]
    pub roles: Vec<String>,
    /// Watch it live in Foxglove: start the `view` role (dpdl-view) serving a Foxglove
    /// WebSocket on this address (default 127.0.0.1:8765). With `eval` and `collect`,
    /// only with `--jobs 1` (each episode in turn on the one address).
    #[arg(long, value_name = "HOST:PORT", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub view: Option<std::net::SocketAddr>,
}

#[derive(Args, Clone)]
pub struct RunArgs {
    #[command(flatten)]
    pub common: Common,
    /// Task (a file in the configured tasks directory, without `.toml`; default: the
    /// scenario's, else put-away-sugar).
    #[arg(long)]
    pub task: Option<String>,
    /// Scene seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// realtime or lockstep.
    #[arg(long, default_value = "realtime")]
    pub mode: Mode,
    /// Service prefix (default: `dpdl-run-<pid>`).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Write the outcome as JSON here.
    #[arg(long)]
    pub result: Option<PathBuf>,
    /// Record the episode into this MCAP file (the `record` role; opens in Foxglove).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Camera frames recorded per second of sim time (0: every frame).
    #[arg(long, default_value_t = 0.0, requires = "record")]
    pub record_rate: f64,
    /// Where the roles' logs go (default: target/runs/<prefix>).
    #[arg(long)]
    pub logs: Option<PathBuf>,
    /// Check this machine instead of running: shared memory, leftovers of dead runs, the
    /// role binaries, the render adapter. Exit 0 when everything is usable.
    #[arg(long)]
    pub check: bool,
}

#[derive(Subcommand)]
pub enum Command {
    /// Swap one role of a running pipeline for another command (scripts/swap).
    Swap {
        /// The role: sim, perception, arbiter or motion.
        role: String,
        /// The run's prefix (default: the one run that is going on).
        #[arg(long)]
        prefix: Option<String>,
        /// The new command; placeholders as in the `[roles.*]` commands ({config} {prefix} ...).
        #[arg(last = true, required = true)]
        command: Vec<String>,
    },
    /// One pipeline of long-lived processes runs episodes back to back (scripts/soak):
    /// each a new random scene (the sim is reset by an episode control, no process is
    /// restarted), some with a random teleport; reports the success rate and each
    /// process's resident memory and open file descriptors at the start and the end.
    Soak {
        #[command(flatten)]
        common: Common,
        /// Episodes, back to back.
        #[arg(long, default_value_t = 20)]
        episodes: usize,
        /// Task of every episode.
        #[arg(long, default_value = "put-away-sugar")]
        task: String,
        /// First scene seed (the next ones follow, skipping scenes where the goal holds).
        #[arg(long, default_value_t = 0)]
        first_seed: u64,
        /// realtime or lockstep.
        #[arg(long, default_value = "realtime")]
        mode: Mode,
        /// Share of episodes with a random teleport of one object at 0.5-1.5 s of sim time.
        #[arg(long, default_value_t = 0.5)]
        disturb_share: f64,
        /// Service prefix (default: `dpdl-soak-<pid>`).
        #[arg(long)]
        prefix: Option<String>,
        /// Write the report as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Every task over seeded scenes, in lockstep; or, with `--matrix`, every column of an
    /// evaluation matrix (the paper's Table II: `--matrix paper`) on its rows.
    Eval {
        #[command(flatten)]
        common: Common,
        /// Scenes per task (seeds first-seed .. first-seed + seeds).
        #[arg(long, default_value_t = 20)]
        seeds: u64,
        /// First seed.
        #[arg(long, default_value_t = 0)]
        first_seed: u64,
        /// Tasks, comma-separated (default: the paper's six).
        #[arg(long, value_delimiter = ',')]
        tasks: Vec<String>,
        /// Pipelines run at the same time.
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Write every outcome and the table as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// An evaluation matrix: a name in config/matrices (`paper`: the paper's Table II)
        /// or a file. Its columns say the perception and motion, its rows the tasks and
        /// scenarios.
        #[arg(long, conflicts_with_all = ["tasks", "perception", "motion", "scenario"])]
        matrix: Option<String>,
        /// Run only the shard I of N of the matrix's episodes (I from 0, a deterministic
        /// split); join the parts' `--json` files with `dpdl-run merge`.
        #[arg(long, value_name = "I/N", requires_all = ["matrix", "json"])]
        shard: Option<Shard>,
        /// Draw the matrix as grouped bars (ours beside the paper's) into this SVG.
        #[arg(long, requires = "matrix")]
        figure: Option<PathBuf>,
    },
    /// Joins the `--json` parts of a matrix run with `--shard` into the whole table
    /// (`scripts/eval merge`).
    Merge {
        /// The parts, one per shard, in any order.
        #[arg(required = true)]
        parts: Vec<PathBuf>,
        /// Write the merged report as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Draw the merged table as grouped bars into this SVG.
        #[arg(long)]
        figure: Option<PathBuf>,
    },
    /// Record expert demonstrations in lockstep over randomized scenes (scripts/collect):
    /// one MCAP per episode and an index.json.
    Collect {
        #[command(flatten)]
        common: Common,
        /// Episodes to record.
        #[arg(long, default_value_t = 20)]
        episodes: usize,
        /// Directory for the episodes and index.json (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Pipelines run at the same time.
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Camera frames recorded per second of sim time (the paper logs at 5 Hz).
        #[arg(long, default_value_t = 5.0)]
        rate: f64,
        /// First seed. Training data comes from seeds >= 1,000,000 (evaluation uses the
        /// seeds below), so the default is the training range's start.
        #[arg(long, default_value_t = TRAINING_FIRST_SEED)]
        first_seed: u64,
        /// Tasks, taken in turn, comma-separated (default: the `--scenario`'s task, else
        /// each object's put-away and pick, and open-drawer: one object handled per episode).
        #[arg(long, value_delimiter = ',')]
        tasks: Vec<String>,
        /// The arbiter holds each change of operator for a random 0..S s of sim time, so
        /// that the demonstrations show the arm at rest at operators' end states (a
        /// perception model never shown a resting arm reads it as moving); 0 turns it off.
        #[arg(long, default_value_t = 1.0, value_name = "S")]
        dwell_max_s: f64,
        /// Record only the shard I of N of the episodes (I from 0, a deterministic split:
        /// the same seeds as one machine recording all), into this shard's own `--out`.
        #[arg(long, value_name = "I/N")]
        shard: Option<Shard>,
        /// Let the tasks share scenes (each task takes seeds from the first one on, so one
        /// scene is demonstrated for several tasks). By default every episode gets a scene
        /// of its own: for a given number of episodes, more scenes to learn from.
        #[arg(long)]
        shared_scenes: bool,
    },
}

/// Scene seeds from here on are for training and validation data; evaluation stays below.
pub const TRAINING_FIRST_SEED: u64 = 1_000_000;
/// Demonstration tasks: never both objects in one task.
pub const COLLECT_TASKS: [&str; 5] = [
    "put-away-sugar",
    "put-away-spam",
    "open-drawer",
    "pick-sugar",
    "pick-spam",
];
