//! Two prefixes on this machine stand for two hosts: "A" runs the sim, the arbiter and
//! motion under `dpdl-run`, with a bridge playing the perception role; "B" runs the real
//! perception process and the other bridge. Everything between them goes over Zenoh on
//! loopback TCP.

use dpdl_rt::Pipeline;
use dpdl_test_support::release_bin as bin;
use dpdl_test_support::{Running, printed, root};
use shm_types::topic;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// What host A's perception reads, sent from A; the predicates come back.
const TO_B: &str = "camera/rgb,camera/seg,robot/joint_state,world/truth";
const TO_A: &str = "perception/predicates";

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Host B: the perception process and its bridge, listening on `port`.
struct HostB {
    prefix: String,
    port: u16,
    link: String,
    mode: String,
    perception: Running,
    bridge: Option<Child>,
    logs: PathBuf,
}

impl HostB {
    fn start(name: &str, mode: &str) -> Self {
        let prefix = format!("dpdl-test-{}-{name}-b", std::process::id());
        let logs = std::env::temp_dir().join(&prefix);
        std::fs::create_dir_all(&logs).unwrap();
        let log = |f: &str| std::fs::File::create(logs.join(f)).unwrap();
        let perception = Running::spawn(
            Command::new(bin("dpdl-perception"))
                .current_dir(root())
                .args(["--prefix", &prefix, "--mode", mode, "--backend", "oracle"])
                .stderr(log("perception.log")),
        );
        let mut b = Self {
            link: format!("{prefix}-link"),
            prefix,
            port: free_port(),
            mode: mode.into(),
            perception,
            bridge: None,
            logs,
        };
        b.start_bridge();
        // Ready once perception publishes its predicates here.
        let p = Pipeline::new(&b.prefix, "test").unwrap();
        let t0 = Instant::now();
        while p.publishers(topic::PREDICATES).unwrap_or(0) == 0 {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "perception on B never came up"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        b
    }

    fn start_bridge(&mut self) {
        let n = std::fs::read_dir(&self.logs)
            .map(|d| d.count())
            .unwrap_or(0);
        let log = std::fs::File::create(self.logs.join(format!("bridge-{n}.log"))).unwrap();
        let listen = format!("tcp/127.0.0.1:{}", self.port);
        self.bridge = Some(
            Command::new(bin("dpdl-bridge"))
                .current_dir(root())
                .args(["--prefix", &self.prefix, "--mode", &self.mode])
                .args(["--send", TO_A, "--receive", TO_B, "--listen", &listen])
                .args(["--link", &self.link, "--status-every-s", "1"])
                .stderr(log)
                .spawn()
                .unwrap(),
        );
    }

    fn kill_bridge(&mut self) {
        let mut b = self.bridge.take().unwrap();
        b.kill().unwrap();
        b.wait().unwrap();
    }

    /// The bridge that plays perception on host A, as a `--role` for `dpdl-run`.
    fn role_for_a(&self) -> String {
        format!(
            "perception=target/release/dpdl-bridge --config {{config}} --prefix {{prefix}} --mode {{mode}} --send {TO_B} --receive {TO_A} --connect tcp/127.0.0.1:{} --link {} --status-every-s 1",
            self.port, self.link
        )
    }

    fn logs(&self) -> String {
        let mut out = String::new();
        for e in std::fs::read_dir(&self.logs).unwrap().flatten() {
            let text = std::fs::read_to_string(e.path()).unwrap_or_default();
            out += &format!("--- B {}:\n{text}\n", e.file_name().to_string_lossy());
        }
        out
    }
}

impl Drop for HostB {
    fn drop(&mut self) {
        if self.bridge.is_some() {
            self.kill_bridge();
        }
        self.perception.terminate();
        let _ = std::fs::remove_dir_all(&self.logs);
    }
}

/// `dpdl-run` on host A: its exit status, output, the JSON result and the logs.
fn run_a(name: &str, args: &[&str]) -> (Command, PathBuf, PathBuf) {
    let prefix = format!("dpdl-test-{}-{name}-a", std::process::id());
    let logs = std::env::temp_dir().join(&prefix);
    let result = logs.with_extension("json");
    let mut c = Command::new(bin("dpdl-run"));
    c.current_dir(root())
        .args(["--prefix", &prefix, "--timeout", "120", "--seed", "0"])
        .args(args)
        .arg("--logs")
        .arg(&logs)
        .arg("--result")
        .arg(&result)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    (c, logs, result)
}

fn operators(result: &PathBuf) -> Vec<String> {
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(result).unwrap()).unwrap();
    run["operators"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o.as_str().unwrap().to_string())
        .collect()
}

#[test]
fn a_lockstep_episode_across_the_bridge_chooses_as_one_without_it() {
    let task = ["--mode", "lockstep", "--task", "pick-sugar"];
    let (mut direct, _, direct_result) = run_a("direct", &task);
    let out = direct.output().unwrap();
    printed(&out);
    assert_eq!(out.status.code(), Some(0));

    let b = HostB::start("lock", "lockstep");
    let role = b.role_for_a();
    let (mut bridged, logs, bridged_result) =
        run_a("lock", &[&task[..], &["--role", &role]].concat());
    let out = bridged.output().unwrap();
    let text = printed(&out);
    let a_log = std::fs::read_to_string(logs.join("perception.log")).unwrap_or_default();
    println!("--- A bridge:\n{a_log}\n{}", b.logs());
    assert_eq!(out.status.code(), Some(0), "{text}");
    assert_eq!(operators(&bridged_result), operators(&direct_result));
    assert!(a_log.contains("is connected"), "{a_log}");
    let _ = std::fs::remove_dir_all(&logs);
}

#[test]
fn a_realtime_episode_holds_while_the_remote_bridge_is_down_then_completes() {
    let mut b = HostB::start("rt", "realtime");
    let role = b.role_for_a();
    let (mut run, logs, _) = run_a(
        "rt",
        &[
            "--mode",
            "realtime",
            "--task",
            "put-away-sugar",
            "--role",
            &role,
        ],
    );
    let child = run.spawn().unwrap();
    // Once the robot is under way, host B's bridge dies and comes back 2 s later.
    let motion_log = logs.join("motion.log");
    let t0 = Instant::now();
    while !std::fs::read_to_string(logs.join("perception.log"))
        .unwrap_or_default()
        .contains("is connected")
    {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the link never came up"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(4));
    b.kill_bridge();
    std::thread::sleep(Duration::from_secs(2));
    b.start_bridge();
    let out = child.wait_with_output().unwrap();
    let text = printed(&out);
    let a_log = std::fs::read_to_string(logs.join("perception.log")).unwrap_or_default();
    let motion = std::fs::read_to_string(&motion_log).unwrap_or_default();
    println!("--- A bridge:\n{a_log}\n{}", b.logs());
    assert_eq!(out.status.code(), Some(0), "{text}");
    assert!(a_log.contains("lost peer"), "{a_log}");
    assert!(a_log.matches("is connected").count() >= 2, "{a_log}");
    assert!(motion.contains("holding the arm"), "{motion}");
    let _ = std::fs::remove_dir_all(&logs);
}
