//! `dpdl-motion --policy vtcn` in a real lockstep pipeline: the learned policy's goal
//! becomes the arm's trajectory, and a goal outside the joint limits is refused and the arm
//! holds; `--policy single` runs with no arbiter and no perception, and its episode is
//! judged from the world truth alone. The models are tiny networks whose head answers one fixed joint configuration
//! whatever it sees (every weight zero, the output bias set), so the test knows the goal.

use dpdl_test_support::{release_bin, root};
use dpdl_vtcn::{Manifest, Vtcn, VtcnConfig, facts_hash, save_weights};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The domain's ground task (operators and facts in wire order).
fn ground() -> dpdl_symbolic::GroundTask {
    let domain = root().join("config/domain/kitchen.pddl");
    let world = dpdl_symbolic::TaskWorld::load(&domain, &root().join("config/tasks"), "pick-sugar")
        .unwrap();
    world.ground
}

/// A low-level model in `dir` that always answers `goal` (7 arm rad, 2 fingers m).
fn constant_model(dir: &Path, goal: [f64; 9]) {
    let ops: Vec<String> = ground().ops.iter().map(|o| o.to_string()).collect();
    let config = VtcnConfig::tiny(0).motion(ops.len());
    write_constant(dir, config, goal, vec![], ops);
}

/// A single V-TCN in `dir` that always answers `goal`.
fn constant_single(dir: &Path, goal: [f64; 9]) {
    let facts: Vec<String> = ground().facts.iter().map(|f| f.to_string()).collect();
    let config = VtcnConfig::tiny(0).single(facts.len());
    write_constant(dir, config, goal, facts, vec![]);
}

fn write_constant(
    dir: &Path,
    config: VtcnConfig,
    goal: [f64; 9],
    facts: Vec<String>,
    ops: Vec<String>,
) {
    let head = config.joint_head_targets(&goal, &[0.0; 9]);
    write_head(dir, config, head, facts, ops);
}

/// A model in `dir` whose head always answers `bias` (the network's units).
fn write_head(
    dir: &Path,
    config: VtcnConfig,
    bias: Vec<f32>,
    facts: Vec<String>,
    ops: Vec<String>,
) {
    let model = Vtcn::constant(&config, bias, &dpdl_vtcn::device());
    std::fs::create_dir_all(dir).unwrap();
    save_weights(&model, &dir.join("model.bpk")).unwrap();
    let manifest = Manifest {
        kind: config.kind.name().into(),
        architecture: config,
        frame_spacing_s: 0.2,
        facts_hash: facts_hash(&facts),
        facts,
        operators_hash: dpdl_vtcn::operators_hash(&ops),
        operators: ops,
        data: serde_json::json!({}),
        command: "test".into(),
        commit: String::new(),
        training: serde_json::json!({}),
        metrics: serde_json::json!({}),
        init: None,
    };
    let text = serde_json::to_string_pretty(&manifest).unwrap();
    std::fs::write(dir.join("manifest.json"), text).unwrap();
}

/// A lockstep pick-sugar of 3 s of sim time with the learned policy over `model`:
/// (the joints of the first and the last recorded joint state, motion's log).
fn run_with(model: &Path, name: &str) -> ([f64; 9], [f64; 9], String) {
    run_with_args(model, name, "")
}

/// The same with more arguments for the motion process.
fn run_with_args(model: &Path, name: &str, extra: &str) -> ([f64; 9], [f64; 9], String) {
    for role in [
        "dpdl-sim",
        "dpdl-perception",
        "dpdl-arbiter",
        "dpdl-motion",
        "dpdl-record",
    ] {
        release_bin(role);
    }
    let dir = std::env::temp_dir().join(format!("dpdl-learned-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let record = dir.join("episode.mcap");
    let motion = format!(
        "motion=target/release/dpdl-motion --config {{config}} --prefix {{prefix}} --mode {{mode}} --policy {{motion}} --model {} {extra}",
        model.display()
    );
    let prefix = format!("dpdl-test-{}-learned-{name}", std::process::id());
    let out = Command::new(release_bin("dpdl-run"))
        .current_dir(root())
        .args(["--mode", "lockstep", "--task", "pick-sugar", "--seed", "0"])
        .args(["--motion", "vtcn", "--max-sim-s", "3", "--prefix", &prefix])
        .args(["--role", &motion, "--logs"])
        .arg(dir.join("logs"))
        .arg("--record")
        .arg(&record)
        .output()
        .unwrap();
    println!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // The goal of pick-sugar is never reached this way: the run ends on its limit.
    assert_eq!(
        out.status.code(),
        Some(1),
        "dpdl-run ends as a failed episode"
    );
    let (alive, dead) = dpdl_rt::Pipeline::nodes_of(&prefix).unwrap();
    assert!(alive.is_empty() && dead.is_empty(), "nothing left behind");
    let log = std::fs::read_to_string(dir.join("logs/motion.log")).unwrap();
    let ep = dpdl_dataset::Episode::open(&record).unwrap();
    let first = ep.joint_states.first().unwrap().position;
    let last = ep.joint_states.last().unwrap().position;
    (first, last, log)
}

/// The scene's home pose (the start is it with noise).
fn home() -> [f64; 9] {
    let scene = dpdl_kitchen::KitchenConfig::load(root().join("config/kitchen.toml")).unwrap();
    scene.robot.home
}

#[test]
fn the_learned_policys_goal_is_where_the_arm_goes() {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("dpdl-vtcn-motion-{}", std::process::id()));
    // A goal off the start pose (the scene's home with noise): the first joint turned.
    let mut goal = home();
    goal[0] = 0.4;
    constant_model(&dir.join("goal"), goal);
    let (first, last, log) = run_with(&dir.join("goal"), "goal");
    assert!(log.contains("policy vtcn"), "{log}");
    assert!(
        (first[0] - 0.4).abs() > 0.1,
        "the start is elsewhere: {first:?}"
    );
    for k in 0..9 {
        assert!(
            (last[k] - goal[k]).abs() < 0.01,
            "joint {k}: {last:?} vs {goal:?}"
        );
    }
}

#[test]
fn a_model_trained_before_the_arm_moves_is_asked_once_a_run_and_its_goal_kept() {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("dpdl-vtcn-window-{}", std::process::id()));
    let mut goal = home();
    goal[0] = 0.4;
    let model = dir.join("early");
    constant_model(&model, goal);
    // Its manifest says it was trained on the frames before the arm moves.
    let path = model.join("manifest.json");
    let mut manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    manifest["training"] = serde_json::json!({"options": {"max_progress": 0.0}});
    std::fs::write(&path, manifest.to_string()).unwrap();
    let queries = |name: &str, extra: &str| {
        let log = dir.join(format!("{name}.jsonl"));
        let (_, last, _) = run_with_args(
            &model,
            name,
            &format!("--query-log {} {extra}", log.display()),
        );
        let ops: Vec<String> = std::fs::read_to_string(&log)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["operator"].to_string())
            .collect();
        let runs = 1 + ops.windows(2).filter(|w| w[0] != w[1]).count();
        (ops.len(), runs, last)
    };
    let (asked, runs, last) = queries("window", "");
    assert_eq!(asked, runs, "one query per operator run");
    for k in 0..9 {
        assert!(
            (last[k] - goal[k]).abs() < 0.01,
            "joint {k}: {last:?} vs {goal:?}"
        );
    }
    let (asked, runs, _) = queries("every-frame", "--ask-until-progress 1");
    assert!(asked > runs + 3, "{asked} queries in {runs} runs");
}

#[test]
fn a_wrist_symmetric_models_wrist_is_its_pairs_angle_at_the_half_turn_of_its_plain_answer() {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("dpdl-vtcn-motion-wrist-{}", std::process::id()));
    let ops: Vec<String> = ground().ops.iter().map(|o| o.to_string()).collect();
    let config = VtcnConfig {
        wrist_symmetric: true,
        ..VtcnConfig::tiny(0).motion(ops.len())
    };
    // The model's pair says a wrist 1.4 rad past the start's (the nearer of its two half
    // turns to the arm), and its plain answer is half a turn back from there and a little
    // off: the arm goes to the pair's angle at the plain answer's half turn, where the
    // demonstrations went, not the one nearest the arm.
    let mut goal = home();
    goal[0] = 0.4;
    goal[6] += 1.4;
    let mut head = config.joint_head_targets(&goal, &[0.0; 9]);
    head[6] = (goal[6] - std::f64::consts::PI + 0.3) as f32;
    write_head(&dir.join("wrist"), config, head, vec![], ops);
    let (_, last, log) = run_with(&dir.join("wrist"), "wrist");
    assert!(log.contains("policy vtcn"), "{log}");
    let mut want = goal;
    want[6] -= std::f64::consts::PI;
    for k in 0..9 {
        assert!(
            (last[k] - want[k]).abs() < 0.01,
            "joint {k}: {last:?} vs {want:?}"
        );
    }
}

#[test]
fn a_learned_goal_outside_the_joint_limits_is_refused_and_the_arm_holds() {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("dpdl-vtcn-motion-bad-{}", std::process::id()));
    // Joint 4 (index 3) must stay below -0.07 rad: 1 rad is far outside.
    let mut goal = home();
    goal[3] = 1.0;
    constant_model(&dir.join("bad"), goal);
    let (first, last, log) = run_with(&dir.join("bad"), "bad");
    assert!(log.contains("target refused"), "{log}");
    for k in 0..9 {
        assert!(
            (last[k] - first[k]).abs() < 0.01,
            "joint {k} held: {first:?} -> {last:?}"
        );
    }
}

#[test]
fn the_single_vtcn_runs_with_no_arbiter_and_the_truth_judges_its_goal() {
    for role in ["dpdl-sim", "dpdl-motion"] {
        release_bin(role);
    }
    let dir: PathBuf =
        std::env::temp_dir().join(format!("dpdl-vtcn-single-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // A scene whose drawer starts wide open: open-drawer's goal (drawer open, the arm free
    // and in its driving posture) holds once the arm settles at home, which the model
    // always answers.
    let scene = dpdl_kitchen::KitchenConfig::load(root().join("config/kitchen.toml")).unwrap();
    let seed = (0..200u64)
        .max_by(|a, b| {
            let o = |s: u64| scene.sample(s).drawer_opening_m;
            o(*a).total_cmp(&o(*b))
        })
        .unwrap();
    constant_single(&dir.join("model"), home());
    let motion = format!(
        "motion=target/release/dpdl-motion --config {{config}} --prefix {{prefix}} --mode {{mode}} --policy {{motion}} --task {{task}} --model {}",
        dir.join("model").display()
    );
    let prefix = format!("dpdl-test-{}-single", std::process::id());
    let out = Command::new(release_bin("dpdl-run"))
        .current_dir(root())
        .args(["--mode", "lockstep", "--task", "open-drawer", "--seed"])
        .arg(seed.to_string())
        .args(["--perception", "none", "--motion", "single"])
        .args(["--max-sim-s", "6", "--prefix", &prefix, "--role", &motion])
        .arg("--logs")
        .arg(dir.join("logs"))
        .output()
        .unwrap();
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{said}");
    assert_eq!(out.status.code(), Some(0), "a success judged by the truth");
    assert!(said.contains("goal held in the world truth"), "{said}");
    let log = std::fs::read_to_string(dir.join("logs/motion.log")).unwrap();
    assert!(log.contains("policy single"), "{log}");
    for absent in ["arbiter.log", "perception.log"] {
        assert!(
            !dir.join("logs").join(absent).exists(),
            "{absent}: no such role ran"
        );
    }
    let (alive, dead) = dpdl_rt::Pipeline::nodes_of(&prefix).unwrap();
    assert!(alive.is_empty() && dead.is_empty(), "nothing left behind");
    // Without --perception none, dpdl-run refuses the single V-TCN before starting anything.
    let refused = Command::new(release_bin("dpdl-run"))
        .current_dir(root())
        .args([
            "--mode",
            "lockstep",
            "--task",
            "open-drawer",
            "--motion",
            "single",
        ])
        .output()
        .unwrap();
    assert_eq!(refused.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--perception none"));
}
