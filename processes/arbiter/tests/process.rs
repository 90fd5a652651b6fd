//! `dpdl-arbiter` as a real process: against a predicate publisher over iceoryx2, and its
//! `plan` command line.

use dpdl_rt::{Pipeline, StreamKind};
use dpdl_symbolic::{GroundTask, Limits, SearchKind, TaskWorld, crisp, plan};
use dpdl_test_support::{ConfigFile, Running, TestConfig, root};
use iceoryx2::prelude::*;
use shm_types::{OperatorCommand, OperatorStatus, PredicateState, topic};
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// The `dpdl-arbiter` binary built for these tests.
fn arbiter_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_dpdl-arbiter"))
}

fn ground(task: &str) -> GroundTask {
    let domain = root().join("config/domain/kitchen.pddl");
    TaskWorld::load(&domain, &root().join("config/tasks"), task)
        .unwrap()
        .ground
}

/// A pipeline config for this test: its own prefix, absolute paths.
fn config(prefix: &str) -> ConfigFile {
    TestConfig::shipped()
        .set("arbiter.heartbeat_hz", 50.0)
        .write(prefix)
}

/// A running `dpdl-arbiter` with this test as its perception: its stderr lines, a
/// predicate writer and an operator reader on its prefix.
struct Harness {
    child: Running,
    stderr: mpsc::Receiver<String>,
    /// The configuration the arbiter reads, removed with the harness.
    _cfg: ConfigFile,
    trace: PathBuf,
    t: GroundTask,
    predicates: dpdl_rt::Writer<PredicateState>,
    commands: dpdl_rt::Reader<OperatorCommand>,
    waitset: WaitSet<ipc::Service>,
    _pipeline: Pipeline,
}

impl Harness {
    /// Starts the arbiter on put-away-sugar with a decision trace, and waits until it runs.
    fn start(prefix: &str) -> Self {
        let cfg = config(prefix);
        let trace = std::env::temp_dir().join(format!("{prefix}.jsonl"));
        let mut child = Running::spawn(
            Command::new(arbiter_bin())
                .args(["--config"])
                .arg(&cfg)
                .args(["--task", "put-away-sugar", "--trace"])
                .arg(&trace)
                .stderr(Stdio::piped()),
        );
        let (tx, stderr) = mpsc::channel();
        let pipe = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines() {
                let _ = tx.send(line.unwrap_or_default());
            }
        });
        let first = stderr
            .recv_timeout(Duration::from_secs(20))
            .expect("the arbiter starts");
        assert!(first.contains("table hash"), "{first}");
        let pipeline = Pipeline::new(prefix, "test-perception").unwrap();
        let predicates = pipeline.writer(topic::PREDICATES).unwrap();
        let commands = pipeline.reader(topic::OPERATOR, StreamKind::State).unwrap();
        let waitset = pipeline.waitset().unwrap();
        Self {
            child,
            stderr,
            _cfg: cfg,
            trace,
            t: ground("put-away-sugar"),
            predicates,
            commands,
            waitset,
            _pipeline: pipeline,
        }
    }

    /// Publishes the symbolic state `s` as crisp predicates of `frame` on table `hash`.
    fn publish(&self, s: &dpdl_symbolic::BitSet, frame: u64, hash: u64) {
        let mut p = PredicateState {
            domain_hash: hash,
            count: self.t.num_facts() as u32,
            ..Default::default()
        };
        for (i, v) in crisp(&self.t, s).into_iter().enumerate() {
            p.probability[i] = v;
            p.set(i, v >= 0.5);
        }
        p.header.trace.frame_seq = frame;
        self.predicates.publish(&p).unwrap();
    }

    /// Publishes predicates of the right table with one bad probability.
    fn publish_bad(&self, frame: u64, value: f32) {
        let mut p = PredicateState {
            domain_hash: self.t.table_hash(),
            count: self.t.num_facts() as u32,
            ..Default::default()
        };
        p.probability[2] = value;
        p.header.trace.frame_seq = frame;
        self.predicates.publish(&p).unwrap();
    }

    /// Waits for the command that answers `frame`.
    fn answer(&self, frame: u64) -> OperatorCommand {
        let _g = self.waitset.attach_notification(&self.commands).unwrap();
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            let mut found = None;
            self.commands
                .drain(|c| {
                    if c.header.trace.frame_seq == frame {
                        found = Some(*c)
                    }
                })
                .unwrap();
            if let Some(c) = found {
                return c;
            }
            self.waitset
                .wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Continue,
                    Duration::from_millis(100),
                )
                .unwrap();
        }
        panic!("no answer to frame {frame}");
    }

    /// The frames of the commands received since the last call.
    fn answered_frames(&self) -> Vec<u64> {
        let mut seen = Vec::new();
        self.commands
            .drain(|c| seen.push(c.header.trace.frame_seq))
            .unwrap();
        seen
    }

    fn next_line(&self) -> String {
        self.stderr.recv_timeout(Duration::from_secs(5)).unwrap()
    }
}

/// Steps the symbolic world through what the arbiter asks until it says the goal is
/// reached; returns the operators it ran and the next frame number.
fn drive_to_the_goal(h: &Harness) -> (Vec<usize>, u64) {
    let t = &h.t;
    let mut s = t.init.clone();
    let mut executed = Vec::new();
    let mut frame = 0;
    loop {
        h.publish(&s, frame, t.table_hash());
        let c = h.answer(frame);
        assert_eq!(c.domain_hash, t.table_hash());
        match c.status() {
            Some(OperatorStatus::Running) => {
                let op = &t.ops[c.operator_index as usize];
                if op.name == "approach-obj" {
                    assert_eq!((c.arg_count, c.args[0]), (1, 0), "sugar_box is object 0");
                }
                executed.push(c.operator_index as usize);
                s = op.apply(&s);
            }
            Some(OperatorStatus::GoalReached) => return (executed, frame),
            other => panic!("unexpected status {other:?}"),
        }
        frame += 1;
        assert!(frame < 40, "no goal after 40 decisions");
    }
}

#[test]
fn the_arbiter_drives_a_symbolic_world_to_the_goal_over_shared_memory() {
    let prefix = format!("dpdl-test-{}-arbiter", std::process::id());
    let mut h = Harness::start(&prefix);
    let t = &h.t;
    let expected = plan(t, &t.init, &t.goal, SearchKind::Astar, Limits::default()).unwrap();
    let (executed, frame) = drive_to_the_goal(&h);
    assert_eq!(
        executed, expected.ops,
        "the process executes the plan's chain in order"
    );

    // Predicates from another domain are refused: only the heartbeat (old trace) answers.
    h.publish(&h.t.init, 1000, 12345);
    let beat = h.answer(frame);
    assert_eq!(beat.status(), Some(OperatorStatus::GoalReached));
    std::thread::sleep(Duration::from_millis(100));
    assert!(
        !h.answered_frames().contains(&1000),
        "a foreign domain's predicates were decided on"
    );
    let refusal = h.next_line();
    assert!(refusal.contains("another table"), "{refusal}");
    // The right table with a NaN, then a 5.0: refused whole, counted, logged at a
    // falling rate (the 1st and 2nd refusal are logged, the 3rd is not); a sound state
    // after them is decided on.
    h.publish_bad(1001, f32::NAN);
    let refusal = h.next_line();
    assert!(refusal.contains("probability NaN"), "{refusal}");
    assert!(refusal.contains("2 refused so far"), "{refusal}");
    h.publish_bad(1002, 5.0);
    // A state reader keeps the newest sample only: let the arbiter take this one before
    // the next replaces it (it answers refused states with nothing to wait on).
    std::thread::sleep(Duration::from_millis(300));
    h.publish(&h.t.init, 1003, h.t.table_hash());
    let sound = h.answer(1003);
    assert_eq!(sound.status(), Some(OperatorStatus::Running));
    let seen = h.answered_frames();
    assert!(!seen.contains(&1001) && !seen.contains(&1002), "{seen:?}");

    let status = h.child.terminate();
    assert!(status.success(), "SIGTERM ends the arbiter cleanly");
    // The stderr reader ends at the child's exit.
    let rest: Vec<String> = h.stderr.iter().collect();
    assert!(
        rest.iter()
            .any(|l| l.contains("3 predicate states refused")),
        "{rest:?}"
    );
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&h.trace)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        lines.len(),
        executed.len() + 2,
        "one trace line per decision (the plan, the goal, the sound state after the refusals)"
    );
    assert_eq!(lines[executed.len()]["chosen"], "goal-reached");
    assert_eq!(lines[0]["chosen"], "(approach-drawer)");
    assert!(lines[0]["unmet_above"].as_array().unwrap().len() == expected.ops.len() - 1);
    let _ = std::fs::remove_file(&h.trace);
}

#[test]
fn plan_prints_the_chain_of_a_task() {
    let out = Command::new(arbiter_bin())
        .current_dir(root())
        .args(["plan", "--task", "put-away-both"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("(lower-obj-into-drawer potted_meat_can)"),
        "{text}"
    );
    assert!(
        text.contains("enter: ") && text.contains("run:   "),
        "{text}"
    );
    assert!(
        text.trim_end().ends_with(
            "goal: (obj-in-drawer sugar_box) (obj-in-drawer potted_meat_can) (drawer-closed)"
        ),
        "{text}"
    );
    let bad = Command::new(arbiter_bin())
        .current_dir(root())
        .args(["plan", "--task", "make-coffee"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown task `make-coffee`"));
}

#[test]
fn facts_prints_the_wire_fact_order_and_table_hash_as_json() {
    let out = Command::new(arbiter_bin())
        .current_dir(root())
        .args(["facts", "--task", "put-away-sugar"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let table: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let g = ground("put-away-sugar");
    assert_eq!(table["table_hash"].as_u64(), Some(g.table_hash()));
    let facts = table["facts"].as_array().unwrap();
    assert_eq!(facts.len(), g.facts.len());
    for (json, fact) in facts.iter().zip(&g.facts) {
        assert_eq!(json["predicate"], fact.predicate.as_str());
        assert_eq!(json["args"], serde_json::json!(fact.args));
    }
}

#[test]
fn plan_solves_classic_pddl_and_reports_unsolvable_problems() {
    let data = root().join("crates/symbolic/tests/data");
    let out = Command::new(arbiter_bin())
        .args(["plan", "--domain"])
        .arg(data.join("gripper-domain.pddl"))
        .arg("--problem")
        .arg(data.join("gripper-p01.pddl"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.lines().next().unwrap().starts_with("(pick "), "{text}");
    assert_eq!(text.lines().last(), Some("plan length: 11"));

    let unsolvable =
        std::env::temp_dir().join(format!("dpdl-unsolvable-{}.pddl", std::process::id()));
    std::fs::write(
        &unsolvable,
        "(define (problem stuck) (:domain blocks) (:objects a b) (:init (ontable a) (ontable b) (clear b)) (:goal (on a b)))",
    )
    .unwrap();
    let out = Command::new(arbiter_bin())
        .args(["plan", "--domain"])
        .arg(data.join("blocksworld-domain.pddl"))
        .arg("--problem")
        .arg(&unsolvable)
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&unsolvable);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("no plan"));
}
