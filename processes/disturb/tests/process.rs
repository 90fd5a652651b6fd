//! `dpdl-disturb` as a real process: bad requests are refused before anything is sent,
//! and each disturbance changes the sim's world truth as asked (a real `dpdl-sim`).

use dpdl_rt::{Pipeline, StreamKind};
use dpdl_test_support::{Running, release_bin, root};
use shm_types::topic;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn disturb(prefix: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dpdl-disturb"))
        .current_dir(root())
        .args(["--prefix", prefix])
        .args(args)
        .output()
        .unwrap()
}

fn refused(prefix: &str, args: &[&str], says: &str) {
    let out = disturb(prefix, args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert!(err.contains(says), "{args:?}: {err}");
    // Refused before any port was opened: the pipeline never saw this process.
    let (alive, dead) = Pipeline::nodes_of(prefix).unwrap();
    assert!(alive.is_empty() && dead.is_empty(), "{alive:?} {dead:?}");
}

#[test]
fn bad_requests_are_refused_and_nothing_is_sent() {
    let prefix = format!("dpdl-test-{}-disturb-bad", std::process::id());
    refused(
        &prefix,
        &["teleport", "--object", "teapot", "--random"],
        "unknown object `teapot`",
    );
    refused(
        &prefix,
        &["teleport", "--object", "sugar_box", "--to", "3.0,0.0,0.8"],
        "not over the counter top",
    );
    refused(
        &prefix,
        &["teleport", "--object", "sugar_box", "--to", "0.6,0.1,0.2"],
        "rests on the counter",
    );
    refused(&prefix, &["open-drawer", "--opening", "0.9"], "--opening");
    let bad = std::env::temp_dir().join(format!("{prefix}.toml"));
    std::fs::write(
        &bad,
        "description = \"x\"\ntask = \"pick-spam\"\n[[event]]\nsim_time_s = 1.0\naction = \"juggle\"\n",
    )
    .unwrap();
    refused(
        &prefix,
        &["scenario", bad.to_str().unwrap()],
        "unknown action `juggle`",
    );
    std::fs::write(
        &bad,
        "description = \"x\"\ntask = \"pick-spam\"\n[[event]]\nwhen = 3\n",
    )
    .unwrap();
    refused(
        &prefix,
        &["scenario", bad.to_str().unwrap()],
        &bad.display().to_string(),
    );
    // Well-formed, but no sim runs: nothing is sent, and it says so.
    let out = disturb(&prefix, &["--wait-s", "0.5", "close-drawer"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no sim is running"));
}

/// The truth once a disturbance with an id of at least `id_at_least` is applied, after
/// 150 ms more to settle (disturbance ids are the sender's CLOCK_MONOTONIC time, so each is
/// larger than the one before).
fn settled(
    truths: &dpdl_rt::Reader<shm_types::WorldTruth>,
    id_at_least: u64,
) -> shm_types::WorldTruth {
    let end = Instant::now() + Duration::from_secs(10);
    loop {
        assert!(
            Instant::now() < end,
            "no truth after disturbance {id_at_least}"
        );
        if let Some(t) = truths.latest().unwrap()
            && t.header.trace.disturbance_id >= id_at_least
        {
            std::thread::sleep(Duration::from_millis(150));
            return truths.latest().unwrap().unwrap();
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Runs `dpdl-disturb args` on `prefix`, which must succeed; returns what it printed.
fn ok(prefix: &str, args: &[&str]) -> String {
    let out = disturb(prefix, args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

#[test]
fn each_disturbance_changes_the_world_truth_as_asked() {
    let prefix = format!("dpdl-test-{}-disturb", std::process::id());
    let _sim = Running::spawn(
        Command::new(release_bin("dpdl-sim"))
            .current_dir(root())
            .args(["--prefix", &prefix, "--mode", "realtime", "--seed", "2"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let watcher = Pipeline::new(&prefix, "test").unwrap();
    let truths = watcher
        .reader(topic::WORLD_TRUTH, StreamKind::State)
        .unwrap();
    let settled = |id_at_least: u64| settled(&truths, id_at_least);
    let ok = |args: &[&str]| ok(&prefix, args);
    let said = ok(&[
        "teleport",
        "--object",
        "sugar_box",
        "--to",
        "0.62,0.2,0.7834,0.5",
    ]);
    assert!(said.contains("teleport sugar_box"), "{said}");
    let t = settled(1);
    let p = t.object_pose[0].position_m;
    assert!(
        (p[0] - 0.62).abs() < 0.005 && (p[1] - 0.2).abs() < 0.005,
        "{p:?}"
    );
    let id = t.header.trace.disturbance_id;
    ok(&["open-drawer"]);
    let t = settled(id + 1);
    assert!(
        (t.drawer_opening_m - 0.25).abs() < 0.005,
        "{}",
        t.drawer_opening_m
    );
    let id = t.header.trace.disturbance_id;
    ok(&["close-drawer"]);
    let t = settled(id + 1);
    assert!(t.drawer_opening_m < 0.005, "{}", t.drawer_opening_m);
    let id = t.header.trace.disturbance_id;
    let before = t.object_pose[1].position_m;
    ok(&[
        "--seed",
        "4",
        "teleport",
        "--object",
        "potted_meat_can",
        "--random",
    ]);
    let t = settled(id + 1);
    let after = t.object_pose[1].position_m;
    assert!(
        ((after[0] - before[0]).powi(2) + (after[1] - before[1]).powi(2)).sqrt() > 0.01,
        "{before:?} -> {after:?}"
    );
    assert!(
        (after[2] - (0.74 + 0.0775 / 2.0)).abs() < 0.005,
        "resting on the counter: {after:?}"
    );
    ok(&["drop"]);
    assert_eq!(
        settled(t.header.trace.disturbance_id + 1).attached_object,
        shm_types::NO_OBJECT
    );
}
