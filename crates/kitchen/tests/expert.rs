//! The expert's cage of an object: straight down from where approach-obj leaves the hand,
//! over the object first when the object has moved away from under it.

use dpdl_kitchen::{ExpertPolicy, KitchenConfig, Observation, Panda};
use glam::{DAffine3, DVec3};
use std::path::PathBuf;

fn config() -> KitchenConfig {
    KitchenConfig::load(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/kitchen.toml"))
        .unwrap()
}

/// A scene with the potted meat can on the counter, and its index.
fn can_on_counter(c: &KitchenConfig) -> (dpdl_kitchen::SceneState, usize) {
    let can = c
        .objects
        .iter()
        .position(|o| o.name == "potted_meat_can")
        .unwrap();
    let s = (0..100)
        .map(|seed| c.sample(seed))
        .find(|s| !s.in_drawer[can])
        .expect("a scene with the can on the counter");
    (s, can)
}

/// The scene `s` at its start, with the arm at joints `q`.
fn observe_at<'a>(s: &'a dpdl_kitchen::SceneState, panda: &Panda, q: [f64; 9]) -> Observation<'a> {
    Observation {
        tcp: panda.tcp_pose(s.base, &q),
        joints: q,
        ..Observation::at_start(s, panda)
    }
}

#[test]
fn the_cage_descends_onto_a_moved_object_from_above_it() {
    let c = config();
    let panda = Panda::load(c.urdf_path()).unwrap();
    let expert = ExpertPolicy::new(c.clone(), panda.clone());
    let (s, can) = can_on_counter(&c);
    let tcp_at = |q: &[f64; 9]| panda.tcp_pose(s.base, q);

    // The hand where approach-obj leaves it: the cage is one waypoint, straight down.
    let start = Observation::at_start(&s, &panda);
    let approach = expert
        .waypoints("approach-obj", &["potted_meat_can"], &start)
        .unwrap();
    let at_approach = observe_at(&s, &panda, approach.last().unwrap().joints);
    let cage = expert
        .waypoints("cage-obj", &["potted_meat_can"], &at_approach)
        .unwrap();
    assert_eq!(
        cage.len(),
        1,
        "{:?}",
        cage.iter().map(|w| w.what).collect::<Vec<_>>()
    );

    // The can teleported 15 cm along the counter while the hand was going down: the cage
    // goes up and over it, and only its last waypoint is low.
    let mut moved = s.objects.clone();
    moved[can] = DAffine3::from_translation(DVec3::new(0.0, 0.15, 0.0)) * moved[can];
    let teleported = Observation {
        objects: &moved,
        ..at_approach
    };
    let cage = expert
        .waypoints("cage-obj", &["potted_meat_can"], &teleported)
        .unwrap();
    assert!(cage.len() >= 2);
    let top_z = moved[can].translation.z + c.objects[can].size_m[2] / 2.0;
    let (last, before) = cage.split_last().unwrap();
    for w in before {
        let z = tcp_at(&w.joints).translation.z;
        assert!(
            z > top_z + 0.05,
            "`{}` at z {z:.3} m, the can's top at {top_z:.3} m",
            w.what
        );
    }
    let end = tcp_at(&last.joints).translation;
    let o = moved[can].translation;
    assert!((end - o).truncate().length() < 0.005, "{end} around {o}");
    assert!(end.z < top_z, "{end}");
}

#[test]
fn grasp_obj_shuts_the_fingers_around_the_object_even_from_above_it() {
    let c = config();
    let panda = Panda::load(c.urdf_path()).unwrap();
    let expert = ExpertPolicy::new(c.clone(), panda.clone());
    let (s, _) = can_on_counter(&c);
    let start = Observation::at_start(&s, &panda);
    let observe_at = |q| observe_at(&s, &panda, q);
    let end = |op: &str, obs: &Observation| {
        let wps = expert.waypoints(op, &["potted_meat_can"], obs).unwrap();
        wps.last().unwrap().joints
    };
    // Where the cage leaves the hand, grasp-obj only shuts the fingers.
    let above = end("approach-obj", &start);
    let around = end("cage-obj", &observe_at(above));
    let grasp = expert
        .waypoints("grasp-obj", &["potted_meat_can"], &observe_at(around))
        .unwrap();
    assert_eq!(grasp.len(), 1);
    assert_eq!(grasp[0].joints[..7], around[..7]);
    assert_eq!(grasp[0].joints[7], 0.0);
    // From the pre-grasp pose (a perception read the can caged there) it goes down around
    // the can first: it ends where the cage does, with the fingers shut.
    let grasp = expert
        .waypoints("grasp-obj", &["potted_meat_can"], &observe_at(above))
        .unwrap();
    assert!(grasp.len() >= 2);
    let last = grasp.last().unwrap().joints;
    let (a, b) = (
        panda.tcp_pose(s.base, &last),
        panda.tcp_pose(s.base, &around),
    );
    assert!(a.translation.distance(b.translation) < 0.005, "{a:?} {b:?}");
    assert_eq!(last[7], 0.0);
    assert!(
        grasp[0].joints[7] > 0.03,
        "open on the way down: {:?}",
        grasp[0]
    );
}
