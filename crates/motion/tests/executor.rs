//! The executor's behaviour at its edges: refused operators hold the arm, a moved target
//! is re-planned, no operator means a smooth stop.

use dpdl_kitchen::{ExpertPolicy, KitchenConfig, Observation, Panda, PolicyError};
use dpdl_motion::{ExecError, Executor, JointLimits, OperatorKey, Status};
use glam::{DAffine3, DVec3};
use std::path::PathBuf;

fn setup() -> (KitchenConfig, Executor) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let scene = KitchenConfig::load(root.join("config/kitchen.toml")).unwrap();
    let panda = Panda::load(scene.urdf_path()).unwrap();
    let (lower, upper) = panda.position_limits();
    let limits = JointLimits {
        lower,
        upper,
        velocity: panda.velocity_limits(),
        acceleration: [10.0, 5.0, 10.0, 10.0, 10.0, 10.0, 10.0, 1.0, 1.0],
    };
    (
        scene.clone(),
        Executor::new(ExpertPolicy::new(scene, panda), limits),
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
    match exec.step(0.0, Some(&bad), &obs) {
        Err(ExecError::Policy(PolicyError::UnknownOperator(n))) => assert_eq!(n, "juggle"),
        other => panic!("{other:?}"),
    }
    for k in 1..10 {
        let c = exec.step(k as f64 / 120.0, Some(&bad), &obs).unwrap();
        assert_eq!(c.position, home);
        assert_eq!(c.status, Status::Holding);
    }
    // An object name the scene does not have is refused the same way.
    let err = exec
        .step(0.1, Some(&op("cage-obj", &["teapot"])), &obs)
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
        .step(0.0, Some(&approach), &observe(&scene, &objects, home))
        .unwrap();
    assert!(matches!(first.status, Status::Moving(_)));
    let mut t = 0.0;
    let mut last = first.position;
    for _ in 0..60 {
        t += 1.0 / 120.0;
        last = exec
            .step(t, Some(&approach), &observe(&scene, &objects, home))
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
                    &observe(&scene, &objects, home),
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
                &observe(&scene, &objects, home),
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
        .step(t, None, &observe(&scene, &objects, home))
        .unwrap();
    let b = exec
        .step(t + 1.0, None, &observe(&scene, &objects, home))
        .unwrap();
    assert_eq!(a.position, b.position);
    assert_eq!(b.velocity, [0.0; 9]);
    assert_eq!(b.status, Status::Holding);
}
