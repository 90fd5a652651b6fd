//! The whole pipeline as real OS processes over real iceoryx2 shared memory: episodes in
//! lockstep through `dpdl-run` (what `scripts/run-pipeline` runs), and motion's watchdog
//! in real time when the arbiter goes away and comes back.

use dpdl_rt::{Pipeline, StreamKind};
use dpdl_test_support::release_bin as bin;
use dpdl_test_support::{Running, TestConfig, printed, python, root};
use shm_types::{OperatorStatus, topic};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A role's binary, built by `cargo test --workspace --release` (which builds every
/// binary of the workspace before any test runs).
/// Runs one lockstep episode through `dpdl-run` and returns its result JSON.
fn episode(task: &str, seed: u64) -> serde_json::Value {
    episode_with(task, seed, &[])
}

/// [`episode`] with more `dpdl-run` arguments.
fn episode_with(task: &str, seed: u64, extra: &[&str]) -> serde_json::Value {
    for role in ["dpdl-sim", "dpdl-perception", "dpdl-arbiter", "dpdl-motion"] {
        bin(role);
    }
    // Unique per call: tests run in parallel and some run the same task twice.
    static RUNS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = RUNS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let prefix = format!("dpdl-test-{}-{task}-{n}", std::process::id());
    let result = std::env::temp_dir().join(format!("{prefix}.json"));
    let out = Command::new(env!("CARGO_BIN_EXE_dpdl-run"))
        .current_dir(root())
        .args([
            "--mode",
            "lockstep",
            "--task",
            task,
            "--seed",
            &seed.to_string(),
        ])
        .args(["--prefix", &prefix, "--timeout", "120", "--result"])
        .arg(&result)
        .args(extra)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    println!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(out.status.code(), Some(0), "dpdl-run failed");
    // A clean shutdown: every process of the run is gone, and so is its shared memory.
    let (alive, dead) = Pipeline::nodes_of(&prefix).unwrap();
    assert!(
        alive.is_empty() && dead.is_empty(),
        "left: {alive:?} {dead:?}"
    );
    assert!(!text.contains("killed"), "a role had to be killed");
    serde_json::from_str(&std::fs::read_to_string(&result).unwrap()).unwrap()
}

#[test]
fn pick_sugar_succeeds_in_lockstep_and_shuts_down_cleanly() {
    let r = episode("pick-sugar", 0);
    assert_eq!(r["success"], true);
    let ops: Vec<&str> = r["operators"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o.as_str().unwrap())
        .collect();
    assert_eq!(
        ops,
        [
            "(approach-obj sugar_box)",
            "(cage-obj sugar_box)",
            "(grasp-obj sugar_box)",
            "(lift-obj sugar_box)"
        ]
    );
    assert!(r["sim_time_s"].as_f64().unwrap() > 1.0);
}

#[test]
fn open_drawer_succeeds_in_lockstep_and_shuts_down_cleanly() {
    let r = episode("open-drawer", 0);
    assert_eq!(r["success"], true);
    let ops = r["operators"].as_array().unwrap();
    assert_eq!(ops.first().unwrap(), "(approach-drawer)");
    assert_eq!(ops.last().unwrap(), "(back-off)");
}

#[test]
fn a_can_teleported_while_caged_makes_the_arbiter_fall_back_and_the_pick_succeeds() {
    let r = episode_with("pick-spam", 0, &["--scenario", "reactive-pick"]);
    assert_eq!(r["success"], true);
    let ops: Vec<&str> = r["operators"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o.as_str().unwrap())
        .collect();
    // Cage, the can is taken away, approach again, cage again, grasp, lift.
    assert_eq!(
        ops,
        [
            "(approach-obj potted_meat_can)",
            "(cage-obj potted_meat_can)",
            "(approach-obj potted_meat_can)",
            "(cage-obj potted_meat_can)",
            "(grasp-obj potted_meat_can)",
            "(lift-obj potted_meat_can)"
        ]
    );
}

#[test]
fn a_scenario_triggered_from_the_world_truth_teleports_the_can_while_it_is_caged() {
    // What a run with no arbiter (`--motion single`) uses: the teleport fires when
    // cage-obj's precondition holds in the truth. Run with the Oracle here, so that the
    // arbiter's choices show when it fired: the same fall-back as with its own trigger.
    let disturb = "disturb=target/release/dpdl-disturb --config {config} --prefix {prefix} --seed {seed} --wait-s 60 scenario {scenario} --operators truth";
    let r = episode_with(
        "pick-spam",
        0,
        &["--scenario", "reactive-pick", "--role", disturb],
    );
    assert_eq!(r["success"], true);
    let ops: Vec<&str> = (r["operators"].as_array().unwrap().iter())
        .map(|o| o.as_str().unwrap())
        .collect();
    assert_eq!(
        &ops[..3],
        [
            "(approach-obj potted_meat_can)",
            "(cage-obj potted_meat_can)",
            "(approach-obj potted_meat_can)",
        ],
        "the can was taken away while caged: {ops:?}"
    );
}

#[test]
fn the_python_example_node_stands_in_for_the_oracle_and_decides_the_same() {
    let Some(python) = python() else {
        eprintln!("skipped: no Python with the iceoryx2 and numpy packages (set DPDL_PYTHON)");
        return;
    };
    let role = format!(
        "perception={python} examples/python/oracle_perception.py --config {{config}} --prefix {{prefix}}"
    );
    let from_python = episode_with("put-away-sugar", 1, &["--role", &role]);
    let from_rust = episode("put-away-sugar", 1);
    assert_eq!(from_python["success"], true);
    // Lockstep is a pure function of the seed: the same predicates give the same
    // decisions at the same ticks, so the two runs agree to the tick.
    assert_eq!(from_python["operators"], from_rust["operators"]);
    assert_eq!(from_python["sim_time_s"], from_rust["sim_time_s"]);
}

#[test]
fn bad_arguments_exit_2_and_start_nothing() {
    for args in [
        vec!["--task", "no-such-task"],
        vec!["--mode", "sometimes"],
        vec!["--perception", "crystal-ball"],
        vec!["--role", "planner=my-planner"],
        vec!["--role", "perception"],
    ] {
        let prefix = format!("dpdl-test-{}-bad", std::process::id());
        let out = Command::new(env!("CARGO_BIN_EXE_dpdl-run"))
            .current_dir(root())
            .args(&args)
            .args(["--prefix", &prefix])
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(!String::from_utf8_lossy(&out.stderr).is_empty());
        let (alive, dead) = Pipeline::nodes_of(&prefix).unwrap();
        assert!(alive.is_empty() && dead.is_empty());
    }
}

#[test]
fn an_eval_whose_episode_cannot_start_says_why_and_fails() {
    bin("dpdl-sim");
    bin("dpdl-perception");
    bin("dpdl-arbiter");
    let motion = bin("dpdl-motion");
    let role = format!(
        "motion={} --config {{config}} --prefix {{prefix}} --mode {{mode}} --policy {{motion}} --model /nonexistent/model",
        motion.display()
    );
    let out = Command::new(env!("CARGO_BIN_EXE_dpdl-run"))
        .current_dir(root())
        .args([
            "eval",
            "--motion",
            "vtcn",
            "--tasks",
            "pick-sugar",
            "--seeds",
            "1",
        ])
        .args(["--jobs", "1", "--max-sim-s", "5", "--role", &role])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(text.contains("1 episode(s) could not be run"), "{text}");
    assert!(text.contains("/nonexistent/model"), "{text}");
}

#[test]
fn a_bad_value_in_a_librarys_table_is_refused_before_any_role_starts() {
    // rt carries `[arbiter]` and `[motion]` unread; the supervisor reads both with their
    // owners' types before it starts anything.
    for (key, value, named) in [
        (
            "arbiter.search",
            toml::Value::from("dijkstra"),
            "arbiter.search",
        ),
        (
            "motion.speed_scale",
            toml::Value::from(2.0),
            "motion.speed_scale",
        ),
    ] {
        let prefix = format!("dpdl-test-{}-table", std::process::id());
        let config = TestConfig::shipped().set(key, value).write(&prefix);
        let out = Command::new(env!("CARGO_BIN_EXE_dpdl-run"))
            .current_dir(root())
            .arg("--config")
            .arg(&config)
            .args(["--prefix", &prefix])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(&format!("key `{named}`")), "{err}");
        assert!(err.contains(&config.display().to_string()), "{err}");
        let (alive, dead) = Pipeline::nodes_of(&prefix).unwrap();
        assert!(alive.is_empty() && dead.is_empty());
    }
}

/// Starts a realtime open-drawer run through `dpdl-run` and returns it once the arm moves
/// (the run refuses to start beside live nodes of its prefix, so the watching node joins
/// only once the run's own node is up, and leaves before returning).
fn realtime_run_once_moving(prefix: &str, result: &std::path::Path) -> Child {
    for role in ["dpdl-sim", "dpdl-perception", "dpdl-arbiter", "dpdl-motion"] {
        bin(role);
    }
    let run = Command::new(env!("CARGO_BIN_EXE_dpdl-run"))
        .current_dir(root())
        .args([
            "--task",
            "open-drawer",
            "--seed",
            "0",
            "--prefix",
            prefix,
            "--result",
        ])
        .arg(result)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let end = Instant::now() + Duration::from_secs(10);
    let run_node = format!("{prefix}/run");
    while Instant::now() < end && !Pipeline::nodes_of(prefix).unwrap().0.contains(&run_node) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let watcher = Pipeline::new(prefix, "test").unwrap();
    let joints = watcher
        .reader(topic::JOINT_STATE, StreamKind::State)
        .unwrap();
    let end = Instant::now() + Duration::from_secs(30);
    let mut moving = false;
    while Instant::now() < end && !moving {
        moving = joints
            .latest()
            .unwrap()
            .is_some_and(|j| j.velocity[..7].iter().any(|v| v.abs() > 0.05));
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(moving, "the arm never moved");
    run
}

/// The pid of the `program` process of the pipeline `prefix`, by its command line in /proc.
fn pid_of(program: &str, prefix: &str) -> i32 {
    std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter_map(|e| {
            let pid: i32 = e.file_name().to_str()?.parse().ok()?;
            let cmdline = std::fs::read(e.path().join("cmdline")).ok()?;
            let words: Vec<String> = cmdline
                .split(|b| *b == 0)
                .map(|w| String::from_utf8_lossy(w).to_string())
                .collect();
            let is_it = words.first().is_some_and(|w| w.ends_with(program))
                && words
                    .windows(2)
                    .any(|w| w[0] == "--prefix" && w[1] == prefix);
            is_it.then_some(pid)
        })
        .next()
        .unwrap_or_else(|| panic!("the {program} process of {prefix}"))
}

/// Waits for a run started by [`realtime_run_once_moving`], checks that it succeeded and
/// left no node of its prefix, and returns its output and its result JSON.
fn succeeded_cleanly(
    run: Child,
    prefix: &str,
    result: &std::path::Path,
) -> (String, serde_json::Value) {
    let out = run.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    println!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(out.status.code(), Some(0));
    let (alive, dead) = Pipeline::nodes_of(prefix).unwrap();
    assert!(
        alive.is_empty() && dead.is_empty(),
        "left: {alive:?} {dead:?}"
    );
    let r = serde_json::from_str(&std::fs::read_to_string(result).unwrap()).unwrap();
    (text, r)
}

/// Roles started by hand, so that one of them can be stopped and started again (each
/// gets SIGTERM when dropped).
struct Roles {
    prefix: String,
    children: Vec<(&'static str, Running)>,
}

impl Roles {
    fn log_path(&self, role: &str) -> PathBuf {
        std::env::temp_dir().join(format!("{}-{role}.log", self.prefix))
    }

    fn start(&mut self, role: &'static str, program: &str, extra: &[&str]) {
        let log = std::fs::File::create(self.log_path(role)).unwrap();
        let child = Running::spawn(
            Command::new(bin(program))
                .current_dir(root())
                .args(["--prefix", &self.prefix])
                .args(extra)
                .stdin(Stdio::null())
                .stdout(log.try_clone().unwrap())
                .stderr(log),
        );
        self.children.push((role, child));
    }

    fn stop(&mut self, role: &str) {
        let i = self.children.iter().position(|(r, _)| *r == role).unwrap();
        let (_, mut c) = self.children.remove(i);
        assert!(c.terminate().success(), "{role} stopped cleanly");
    }

    fn log(&self, role: &str) -> String {
        std::fs::read_to_string(self.log_path(role)).unwrap()
    }
}

#[test]
fn motion_holds_the_arm_while_the_arbiter_is_gone_and_resumes_when_it_is_back() {
    let prefix = format!("dpdl-test-{}-watchdog", std::process::id());
    let mut roles = Roles {
        prefix: prefix.clone(),
        children: Vec::new(),
    };
    let watcher = Pipeline::new(&prefix, "test").unwrap();
    let joints = watcher
        .reader(topic::JOINT_STATE, StreamKind::State)
        .unwrap();
    let operators = watcher
        .reader(topic::OPERATOR, StreamKind::Queue(64))
        .unwrap();
    let arbiter_args = ["--task", "open-drawer", "--mode", "realtime"];
    roles.start("perception", "dpdl-perception", &[]);
    roles.start("arbiter", "dpdl-arbiter", &arbiter_args);
    roles.start("motion", "dpdl-motion", &["--mode", "realtime"]);
    roles.start("sim", "dpdl-sim", &["--mode", "realtime", "--seed", "0"]);

    // Wait until the arm is on its way (approaching the drawer takes about 2 s).
    let end = Instant::now() + Duration::from_secs(20);
    let mut moving = false;
    while Instant::now() < end && !moving {
        if let Some(j) = joints.latest().unwrap() {
            moving = j.velocity[..7].iter().any(|v| v.abs() > 0.05);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(
        moving,
        "the arm never moved; motion log:\n{}",
        roles.log("motion")
    );
    roles.stop("arbiter");
    // Past the watchdog's 0.5 s (and a smooth stop), the arm is held still ...
    std::thread::sleep(Duration::from_millis(1200));
    let held = joints.latest().unwrap().expect("joint states");
    std::thread::sleep(Duration::from_millis(500));
    let later = joints.latest().unwrap().expect("joint states");
    assert!(later.header.seq > held.header.seq, "the sim kept running");
    let drift = (0..7)
        .map(|i| (later.position[i] - held.position[i]).abs())
        .fold(0.0, f64::max);
    assert!(drift < 1e-9, "the arm moved by {drift} rad while held");
    let log = roles.log("motion");
    assert!(
        log.contains("watchdog: holding the arm: operator stream"),
        "{log}"
    );
    // ... and with the arbiter back, the task goes on to its goal.
    operators.drain(|_| {}).unwrap();
    roles.start("arbiter", "dpdl-arbiter", &arbiter_args);
    let end = Instant::now() + Duration::from_secs(60);
    let mut reached = false;
    while Instant::now() < end && !reached {
        operators
            .drain(|o| reached |= o.status() == Some(OperatorStatus::GoalReached))
            .unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        reached,
        "no goal after the arbiter came back; motion log:\n{}",
        roles.log("motion")
    );
    for role in ["sim", "motion", "arbiter", "perception"] {
        roles.stop(role);
    }
}

#[test]
fn motion_killed_mid_episode_is_restarted_and_the_task_completes() {
    let prefix = format!("dpdl-test-{}-crash", std::process::id());
    let result = std::env::temp_dir().join(format!("{prefix}.json"));
    // Once the arm moves, kill -9 the motion process of this run.
    let run = realtime_run_once_moving(&prefix, &result);
    let pid = pid_of("dpdl-motion", &prefix);
    // SAFETY: kill(2) on a process of this test's own pipeline.
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let (text, r) = succeeded_cleanly(run, &prefix, &result);
    assert!(
        text.contains("the motion role exited (signal: 9 (SIGKILL)); restarted it"),
        "{text}"
    );
    assert_eq!(r["restarts"], serde_json::json!(["motion"]));
}

#[test]
fn perception_swapped_live_mid_episode_and_the_task_completes() {
    let prefix = format!("dpdl-test-{}-swap", std::process::id());
    let result = std::env::temp_dir().join(format!("{prefix}.json"));
    let run = realtime_run_once_moving(&prefix, &result);
    // A command that cannot start is refused before the running perception is stopped.
    let refused = Command::new(env!("CARGO_BIN_EXE_dpdl-run"))
        .current_dir(root())
        .args(["swap", "perception", "--prefix", &prefix, "--"])
        .args(["target/release/no-such-perception", "--prefix", "{prefix}"])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(
        refused.status.code(),
        Some(2),
        "a refused swap exits 2: {said}"
    );
    assert!(said.contains("no-such-perception not found"), "{said}");
    let swap = Command::new(env!("CARGO_BIN_EXE_dpdl-run"))
        .current_dir(root())
        .args(["swap", "perception", "--prefix", &prefix, "--"])
        .args([
            "target/release/dpdl-perception",
            "--config",
            "{config}",
            "--prefix",
            "{prefix}",
        ])
        .output()
        .unwrap();
    assert!(
        swap.status.success(),
        "{}",
        String::from_utf8_lossy(&swap.stderr)
    );
    let (text, r) = succeeded_cleanly(run, &prefix, &result);
    assert!(
        text.contains("swapped the perception role for: target/release/dpdl-perception"),
        "{text}"
    );
    assert!(
        text.contains(
            "refusing to swap the perception role for target/release/no-such-perception --prefix"
        ) && text.contains("not found; the running one goes on"),
        "{text}"
    );
    assert_eq!(r["swaps"].as_array().unwrap().len(), 1);
    assert_eq!(r["restarts"], serde_json::json!([]));
}

#[test]
fn the_sim_killed_mid_episode_ends_the_run_with_its_reason_and_leaves_no_shared_memory() {
    let prefix = format!("dpdl-test-{}-sim-killed", std::process::id());
    let result = std::env::temp_dir().join(format!("{prefix}.json"));
    let run = realtime_run_once_moving(&prefix, &result);
    // SAFETY: kill(2) on a process of this test's own pipeline.
    unsafe { libc::kill(pid_of("dpdl-sim", &prefix), libc::SIGKILL) };
    let out = run.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    println!("{text}{}", String::from_utf8_lossy(&out.stderr));
    // The sim is not restarted (its world would start over): the episode fails, saying why.
    assert_eq!(out.status.code(), Some(1), "{text}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&result).unwrap()).unwrap();
    assert_eq!(r["success"], false);
    let reason = r["reason"].as_str().unwrap();
    assert!(
        reason.contains("the sim role exited (signal: 9 (SIGKILL))"),
        "{reason}"
    );
    // What the killed sim left in shared memory was removed with the rest.
    let (alive, dead) = Pipeline::nodes_of(&prefix).unwrap();
    assert!(
        alive.is_empty() && dead.is_empty(),
        "left: {alive:?} {dead:?}"
    );
}

#[test]
fn perception_stopped_for_2_s_holds_the_arm_and_the_task_completes_after_sigcont() {
    let prefix = format!("dpdl-test-{}-sigstop", std::process::id());
    let result = std::env::temp_dir().join(format!("{prefix}.json"));
    let run = realtime_run_once_moving(&prefix, &result);
    let perception = pid_of("dpdl-perception", &prefix);
    // SAFETY: kill(2) on a process of this test's own pipeline.
    unsafe { libc::kill(perception, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_secs(2));
    // SAFETY: as above.
    unsafe { libc::kill(perception, libc::SIGCONT) };
    let (text, r) = succeeded_cleanly(run, &prefix, &result);
    assert_eq!(r["restarts"], serde_json::json!([]), "{text}");
    let motion =
        std::fs::read_to_string(root().join("target/runs").join(&prefix).join("motion.log"))
            .unwrap();
    assert!(
        motion.contains("watchdog: holding the arm: predicates stream"),
        "{motion}"
    );
}

#[test]
fn a_second_supervisor_for_a_running_prefix_is_refused_and_the_first_goes_on() {
    let prefix = format!("dpdl-test-{}-twice", std::process::id());
    let result = std::env::temp_dir().join(format!("{prefix}.json"));
    let run = realtime_run_once_moving(&prefix, &result);
    let second = Command::new(env!("CARGO_BIN_EXE_dpdl-run"))
        .current_dir(root())
        .args(["--task", "open-drawer", "--prefix", &prefix])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&second.stderr);
    assert_ne!(second.status.code(), Some(0), "{err}");
    assert!(err.contains("another pipeline runs with prefix"), "{err}");
    let (text, r) = succeeded_cleanly(run, &prefix, &result);
    assert_eq!(r["restarts"], serde_json::json!([]), "{text}");
}

#[test]
fn a_soak_runs_episodes_back_to_back_with_the_same_processes_and_leaves_nothing() {
    let prefix = format!("dpdl-test-{}-soak", std::process::id());
    let json = std::env::temp_dir().join(format!("{prefix}.json"));
    let out = Command::new(env!("CARGO_BIN_EXE_dpdl-run"))
        .current_dir(root())
        .args([
            "soak",
            "--episodes",
            "3",
            "--mode",
            "lockstep",
            "--task",
            "pick-sugar",
        ])
        .args(["--disturb-share", "1", "--prefix", &prefix, "--json"])
        .arg(&json)
        .output()
        .unwrap();
    let text = printed(&out);
    assert_eq!(out.status.code(), Some(0), "{text}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(
        (r["episodes"].as_u64(), r["successes"].as_u64()),
        (Some(3), Some(3))
    );
    // Every episode was a new scene, disturbed, in the processes started once.
    let runs = r["runs"].as_array().unwrap();
    assert!(runs.iter().all(|e| e["disturbed"] == true), "{text}");
    // Lockstep never overruns; the count comes from the sim's own last line.
    assert!(r["sim_ticks"].as_u64().unwrap() > 0, "{text}");
    assert_eq!(r["sim_overruns"], 0, "{text}");
    // Motion answers each tick of a new episode from the new world: nothing to refuse.
    assert_eq!(r["sim_commands_refused"], 0, "{text}");
    let processes = r["processes"].as_array().unwrap();
    assert_eq!(processes.len(), 4);
    for p in processes {
        assert_eq!(p["fds_start"], p["fds_end"], "{p}");
        assert!(p["rss_kib_end"].as_u64().unwrap() > 0, "{p}");
    }
    let motion =
        std::fs::read_to_string(root().join("target/runs").join(&prefix).join("motion.log"))
            .unwrap();
    assert!(motion.contains("the sim was reset"), "{motion}");
    assert!(!motion.contains("refusing"), "{motion}");
    let sim =
        std::fs::read_to_string(root().join("target/runs").join(&prefix).join("sim.log")).unwrap();
    assert_eq!(sim.matches("reset (seed").count(), 2, "{sim}");
    assert!(sim.contains("0 joint commands,"), "{sim}");
    let (alive, dead) = Pipeline::nodes_of(&prefix).unwrap();
    assert!(
        alive.is_empty() && dead.is_empty(),
        "left: {alive:?} {dead:?}"
    );
}

#[test]
fn the_supervisor_killed_mid_episode_takes_its_roles_with_it() {
    let prefix = format!("dpdl-test-{}-run-killed", std::process::id());
    let result = std::env::temp_dir().join(format!("{prefix}.json"));
    let mut run = realtime_run_once_moving(&prefix, &result);
    let sim = pid_of("dpdl-sim", &prefix);
    // SAFETY: kill(2) on this test's own child.
    unsafe { libc::kill(run.id() as i32, libc::SIGKILL) };
    let _ = run.wait();
    // The roles get SIGTERM from the kernel and stop as on a clean shutdown.
    let end = Instant::now() + Duration::from_secs(20);
    // Running, not a zombie its new parent has yet to reap.
    let alive = || {
        std::fs::read_to_string(format!("/proc/{sim}/stat")).is_ok_and(|stat| {
            stat.rsplit_once(") ")
                .is_some_and(|(_, s)| !s.starts_with('Z'))
        })
    };
    while Instant::now() < end && (alive() || !Pipeline::nodes_of(&prefix).unwrap().0.is_empty()) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(!alive(), "the sim outlived its supervisor");
    let (alive_nodes, _) = Pipeline::nodes_of(&prefix).unwrap();
    assert!(alive_nodes.is_empty(), "left running: {alive_nodes:?}");
}
