//! The low-level V-TCN in a real motion process, on a replayed episode: a tiny model
//! trained by `dpdl-train motion --quick` on two recorded demonstrations drives
//! `dpdl-motion --policy vtcn` while `dpdl-replay` plays one of them back in place of the
//! sim, into the real oracle perception and arbiter (no sim runs). Every query motion made
//! (its `--query-log`) showed the network a recorded frame beside the joints of that
//! frame's own tick, for an operator of the recorded run, and got exactly what the same
//! model answers offline on the same frames in the same order: what the process feeds the
//! network is what the training data paired.

use dpdl_dataset::Episode;
use dpdl_rt::Pipeline;
use dpdl_test_support::{
    Running, collect_demonstrations, release_bin as bin, root, run_release as run,
};
use dpdl_vtcn::{FrameIn, Predictor};
use shm_types::topic;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A role's process, its output in `log`; stopped (SIGTERM) when dropped, so a failing
/// assertion leaves nothing running.
struct Role {
    child: Running,
    log: PathBuf,
}

impl Role {
    fn spawn(name: &str, args: &[&str], log: PathBuf) -> Self {
        let child = Running::spawn(
            Command::new(bin(name))
                .current_dir(root())
                .args(args)
                .stdout(Stdio::null())
                .stderr(std::fs::File::create(&log).unwrap()),
        );
        Self { child, log }
    }

    /// Stops it and asks that it stopped cleanly.
    fn stop(mut self) {
        let status = self.child.terminate();
        let said = std::fs::read_to_string(&self.log).unwrap_or_default();
        assert!(status.success(), "{}: {status}\n{said}", self.log.display());
    }
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn a_trained_policy_in_a_real_motion_process_sees_a_replayed_episode_as_in_training() {
    // The offline predictor below on one thread, as the motion process (`--threads 1`).
    // SAFETY: set before burn's first use, by the only test of this binary.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    let dir: PathBuf =
        std::env::temp_dir().join(format!("dpdl-motion-replayed-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (data, model) = (dir.join("data"), dir.join("model"));

    // Two demonstrations of the training range, and a tiny model trained on them.
    collect_demonstrations(&data, 2, "open-drawer");
    let train = [
        "motion",
        "--quick",
        "--data",
        path(&data),
        "--out",
        path(&model),
        "--epochs",
        "2",
        "--validation",
        "0.5",
        "--threads",
        "1",
    ];
    assert_eq!(run("dpdl-train", &train), Some(0), "training");
    let mut episodes: Vec<PathBuf> = std::fs::read_dir(&data)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    episodes.sort();
    let recorded = Episode::open(&episodes[0]).unwrap();
    assert!(
        recorded.frames.len() >= 10,
        "{} frames",
        recorded.frames.len()
    );

    // Perception, the arbiter and the learned motion; the replay in place of the sim.
    let p = format!("dpdl-test-{}-replayed", std::process::id());
    let queries = dir.join("queries.jsonl");
    let logs = |role: &str| dir.join(format!("{role}.log"));
    let perception = Role::spawn("dpdl-perception", &["--prefix", &p], logs("perception"));
    let arbiter = Role::spawn(
        "dpdl-arbiter",
        &["--prefix", &p, "--task", "open-drawer"],
        logs("arbiter"),
    );
    let motion_args = [
        "--prefix",
        &p,
        "--task",
        "open-drawer",
        "--policy",
        "vtcn",
        "--model",
        path(&model),
        "--query-log",
        path(&queries),
    ];
    let motion = Role::spawn("dpdl-motion", &motion_args, logs("motion"));
    let watch = Pipeline::new(&p, "test").unwrap();
    let t0 = Instant::now();
    while watch.publishers(topic::OPERATOR).unwrap() == 0
        || watch.publishers(topic::JOINT_COMMAND).unwrap() == 0
        || watch.image_subscribers(topic::CAMERA_RGB).unwrap() < 2
    {
        assert!(t0.elapsed() < Duration::from_secs(30), "not started");
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(watch);
    let replay = [
        path(&episodes[0]),
        "--prefix",
        &p,
        "--wait-subscribers",
        "2",
        // As live: the frame comes 6 control ticks after its tick's joint state, so the
        // newest joints are not the frame's.
        "--frame-latency-s",
        "0.05",
    ];
    assert_eq!(run("dpdl-replay", &replay), Some(0), "replaying");
    std::thread::sleep(Duration::from_millis(300));
    motion.stop();
    arbiter.stop();
    perception.stop();
    let (alive, dead) = Pipeline::nodes_of(&p).unwrap();
    assert!(
        alive.is_empty() && dead.is_empty(),
        "left: {alive:?} {dead:?}"
    );

    // What motion asked, against the recording and the same model offline.
    let asked: Vec<serde_json::Value> = std::fs::read_to_string(&queries)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let frames = recorded.frames.len();
    assert!(
        asked.len() * 2 >= frames,
        "{} queries for {frames} frames at the model's 5 Hz",
        asked.len()
    );
    let frame_at: BTreeMap<u64, &dpdl_dataset::Frame> = (recorded.frames.iter())
        .map(|f| (f.header.header.sim_time_ns, f))
        .collect();
    let joints_at: BTreeMap<u64, [f64; 9]> = (recorded.joint_states.iter())
        .map(|j| (j.header.trace.sim_tick, j.position))
        .collect();
    let operators = recorded.operator_sequence();
    let device = dpdl_vtcn::device();
    let (manifest, net) = dpdl_vtcn::load_model(&model, &device).unwrap();
    let mut offline = Predictor::new(net, device, manifest.frame_spacing_s);
    let nine = |v: &serde_json::Value| -> [f64; 9] { serde_json::from_value(v.clone()).unwrap() };
    for q in &asked {
        let t = q["sim_time_ns"].as_u64().unwrap();
        let frame = frame_at
            .get(&t)
            .unwrap_or_else(|| panic!("{q}: no recorded frame"));
        let tick = frame.header.header.trace.sim_tick;
        // Equal but for JSON's last digit (serde_json parses floats to within 1 ulp).
        let shown = nine(&q["joints"]);
        for k in 0..9 {
            let own = joints_at[&tick][k];
            assert!(
                (shown[k] - own).abs() < 1e-12,
                "{q}: not the frame's own joints"
            );
        }
        let op = q["operator"].as_str().unwrap();
        assert!(
            operators.iter().any(|o| o == op),
            "{op} not in {operators:?}"
        );
        let index = q["operator_index"].as_u64().unwrap() as usize;
        assert_eq!(manifest.operators[index], op);
        let h = &frame.header;
        let input = FrameIn {
            rgb: &frame.rgb,
            width: h.width as usize,
            height: h.height as usize,
            stride: (h.row_stride_bytes as usize).max(3 * h.width as usize),
            joints: &joints_at[&tick],
            sim_time_ns: t,
        };
        let expected = offline.predict_target(&input, index);
        let got = nine(&q["predicted"]);
        for k in 0..9 {
            assert!(
                (got[k] - expected[k]).abs() < 1e-4,
                "{q}: joint {k} {} offline",
                expected[k]
            );
        }
    }
    let said = std::fs::read_to_string(logs("motion")).unwrap();
    assert!(said.contains("inference per query"), "{said}");
    std::fs::remove_dir_all(&dir).unwrap();
}
