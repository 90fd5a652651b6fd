//! The second process of the cross-process tests: it plays one side of a conversation
//! over real iceoryx2 shared memory, chosen by subcommand, and says on stdout when it is
//! ready so the test never races it.

mod hostile;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use dpdl_rt::{Pipeline, StreamKind, shutdown};
use iceoryx2::prelude::*;
use shm_types::{
    ImageEncoding, ImageHeader, JointCommand, JointState, Topic, WorldTruth, service, topic,
};
use std::time::Duration;

#[derive(Parser)]
struct Args {
    /// Pipeline prefix to join.
    #[arg(long)]
    prefix: String,
    #[command(subcommand)]
    role: Role,
}

#[derive(Subcommand)]
enum Role {
    /// Answers every JointCommand with a JointState of the same positions and trace, and an
    /// RGB image of WIDTHxHEIGHT whose byte i is (i + command seq) % 251.
    Mirror {
        #[arg(long)]
        width: u32,
        #[arg(long)]
        height: u32,
        /// Commands to answer before exiting.
        #[arg(long)]
        count: u64,
    },
    /// Opens the joint-state service with the JointCommand payload type (a mismatch).
    WrongType,
    /// Publishes one WorldTruth (drawer opening = VALUE) on the state service, then serves
    /// late joiners until SIGTERM.
    HoldState {
        #[arg(long)]
        value: f64,
    },
    /// Publishes JointState messages at 200 Hz until SIGTERM.
    Stream,
    /// Sends malformed messages on SERVICE for a while (see `hostile.rs`), then runs the
    /// command after `--` if one is given: the real role it stood in for.
    Hostile {
        /// The service to attack, e.g. `robot/joint_command`.
        service: String,
        /// The pipeline configuration (for the domain's hash and tables).
        #[arg(long, default_value = "config/pipeline.toml")]
        config: std::path::PathBuf,
        /// How long to attack, s.
        #[arg(long, default_value_t = 3.0)]
        attack_s: f64,
        /// Messages per second.
        #[arg(long, default_value_t = 200.0)]
        hz: f64,
        /// The real role's command, started when the attack is over.
        #[arg(last = true)]
        then: Vec<String>,
    },
}

fn main() -> Result<()> {
    let args = Args::parse();
    let pipeline = Pipeline::new(&args.prefix, &format!("test-peer-{}", std::process::id()))?;
    match args.role {
        Role::Mirror {
            width,
            height,
            count,
        } => mirror(&pipeline, width, height, count),
        Role::WrongType => {
            // The shipped topics cannot pair a name with another payload, so this peer
            // declares its own, as a foreign process could: iceoryx2 refuses it.
            let mistyped = Topic::<JointCommand>::stream(service::JOINT_STATE);
            let r = pipeline.reader(mistyped, StreamKind::Queue(4));
            match r {
                Ok(_) => bail!("opening with the wrong type unexpectedly succeeded"),
                Err(e) => {
                    eprintln!("{e}");
                    std::process::exit(3)
                }
            }
        }
        Role::HoldState { value } => hold_state(&pipeline, value),
        Role::Stream => stream(&pipeline),
        Role::Hostile {
            service,
            config,
            attack_s,
            hz,
            then,
        } => {
            let result = hostile::run(&pipeline, &config, &service, attack_s, hz, &then);
            drop(pipeline);
            result
        }
    }
}

fn ready() {
    println!("ready");
}

fn mirror(pipeline: &Pipeline, width: u32, height: u32, count: u64) -> Result<()> {
    let commands = pipeline.reader(topic::JOINT_COMMAND, StreamKind::Queue(8))?;
    let states = pipeline.writer(topic::JOINT_STATE)?;
    let meta = ImageHeader::packed(width, height, ImageEncoding::Rgb8);
    let images = pipeline.image_writer(topic::CAMERA_RGB, meta.payload_len())?;
    let waitset = pipeline.waitset()?;
    let _guard = waitset.attach_notification(&commands)?;
    ready();
    let mut answered = 0;
    while answered < count && !shutdown::requested() {
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_secs(10),
            )
            .context("waiting for joint commands")?;
        let mut received = Vec::new();
        commands.drain(|c| received.push(*c))?;
        for c in received {
            let mut s = JointState {
                position: c.position,
                ..Default::default()
            };
            s.header.trace = c.header.trace;
            states.publish(&s)?;
            let mut m = meta;
            m.header.trace = c.header.trace;
            let k = c.header.seq as usize;
            images.publish_from_fn(&m, |i| ((i + k) % 251) as u8)?;
            answered += 1;
        }
    }
    Ok(())
}

fn hold_state(pipeline: &Pipeline, value: f64) -> Result<()> {
    let truth = pipeline.writer(topic::WORLD_TRUTH)?;
    let msg = WorldTruth {
        drawer_opening_m: value,
        ..Default::default()
    };
    truth.publish(&msg)?;
    let waitset = pipeline.waitset()?;
    let listener = truth
        .connect_listener()
        .context("state writers have a connect listener")?;
    let _guard = waitset.attach_notification(listener)?;
    ready();
    while !shutdown::requested() {
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_secs(1),
            )
            .context("waiting for readers")?;
        if truth.serve_late_joiners()? {
            eprintln!("served a late joiner");
        }
    }
    eprintln!("shutting down");
    Ok(())
}

fn stream(pipeline: &Pipeline) -> Result<()> {
    let states = pipeline.writer(topic::JOINT_STATE)?;
    let mut rate = dpdl_rt::RateLoop::new(dpdl_rt::MonotonicClock, 200.0)?;
    ready();
    while !shutdown::requested() {
        if rate.wait().is_some() {
            states.publish(&JointState::default())?;
        }
    }
    Ok(())
}
