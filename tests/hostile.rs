//! Hostile input on the wire: a realtime episode runs while `dpdl-test-peer hostile` sends
//! malformed messages on one service, and the pipeline must shrug it off: no process
//! exits, what is refused is counted and logged at a falling rate, the arm never gets a
//! non-finite or out-of-limit position (read back from the episode's recording), and the
//! task still succeeds once the attack is over.
//!
//! Services one role writes admit one publisher, so there the peer stands in for that role
//! during the attack and then starts it (`--role ROLE=dpdl-test-peer hostile ... -- CMD`);
//! disturbances and episode controls admit several writers and are attacked beside the
//! real ones.

use dpdl_kitchen::{KitchenConfig, Panda};
use dpdl_rt::Pipeline;
use dpdl_test_support::{printed, root};
use shm_types::topic;
use std::path::PathBuf;
use std::process::{Command, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// One realtime pipeline at a time: on 2 cores, parallel ones would test the machine.
static SERIAL: Mutex<()> = Mutex::new(());

fn peer() -> &'static str {
    env!("CARGO_BIN_EXE_dpdl-test-peer")
}

/// The roles' default commands (`config/pipeline.toml`), which the peer starts after the
/// attack when it stands in for one.
fn real_role(role: &str) -> &'static str {
    match role {
        "sim" => {
            "target/release/dpdl-sim --config {config} --prefix {prefix} --mode {mode} --seed {seed}"
        }
        "perception" => {
            "target/release/dpdl-perception --config {config} --prefix {prefix} --mode {mode} --backend {perception}"
        }
        "arbiter" => {
            "target/release/dpdl-arbiter --config {config} --prefix {prefix} --mode {mode} --task {task}"
        }
        "motion" => {
            "target/release/dpdl-motion --config {config} --prefix {prefix} --mode {mode} --policy {motion}"
        }
        other => panic!("no role {other}"),
    }
}

/// Where the attack comes from.
enum Attack {
    /// The peer stands in for `role`, the only writer of `service`.
    InsteadOf {
        role: &'static str,
        service: &'static str,
    },
    /// The peer writes `service` beside the real writers, once the arm moves.
    Beside { service: &'static str },
    /// As `Beside`, but the peer runs as another user (uid and gid `nobody`).
    AsAnotherUser { service: &'static str },
}

/// The user the other-user attack runs as.
const NOBODY: u32 = 65534;

struct Attacked {
    /// The peer's own output, when it ran beside the pipeline.
    peer: Option<std::io::Result<Output>>,
    /// The other user's live-swap request (`dpdl-run swap`), for `AsAnotherUser`.
    swap: Option<std::io::Result<Output>>,
    prefix: String,
    text: String,
    result: serde_json::Value,
    logs: PathBuf,
    record: PathBuf,
}

impl Attacked {
    /// A role's log.
    fn log(&self, role: &str) -> String {
        std::fs::read_to_string(self.logs.join(format!("{role}.log"))).unwrap_or_default()
    }

    /// The lines of `role`'s log that report a refusal of `what`.
    fn refusal_lines(&self, role: &str, what: &str) -> usize {
        let needle = format!("refusing {what}");
        self.log(role)
            .lines()
            .filter(|l| l.contains(&needle))
            .count()
    }

    /// What every attacked episode must show.
    fn survived(&self, task: &str) {
        assert_eq!(self.result["task"], task, "{}", self.text);
        assert_eq!(self.result["success"], true, "{}", self.text);
        assert_eq!(
            self.result["restarts"],
            serde_json::json!([]),
            "a role exited: {}",
            self.text
        );
        for role in ["sim", "perception", "arbiter", "motion"] {
            let log = self.log(role);
            assert!(!log.contains("panicked"), "{role} panicked:\n{log}");
            assert!(
                log.contains("stopped"),
                "{role} did not stop cleanly:\n{log}"
            );
        }
        let (alive, dead) = Pipeline::nodes_of(&self.prefix).unwrap();
        assert!(
            alive.is_empty() && dead.is_empty(),
            "left: {alive:?} {dead:?}"
        );
        // The arm never had a position it may not have, in any joint state recorded.
        let scene = KitchenConfig::load(root().join("config/kitchen.toml")).unwrap();
        let (lower, upper) = Panda::load(scene.urdf_path()).unwrap().position_limits();
        let episode = dpdl_dataset::Episode::open(&self.record).unwrap();
        assert!(episode.joint_states.len() > 100, "{}", self.text);
        for j in &episode.joint_states {
            for i in 0..9 {
                let q = j.position[i];
                assert!(
                    q.is_finite() && q >= lower[i] - 1e-6 && q <= upper[i] + 1e-6,
                    "joint {i} at {q} (limits {}..{}) at tick {}",
                    lower[i],
                    upper[i],
                    j.header.trace.sim_tick
                );
            }
        }
        let _ = std::fs::remove_file(&self.record);
    }

    /// `role` refused at least `at_least` messages (the count its stop line gives before
    /// `counted`) and logged refusals of `what` at a falling rate: a few lines for
    /// hundreds of messages. Which reasons the logged lines show depends on which messages
    /// arrive at the 1st, 2nd, 4th, ... refusal; every reason is unit-tested where it is
    /// decided.
    fn refused(&self, role: &str, what: &str, counted: &str, at_least: u64) {
        let log = self.log(role);
        let lines = self.refusal_lines(role, what);
        assert!(
            (1..=12).contains(&lines),
            "{lines} refusal lines of {what} in the {role} log:\n{log}"
        );
        let n = number_before(&log, counted)
            .unwrap_or_else(|| panic!("no `N {counted}` in the {role} log:\n{log}"));
        assert!(
            n >= at_least,
            "{n} {counted}, expected at least {at_least}:\n{log}"
        );
    }
}

/// The number just before the last `marker` in `text` ("... 284 joint commands, ...").
fn number_before(text: &str, marker: &str) -> Option<u64> {
    let at = text.rfind(marker)?;
    text[..at]
        .split_whitespace()
        .last()?
        .trim_start_matches('(')
        .parse()
        .ok()
}

/// Runs `task` (seed 0, realtime, recorded) under `attack`, for `attack_s`.
fn attacked(name: &str, task: &str, attack: Attack, attack_s: f64) -> Attacked {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let prefix = format!("dpdl-test-{}-hostile-{name}", std::process::id());
    let dir = std::env::temp_dir();
    let result = dir.join(format!("{prefix}.json"));
    let record = dir.join(format!("{prefix}.mcap"));
    let logs = root().join("target/runs").join(&prefix);
    let attack_s = attack_s.to_string();
    let mut run = Command::new(root().join("target/release/dpdl-run"));
    run.current_dir(root())
        .args(["--mode", "realtime", "--task", task, "--seed", "0"])
        .args(["--prefix", &prefix, "--timeout", "90", "--record-rate", "5"])
        .arg("--result")
        .arg(&result)
        .arg("--record")
        .arg(&record)
        .arg("--logs")
        .arg(&logs);
    let (output, peer_output, swap) = match attack {
        Attack::InsteadOf { role, service } => {
            let template = format!(
                "{role}={} --prefix {{prefix}} hostile {service} --attack-s {attack_s} -- {}",
                peer(),
                real_role(role)
            );
            (
                run.arg("--role").arg(template).output().unwrap(),
                None,
                None,
            )
        }
        Attack::Beside { service } | Attack::AsAnotherUser { service } => {
            let child = run
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            wait_until_moving(&prefix);
            let mut hostile = Command::new(peer());
            hostile.current_dir(root()).args([
                "--prefix",
                &prefix,
                "hostile",
                service,
                "--attack-s",
                &attack_s,
            ]);
            if matches!(attack, Attack::AsAnotherUser { .. }) {
                use std::os::unix::process::CommandExt;
                hostile
                    .uid(NOBODY)
                    .gid(NOBODY)
                    .env("XDG_RUNTIME_DIR", "/tmp");
            }
            let peer_output = hostile.output();
            // The other user also asks for a live swap of perception (to a command of
            // its own): the request goes through the run's owner-only swap service.
            let swap = matches!(attack, Attack::AsAnotherUser { .. }).then(|| {
                use std::os::unix::process::CommandExt;
                Command::new(root().join("target/release/dpdl-run"))
                    .current_dir(root())
                    .args(["swap", "perception", "--prefix", &prefix])
                    .args(["--", "/bin/true"])
                    .uid(NOBODY)
                    .gid(NOBODY)
                    .env("XDG_RUNTIME_DIR", "/tmp")
                    .output()
            });
            if matches!(attack, Attack::Beside { .. }) {
                let out = peer_output.as_ref().unwrap();
                assert!(out.status.success(), "the hostile peer failed: {out:?}");
            }
            (child.wait_with_output().unwrap(), Some(peer_output), swap)
        }
    };
    let text = printed(&output);
    assert_eq!(output.status.code(), Some(0), "dpdl-run failed:\n{text}");
    let result = serde_json::from_str(&std::fs::read_to_string(&result).unwrap()).unwrap();
    Attacked {
        peer: peer_output,
        swap,
        prefix,
        text,
        result,
        logs,
        record,
    }
}

/// Waits until the pipeline's arm moves (its joint state shows a velocity).
fn wait_until_moving(prefix: &str) {
    // The supervisor refuses a prefix that has live nodes: join only once it is there.
    let run_node = format!("{prefix}/run");
    let end = Instant::now() + Duration::from_secs(20);
    while Instant::now() < end && !Pipeline::nodes_of(prefix).unwrap().0.contains(&run_node) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let watcher = Pipeline::new(prefix, "hostile-test-watcher").unwrap();
    let joints = watcher
        .reader(topic::JOINT_STATE, dpdl_rt::StreamKind::State)
        .unwrap();
    let end = Instant::now() + Duration::from_secs(60);
    while Instant::now() < end {
        if let Some(j) = joints.latest().unwrap()
            && j.velocity[..7].iter().any(|v| v.abs() > 0.05)
        {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    panic!("the arm of {prefix} never moved");
}

#[test]
fn joint_commands_of_nan_inf_beyond_the_limits_and_jumps_are_refused_by_the_sim() {
    let a = attacked(
        "joint-command",
        "pick-sugar",
        Attack::InsteadOf {
            role: "motion",
            service: shm_types::service::JOINT_COMMAND,
        },
        3.0,
    );
    a.survived("pick-sugar");
    a.refused("sim", "a joint command", " joint commands,", 50);
}

#[test]
fn predicate_states_with_no_probabilities_or_another_table_are_refused_by_the_arbiter() {
    let a = attacked(
        "predicates",
        "pick-sugar",
        Attack::InsteadOf {
            role: "perception",
            service: shm_types::service::PREDICATES,
        },
        3.0,
    );
    a.survived("pick-sugar");
    a.refused(
        "arbiter",
        "a predicate state",
        " predicate states refused",
        50,
    );
    // Nothing was planned on them.
    let arbiter = a.log("arbiter");
    assert!(arbiter.contains("stopped (0 replans"), "{arbiter}");
}

#[test]
fn operator_commands_beyond_the_table_or_of_unknown_status_are_refused_by_motion() {
    let a = attacked(
        "operator",
        "pick-sugar",
        Attack::InsteadOf {
            role: "arbiter",
            service: shm_types::service::OPERATOR,
        },
        3.0,
    );
    a.survived("pick-sugar");
    a.refused(
        "motion",
        "an operator command",
        " operator commands refused",
        50,
    );
    // The supervisor's own report is not fooled either.
    assert_eq!(a.result["replans"], 0, "{}", a.text);
    assert_eq!(
        a.result["operators"].as_array().unwrap().len(),
        4,
        "{}",
        a.text
    );
    assert!(
        a.text.contains("dpdl-run: refusing an operator command"),
        "{}",
        a.text
    );
}

#[test]
fn camera_images_that_disagree_with_their_headers_are_refused_by_perception_and_recorder() {
    let a = attacked(
        "image",
        "pick-sugar",
        Attack::InsteadOf {
            role: "sim",
            service: shm_types::service::CAMERA_RGB,
        },
        2.0,
    );
    a.survived("pick-sugar");
    a.refused("perception", "a camera image", " images refused", 50);
    a.refused("record", "a camera image", " images refused", 50);
}

#[test]
fn disturbances_of_unknown_kinds_objects_and_impossible_poses_are_refused_by_the_sim() {
    let a = attacked(
        "disturbance",
        "put-away-sugar",
        Attack::Beside {
            service: shm_types::service::DISTURBANCE,
        },
        2.0,
    );
    a.survived("put-away-sugar");
    a.refused("sim", "a disturbance", " disturbances and", 50);
}

#[test]
fn stale_and_malformed_episode_controls_are_refused_by_the_sim() {
    let a = attacked(
        "episode",
        "put-away-sugar",
        Attack::Beside {
            service: shm_types::service::EPISODE,
        },
        2.0,
    );
    a.survived("put-away-sugar");
    a.refused("sim", "an episode control", " episode controls refused", 50);
    let sim = a.log("sim");
    assert!(
        !sim.contains("reset (seed"),
        "a hostile reset was taken:\n{sim}"
    );
}

#[test]
fn another_user_cannot_join_the_pipeline_to_send_it_anything() {
    // SAFETY: geteuid(2) has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        println!("skipped: only root can run the peer as another user");
        return;
    }
    let a = attacked(
        "other-user",
        "put-away-sugar",
        Attack::AsAnotherUser {
            service: shm_types::service::DISTURBANCE,
        },
        1.0,
    );
    a.survived("put-away-sugar");
    let peer = match a.peer.as_ref().unwrap() {
        Ok(out) => out,
        // The checkout is not readable by that user: nothing to show here.
        Err(e) => {
            println!("skipped: the peer cannot be started as uid {NOBODY}: {e}");
            return;
        }
    };
    let err = String::from_utf8_lossy(&peer.stderr);
    assert!(
        !peer.status.success(),
        "the other user's peer joined: {err}"
    );
    assert!(err.contains("cannot create node"), "{err}");
    // Nothing it could have sent arrived.
    assert_eq!(
        number_before(&a.log("sim"), " disturbances and"),
        Some(0),
        "{}",
        a.log("sim")
    );
    // Nor could it swap a role: it cannot reach the run's swap service.
    let swap = match a.swap.as_ref().unwrap() {
        Ok(out) => out,
        Err(e) => {
            println!("skipped the swap: dpdl-run cannot be started as uid {NOBODY}: {e}");
            return;
        }
    };
    let err = String::from_utf8_lossy(&swap.stderr);
    assert!(
        !swap.status.success(),
        "the other user's swap was taken: {err}"
    );
    assert!(err.contains("cannot create node"), "{err}");
    assert_eq!(a.result["swaps"], serde_json::json!([]), "{}", a.text);
}
