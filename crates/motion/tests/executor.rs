//! The executor's behaviour at its edges: refused operators hold the arm, a moved target
//! is re-planned, no operator means a smooth stop, any policy plugs in and what it returns
//! is checked.

use dpdl_kitchen::{ExpertPolicy, KitchenConfig, Observation, Panda, PolicyError, Waypoint};
use dpdl_motion::{
    ExecError, Executor, Expert, JointLimits, OperatorKey, Policy, PolicyInput, Status,
};
use glam::{DAffine3, DVec3};
use std::path::PathBuf;

/// The Panda's limits, with the accelerations the tests drive at.
fn exec_limits(scene: &KitchenConfig) -> JointLimits {
    let panda = Panda::load(scene.urdf_path()).unwrap();
    let (lower, upper) = panda.position_limits();
    JointLimits {
        lower,
        upper,
        velocity: panda.velocity_limits(),
        acceleration: [10.0, 5.0, 10.0, 10.0, 10.0, 10.0, 10.0, 1.0, 1.0],
    }
}

fn setup() -> (KitchenConfig, Executor) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let scene = KitchenConfig::load(root.join("config/kitchen.toml")).unwrap();
    let panda = Panda::load(scene.urdf_path()).unwrap();
    let limits = exec_limits(&scene);
    (
        scene.clone(),
        Executor::new(
            Box::new(Expert::new(ExpertPolicy::new(scene, panda))),
            limits,
        ),
    )
}

fn op(name: &str, args: &[&str]) -> OperatorKey {
    OperatorKey {
        name: name.into(),
        args: args.iter().map(|s| s.to_string()).collect(),
    }
}

/// The scene's start state as an observation (TCP from forward kinematics).
fn observe<'a>(
    scene: &KitchenConfig,
    objects: &'a [DAffine3],
    joints: [f64; 9],
) -> Observation<'a> {
    static PANDA: std::sync::OnceLock<Panda> = std::sync::OnceLock::new();
    let panda = PANDA.get_or_init(|| Panda::load(scene.urdf_path()).unwrap());
    let base = DAffine3::from_translation(DVec3::from_array(scene.robot.base_xyz_m));
    Observation {
        objects,
        tcp: panda.tcp_pose(base, &joints),
        drawer_opening_m: 0.0,
        gripper_opening_m: joints[7] + joints[8],
        attached: None,
        joints,
        joint_velocities: [0.0; 9],
        sightings: None,
    }
}

#[test]
fn an_unknown_operator_is_refused_once_and_the_arm_holds() {
    let (scene, mut exec) = setup();
    let objects = scene.sample(0).objects;
    let home = scene.robot.home;
    let obs = observe(&scene, &objects, home);
    let bad = op("juggle", &[]);
    match exec.step(0.0, Some(&bad), &PolicyInput::with_truth(&obs)) {
        Err(ExecError::Policy(PolicyError::UnknownOperator(n))) => assert_eq!(n, "juggle"),
        other => panic!("{other:?}"),
    }
    for k in 1..10 {
        let c = exec
            .step(k as f64 / 120.0, Some(&bad), &PolicyInput::with_truth(&obs))
            .unwrap();
        assert_eq!(c.position, home);
        assert_eq!(c.status, Status::Holding);
    }
    // An object name the scene does not have is refused the same way.
    let err = exec
        .step(
            0.1,
            Some(&op("cage-obj", &["teapot"])),
            &PolicyInput::with_truth(&obs),
        )
        .unwrap_err();
    assert!(err.to_string().contains("teapot"), "{err}");
}

#[test]
fn a_target_that_moves_is_replanned_and_no_operator_stops_smoothly() {
    let (scene, mut exec) = setup();
    let mut objects = scene.sample(0).objects;
    let home = scene.robot.home;
    let approach = op("approach-obj", &["sugar_box"]);
    let first = exec
        .step(
            0.0,
            Some(&approach),
            &PolicyInput::with_truth(&observe(&scene, &objects, home)),
        )
        .unwrap();
    assert!(matches!(first.status, Status::Moving(_)));
    let mut t = 0.0;
    let mut last = first.position;
    for _ in 0..60 {
        t += 1.0 / 120.0;
        last = exec
            .step(
                t,
                Some(&approach),
                &PolicyInput::with_truth(&observe(&scene, &objects, home)),
            )
            .unwrap()
            .position;
    }
    // The sugar box is teleported 20 cm: the same operator now goes somewhere else.
    let before = {
        let mut probe = setup().1;
        let mut q = [0.0; 9];
        for k in 0..2000 {
            q = probe
                .step(
                    k as f64 / 120.0,
                    Some(&approach),
                    &PolicyInput::with_truth(&observe(&scene, &objects, home)),
                )
                .unwrap()
                .position;
        }
        q
    };
    objects[0].translation += DVec3::new(0.0, -0.2, 0.0);
    let mut end = last;
    for k in 0..2000 {
        end = exec
            .step(
                t + k as f64 / 120.0,
                Some(&approach),
                &PolicyInput::with_truth(&observe(&scene, &objects, home)),
            )
            .unwrap()
            .position;
    }
    let moved = (0..7)
        .map(|i| (end[i] - before[i]).abs())
        .fold(0.0, f64::max);
    assert!(
        moved > 0.05,
        "the target did not follow the object ({moved} rad)"
    );
    // With no operator it comes to rest and stays.
    let t = t + 2000.0 / 120.0;
    let a = exec
        .step(
            t,
            None,
            &PolicyInput::with_truth(&observe(&scene, &objects, home)),
        )
        .unwrap();
    let b = exec
        .step(
            t + 1.0,
            None,
            &PolicyInput::with_truth(&observe(&scene, &objects, home)),
        )
        .unwrap();
    assert_eq!(a.position, b.position);
    assert_eq!(b.velocity, [0.0; 9]);
    assert_eq!(b.status, Status::Holding);
}

/// A policy that answers from a script, as a learned one would (no truth): the target of
/// the k-th call, or `None` to keep the plan.
struct Scripted {
    targets: Vec<Option<[f64; 9]>>,
    calls: usize,
}

impl Policy for Scripted {
    fn name(&self) -> &'static str {
        "scripted"
    }

    fn plan(
        &mut self,
        _op: &OperatorKey,
        started: bool,
        input: &PolicyInput,
    ) -> Result<Option<Vec<Waypoint>>, PolicyError> {
        assert!(input.truth.is_none(), "this policy is given no truth");
        assert_eq!(started, self.calls == 0, "started on the first call only");
        let target = self.targets.get(self.calls).copied().flatten();
        self.calls += 1;
        Ok(target.map(|joints| {
            vec![Waypoint {
                joints,
                what: "predicted",
            }]
        }))
    }
}

#[test]
fn any_policy_plugs_in_and_a_non_finite_target_it_returns_holds_the_arm() {
    let (scene, _) = setup();
    let limits = exec_limits(&scene);
    let home = scene.robot.home;
    let mut a = home;
    a[0] += 0.2;
    let mut bad = a;
    bad[3] = f64::NAN;
    let mut exec = Executor::new(
        Box::new(Scripted {
            // Plan a, keep it for 199 ticks, then a NaN target.
            targets: std::iter::once(Some(a))
                .chain(std::iter::repeat_n(None, 199))
                .chain([Some(bad)])
                .collect(),
            calls: 0,
        }),
        limits,
    );
    assert_eq!(exec.policy_name(), "scripted");
    let cage = op("cage-obj", &["sugar_box"]);
    let input = PolicyInput {
        joints: &home,
        truth: None,
        camera: None,
    };
    let mut last = home;
    for k in 0..200 {
        let c = exec.step(k as f64 / 120.0, Some(&cage), &input).unwrap();
        last = c.position;
    }
    assert!(
        (last[0] - a[0]).abs() < 1e-6,
        "the arm went to the policy's target: {last:?}"
    );
    let err = exec.step(200.0 / 120.0, Some(&cage), &input).unwrap_err();
    assert!(matches!(err, ExecError::Target { .. }), "{err}");
    for k in 201..210 {
        let c = exec.step(k as f64 / 120.0, Some(&cage), &input).unwrap();
        assert!(c.position.iter().all(|q| q.is_finite()), "never sent");
        assert!((c.position[0] - a[0]).abs() < 1e-6, "holds where it was");
        assert_eq!(c.status, Status::Holding);
    }
}

#[test]
fn the_expert_refuses_a_tick_without_the_truth() {
    let (scene, mut exec) = setup();
    let input = PolicyInput {
        joints: &scene.robot.home,
        truth: None,
        camera: None,
    };
    let err = exec
        .step(0.0, Some(&op("approach-drawer", &[])), &input)
        .unwrap_err();
    assert!(
        matches!(err, ExecError::Policy(PolicyError::NoTruth)),
        "{err}"
    );
}

/// The motion process's step: a refused operator and a watchdog hold are said once each,
/// the arm holds on both, and an episode reset starts again from the current joints.
#[test]
fn the_controller_holds_says_why_once_and_starts_over_on_a_reset() {
    use dpdl_motion::{Ask, Controller, TickInput};
    let (scene, exec) = setup();
    let objects = scene.sample(0).objects;
    let home = scene.robot.home;
    let obs = observe(&scene, &objects, home);
    let mut c = Controller::new(exec);
    let tick = |c: &mut Controller, k: u64, operator, hold: Option<&str>| {
        c.tick(TickInput {
            time_s: k as f64 / 120.0,
            sim_time_ns: k * 8_333_333,
            policy: PolicyInput::with_truth(&obs),
            operator,
            hold: hold.map(String::from),
        })
        .unwrap()
    };
    let first = tick(&mut c, 0, Err("another table".into()), None);
    assert_eq!(first.said, vec!["holding: another table".to_string()]);
    assert_eq!(first.command.position, home);
    assert!(
        tick(&mut c, 1, Err("another table".into()), None)
            .said
            .is_empty()
    );
    let bad = tick(&mut c, 2, Ok(Ask::Run(op("juggle", &[]))), None);
    assert_eq!(bad.said.len(), 1);
    assert!(bad.said[0].starts_with("refused:"), "{:?}", bad.said);
    assert_eq!(
        bad.command.position, home,
        "a refused operator holds the arm"
    );
    let run = tick(
        &mut c,
        3,
        Ok(Ask::Run(op("approach-obj", &["sugar_box"]))),
        None,
    );
    assert_eq!(
        run.said,
        vec!["executing (approach-obj sugar_box)".to_string()]
    );
    // The goal reached mid-operator: the movement goes on to its end.
    let finishing = tick(&mut c, 4, Ok(Ask::Finish), None);
    assert_eq!(
        finishing.said,
        vec!["goal reached: finishing (approach-obj sugar_box), then resting".to_string()]
    );
    let moving =
        |out: &dpdl_motion::TickOutput| out.command.velocity.iter().any(|v| v.abs() > 1e-9);
    assert!(
        moving(&finishing),
        "the arm keeps moving to the operator's end"
    );
    let mut k = 5;
    let rest = loop {
        let out = tick(&mut c, k, Ok(Ask::Finish), None);
        if !moving(&out) {
            break out;
        }
        k += 1;
        assert!(k < 120 * 30, "the movement ends");
    };
    assert_ne!(
        rest.command.position, home,
        "it rests at the operator's end, not where it was"
    );
    let held = tick(
        &mut c,
        k + 1,
        Ok(Ask::Run(op("approach-obj", &["sugar_box"]))),
        Some("no predicates yet"),
    );
    assert_eq!(
        held.said,
        vec!["watchdog: holding the arm: no predicates yet".to_string()]
    );
    // Sim time going back: an episode reset, said, and the arm starts from where it is.
    let reset = tick(&mut c, 1, Ok(Ask::Hold), None);
    assert!(
        reset.said[0].starts_with("the sim was reset"),
        "{:?}",
        reset.said
    );
    assert_eq!(reset.command.position, home);
}

#[test]
fn an_approach_rested_at_and_still_asked_for_is_tried_another_way() {
    use dpdl_motion::{Ask, Controller, TickInput};
    let (scene, _) = setup();
    let objects = scene.sample(0).objects;
    let sugar = scene
        .objects
        .iter()
        .position(|o| o.name == "sugar_box")
        .unwrap();
    let approach = op("approach-obj", &["sugar_box"]);
    // 40 s of ticks with the arm following every command exactly; what the arbiter asks
    // at tick k is `ask(k)`. Returns what was said and where the arm came to rest.
    let run = |c: &mut Controller, ask: &dyn Fn(u64) -> Ask| {
        let mut joints = scene.robot.home;
        let (mut said, mut rests) = (Vec::new(), Vec::new());
        // The hand's lowest height after the first rest, m.
        let mut low_z = f64::INFINITY;
        let mut still = 1; // not a rest: the arm has not moved yet
        for k in 0..120 * 40 {
            let obs = observe(&scene, &objects, joints);
            let out = c
                .tick(TickInput {
                    time_s: k as f64 / 120.0,
                    sim_time_ns: k * 8_333_333,
                    policy: PolicyInput::with_truth(&obs),
                    operator: Ok(ask(k)),
                    hold: None,
                })
                .unwrap();
            said.extend(out.said);
            let moving = out.command.velocity.iter().any(|v| v.abs() > 1e-9);
            still = if moving { 0 } else { still + 1 };
            if still == 1 {
                rests.push(obs.tcp);
            }
            if !rests.is_empty() {
                low_z = low_z.min(obs.tcp.translation.z);
            }
            joints = out.command.position;
        }
        (said, rests, low_z)
    };
    let asked = |_| Ask::Run(approach.clone());
    let retrying = || Controller::new(setup().1.with_retry_resting(2.0));
    let (said, rests, low_z) = run(&mut retrying(), &asked);
    assert!(rests.len() >= 3, "{said:?}");
    assert!(
        said.iter().any(|l| l.contains("another way (attempt 1)")),
        "{said:?}"
    );
    // Every rest is over the box, inside its approach region; the first retry turns the
    // wrist half a turn.
    let box_ = objects[sugar].translation;
    let top = box_.z + scene.objects[sugar].size_m[2] / 2.0;
    let th = &scene.predicates;
    for tcp in &rests {
        let p = tcp.translation;
        assert!(
            (p - box_).truncate().length() < th.approach_lateral_m,
            "{p}"
        );
        let above = p.z - top;
        assert!(
            (th.approach_height_min_m..=th.approach_height_max_m).contains(&above),
            "{above}"
        );
    }
    // Never lower than the approach region on the way (a joint-space move between the two
    // wrist solutions dipped the hand into the box).
    assert!(low_z - top >= th.approach_height_min_m, "{}", low_z - top);
    let side = |t: &DAffine3| t.matrix3 * DVec3::X;
    assert!(side(&rests[0]).dot(side(&rests[1])) < -0.99, "{rests:?}");
    // Without the setting, or with the goal reached on the way (the arm finishing the
    // movement), it rests for good at the first pose.
    let (said, rests, _) = run(&mut Controller::new(setup().1), &asked);
    assert_eq!(rests.len(), 1, "{said:?}");
    let finishing = |k| match k {
        0..60 => Ask::Run(approach.clone()),
        _ => Ask::Finish,
    };
    let (said, rests, _) = run(&mut retrying(), &finishing);
    assert_eq!(rests.len(), 1, "{said:?}");
}
