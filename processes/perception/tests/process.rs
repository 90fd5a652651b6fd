//! `dpdl-perception` as a real process: this test plays the sim (frames, joint states and
//! world truth over iceoryx2) and reads the predicates it publishes.

use dpdl_kitchen::{KitchenConfig, Panda};
use dpdl_rt::{ImageWriter, Pipeline, Reader, StreamKind, Writer};
use dpdl_symbolic::{GroundTask, TaskWorld};
use dpdl_test_support::{ConfigFile, Running, TestConfig, root};
use iceoryx2::prelude::*;
use shm_types::{
    ImageEncoding, ImageHeader, JointState, NO_OBJECT, PredicateState, WorldTruth, topic,
};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use dpdl_kitchen::wire::pose;

/// A pipeline configuration for `prefix` with a 64x64 camera (the frames these tests
/// publish).
fn config_for(prefix: &str) -> ConfigFile {
    TestConfig::shipped()
        .set("camera.width", 64)
        .set("camera.height", 64)
        .write(prefix)
}

/// The grounding of put-away-sugar (the fact table perception publishes in).
fn put_away_sugar() -> GroundTask {
    let domain = root().join("config/domain/kitchen.pddl");
    TaskWorld::load(&domain, &root().join("config/tasks"), "put-away-sugar")
        .unwrap()
        .ground
}

/// The sim's side of a perception test: its output ports and the predicates' reader.
struct TestSim {
    pipeline: Pipeline,
    joints: Writer<JointState>,
    truths: Writer<WorldTruth>,
    rgb: ImageWriter,
    seg: ImageWriter,
    predicates: Reader<PredicateState>,
}

impl TestSim {
    fn new(prefix: &str) -> Self {
        let pipeline = Pipeline::new(prefix, "test-sim").unwrap();
        Self {
            joints: pipeline.writer(topic::JOINT_STATE).unwrap(),
            truths: pipeline.writer(topic::WORLD_TRUTH).unwrap(),
            rgb: pipeline
                .image_writer(topic::CAMERA_RGB, 64 * 64 * 3)
                .unwrap(),
            seg: pipeline.image_writer(topic::CAMERA_SEG, 64 * 64).unwrap(),
            predicates: pipeline
                .reader(topic::PREDICATES, StreamKind::Queue(8))
                .unwrap(),
            pipeline,
        }
    }
}

/// Starts `dpdl-perception` on `cfg` with `args` and waits until it listens: returns the
/// process, its stderr (kept open: the process writes to it when it stops) and its
/// startup line.
fn start_perception(
    cfg: &std::path::Path,
    args: &[&std::ffi::OsStr],
) -> (
    Running,
    std::io::BufReader<std::process::ChildStderr>,
    String,
) {
    let mut child = Running::spawn(
        Command::new(env!("CARGO_BIN_EXE_dpdl-perception"))
            .args(args)
            .arg("--config")
            .arg(cfg)
            .arg("--scene")
            .arg(root().join("config/kitchen.toml"))
            .stderr(Stdio::piped()),
    );
    let mut err = std::io::BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(&mut err, &mut line).unwrap();
    (child, err, line)
}

/// [`start_perception`] with `--backend backend --model model`.
fn start_with_model(
    cfg: &std::path::Path,
    backend: &str,
    model: &std::path::Path,
) -> (
    Running,
    std::io::BufReader<std::process::ChildStderr>,
    String,
) {
    start_perception(
        cfg,
        &[
            "--backend".as_ref(),
            backend.as_ref(),
            "--model".as_ref(),
            model.as_os_str(),
        ],
    )
}

/// `dpdl-perception --backend backend --model model`, which must refuse to start (exit
/// 1): its stderr.
fn refused_at_start(cfg: &std::path::Path, backend: &str, model: &std::path::Path) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_dpdl-perception"))
        .args(["--backend", backend, "--model"])
        .arg(model)
        .arg("--config")
        .arg(cfg)
        .arg("--scene")
        .arg(root().join("config/kitchen.toml"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The predicate state answering frame `frame_seq`, waiting up to `limit_s`.
fn answer(
    pipeline: &Pipeline,
    predicates: &Reader<PredicateState>,
    frame_seq: u64,
    limit_s: u64,
) -> Option<PredicateState> {
    let waitset = pipeline.waitset().unwrap();
    let _g = waitset.attach_notification(predicates).unwrap();
    let deadline = Instant::now() + Duration::from_secs(limit_s);
    let mut got = None;
    while got.is_none() && Instant::now() < deadline {
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(100),
            )
            .unwrap();
        predicates
            .drain(|p| {
                if p.header.trace.frame_seq == frame_seq {
                    got = Some(*p)
                }
            })
            .unwrap();
    }
    got
}

/// Both objects standing on the counter, the drawer shut, the arm at home: what the
/// oracle test shows perception, one tick at a time.
struct CounterWorld<'a> {
    scene: &'a KitchenConfig,
    state: dpdl_kitchen::SceneState,
    tcp: glam::DAffine3,
}

impl<'a> CounterWorld<'a> {
    fn new(scene: &'a KitchenConfig) -> Self {
        let mut state = scene.sample(0);
        state.drawer_opening_m = 0.0;
        for (k, o) in state.objects.iter_mut().enumerate() {
            *o = glam::DAffine3::from_translation(glam::DVec3::new(
                0.6,
                0.05 + 0.2 * k as f64,
                scene.counter_top_m() + scene.objects[k].size_m[2] / 2.0,
            ));
        }
        let panda = Panda::load(scene.urdf_path()).unwrap();
        let tcp = panda.tcp_pose(state.base, &scene.robot.home);
        Self { scene, state, tcp }
    }

    /// Publishes the frame of `tick` (its segmentation showing the sugar box on
    /// `sugar_px` pixels, and the can on one when that is above 0), then the tick's joint
    /// state and truth (`attached`: the held object), and waits for the predicates.
    fn tick(
        &self,
        sim: &TestSim,
        tick: u64,
        attached: u32,
        sim_time_ns: u64,
        sugar_px: usize,
    ) -> PredicateState {
        let (sugar_id, can_id) = (self.scene.objects[0].seg_id, self.scene.objects[1].seg_id);
        let mut js = JointState {
            position: self.scene.robot.home,
            ..Default::default()
        };
        js.header.trace.sim_tick = tick;
        let mut wt = WorldTruth {
            tcp_pose: pose(&self.tcp),
            gripper_opening_m: 0.08,
            object_count: 2,
            attached_object: attached,
            ..Default::default()
        };
        wt.object_pose[0] = pose(&self.state.objects[0]);
        wt.object_pose[1] = pose(&self.state.objects[1]);
        wt.header.trace.sim_tick = tick;
        // The frame first, then the state of its tick: perception must wait for both.
        let mut meta = ImageHeader::packed(64, 64, ImageEncoding::Rgb8);
        meta.header.trace.sim_tick = tick;
        meta.header.sim_time_ns = sim_time_ns;
        let frame_seq = sim.rgb.publish_from_fn(&meta, |i| i as u8).unwrap();
        let mut seg_meta = ImageHeader::packed(64, 64, ImageEncoding::SegU8);
        seg_meta.header = meta.header;
        sim.seg
            .publish_from_fn(&seg_meta, |i| match i {
                i if i < sugar_px => sugar_id,
                i if i == 4095 && sugar_px > 0 => can_id,
                _ => 0,
            })
            .unwrap();
        sim.joints.publish(&js).unwrap();
        sim.truths.publish(&wt).unwrap();
        answer(&sim.pipeline, &sim.predicates, frame_seq, 10)
            .unwrap_or_else(|| panic!("no predicates for frame {frame_seq}"))
    }
}

#[test]
fn the_oracle_answers_every_frame_with_its_ticks_ground_truth() {
    let prefix = format!("dpdl-test-{}-perception", std::process::id());
    let cfg = config_for(&prefix);

    let sim = TestSim::new(&prefix);

    let (mut child, _stderr, line) = start_perception(&cfg, &[]);
    assert!(line.contains("backend oracle"), "{line}");

    let scene = KitchenConfig::load(root().join("config/kitchen.toml")).unwrap();
    let world = CounterWorld::new(&scene);
    let g = put_away_sugar();
    let fact = |p: &str, a: &[&str]| g.fact(p, a).unwrap();

    // The first frame's segmentation shows the sugar box's id on 200 pixels (of 4096,
    // above the detection threshold) and the can's on one; the second shows neither.
    let answers: Vec<PredicateState> = [(0u64, NO_OBJECT, 0u64, 200usize), (4, 0, 200_000_000, 0)]
        .into_iter()
        .map(|(tick, attached, sim_time_ns, sugar_px)| {
            world.tick(&sim, tick, attached, sim_time_ns, sugar_px)
        })
        .collect();
    let (a, b) = (answers[0], answers[1]);
    assert_eq!(
        a.domain_hash,
        g.table_hash(),
        "grounded from the same domain"
    );
    assert_eq!(a.count as usize, g.num_facts());
    for (p, args) in [
        ("gripper-open", &[][..]),
        ("arm-free", &[]),
        ("arm-in-driving-posture", &[]),
        ("drawer-closed", &[]),
        ("obj-on-counter", &["sugar_box"]),
        ("obj-on-counter", &["potted_meat_can"]),
    ] {
        assert!(a.get(fact(p, args)), "({p} {args:?}) holds at the start");
        assert_eq!(a.probability[fact(p, args)], 1.0);
    }
    assert!(!a.get(fact("attached", &["sugar_box"])));
    assert!(
        b.get(fact("attached", &["sugar_box"])) && !b.get(fact("arm-free", &[])),
        "the second tick's truth"
    );
    assert_eq!(b.header.trace.sim_tick, 4);
    // Visibility from the segmentation: detected where enough pixels show the object,
    // tracked for a while after.
    let detected = |p: &PredicateState, o: &str| p.get(fact("obj-detected", &[o]));
    let tracked = |p: &PredicateState, o: &str| p.get(fact("obj-tracked", &[o]));
    assert!(detected(&a, "sugar_box") && tracked(&a, "sugar_box"));
    assert!(
        !detected(&a, "potted_meat_can") && !tracked(&a, "potted_meat_can"),
        "one pixel is not a detection"
    );
    assert!(
        !detected(&b, "sugar_box") && tracked(&b, "sugar_box"),
        "gone from the frame, seen 0.2 s ago"
    );

    assert!(child.terminate().success(), "SIGTERM ends it cleanly");
}

/// A V-TCN model directory for the domain's facts (untrained, tiny: what matters here is
/// that the process runs it, not what it predicts).
fn tiny_model(dir: &std::path::Path, facts: Vec<String>) {
    let config = dpdl_vtcn::VtcnConfig::tiny(facts.len());
    let model = dpdl_vtcn::Vtcn::new(&config, &dpdl_vtcn::device());
    write_model(dir, &model, facts);
}

/// `model` as a model directory whose manifest lists `facts` (for a pose model: its
/// entries).
fn write_model(dir: &std::path::Path, model: &dpdl_vtcn::Vtcn, facts: Vec<String>) {
    let config = model.config().clone();
    std::fs::create_dir_all(dir).unwrap();
    dpdl_vtcn::save_weights(model, &dir.join("model.bpk")).unwrap();
    let manifest = dpdl_vtcn::Manifest {
        kind: config.kind.name().into(),
        architecture: config,
        frame_spacing_s: 0.2,
        facts_hash: dpdl_vtcn::facts_hash(&facts),
        facts,
        operators: vec![],
        operators_hash: String::new(),
        data: serde_json::json!({}),
        command: "test".into(),
        commit: String::new(),
        training: serde_json::json!({}),
        metrics: serde_json::json!({}),
        init: None,
    };
    std::fs::write(
        dir.join("manifest.json"),
        serde_json::to_string_pretty(&manifest).unwrap(),
    )
    .unwrap();
}

/// The learned backend in a real process: it answers every frame from pixels and joints
/// alone, identically whether or not a world truth is published (it never opens that
/// service), and a model trained for another fact table is refused, naming both tables.
/// Runs `dpdl-perception --backend vtcn` with the model in `dir/model` on four frames
/// and joint states (and world truths, `with_truth`); returns the probabilities it
/// published for each.
fn vtcn_answers(
    dir: &std::path::Path,
    g: &GroundTask,
    label: &str,
    with_truth: bool,
) -> Vec<Vec<f32>> {
    let names: Vec<String> = g.facts.iter().map(|f| f.to_string()).collect();
    let prefix = format!("dpdl-test-{}-vtcn-{label}", std::process::id());
    let cfg = config_for(&prefix);
    let TestSim {
        pipeline,
        joints,
        truths,
        rgb,
        seg: _,
        predicates,
    } = TestSim::new(&prefix);
    let (mut child, _stderr, line) = start_with_model(&cfg, "vtcn", &dir.join("model"));
    assert!(line.contains("backend vtcn"), "{line}");
    let mut answers = Vec::new();
    for k in 0..4u64 {
        let tick = 4 * k;
        let mut js = JointState::default();
        js.position[0] = 0.1 * k as f64;
        js.header.trace.sim_tick = tick;
        let mut meta = ImageHeader::packed(64, 64, ImageEncoding::Rgb8);
        meta.header.trace.sim_tick = tick;
        meta.header.sim_time_ns = k * 33_333_333;
        let frame_seq = rgb
            .publish_from_fn(&meta, |i| (i as u64 * (k + 1)) as u8)
            .unwrap();
        joints.publish(&js).unwrap();
        if with_truth {
            let mut wt = WorldTruth {
                object_count: 2,
                gripper_opening_m: 0.08,
                ..Default::default()
            };
            wt.header.trace.sim_tick = tick;
            truths.publish(&wt).unwrap();
        }
        let p = answer(&pipeline, &predicates, frame_seq, 20)
            .unwrap_or_else(|| panic!("{label}: no predicates for frame {frame_seq}"));
        assert_eq!(p.count as usize, names.len());
        assert_eq!(p.domain_hash, g.table_hash());
        let probs = p.probability[..names.len()].to_vec();
        assert!(probs.iter().all(|x| (0.0..=1.0).contains(x)), "{probs:?}");
        answers.push(probs);
    }
    assert!(child.terminate().success(), "SIGTERM ends it cleanly");
    answers
}

#[test]
fn the_vtcn_backend_sees_pixels_and_joints_only() {
    let g = put_away_sugar();
    let names: Vec<String> = g.facts.iter().map(|f| f.to_string()).collect();
    let dir = std::env::temp_dir().join(format!("dpdl-perception-vtcn-{}", std::process::id()));
    tiny_model(&dir.join("model"), names.clone());

    let without = vtcn_answers(&dir, &g, "no-truth", false);
    let with = vtcn_answers(&dir, &g, "truth", true);
    assert_eq!(without, with, "the world truth changes nothing");
    assert_ne!(without[0], without[3], "the frames and joints do");

    // Another fact table: refused at start with both tables' hashes.
    let mut other = names.clone();
    other.swap(0, 1);
    tiny_model(&dir.join("other"), other.clone());
    let cfg = config_for(&format!("dpdl-test-{}-vtcn-other", std::process::id()));
    let err = refused_at_start(&cfg, "vtcn", &dir.join("other"));
    assert!(err.contains(&dpdl_vtcn::facts_hash(&other)), "{err}");
    assert!(err.contains(&dpdl_vtcn::facts_hash(&names)), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The pose backend in a real process: a pose model that always estimates the counter
/// world (both objects where `CounterWorld` stands them, the drawer shut, the robot base
/// where the scene's seed 0 put it, both objects detected) answers every frame with the
/// ground-truth code's predicates of that world, from frames and joints alone. A model of
/// another kind is refused.
#[test]
fn the_pose_backend_reads_its_estimate_with_the_ground_truth_code() {
    use dpdl_kitchen::pose_estimate::PoseLayout;
    let scene = KitchenConfig::load(root().join("config/kitchen.toml")).unwrap();
    let world = CounterWorld::new(&scene);
    let panda = Panda::load(scene.urdf_path()).unwrap();
    let home = scene.robot.home;
    let js = JointState {
        position: home,
        ..Default::default()
    };
    let mut wt = WorldTruth {
        tcp_pose: pose(&world.tcp),
        gripper_opening_m: home[7] + home[8],
        object_count: 2,
        attached_object: NO_OBJECT,
        ..Default::default()
    };
    wt.object_pose[0] = pose(&world.state.objects[0]);
    wt.object_pose[1] = pose(&world.state.objects[1]);
    let layout = PoseLayout::new(scene.clone());
    let mut outputs = layout.targets(&panda, &js, &wt, &[true, true]).unwrap();
    // The detections are logits: sure of both.
    let n = outputs.len();
    outputs[n - layout.binary()..].fill(8.0);
    let config = dpdl_vtcn::VtcnConfig::tiny(0).pose(layout.len(), layout.binary());
    let dir = std::env::temp_dir().join(format!("dpdl-perception-pose-{}", std::process::id()));
    let model = dpdl_vtcn::Vtcn::constant(&config, outputs, &dpdl_vtcn::device());
    write_model(&dir.join("model"), &model, layout.names());

    // What the ground-truth code says of that world, every object seen.
    let g = put_away_sugar();
    let names: Vec<String> = g.facts.iter().map(|f| f.to_string()).collect();
    let table = dpdl_kitchen::FactTable::from_names(scene.clone(), &names).unwrap();
    let seen = dpdl_kitchen::Sightings {
        detected: vec![true, true],
        tracked: vec![true, true],
    };
    let truth = dpdl_kitchen::wire::WireState::new(&js, &wt);
    let want: Vec<f32> = (table.eval(&dpdl_kitchen::Observation {
        sightings: Some(&seen),
        ..truth.observation()
    }))
    .into_iter()
    .map(|v| v as u8 as f32)
    .collect();
    assert!(want.contains(&1.0) && want.contains(&0.0));

    let prefix = format!("dpdl-test-{}-pose", std::process::id());
    let cfg = config_for(&prefix);
    let sim = TestSim::new(&prefix);
    let (mut child, _stderr, line) = start_with_model(&cfg, "pose", &dir.join("model"));
    assert!(line.contains("backend pose"), "{line}");
    for k in 0..3u64 {
        let mut js = js;
        js.header.trace.sim_tick = 4 * k;
        let mut meta = ImageHeader::packed(64, 64, ImageEncoding::Rgb8);
        meta.header.trace.sim_tick = 4 * k;
        meta.header.sim_time_ns = k * 33_333_333;
        let frame_seq = sim.rgb.publish_from_fn(&meta, |i| i as u8).unwrap();
        sim.joints.publish(&js).unwrap();
        let p = answer(&sim.pipeline, &sim.predicates, frame_seq, 20)
            .unwrap_or_else(|| panic!("no predicates for frame {frame_seq}"));
        assert_eq!(p.count as usize, names.len());
        let got = p.probability[..names.len()].to_vec();
        let differ: Vec<&String> = (names.iter().enumerate())
            .filter(|(i, _)| got[*i] != want[*i])
            .map(|(_, n)| n)
            .collect();
        assert!(
            differ.is_empty(),
            "frame {k}: the estimate's predicates differ on {differ:?}"
        );
    }
    assert!(child.terminate().success(), "SIGTERM ends it cleanly");

    // A V-TCN's directory is not a pose estimator's.
    tiny_model(&dir.join("vtcn"), names);
    let err = refused_at_start(&cfg, "pose", &dir.join("vtcn"));
    assert!(err.contains("not a pose estimator"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
