//! `dpdl-replay FILE.mcap [--rate 1.0]`: plays a recorded episode back on the wire in place
//! of the sim, so perception and the arbiter can be run, swapped and measured against
//! recorded data with no sim running.
//!
//! It publishes what the sim published: joint states and world truth (state services)
//! and the three camera streams, in recorded order (a tick's state before its frame), at
//! the recorded pace divided by `--rate`. Headers keep their sim time and trace (so
//! perception matches frames to states by `trace.sim_tick` as it does live); sequence
//! numbers are this publisher's own, and a frame's capture time is the moment it is
//! replayed. `--zero-truth` keeps each truth's header and blanks the rest.

use anyhow::{Result, bail};
use clap::Parser;
use dpdl_dataset::Episode;
use dpdl_rt::{Pipeline, PipelineConfig, shutdown};
use std::path::PathBuf;
use std::time::{Duration, Instant};

mod schedule;
mod writers;

use schedule::schedule;
use writers::{Writers, wait_for_readers};

#[derive(Parser)]
#[command(about = "DPDL-RT replay: a recorded episode back on the wire", version)]
struct Cli {
    /// The recorded episode.
    file: PathBuf,
    /// Pace: 1.0 plays at the recorded speed, 4.0 four times faster.
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Pipeline configuration.
    #[arg(long, default_value = "config/pipeline.toml")]
    config: PathBuf,
    /// Override the configured service prefix.
    #[arg(long)]
    prefix: Option<String>,
    /// Start once this many readers subscribed to the RGB camera, the joint states and the
    /// world truth each (waits at most 30 s).
    #[arg(long, default_value_t = 1)]
    wait_subscribers: usize,
    /// Publish each camera frame this long after its tick's joint state and truth, s (its
    /// headers unchanged), as the live renderer's latency does; 0: right after them.
    #[arg(long, default_value_t = 0.0)]
    frame_latency_s: f64,
    /// Publish every world truth with its header alone (object, handle and hand poses,
    /// drawer and gripper openings zeroed, nothing attached): what a backend that claims not
    /// to read the truth is checked against.
    #[arg(long)]
    zero_truth: bool,
}

fn main() -> std::process::ExitCode {
    dpdl_rt::exit::finish("dpdl-replay", run(&Cli::parse()).map(|()| true))
}

fn run(cli: &Cli) -> Result<()> {
    if !(cli.rate > 0.0 && cli.rate.is_finite()) {
        bail!("--rate must be a positive factor (1.0: the recorded pace)");
    }
    let mut config = PipelineConfig::load(&cli.config)?;
    if let Some(p) = &cli.prefix {
        config.set_prefix(p).map_err(dpdl_rt::Refused::new)?;
    }
    let ep = Episode::open(&cli.file)?;

    if !(0.0..=10.0).contains(&cli.frame_latency_s) {
        bail!("--frame-latency-s must be between 0 and 10 s");
    }
    let events = schedule(&ep, (cli.frame_latency_s * 1e9).round() as u64);
    let Some(t0) = events.first().map(|e| e.0) else {
        bail!(
            "{}: nothing to replay (no joint states, truths or frames)",
            cli.file.display()
        );
    };

    let pipeline = Pipeline::from_config(&config, "replay")?;
    let frame_bytes = ep.frames.first().map_or(1, |f| f.rgb.len() * 2);
    let mut out = Writers::open(&pipeline, frame_bytes)?;
    if !wait_for_readers(&pipeline, cli.wait_subscribers)? {
        return Ok(());
    }
    eprintln!(
        "dpdl-replay: {} ({} frames, {} joint states, {:.2} s of sim time) at {}x into prefix {}{}",
        cli.file.display(),
        ep.frames.len(),
        ep.joint_states.len(),
        events.last().map_or(0, |e| e.0 - t0) as f64 * 1e-9,
        cli.rate,
        pipeline.prefix(),
        if cli.zero_truth {
            ", world truth zeroed"
        } else {
            ""
        }
    );

    let start = Instant::now();
    let mut published = 0u64;
    for (t, _, event) in &events {
        let due = Duration::from_secs_f64((t - t0) as f64 * 1e-9 / cli.rate);
        loop {
            if shutdown::requested() {
                eprintln!("dpdl-replay: interrupted after {published} messages");
                return Ok(());
            }
            let left = due.saturating_sub(start.elapsed());
            if left.is_zero() {
                break;
            }
            out.joints.serve_late_joiners()?;
            out.truths.serve_late_joiners()?;
            std::thread::sleep(left.min(Duration::from_millis(20)));
        }
        out.publish(event, cli.zero_truth)?;
        published += 1;
    }
    eprintln!(
        "dpdl-replay: done, {published} messages in {:.2} s",
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
