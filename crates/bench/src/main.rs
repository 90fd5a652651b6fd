//! `dpdl-bench`: the benchmarks behind `scripts/bench`.
//!
//! `dpdl-bench ipc` measures one-way image latency between two OS processes for several
//! transports; see `ipc.rs`. `dpdl-bench plan` measures planning and operator choice;
//! see `plan.rs`. `sim`: the simulator (`sim.rs`); `perception`: the V-TCN's inference
//! cost (`perception.rs`); `reaction`: disturbance to reaction
//! through the whole pipeline (`reaction.rs`).

mod bridge;
mod ipc;
mod perception;
mod plan;
mod reaction;
mod sim;
mod watch;

use anyhow::{Result, bail};
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(about = "DPDL-RT benchmarks", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// One-way image latency between two processes: iceoryx2 zero-copy vs a Unix socket.
    Ipc(ipc::IpcArgs),
    /// Planning time per task (A* and GBFS) and operator-choice time per tick.
    Plan(plan::PlanArgs),
    /// Physics steps/s, camera frames/s and frame publish time of the kitchen simulator.
    Sim(sim::SimArgs),
    /// V-TCN inference per new frame and cold, and the memory it takes.
    Perception(perception::PerceptionArgs),
    /// One-way image latency across a Zenoh bridge (two `dpdl-bridge` over loopback)
    /// beside the iceoryx2 hop, per image size.
    Bridge(bridge::BridgeArgs),
    /// Disturbance-to-reaction latency of the whole pipeline in real time, per stage.
    Reaction(reaction::ReactionArgs),
    /// The publishing side of `ipc`, started by it as a second process.
    #[command(hide = true)]
    IpcPublisher(ipc::PublisherArgs),
}

fn main() -> Result<()> {
    if cfg!(debug_assertions) {
        bail!(
            "dpdl-bench was built without optimizations (a debug build): its latencies would \
             mean nothing. Run it through scripts/bench, which builds it with --release."
        );
    }
    match Cli::parse().command {
        Command::Ipc(args) => ipc::run(&args),
        Command::IpcPublisher(args) => ipc::publish(&args),
        Command::Plan(args) => plan::run(&args),
        Command::Sim(args) => sim::run(&args),
        Command::Reaction(args) => reaction::run(&args),
        Command::Bridge(args) => bridge::run(&args),
        Command::Perception(args) => perception::run(&args),
    }
}
