//! Replay as a regression check: a recorded episode, played back into real oracle
//! perception and a real arbiter (no sim running), gives the same predicates for every
//! frame and the same operator sequence as the live run; played back into the learned
//! perception with its world truth zeroed, the same predicates as with the truth.

use dpdl_dataset::Episode;
use dpdl_rt::Pipeline;
use dpdl_test_support::release_bin as bin;
use dpdl_test_support::{Running, root};
use shm_types::topic;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("dpdl-replay-test-{}-{name}", std::process::id()))
}

fn spawn(name: &str, args: &[&str]) -> Running {
    Running::spawn(
        Command::new(bin(name))
            .current_dir(root())
            .args(args)
            .stderr(Stdio::null()),
    )
}

/// A recorder of the pick-sugar task's topics on prefix `p`, into `out`.
fn record_into(p: &str, out: &std::path::Path) -> Running {
    spawn(
        "dpdl-record",
        &[
            "--prefix",
            p,
            "--task",
            "pick-sugar",
            "--out",
            out.to_str().unwrap(),
        ],
    )
}

/// Plays `live` back with `dpdl-replay` and `args`, to its end.
fn replay_file(live: &std::path::Path, args: &[&str]) {
    let status = Command::new(env!("CARGO_BIN_EXE_dpdl-replay"))
        .current_dir(root())
        .arg(live)
        .args(args)
        .status()
        .unwrap();
    assert!(status.success());
}

fn stop(mut c: Running) {
    assert!(c.terminate().success());
}

/// Records a live lockstep pick-sugar episode (oracle perception) into `live`, under its
/// own prefix, with `args` for `dpdl-run`; returns the prefix.
fn record_live(live: &std::path::Path, label: &str, args: &[&str]) -> String {
    let prefix = format!("dpdl-test-{}-replay-{label}", std::process::id());
    let out = Command::new(bin("dpdl-run"))
        .current_dir(root())
        .args(["--mode", "lockstep", "--task", "pick-sugar", "--seed", "3"])
        .args(["--prefix", &prefix, "--timeout", "120", "--record"])
        .arg(live)
        .args(args)
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    prefix
}

#[test]
fn replaying_an_episode_reproduces_its_predicates_and_operators() {
    let live = tmp("live.mcap");
    let replayed = tmp("replayed.mcap");
    let prefix = record_live(&live, "live", &[]);

    // Perception, the arbiter and a recorder; replay in place of the sim.
    let p = format!("dpdl-test-{}-replay", std::process::id());
    let rec = record_into(&p, &replayed);
    let perception = spawn("dpdl-perception", &["--prefix", &p]);
    let arbiter = spawn("dpdl-arbiter", &["--prefix", &p, "--task", "pick-sugar"]);
    let watch = Pipeline::new(&p, "test").unwrap();
    let t0 = Instant::now();
    while watch.publishers(topic::OPERATOR).unwrap() == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the arbiter did not start"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(watch);
    replay_file(
        &live,
        &["--prefix", &p, "--wait-subscribers", "2", "--rate", "1.0"],
    );
    std::thread::sleep(Duration::from_millis(300));
    stop(arbiter);
    stop(perception);
    stop(rec);

    let a = Episode::open(&live).unwrap();
    let b = Episode::open(&replayed).unwrap();
    assert_eq!(b.frames.len(), a.frames.len());
    let by_tick = |e: &Episode| -> BTreeMap<u64, ([u64; 2], u32)> {
        e.predicates
            .iter()
            .map(|p| (p.header.trace.sim_tick, (p.truth, p.count)))
            .collect()
    };
    let (la, lb) = (by_tick(&a), by_tick(&b));
    assert!(
        lb.len() + 1 >= la.len(),
        "{} of {} frames answered",
        lb.len(),
        la.len()
    );
    for (tick, bits) in &lb {
        assert_eq!(la.get(tick), Some(bits), "predicates differ at tick {tick}");
    }
    assert_eq!(b.operator_sequence(), a.operator_sequence());
    for f in [live, replayed] {
        std::fs::remove_file(f).unwrap();
    }
    for prefix in [prefix, p] {
        let (alive, dead) = Pipeline::nodes_of(&prefix).unwrap();
        assert!(
            alive.is_empty() && dead.is_empty(),
            "left: {alive:?} {dead:?}"
        );
    }
}

/// The learned perception (the shipped V-TCN) on a replayed episode: the predicates it
/// publishes, to the probability, are the same whether the replay carries the recorded
/// world truth or one with everything but its header zeroed.
#[test]
fn the_learned_perception_gives_the_same_predicates_with_the_world_truth_zeroed() {
    let live = tmp("vtcn-live.mcap");
    // Frames at the V-TCN's 5 Hz: a frame's inference fits well inside its period, so no
    // frame is skipped and both replays give the model the same history.
    let live_prefix = record_live(&live, "vtcn-live", &["--record-rate", "5"]);
    let frames = Episode::open(&live).unwrap().frames.len();
    assert!(frames >= 10, "{frames} frames recorded");
    let replay = |label: &str, zero_truth: bool| -> BTreeMap<u64, Vec<f32>> {
        let p = format!("dpdl-test-{}-replay-vtcn-{label}", std::process::id());
        let out = tmp(&format!("vtcn-{label}.mcap"));
        let rec = record_into(&p, &out);
        let perception = spawn("dpdl-perception", &["--prefix", &p, "--backend", "vtcn"]);
        // Both listen before the replay starts: the recorder subscribes to RGB last, the
        // perception opens its writer after its readers.
        let watch = Pipeline::new(&p, "test").unwrap();
        let t0 = Instant::now();
        while watch.image_subscribers(topic::CAMERA_RGB).unwrap() < 2
            || watch.publishers(topic::PREDICATES).unwrap() == 0
        {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "{label}: not started"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        drop(watch);
        let mut args = vec!["--prefix", p.as_str(), "--rate", "1.0"];
        if zero_truth {
            args.push("--zero-truth");
        }
        replay_file(&live, &args);
        std::thread::sleep(Duration::from_millis(500));
        stop(perception);
        stop(rec);
        let ep = Episode::open(&out).unwrap();
        std::fs::remove_file(&out).unwrap();
        let (alive, dead) = Pipeline::nodes_of(&p).unwrap();
        assert!(
            alive.is_empty() && dead.is_empty(),
            "left: {alive:?} {dead:?}"
        );
        ep.predicates
            .iter()
            .map(|s| {
                (
                    s.header.trace.sim_tick,
                    s.probability[..s.count as usize].to_vec(),
                )
            })
            .collect()
    };
    let with = replay("truth", false);
    let zeroed = replay("zeroed", true);
    assert!(
        with.len() + 1 >= frames && zeroed.len() + 1 >= frames,
        "every frame answered: {} and {} of {frames}",
        with.len(),
        zeroed.len()
    );
    assert_eq!(with, zeroed, "the world truth changes nothing");
    // And the frames do: the learned predicates are not constant over the episode.
    let first = with.values().next().unwrap();
    assert!(with.values().any(|p| p != first));
    std::fs::remove_file(&live).unwrap();
    let (alive, dead) = Pipeline::nodes_of(&live_prefix).unwrap();
    assert!(
        alive.is_empty() && dead.is_empty(),
        "left: {alive:?} {dead:?}"
    );
}
