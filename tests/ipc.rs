//! Cross-process tests of the runtime kit: every test starts a real second process
//! (`dpdl-test-peer`) and talks to it through real iceoryx2 shared memory.

use dpdl_rt::{Pipeline, StreamKind};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use shm_types::{JointCommand, Trace, WorldTruth, topic};
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

const TIMEOUT: Duration = Duration::from_secs(20);

/// A unique prefix per test, so parallel tests (and other pipelines) never meet.
fn prefix(test: &str) -> String {
    format!("dpdl-test-{}-{test}", std::process::id())
}

/// A running peer; terminated (SIGTERM, then waited for) when dropped.
struct Peer {
    child: Child,
}

impl Peer {
    /// Starts the peer and waits until it prints "ready".
    fn start(prefix: &str, role: &[&str]) -> Peer {
        let mut child = Command::new(env!("CARGO_BIN_EXE_dpdl-test-peer"))
            .arg("--prefix")
            .arg(prefix)
            .args(role)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start dpdl-test-peer");
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                if tx.send(line.unwrap_or_default()).is_err() {
                    break;
                }
            }
        });
        match rx.recv_timeout(TIMEOUT) {
            Ok(line) if line == "ready" => Peer { child },
            other => {
                let _ = child.kill();
                let out = child.wait_with_output().unwrap();
                panic!(
                    "peer did not get ready ({other:?}); stderr: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
        }
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    /// SIGTERM, then the exit status and stderr.
    fn terminate(mut self) -> (std::process::ExitStatus, String) {
        // SAFETY: plain kill(2) on our own child.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        self.wait()
    }

    fn wait(&mut self) -> (std::process::ExitStatus, String) {
        let deadline = Instant::now() + TIMEOUT;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                let mut err = String::new();
                if let Some(mut s) = self.child.stderr.take() {
                    use std::io::Read;
                    let _ = s.read_to_string(&mut err);
                }
                return (status, err);
            }
            assert!(Instant::now() < deadline, "peer did not exit");
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Blocks on a WaitSet until `reader` has a message or the timeout passes; returns it.
fn wait_for<T: shm_types::Message>(pipeline: &Pipeline, reader: &dpdl_rt::Reader<T>) -> Option<T> {
    let waitset = pipeline.waitset().unwrap();
    let _guard = waitset.attach_notification(reader).unwrap();
    let deadline = Instant::now() + TIMEOUT;
    while Instant::now() < deadline {
        if let Some(m) = reader.latest().unwrap() {
            return Some(m);
        }
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(200),
            )
            .unwrap();
    }
    None
}

/// Nodes in the iceoryx2 registry that belong to process `pid`: (alive, dead).
fn nodes_of(pid: u32) -> (usize, usize) {
    let (mut alive, mut dead) = (0, 0);
    Node::<ipc::Service>::list(Config::global_config(), |state| {
        let of_pid = |d: &Option<iceoryx2::node::NodeDetails>| {
            d.as_ref()
                .is_some_and(|d| d.process_id().value() as u32 == pid)
        };
        match state {
            NodeState::Alive(v) if of_pid(v.details()) => alive += 1,
            NodeState::Dead(v) if of_pid(v.details()) => dead += 1,
            _ => {}
        }
        CallbackProgression::Continue
    })
    .unwrap();
    (alive, dead)
}

#[test]
fn fixed_payloads_and_image_slices_make_a_round_trip() {
    let prefix = prefix("roundtrip");
    let pipeline = Pipeline::new(&prefix, "test-main").unwrap();
    let commands = pipeline.writer(topic::JOINT_COMMAND).unwrap();
    let states = pipeline
        .reader(topic::JOINT_STATE, StreamKind::Queue(8))
        .unwrap();
    let images = pipeline.image_reader(topic::CAMERA_RGB, 4).unwrap();
    let (w, h) = (64u32, 48u32);
    let peer = Peer::start(
        &prefix,
        &[
            "mirror",
            "--width",
            &w.to_string(),
            "--height",
            &h.to_string(),
            "--count",
            "3",
        ],
    );

    for k in 0..3u64 {
        let mut c = JointCommand {
            position: [0.1 * k as f64, -0.7, 0.0, -2.3, 0.0, 1.57, 0.78, 0.04, 0.04],
            ..Default::default()
        };
        c.header.trace = Trace {
            frame_seq: 100 + k,
            frame_capture_ns: 5,
            disturbance_id: 7,
            disturbance_applied_ns: 6,
            sim_tick: 400 + k,
        };
        let seq = commands.publish(&c).unwrap();
        assert_eq!(seq, k);

        let s = wait_for(&pipeline, &states).expect("an answer from the peer");
        assert_eq!(s.position, c.position, "positions cross intact");
        assert_eq!(
            s.header.trace, c.header.trace,
            "the trace is carried forward"
        );
        assert_eq!(s.header.seq, k, "the peer's seq counts its messages");
        assert!(s.header.publish_ns > 0);

        // The peer publishes the image after the joint state: wait for it.
        let waitset = pipeline.waitset().unwrap();
        let _guard = waitset.attach_notification(&images).unwrap();
        let deadline = Instant::now() + TIMEOUT;
        let img = loop {
            images.clear_events().unwrap();
            if let Some(img) = images.receive().unwrap() {
                break img;
            }
            assert!(
                Instant::now() < deadline,
                "the image follows its joint state"
            );
            waitset
                .wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Continue,
                    Duration::from_millis(100),
                )
                .unwrap();
        };
        let hd = img.header();
        assert_eq!((hd.width, hd.height, hd.row_stride_bytes), (w, h, w * 3));
        assert_eq!(hd.header.trace, c.header.trace);
        assert_eq!(img.pixels().len(), (w * h * 3) as usize);
        assert!(
            img.pixels()
                .iter()
                .enumerate()
                .all(|(i, &b)| b as usize == (i + k as usize) % 251),
            "pixels were written in place by the peer, byte for byte"
        );
    }
    let mut peer = peer;
    let (status, err) = peer.wait();
    assert!(status.success(), "peer failed: {err}");
}

#[test]
fn a_payload_type_mismatch_is_a_clear_error_naming_the_service() {
    let prefix = prefix("mismatch");
    let pipeline = Pipeline::new(&prefix, "test-main").unwrap();
    let _states = pipeline.writer(topic::JOINT_STATE).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_dpdl-test-peer"))
        .args(["--prefix", &prefix, "wrong-type"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "stderr: {err}");
    let full = format!("{prefix}/robot/joint_state");
    assert!(
        err.contains(&format!("service `{full}`")),
        "names the service: {err}"
    );
    assert!(
        err.contains("dpdl::v1::JointCommand"),
        "names the type it tried: {err}"
    );
    assert!(err.contains("IncompatibleTypes"), "says why: {err}");
}

#[test]
fn pipelines_with_different_prefixes_do_not_see_each_other() {
    let a = prefix("isolation-a");
    let b = prefix("isolation-b");
    let pa = Pipeline::new(&a, "test-a").unwrap();
    let pb = Pipeline::new(&b, "test-b").unwrap();
    let ra = pa
        .reader(topic::JOINT_STATE, StreamKind::Queue(16))
        .unwrap();
    let rb = pb
        .reader(topic::JOINT_STATE, StreamKind::Queue(16))
        .unwrap();
    let peer = Peer::start(&a, &["stream"]);
    let mut got_a = 0;
    let deadline = Instant::now() + TIMEOUT;
    while got_a < 20 && Instant::now() < deadline {
        if wait_for(&pa, &ra).is_some() {
            got_a += 1;
        }
    }
    assert!(got_a >= 20, "pipeline A receives its own stream");
    assert_eq!(
        rb.drain(|_| {}).unwrap(),
        0,
        "pipeline B received A's messages"
    );
    let (status, err) = peer.terminate();
    assert!(status.success(), "peer failed: {err}");
}

#[test]
fn a_late_joiner_gets_the_last_state_at_once_and_shutdown_cleans_up() {
    let prefix = prefix("latejoin");
    let peer = Peer::start(&prefix, &["hold-state", "--value", "0.125"]);
    // The peer published once, before this reader existed, and publishes nothing more:
    // the value can only arrive because the writer serves the joiner.
    let pipeline = Pipeline::new(&prefix, "test-main").unwrap();
    let truth = pipeline
        .reader(topic::WORLD_TRUTH, StreamKind::State)
        .unwrap();
    let t = wait_for(&pipeline, &truth).expect("the last state arrives");
    assert_eq!(t.drawer_opening_m, 0.125);
    assert_eq!(
        t.header.seq, 0,
        "it is the one sample published before we joined"
    );

    let pid = peer.pid();
    assert_eq!(
        nodes_of(pid),
        (1, 0),
        "the peer's node is registered while it runs"
    );
    let (status, err) = peer.terminate();
    assert!(status.success(), "SIGTERM ends the peer cleanly: {err}");
    assert!(err.contains("shutting down"), "{err}");
    assert_eq!(
        nodes_of(pid),
        (0, 0),
        "no node (and so no shared memory) is left behind"
    );
}

#[test]
fn a_killed_process_leaves_a_dead_node_that_is_cleaned_up() {
    let prefix = prefix("crash");
    let mut peer = Peer::start(&prefix, &["stream"]);
    let pid = peer.pid();
    peer.child.kill().unwrap(); // SIGKILL: no chance to clean up
    let _ = peer.child.wait();
    assert_eq!(nodes_of(pid), (0, 1), "the registry shows the node dead");
    // Anyone may clean up; a new node of the pipeline does.
    let pipeline = Pipeline::new(&prefix, "test-main").unwrap();
    pipeline.node().try_cleanup_dead_nodes();
    // Another process's new node may be cleaning it up at this moment (every node creation
    // does by default, and the other tests start processes in parallel): then this try
    // leaves it to that one, which finishes shortly.
    let end = Instant::now() + TIMEOUT;
    while nodes_of(pid) != (0, 0) && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(nodes_of(pid), (0, 0), "its resources are gone");
    // And the service works again with a new publisher.
    let r = pipeline
        .reader(topic::JOINT_STATE, StreamKind::Queue(8))
        .unwrap();
    let peer2 = Peer::start(&prefix, &["stream"]);
    assert!(wait_for(&pipeline, &r).is_some());
    drop(peer2);
}

#[test]
fn state_and_queue_ports_share_a_service_in_either_order() {
    let prefix = prefix("mixed");
    let pipeline = Pipeline::new(&prefix, "test-main").unwrap();
    // A queue reader first (a recorder, say), then the state writer, then a state reader.
    let queued = pipeline
        .reader(topic::WORLD_TRUTH, StreamKind::Queue(8))
        .unwrap();
    let writer = pipeline.writer(topic::WORLD_TRUTH).unwrap();
    writer.publish(&WorldTruth::default()).unwrap();
    let late = pipeline
        .reader(topic::WORLD_TRUTH, StreamKind::State)
        .unwrap();
    writer.serve_late_joiners().unwrap();
    assert_eq!(queued.drain(|_| {}).unwrap(), 1);
    assert!(
        wait_for(&pipeline, &late).is_some(),
        "the late state reader gets the last value"
    );
}

#[test]
fn a_one_writer_service_refuses_a_second_writer_until_the_first_is_gone() {
    let prefix = prefix("sole");
    let peer = Peer::start(&prefix, &["hold-state", "--value", "0.25"]);
    let pipeline = Pipeline::new(&prefix, "test-stray").unwrap();
    let err = pipeline
        .writer(topic::WORLD_TRUTH)
        .err()
        .expect("a second writer on world/truth is refused")
        .to_string();
    assert!(
        err.contains(&format!("{prefix}/world/truth")) && err.contains("admits 1 writer"),
        "{err}"
    );
    // Services that several tools write take more than one writer.
    let _a = pipeline.writer(topic::DISTURBANCE).unwrap();
    let _b = pipeline
        .writer(topic::DISTURBANCE)
        .expect("disturbances may come from several tools");
    let (status, stderr) = peer.terminate();
    assert!(status.success(), "{stderr}");
    pipeline
        .writer(topic::WORLD_TRUTH)
        .expect("a writer connects once the old one is gone");
}
