//! `dpdl-sim` as a real process, against a test process that plays motion over iceoryx2.

use dpdl_rt::{Pipeline, StreamKind};
use dpdl_test_support::{ConfigFile, TestConfig, root};
use iceoryx2::prelude::*;
use shm_types::{Disturbance, DisturbanceKind, Header, JointCommand, Pose, WorldTruth, topic};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A started `dpdl-sim` and the configuration file it reads (removed when dropped).
fn sim(prefix: &str, args: &[&str]) -> (Child, ConfigFile) {
    let config = TestConfig::shipped().write(prefix);
    let child = Command::new(env!("CARGO_BIN_EXE_dpdl-sim"))
        .arg("--config")
        .arg(&config)
        .arg("--scene")
        .arg(root().join("config/kitchen.toml"))
        .args(args)
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    (child, config)
}

fn finish(mut child: Child) -> (bool, String) {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let mut err = String::new();
            use std::io::Read;
            child
                .stderr
                .take()
                .unwrap()
                .read_to_string(&mut err)
                .unwrap();
            return (status.success(), err);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("dpdl-sim did not finish");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// A world-truth record without the wall-clock parts of its header.
fn essence(t: &WorldTruth) -> (Header, Vec<[f64; 7]>, f64, f64, u32) {
    let mut h = t.header;
    h.publish_ns = 0;
    h.trace.frame_capture_ns = 0;
    let poses = t.object_pose[..t.object_count as usize]
        .iter()
        .map(|p| {
            [
                p.position_m[0],
                p.position_m[1],
                p.position_m[2],
                p.orientation_xyzw[0],
                p.orientation_xyzw[1],
                p.orientation_xyzw[2],
                p.orientation_xyzw[3],
            ]
        })
        .collect();
    (
        h,
        poses,
        t.drawer_opening_m,
        t.gripper_opening_m,
        t.attached_object,
    )
}

/// Plays motion in lockstep for `ticks` ticks: answers every joint state with a command that
/// turns joint 1 by `turn` rad. Returns the world truths and a digest of every RGB frame.
fn lockstep_episode(
    tag: &str,
    seed: u64,
    ticks: u64,
    turn: f64,
) -> (Vec<WorldTruth>, Vec<(u64, u64)>) {
    let prefix = format!("dpdl-test-{}-{tag}", std::process::id());
    let pipeline = Pipeline::new(&prefix, "test-motion").unwrap();
    let states = pipeline
        .reader(topic::JOINT_STATE, StreamKind::Queue(16))
        .unwrap();
    let truths = pipeline
        .reader(topic::WORLD_TRUTH, StreamKind::Queue(16))
        .unwrap();
    let images = pipeline.image_reader(topic::CAMERA_RGB, 16).unwrap();
    let commands = pipeline.writer(topic::JOINT_COMMAND).unwrap();
    let waitset = pipeline.waitset().unwrap();
    let _g = waitset.attach_notification(&states).unwrap();
    let (child, _config) = sim(
        &prefix,
        &[
            "--mode",
            "lockstep",
            "--seed",
            &seed.to_string(),
            "--ticks",
            &ticks.to_string(),
        ],
    );

    let mut out_truths = Vec::new();
    let mut frames = Vec::new();
    let mut answered = 0;
    let deadline = Instant::now() + Duration::from_secs(60);
    while answered < ticks && Instant::now() < deadline {
        let mut got = Vec::new();
        states.drain(|s| got.push(*s)).unwrap();
        truths.drain(|t| out_truths.push(*t)).unwrap();
        images.clear_events().unwrap();
        while let Some(img) = images.receive().unwrap() {
            let digest = img.pixels().iter().fold(0xcbf29ce484222325u64, |h, b| {
                (h ^ *b as u64).wrapping_mul(0x100000001b3)
            });
            frames.push((img.header().header.trace.sim_tick, digest));
        }
        for s in got {
            let mut target = s.position;
            target[0] = turn;
            let mut c = JointCommand {
                position: target,
                ..Default::default()
            };
            c.header.trace = s.header.trace;
            commands.publish(&c).unwrap();
            answered += 1;
        }
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(200),
            )
            .unwrap();
    }
    let (ok, err) = finish(child);
    assert!(ok, "dpdl-sim failed: {err}");
    truths.drain(|t| out_truths.push(*t)).unwrap();
    (out_truths, frames)
}

#[test]
fn lockstep_episodes_are_a_pure_function_of_the_seed() {
    let ticks = 24;
    let (a, fa) = lockstep_episode("lock-a", 7, ticks, 0.4);
    let (b, fb) = lockstep_episode("lock-b", 7, ticks, 0.4);
    assert_eq!(a.len() as u64, ticks, "one world truth per control tick");
    for (k, t) in a.iter().enumerate() {
        assert_eq!(t.header.trace.sim_tick, k as u64, "ticks answered in order");
    }
    // One camera frame every 4 control ticks (120 Hz control, 30 Hz camera).
    assert_eq!(
        fa.iter().map(|f| f.0).collect::<Vec<_>>(),
        (0..ticks).step_by(4).collect::<Vec<_>>()
    );
    assert_eq!(
        a.iter().map(essence).collect::<Vec<_>>(),
        b.iter().map(essence).collect::<Vec<_>>()
    );
    assert_eq!(fa, fb, "byte-identical images for the same seed");
    let (c, fc) = lockstep_episode("lock-c", 8, ticks, 0.4);
    assert_ne!(
        a.iter().map(essence).collect::<Vec<_>>(),
        c.iter().map(essence).collect::<Vec<_>>()
    );
    assert_ne!(fa, fc);
}

#[test]
fn lockstep_names_the_tick_nobody_answered() {
    let prefix = format!("dpdl-test-{}-noanswer", std::process::id());
    let (child, _config) = sim(
        &prefix,
        &[
            "--mode",
            "lockstep",
            "--lockstep-timeout-s",
            "0.5",
            "--ticks",
            "5",
        ],
    );
    let (ok, err) = finish(child);
    assert!(!ok);
    assert!(err.contains("no joint command answered tick 0"), "{err}");
}

/// The first world truth that `wanted` accepts, waiting on `waitset` (which `truths` is
/// attached to) until `deadline`.
fn first_truth(
    waitset: &WaitSet<ipc::Service>,
    truths: &dpdl_rt::Reader<WorldTruth>,
    deadline: Instant,
    wanted: impl Fn(&WorldTruth) -> bool,
) -> Option<WorldTruth> {
    while Instant::now() < deadline {
        let mut seen = None;
        truths
            .drain(|t| {
                if seen.is_none() && wanted(t) {
                    seen = Some(*t)
                }
            })
            .unwrap();
        if seen.is_some() {
            return seen;
        }
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(100),
            )
            .unwrap();
    }
    None
}

#[test]
fn realtime_applies_joint_commands_and_stamps_disturbances() {
    let prefix = format!("dpdl-test-{}-realtime", std::process::id());
    let pipeline = Pipeline::new(&prefix, "test-tool").unwrap();
    let truths = pipeline
        .reader(topic::WORLD_TRUTH, StreamKind::Queue(16))
        .unwrap();
    let commands = pipeline.writer(topic::JOINT_COMMAND).unwrap();
    let disturb = pipeline.writer(topic::DISTURBANCE).unwrap();
    let (child, _config) = sim(
        &prefix,
        &["--mode", "realtime", "--seed", "1", "--ticks", "360"],
    );
    // Wait for the first truth, then teleport the can onto the counter and close the gripper.
    let waitset = pipeline.waitset().unwrap();
    let _g = waitset.attach_notification(&truths).unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    let first = first_truth(&waitset, &truths, deadline, |_| true).expect("world truth arrives");
    let target_z = 0.74 + 0.0775 / 2.0;
    let d = Disturbance {
        id: 42,
        kind: DisturbanceKind::Teleport as u32,
        object: 1,
        pose: Pose {
            position_m: [0.62, 0.30, target_z],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        },
        drawer_opening_m: 0.0,
        header: Header::default(),
    };
    disturb.publish(&d).unwrap();
    // The first truth's joints with the fingers closing by 1 cm each (a step the sim
    // takes: within what their 0.2 m/s allows in 0.1 s).
    let mut position = [0.03; 9];
    position[..7].copy_from_slice(&joints_of(&pipeline));
    let c = JointCommand {
        position,
        ..Default::default()
    };
    commands.publish(&c).unwrap();
    let t = first_truth(&waitset, &truths, deadline, |t| {
        t.header.trace.disturbance_id == 42
    })
    .expect("a truth stamped with the disturbance");
    assert!(t.header.trace.disturbance_applied_ns > first.header.publish_ns);
    let p = t.object_pose[1].position_m;
    assert!(
        (p[0] - 0.62).abs() < 1e-3 && (p[1] - 0.30).abs() < 1e-3 && (p[2] - target_z).abs() < 2e-3,
        "{p:?}"
    );
    // A jump of half a radian on the base joint is refused: the previous target holds.
    // (After a pause: in real time the sim takes the newest command of each tick.)
    std::thread::sleep(Duration::from_millis(200));
    let mut jump = c;
    jump.position[0] += 0.5;
    commands.publish(&jump).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let after = joints_of(&pipeline);
    let (ok, err) = finish(child);
    assert!(ok, "{err}");
    assert!(
        err.contains("refusing a joint command") && err.contains("joint 0 target jumps"),
        "{err}"
    );
    let mut last = None;
    truths.drain(|t| last = Some(*t)).unwrap();
    let last = last.expect("truths after the commands");
    assert!(
        (last.gripper_opening_m - 0.06).abs() < 0.005,
        "the fingers closed as commanded: {}; {err}",
        last.gripper_opening_m
    );
    assert!(
        (after[0] - c.position[0]).abs() < 1e-6,
        "the refused jump did not move the arm: {} vs {}",
        after[0],
        c.position[0]
    );
}

/// The arm joints the sim reports now.
fn joints_of(pipeline: &Pipeline) -> [f64; 7] {
    let states = pipeline
        .reader(topic::JOINT_STATE, StreamKind::State)
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        if let Some(s) = states.latest().unwrap() {
            let mut q = [0.0; 7];
            q.copy_from_slice(&s.position[..7]);
            return q;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("no joint state");
}

#[test]
fn snapshot_writes_three_pictures() {
    let out = std::env::temp_dir().join(format!("dpdl-snap-{}", std::process::id()));
    let status = Command::new(env!("CARGO_BIN_EXE_dpdl-sim"))
        .current_dir(root())
        .args([
            "snapshot", "--seed", "3", "--width", "96", "--height", "64", "--out",
        ])
        .arg(&out)
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .status()
        .unwrap();
    assert!(status.success());
    for name in ["rgb.png", "depth.png", "seg.png"] {
        let bytes = std::fs::read(out.join(name)).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name}");
        assert_eq!(
            u32::from_be_bytes(bytes[16..20].try_into().unwrap()),
            96,
            "{name} width"
        );
        assert_eq!(
            u32::from_be_bytes(bytes[20..24].try_into().unwrap()),
            64,
            "{name} height"
        );
    }
    let _ = std::fs::remove_dir_all(&out);
}
