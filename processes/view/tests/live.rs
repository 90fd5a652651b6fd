//! `dpdl-view` as a real process beside a real pipeline (started by `dpdl-run --view`),
//! watched by a real WebSocket client speaking Foxglove's protocol
//! (`tests/python/foxglove_client.py`, on the `websockets` package).

use dpdl_dataset::view::ViewChannel;
use dpdl_test_support::release_bin as bin;
use dpdl_test_support::{printed, python, root};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A pipeline run by `dpdl-run` with the view on a free port, its logs in a directory of
/// its own.
struct Run {
    child: Child,
    logs: PathBuf,
}

impl Run {
    fn start(name: &str, mode: &str, task: &str) -> Self {
        let prefix = format!("dpdl-test-{}-{name}", std::process::id());
        let logs = std::env::temp_dir().join(&prefix);
        let child = Command::new(bin("dpdl-run"))
            .current_dir(root())
            .args(["--mode", mode, "--task", task, "--seed", "0"])
            .args([
                "--prefix",
                &prefix,
                "--timeout",
                "150",
                "--view",
                "127.0.0.1:0",
            ])
            .arg("--logs")
            .arg(&logs)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        Self { child, logs }
    }

    fn view_log(&self) -> String {
        std::fs::read_to_string(self.logs.join("view.log")).unwrap_or_default()
    }

    /// The view's address, once it says where it serves.
    fn uri(&mut self) -> String {
        let t0 = Instant::now();
        loop {
            let log = self.view_log();
            if let Some(rest) = log.split("on ws://").nth(1) {
                let addr = rest.split_whitespace().next().unwrap();
                return format!("ws://{addr}");
            }
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!("dpdl-run ended ({status}) before the view served; view.log:\n{log}");
            }
            assert!(t0.elapsed() < Duration::from_secs(60), "view.log:\n{log}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Waits for the episode; its output is printed.
    fn finish(self) -> (Option<i32>, String) {
        let out = self.child.wait_with_output().unwrap();
        (out.status.code(), printed(&out))
    }
}

fn client(python: &str, args: &[&str]) -> Command {
    let mut c = Command::new(python);
    c.arg(root().join("tests/python/foxglove_client.py"))
        .args(args);
    c
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text.lines().last().unwrap_or_default())
        .unwrap_or_else(|e| panic!("{e}: {text}"))
}

#[test]
fn a_foxglove_client_sees_the_recorders_channels_live_and_the_episode_completes() {
    let Some(python) = python() else {
        eprintln!("skipped: no Python with the websockets package (DPDL_PYTHON)");
        return;
    };
    let mut run = Run::start("view", "realtime", "put-away-sugar");
    let uri = run.uri();
    let out = client(&python, &["check", &uri]).output().unwrap();
    let text = printed(&out);
    assert!(out.status.success(), "the client failed: {text}");
    let seen = json(&text);
    let (code, run_text) = run.finish_keeping_logs();
    assert_eq!(code, Some(0), "{run_text}");

    assert_eq!(seen["server"]["name"], "dpdl-view");
    assert!(
        (seen["server"]["capabilities"].as_array().unwrap()).contains(&"time".into()),
        "{seen}"
    );
    // Every viewer channel the recorder writes, with its schema.
    for c in ViewChannel::all() {
        let advertised = &seen["channels"][c.topic];
        assert_eq!(
            advertised["schemaName"],
            c.schema_name.as_str(),
            "{}",
            c.topic
        );
        assert_eq!(advertised["encoding"], c.message_encoding, "{}", c.topic);
    }
    let image = &seen["image"];
    assert_eq!(image["encoding"], "rgb8");
    assert_eq!(
        (image["width"].as_u64(), image["height"].as_u64()),
        (Some(256), Some(256))
    );
    assert_eq!(image["step"], 256 * 3);
    assert_eq!(image["bytes"], 256 * 256 * 3);
    assert_eq!(image["frame_id"], "camera");
    // Latched for the client that subscribed late: the robot base and the camera.
    assert_eq!(
        seen["tf_static"],
        serde_json::json!(["panda_link0", "camera"])
    );
    assert!(seen["predicates"]["facts"].as_u64().unwrap() > 5, "{seen}");
    assert!(seen["time_messages"].as_u64().unwrap() > 0, "{seen}");
    assert_eq!(seen["images_after_unsubscribe"], 0);
}

#[test]
fn a_client_that_never_reads_does_not_hold_the_pipeline_up() {
    let Some(python) = python() else {
        eprintln!("skipped: no Python with the websockets package (DPDL_PYTHON)");
        return;
    };
    // Lockstep: the pipeline runs as fast as its slowest part, so a view that waited for
    // its client would stop the episode.
    let mut run = Run::start("view-stall", "lockstep", "put-away-both");
    let uri = run.uri();
    let mut stalled = client(&python, &["stall", &uri, "600"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut subscribed = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(stalled.stdout.take().unwrap()),
        &mut subscribed,
    )
    .unwrap();
    assert!(subscribed.contains("/camera/rgb"), "{subscribed}");
    let (code, run_text) = run.finish_keeping_logs();
    let _ = stalled.kill();
    let _ = stalled.wait();
    assert_eq!(code, Some(0), "{run_text}");
    // The client really stopped reading: foxglove dropped its oldest queued messages.
    assert!(run_text.contains("outbox for client"), "{run_text}");
}

impl Run {
    /// Waits for the episode, then prints the view's log and removes the logs.
    fn finish_keeping_logs(self) -> (Option<i32>, String) {
        let logs = self.logs.clone();
        let (code, text) = self.finish();
        let view = std::fs::read_to_string(logs.join("view.log")).unwrap_or_default();
        println!("view.log:\n{view}");
        let _ = std::fs::remove_dir_all(&logs);
        (code, format!("{text}\nview.log:\n{view}"))
    }
}
