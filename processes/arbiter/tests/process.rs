//! `dpdl-arbiter` as a real process: against a predicate publisher over iceoryx2, and its
//! `plan` command line.

use dpdl_rt::{Pipeline, StreamKind};
use dpdl_symbolic::{Domain, GroundTask, Limits, SearchKind, Task, crisp, plan};
use dpdl_test_support::{TestConfig, root};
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
    let d = Domain::load(root().join("config/domain/kitchen.pddl")).unwrap();
    let t = Task::load(root().join(format!("config/tasks/{task}.toml")), &d).unwrap();
    GroundTask::new(&d, &t.problem).unwrap()
}

/// A pipeline config for this test: its own prefix, absolute paths.
fn config(prefix: &str) -> PathBuf {
    TestConfig::shipped()
        .set("arbiter.heartbeat_hz", 50.0)
        .write(prefix)
}

#[test]
fn the_arbiter_drives_a_symbolic_world_to_the_goal_over_shared_memory() {
    let prefix = format!("dpdl-test-{}-arbiter", std::process::id());
    let cfg = config(&prefix);
    let trace = std::env::temp_dir().join(format!("{prefix}.jsonl"));
    let mut child = Command::new(arbiter_bin())
        .args(["--config"])
        .arg(&cfg)
        .args(["--task", "put-away-sugar", "--trace"])
        .arg(&trace)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, rx) = mpsc::channel();
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines() {
            let _ = tx.send(line.unwrap_or_default());
        }
    });
    let first = rx
        .recv_timeout(Duration::from_secs(20))
        .expect("the arbiter starts");
    assert!(first.contains("table hash"), "{first}");

    let t = ground("put-away-sugar");
    let pipeline = Pipeline::new(&prefix, "test-perception").unwrap();
    let mut predicates = pipeline.writer(topic::PREDICATES).unwrap();
    let commands = pipeline.reader(topic::OPERATOR, StreamKind::State).unwrap();
    let waitset = pipeline.waitset().unwrap();
    let _g = waitset.attach_notification(&commands).unwrap();

    let publish = |w: &mut dpdl_rt::Writer<PredicateState>,
                   s: &dpdl_symbolic::BitSet,
                   frame: u64,
                   hash: u64| {
        let mut p = PredicateState {
            domain_hash: hash,
            count: t.num_facts() as u32,
            ..Default::default()
        };
        for (i, v) in crisp(&t, s).into_iter().enumerate() {
            p.probability[i] = v;
            p.set(i, v >= 0.5);
        }
        p.header.trace.frame_seq = frame;
        w.publish(&p).unwrap();
    };
    // Waits for the command that answers `frame`.
    let answer = |frame: u64| -> OperatorCommand {
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            let mut found = None;
            commands
                .drain(|c| {
                    if c.header.trace.frame_seq == frame {
                        found = Some(*c)
                    }
                })
                .unwrap();
            if let Some(c) = found {
                return c;
            }
            waitset
                .wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Continue,
                    Duration::from_millis(100),
                )
                .unwrap();
        }
        panic!("no answer to frame {frame}");
    };

    let expected = plan(&t, &t.init, &t.goal, SearchKind::Astar, Limits::default()).unwrap();
    let mut s = t.init.clone();
    let mut executed = Vec::new();
    let mut frame = 0;
    loop {
        publish(&mut predicates, &s, frame, t.table_hash());
        let c = answer(frame);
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
            Some(OperatorStatus::GoalReached) => break,
            other => panic!("unexpected status {other:?}"),
        }
        frame += 1;
        assert!(frame < 40, "no goal after 40 decisions");
    }
    assert_eq!(
        executed, expected.ops,
        "the process executes the plan's chain in order"
    );

    // Predicates from another domain are refused: only the heartbeat (old trace) answers.
    publish(&mut predicates, &t.init, 1000, 12345);
    let beat = answer(frame);
    assert_eq!(beat.status(), Some(OperatorStatus::GoalReached));
    std::thread::sleep(Duration::from_millis(100));
    let mut stale = Vec::new();
    commands
        .drain(|c| stale.push(c.header.trace.frame_seq))
        .unwrap();
    assert!(
        !stale.contains(&1000),
        "a foreign domain's predicates were decided on"
    );
    let refusal = rx.recv_timeout(Duration::from_secs(5)).unwrap();
    assert!(refusal.contains("another table"), "{refusal}");
    // The right table with a NaN, then a 5.0: refused whole, counted, logged at a
    // falling rate (the 1st and 2nd refusal are logged, the 3rd is not); a sound state
    // after them is decided on.
    let publish_bad = |w: &mut dpdl_rt::Writer<PredicateState>, frame: u64, value: f32| {
        let mut p = PredicateState {
            domain_hash: t.table_hash(),
            count: t.num_facts() as u32,
            ..Default::default()
        };
        p.probability[2] = value;
        p.header.trace.frame_seq = frame;
        w.publish(&p).unwrap();
    };
    publish_bad(&mut predicates, 1001, f32::NAN);
    let refusal = rx.recv_timeout(Duration::from_secs(5)).unwrap();
    assert!(refusal.contains("probability NaN"), "{refusal}");
    assert!(refusal.contains("2 refused so far"), "{refusal}");
    publish_bad(&mut predicates, 1002, 5.0);
    // A state reader keeps the newest sample only: let the arbiter take this one before
    // the next replaces it (it answers refused states with nothing to wait on).
    std::thread::sleep(Duration::from_millis(300));
    publish(&mut predicates, &t.init, 1003, t.table_hash());
    let sound = answer(1003);
    assert_eq!(sound.status(), Some(OperatorStatus::Running));
    let mut seen = Vec::new();
    commands
        .drain(|c| seen.push(c.header.trace.frame_seq))
        .unwrap();
    assert!(!seen.contains(&1001) && !seen.contains(&1002), "{seen:?}");

    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = child.wait().unwrap();
    assert!(status.success(), "SIGTERM ends the arbiter cleanly");
    // The stderr reader ends at the child's exit.
    let rest: Vec<String> = rx.iter().collect();
    assert!(
        rest.iter()
            .any(|l| l.contains("3 predicate states refused")),
        "{rest:?}"
    );
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&trace)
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
    let _ = std::fs::remove_file(&trace);
    let _ = std::fs::remove_file(&cfg);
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
