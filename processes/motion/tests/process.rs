//! `dpdl-motion` as a real process: bad arguments are refused before anything starts, and
//! with no sim it sends nothing and stops cleanly on SIGTERM, leaving nothing of its pipeline behind. (Driving the arm is
//! tested with the whole pipeline in processes/run/tests.)

use dpdl_test_support::{Running, root};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn motion() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_dpdl-motion"));
    c.current_dir(root());
    c
}

#[test]
fn unknown_policy_mode_and_prefix_are_refused_input() {
    for (args, says) in [
        (vec!["--policy", "crystal-ball"], "expected expert"),
        (vec!["--mode", "sometimes"], "expected realtime or lockstep"),
        (vec!["--prefix", "no spaces"], "--prefix"),
    ] {
        let out = motion().args(&args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{args:?}: {err}");
    }
}

#[test]
fn it_waits_for_a_sim_and_stops_cleanly_on_sigterm() {
    let prefix = format!("dpdl-test-{}-motion", std::process::id());
    let child = Running::spawn(
        motion()
            .args(["--prefix", &prefix])
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    );
    let end = Instant::now() + Duration::from_secs(10);
    while Instant::now() < end && dpdl_rt::Pipeline::nodes_of(&prefix).unwrap().0.is_empty() {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(
        dpdl_rt::Pipeline::nodes_of(&prefix).unwrap().0,
        [format!("{prefix}/motion")]
    );
    let out = child.terminate_with_output();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("dpdl-motion: stopped (0 joint commands sent, 0 operator commands refused)"),
        "{err}"
    );
    let (alive, dead) = dpdl_rt::Pipeline::nodes_of(&prefix).unwrap();
    assert!(alive.is_empty() && dead.is_empty());
}

#[test]
fn a_query_log_is_refused_for_the_expert_and_not_left_behind_by_a_model_that_fails_to_open() {
    let log = std::env::temp_dir().join(format!("dpdl-motion-query-log-{}", std::process::id()));
    let _ = std::fs::remove_file(&log);
    let log_arg = log.to_str().unwrap();
    let out = motion()
        .args(["--policy", "expert", "--query-log", log_arg])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("only a learned policy"), "{err}");
    assert!(
        !log.exists(),
        "the expert's refusal wrote {}",
        log.display()
    );
    let out = motion()
        .args(["--policy", "vtcn", "--model", "/nonexistent/model"])
        .args(["--query-log", log_arg])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/model"), "{err}");
    assert!(
        !log.exists(),
        "a model that did not open left {}",
        log.display()
    );
}

#[test]
fn detours_are_refused_for_a_learned_policy_and_outside_their_range() {
    for (policy, rad, says) in [
        (
            "vtcn",
            "0.1",
            "--detour-rad: only the expert's demonstrations detour",
        ),
        (
            "expert",
            "0.9",
            "detour amplitude 0.9 rad is not within 0..=0.5",
        ),
    ] {
        let out = motion()
            .args(["--policy", policy, "--detour-rad", rad])
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{err}");
    }
}

#[test]
fn an_ask_window_is_refused_for_the_expert_and_outside_zero_to_one() {
    for (policy, share, says) in [
        (
            "expert",
            "0.3",
            "--ask-until-progress: only a learned policy (vtcn, single) is queried",
        ),
        ("vtcn", "1.5", "--ask-until-progress 1.5: a share in [0, 1]"),
    ] {
        let out = motion()
            .args(["--policy", policy, "--ask-until-progress", share])
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{err}");
    }
}
