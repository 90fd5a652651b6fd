//! `dpdl-record` as a real process beside a real pipeline: what it writes is what the
//! pipeline published, Ctrl-C leaves a complete file, a cut file is refused clearly.

use dpdl_dataset::{DatasetError, Episode};
use dpdl_kitchen::{FactTable, KitchenConfig, SegImage, Tracker};
use dpdl_rt::Pipeline;
use dpdl_test_support::release_bin as bin;
use dpdl_test_support::{printed, root};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("dpdl-record-test-{}-{name}", std::process::id()))
}

/// Every sequence number from 0 to the last one, each once.
fn contiguous(seqs: impl Iterator<Item = u64>) -> bool {
    seqs.enumerate().all(|(i, s)| s == i as u64)
}

/// Each frame's labels can be made again from the truth recorded with it: what the
/// oracle published is what the kitchen computes from that tick's truth and joints
/// (training labels closed-loop runs of a learned perception this way).
fn labels_are_remade_from_the_recorded_truth(ep: &Episode, samples: &[dpdl_dataset::Sample]) {
    // `obj-detected` comes from the recorded segmentation; `obj-tracked` from the recorded
    // frames' sightings, which the oracle saw at the camera's full rate: whenever the
    // recorded frames say an object is tracked, the oracle said so too.
    let scene = KitchenConfig::load(root().join("config/kitchen.toml")).unwrap();
    let table = FactTable::from_names(scene.clone(), &ep.facts).unwrap();
    let tracked: Vec<bool> = ep
        .facts
        .iter()
        .map(|f| f.starts_with("(obj-tracked"))
        .collect();
    let mut tracker = Tracker::new(&scene);
    let (mut positives, mut detections) = (0, 0);
    for (i, s) in samples.iter().enumerate() {
        let (js, wt) = s.truth.expect("every labelled frame's tick is recorded");
        let f = s.frames.last().unwrap();
        let ids = f.seg.as_deref().expect("segmentation recorded");
        let (w, h) = (f.header.width as usize, f.header.height as usize);
        let seg = SegImage {
            ids,
            width: w,
            height: h,
            stride: ids.len() / h,
        };
        let seen = tracker.see_image(f.header.header.sim_time_ns, &seg);
        detections += seen.detected.iter().filter(|&&d| d).count();
        let truth = table.eval_wire(js, wt, Some(&seen)).unwrap();
        for (k, (t, published)) in truth.iter().zip(&s.labels).enumerate() {
            if tracked[k] {
                assert!(!t || *published, "frame {i}: {}", ep.facts[k]);
            } else {
                assert_eq!(t, published, "frame {i}: {}", ep.facts[k]);
            }
        }
        positives += truth.iter().filter(|&&v| v).count();
    }
    assert!(positives > samples.len(), "some facts hold: {positives}");
    assert!(detections > 0, "the objects were seen");
}

#[test]
fn a_recorded_lockstep_episode_reads_back_as_published() {
    let prefix = format!("dpdl-test-{}-record", std::process::id());
    let file = tmp("pick.mcap");
    let result = tmp("pick.json");
    let out = Command::new(bin("dpdl-run"))
        .current_dir(root())
        .args(["--mode", "lockstep", "--task", "pick-sugar", "--seed", "0"])
        .args(["--prefix", &prefix, "--timeout", "120", "--record"])
        .arg(&file)
        .arg("--result")
        .arg(&result)
        .output()
        .unwrap();
    printed(&out);
    assert_eq!(out.status.code(), Some(0));
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&result).unwrap()).unwrap();
    let ep = Episode::open(&file).unwrap();

    assert!(ep.drops.is_empty(), "dropped: {:?}", ep.drops);
    // Every message of the run up to the end, none twice, none lost.
    assert!(ep.joint_states.len() > 100);
    assert!(contiguous(ep.joint_states.iter().map(|j| j.header.seq)));
    assert!(contiguous(ep.truths.iter().map(|t| t.header.seq)));
    assert!(contiguous(ep.frames.iter().map(|f| f.header.header.seq)));
    assert!(contiguous(ep.predicates.iter().map(|p| p.header.seq)));
    // In lockstep perception answers every frame (the last may be cut off by the stop).
    assert!(
        ep.predicates.len() + 1 >= ep.frames.len(),
        "{} {}",
        ep.predicates.len(),
        ep.frames.len()
    );
    assert_eq!(ep.counts["/camera/rgb"], ep.frames.len() as u64);
    assert_eq!(
        ep.counts["/dpdl/wire/robot/joint_state"],
        ep.joint_states.len() as u64
    );
    // The operators the supervisor saw, in the same order, then the goal.
    let mut ops: Vec<String> = run["operators"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o.as_str().unwrap().to_string())
        .collect();
    ops.push("GoalReached".into());
    assert_eq!(ep.operator_sequence(), ops);
    // The last truth has the sugar box in the hand (object 0 of the scene).
    assert_eq!(ep.truths.last().unwrap().attached_object, 0);
    // Real images: 256x256, all three streams, and the RGB is not blank.
    let f = &ep.frames[ep.frames.len() / 2];
    assert_eq!((f.header.width, f.header.height), (256, 256));
    assert_eq!(f.rgb.len(), 256 * 256 * 3);
    assert_eq!(f.depth.as_ref().map(Vec::len), Some(256 * 256 * 4));
    assert_eq!(f.seg.as_ref().map(Vec::len), Some(256 * 256));
    assert!(f.rgb.iter().any(|&v| v != f.rgb[0]));
    assert!(
        f.seg.as_ref().unwrap().contains(&1),
        "the sugar box is in view"
    );
    // What a viewer needs that is published once is in the file.
    assert_eq!(ep.counts["/tf_static"], 1);
    assert_eq!(ep.info["task"], "pick-sugar");
    assert_eq!(ep.info["mode"], "lockstep");
    // Training samples: one per frame with labels, three frames each.
    let samples = ep.samples(3);
    assert_eq!(samples.len(), ep.predicates.len().min(ep.frames.len()));
    assert!(
        samples
            .iter()
            .any(|s| s.operator == Some("(grasp-obj sugar_box)"))
    );
    labels_are_remade_from_the_recorded_truth(&ep, &samples);
    let (alive, dead) = Pipeline::nodes_of(&prefix).unwrap();
    assert!(
        alive.is_empty() && dead.is_empty(),
        "left: {alive:?} {dead:?}"
    );
    std::fs::remove_file(&file).unwrap();
}

#[test]
fn ctrl_c_leaves_a_complete_file_and_a_cut_one_is_refused() {
    let prefix = format!("dpdl-test-{}-record-int", std::process::id());
    let file = tmp("int.mcap");
    let mut sim = Command::new(bin("dpdl-sim"))
        .current_dir(root())
        .args(["--prefix", &prefix, "--mode", "realtime"])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut rec = Command::new(env!("CARGO_BIN_EXE_dpdl-record"))
        .current_dir(root())
        .args(["--prefix", &prefix, "--rate", "10", "--out"])
        .arg(&file)
        .spawn()
        .unwrap();
    // Let a second of frames arrive, then Ctrl-C.
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(100));
        if std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0) > 2_000_000 {
            break;
        }
    }
    std::thread::sleep(Duration::from_millis(500));
    // SAFETY: kill(2) on our own children.
    unsafe { libc::kill(rec.id() as i32, libc::SIGINT) };
    assert!(rec.wait().unwrap().success());
    unsafe { libc::kill(sim.id() as i32, libc::SIGTERM) };
    sim.wait().unwrap();

    let ep = Episode::open(&file).unwrap();
    assert!(ep.frames.len() >= 5, "{} frames", ep.frames.len());
    // At 10 Hz of sim time out of a 30 Hz camera: every third frame.
    let seqs: Vec<u64> = ep.frames.iter().map(|f| f.header.header.seq).collect();
    assert!(seqs.windows(2).all(|w| w[1] - w[0] == 3), "{seqs:?}");
    assert!(ep.joint_states.len() > 30);

    let bytes = std::fs::read(&file).unwrap();
    let cut = tmp("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let e = Episode::open(&cut).unwrap_err();
    assert!(
        matches!(e, DatasetError::Truncated { readable, .. } if readable > 0),
        "{e}"
    );
    assert!(e.to_string().contains("truncated MCAP file"), "{e}");
    let (alive, dead) = Pipeline::nodes_of(&prefix).unwrap();
    assert!(
        alive.is_empty() && dead.is_empty(),
        "left: {alive:?} {dead:?}"
    );
    for f in [file, cut] {
        std::fs::remove_file(f).unwrap();
    }
}

#[test]
fn a_full_disk_cuts_the_file_the_episode_goes_on_and_the_loss_is_reported() {
    let prefix = format!("dpdl-test-{}-record-full", std::process::id());
    let file = tmp("full.mcap");
    let result = tmp("full.json");
    // A 1 MiB file size limit (dash counts 512-byte blocks) stands for a full disk: a
    // write past it fails with EFBIG, as one on a full disk fails with ENOSPC.
    let record = "record=sh -c 'ulimit -f 2048; exec target/release/dpdl-record --config {config} \
                  --prefix {prefix} --mode {mode} --task {task} --seed {seed} --out {record} \
                  --rate {record_rate}'";
    let out = Command::new(bin("dpdl-run"))
        .current_dir(root())
        .args(["--mode", "lockstep", "--task", "pick-sugar", "--seed", "0"])
        .args(["--prefix", &prefix, "--timeout", "120", "--record"])
        .arg(&file)
        .arg("--result")
        .arg(&result)
        .args(["--role", record])
        .output()
        .unwrap();
    let text = printed(&out);
    // The episode went on to its goal ...
    assert_eq!(out.status.code(), Some(0), "{text}");
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&result).unwrap()).unwrap();
    assert_eq!(run["success"], true);
    // ... the recorder said what it lost ...
    let log = std::fs::read_to_string(root().join("target/runs").join(&prefix).join("record.log"))
        .unwrap();
    assert!(log.contains("recording cut short"), "{log}");
    assert!(log.contains("messages lost after the cut"), "{log}");
    // ... and the file is readable up to the cut.
    assert!(std::fs::metadata(&file).unwrap().len() <= 1 << 20);
    match Episode::open(&file) {
        Err(dpdl_dataset::DatasetError::Truncated { readable, .. }) => {
            assert!(readable > 10, "{readable} messages readable")
        }
        other => panic!("expected a truncated file, got {:?}", other.map(|_| ())),
    }
    let (alive, dead) = dpdl_rt::Pipeline::nodes_of(&prefix).unwrap();
    assert!(
        alive.is_empty() && dead.is_empty(),
        "left: {alive:?} {dead:?}"
    );
    std::fs::remove_file(&file).unwrap();
}
