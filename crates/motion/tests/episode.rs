//! Whole episodes without processes: the rapier world, ground-truth predicates, the
//! symbolic arbiter and the executor over the expert policy, stepped in one loop at the
//! pipeline's rates (physics 240 Hz, control 120 Hz, decisions at the 30 Hz frame rate).
//! What the four processes do over shared memory, minus the transport, so that a policy
//! failure shows here first and deterministically.

use dpdl_kitchen::{ExpertPolicy, KitchenConfig, Observation, Panda};
use dpdl_motion::{
    DETOUR_WHAT, Detours, Executor, Expert, JointLimits, OperatorKey, Policy, PolicyInput, Status,
};
use dpdl_symbolic::{
    Arbiter, Decision, Domain, GroundTask, Limits, SearchKind, Task, Thresholds, plan,
};
use dpdl_test_support::root;
use dpdl_world::World;

/// Franka's published joint acceleration limits, rad/s² (fingers m/s²).
const ACCELERATION: [f64; 9] = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0, 1.0, 1.0];

pub struct Outcome {
    pub success: bool,
    pub ops: Vec<String>,
    pub sim_s: f64,
    pub error: Option<String>,
    /// Detours ([`Detours`]) whose miss the arm reached and left for the operator's end
    /// while the operator still ran.
    pub detours_passed: usize,
}

pub fn episode(task_name: &str, seed: u64, max_sim_s: f64) -> Outcome {
    episode_with(task_name, seed, max_sim_s, None)
}

/// An episode of the expert, with `detour_rad` detours ([`Detours`], every approach) if
/// given.
pub fn episode_with(
    task_name: &str,
    seed: u64,
    max_sim_s: f64,
    detour_rad: Option<f64>,
) -> Outcome {
    let scene = KitchenConfig::load(root().join("config/kitchen.toml")).unwrap();
    let domain = Domain::load(root().join("config/domain/kitchen.pddl")).unwrap();
    let task = Task::load(
        root().join(format!("config/tasks/{task_name}.toml")),
        &domain,
    )
    .unwrap();
    let ground = GroundTask::new(&domain, &task.problem).unwrap();
    let facts: Vec<(String, Vec<String>)> = ground
        .facts
        .iter()
        .map(|a| (a.predicate.clone(), a.args.clone()))
        .collect();
    let initial = plan(
        &ground,
        &ground.init,
        &ground.goal,
        SearchKind::Astar,
        Limits::default(),
    )
    .unwrap();
    let mut arbiter = Arbiter::with_plan(
        ground,
        &initial.ops,
        Thresholds {
            enter: 0.7,
            stay: 0.5,
        },
        SearchKind::Astar,
        Limits::default(),
    )
    .unwrap();
    let panda = Panda::load(scene.urdf_path()).unwrap();
    let (lower, upper) = panda.position_limits();
    let mut velocity = panda.velocity_limits();
    for v in &mut velocity[..7] {
        *v *= 0.5;
    }
    let limits = JointLimits {
        lower,
        upper,
        velocity,
        acceleration: ACCELERATION,
    };
    let mut world = World::new(&scene, &scene.sample(seed), 240.0).unwrap();
    let expert = Expert::new(ExpertPolicy::new(scene.clone(), panda));
    let policy: Box<dyn Policy + Send> = match detour_rad {
        None => Box::new(expert),
        Some(rad) => Box::new(Detours::new(expert, rad, 1.0, limits, seed).unwrap()),
    };
    let mut exec = Executor::new(policy, limits);
    let mut detours_passed = 0;
    let mut detouring: Option<OperatorKey> = None;
    let mut ops: Vec<String> = Vec::new();
    let mut op: Option<OperatorKey> = None;
    let mut error = None;
    let mut refused: Option<String> = None;
    let mut last_true = String::new();
    let ticks = (max_sim_s * 120.0) as u64;
    for tick in 0..ticks {
        let t = world.truth();
        let obs = Observation {
            objects: &t.objects,
            tcp: t.tcp,
            drawer_opening_m: t.drawer_opening_m,
            gripper_opening_m: t.gripper_opening_m,
            attached: t.attached,
            joints: t.joints,
            joint_velocities: t.joint_velocities,
            sightings: None,
        };
        if tick % 4 == 0 {
            let probs: Vec<f32> = facts
                .iter()
                .map(|(p, a)| {
                    let a: Vec<&str> = a.iter().map(|s| s.as_str()).collect();
                    if scene.evaluate(p, &a, &obs, &scene.predicates) == Some(true) {
                        1.0
                    } else {
                        0.0
                    }
                })
                .collect();
            last_true = facts
                .iter()
                .zip(&probs)
                .filter(|(_, p)| **p > 0.5)
                .map(|((p, a), _)| format!("({p} {})", a.join(" ")))
                .collect::<Vec<_>>()
                .join(" ");
            match arbiter.decide(&probs) {
                Decision::GoalReached => {
                    return Outcome {
                        success: refused.is_none(),
                        ops,
                        sim_s: tick as f64 / 120.0,
                        error: error.or(refused.map(|r| format!("the sim refused {r}"))),
                        detours_passed,
                    };
                }
                Decision::NoPlan => {
                    op = None;
                }
                Decision::Run { op: o, .. } => {
                    let g = &arbiter.task().ops[o];
                    let key = OperatorKey {
                        name: g.name.clone(),
                        args: g.args.clone(),
                    };
                    if op.as_ref() != Some(&key) {
                        ops.push(format!("{key}@{:.2}", tick as f64 / 120.0));
                    }
                    op = Some(key);
                }
            }
        }
        match exec.step(
            tick as f64 / 120.0,
            op.as_ref(),
            &PolicyInput::with_truth(&obs),
        ) {
            Ok(c) => {
                let on_detour = matches!(&c.status, Status::Moving(w) if w == DETOUR_WHAT);
                if on_detour {
                    detouring = op.clone();
                } else if let Some(d) = detouring.take() {
                    detours_passed +=
                        (Some(&d) == op.as_ref() && matches!(c.status, Status::Moving(_))) as usize;
                }
                if std::env::var("DPDL_DEBUG").is_ok() && tick % 15 == 0 {
                    println!(
                        "v {:.3?} t {:.2} {:?} cmd {:?} drawer {:.3} tcp {:.3?} obj0 {:.3?}",
                        &obs.joint_velocities[..3],
                        tick as f64 / 120.0,
                        c.status,
                        &c.position[6..],
                        obs.drawer_opening_m,
                        obs.tcp.translation,
                        obs.objects[0].translation
                    );
                }
                // The expert's commands are ones the sim accepts (continuous, in limits).
                if let Err(why) = world.accept_command(&c.position) {
                    refused.get_or_insert(format!("tick {tick}: {why}"));
                }
            }
            Err(e) => {
                if error.is_none() {
                    error = Some(e.to_string());
                }
            }
        }
        world.step();
        world.step();
    }
    let t = world.truth();
    error.get_or_insert_with(|| format!("timed out; true: {last_true}; truth: tcp {:?} objects {:?} drawer {:.3} gripper {:.3} attached {:?}", t.tcp.translation, t.objects.iter().map(|o| o.translation).collect::<Vec<_>>(), t.drawer_opening_m, t.gripper_opening_m, t.attached));
    Outcome {
        success: false,
        ops,
        sim_s: max_sim_s,
        error,
        detours_passed,
    }
}

fn report(task: &str, seeds: std::ops::Range<u64>) -> usize {
    let mut ok = 0;
    for seed in seeds {
        let o = episode(task, seed, 60.0);
        println!(
            "{task} seed {seed}: {} in {:.1} s sim; {}{}",
            if o.success { "success" } else { "FAILED" },
            o.sim_s,
            o.ops.join(" "),
            o.error.map(|e| format!("; error: {e}")).unwrap_or_default()
        );
        ok += o.success as usize;
    }
    ok
}

#[test]
fn the_expert_picks_the_sugar_box() {
    assert_eq!(report("pick-sugar", 0..2), 2);
}

#[test]
fn the_expert_opens_the_drawer() {
    assert_eq!(report("open-drawer", 0..2), 2);
}

#[test]
fn the_expert_puts_the_sugar_box_away() {
    assert_eq!(report("put-away-sugar", 0..2), 2);
}

/// The expert with a detour on every approach (`scripts/collect`'s `--detour-rad`) still
/// does its tasks, and its arm reaches the misses and goes on from them to the approaches'
/// ends (the frames a learned low level learns a correction from). Measured 2026-12-24 over
/// 10 seeds each at 0.1 rad: 20 of 20 succeeded, 12 passed a detour. Over many seeds:
/// `DPDL_DETOUR_SEEDS=20 DPDL_DETOUR_RAD=0.1 cargo test --release -p dpdl-motion --test
/// episode detour -- --nocapture`.
#[test]
fn the_detoured_expert_misses_then_corrects_and_still_succeeds() {
    let env = |k: &str| std::env::var(k).ok().and_then(|s| s.parse::<f64>().ok());
    let n = env("DPDL_DETOUR_SEEDS").unwrap_or(2.0) as u64;
    let rad = env("DPDL_DETOUR_RAD").unwrap_or(0.1);
    let (mut ok, mut passed, mut all) = (0, 0, 0);
    for task in ["pick-sugar", "open-drawer"] {
        for seed in 0..n {
            let o = episode_with(task, seed, 60.0, Some(rad));
            println!(
                "{task} seed {seed}: {} in {:.1} s sim, {} detours passed; {}{}",
                if o.success { "success" } else { "FAILED" },
                o.sim_s,
                o.detours_passed,
                o.ops.join(" "),
                o.error.map(|e| format!("; error: {e}")).unwrap_or_default()
            );
            ok += o.success as usize;
            passed += (o.detours_passed > 0) as usize;
            all += 1;
        }
    }
    println!("{ok} of {all} succeeded, {passed} passed a detour");
    assert_eq!(ok, all, "the detoured expert does its tasks");
    // Not every one: a scene with the drawer open already has nothing to approach, and an
    // approach may end on the way to its miss (the way crossed the approach region).
    assert!(
        passed * 2 >= all,
        "at least half the episodes correct a miss"
    );
}

/// Every task over many seeds: `DPDL_EPISODE_SEEDS=20 cargo test --release -p dpdl-motion
/// --test episode -- --ignored --nocapture`.
#[test]
#[ignore]
fn every_task_over_many_seeds() {
    let n: u64 = std::env::var("DPDL_EPISODE_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let mut failed = Vec::new();
    for task in [
        "open-drawer",
        "pick-sugar",
        "pick-spam",
        "put-away-sugar",
        "put-away-spam",
        "put-away-both",
    ] {
        let ok = report(task, 0..n);
        println!("== {task}: {ok}/{n}");
        if ok < n as usize {
            failed.push(task);
        }
    }
    assert!(failed.is_empty(), "{failed:?}");
}

/// One episode, to look into a failure without processes: `DPDL_EPISODE=put-away-both:510022
/// DPDL_DEBUG=1 cargo test --release -p dpdl-motion --test episode one_episode -- --ignored
/// --nocapture` (`DPDL_DEBUG` prints the arm, the drawer and the first object twice a
/// second of sim time... every 15 control ticks).
#[test]
#[ignore]
fn one_episode() {
    let spec = std::env::var("DPDL_EPISODE").unwrap_or_else(|_| "put-away-sugar:0".into());
    let (task, seed) = spec.split_once(':').expect("DPDL_EPISODE is TASK:SEED");
    let seed: u64 = seed.parse().expect("a seed is a number");
    assert_eq!(report(task, seed..seed + 1), 1);
}
