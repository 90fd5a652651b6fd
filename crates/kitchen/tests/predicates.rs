//! Ground-truth predicates on constructed world states: every ground predicate of the
//! domain is defined, and each is true in some state and false in another.

use dpdl_kitchen::{FactTable, KitchenConfig, Observation, Panda, Sightings};
use dpdl_symbolic::{Domain, GroundTask, Task};
use dpdl_test_support::root;
use glam::{DAffine3, DMat3, DQuat, DVec3};
use std::collections::HashMap;

struct State {
    objects: Vec<DAffine3>,
    tcp: DAffine3,
    drawer_opening_m: f64,
    gripper_opening_m: f64,
    attached: Option<usize>,
    joints: [f64; 9],
    velocities: [f64; 9],
    /// What the camera saw (both objects, unless a state says otherwise).
    seen: Sightings,
}

impl State {
    fn obs(&self) -> Observation<'_> {
        Observation {
            objects: &self.objects,
            tcp: self.tcp,
            drawer_opening_m: self.drawer_opening_m,
            gripper_opening_m: self.gripper_opening_m,
            attached: self.attached,
            joints: self.joints,
            joint_velocities: self.velocities,
            sightings: Some(&self.seen),
        }
    }
}

/// States that walk through putting object `k` away and the drawer's handling.
fn states(c: &KitchenConfig, k: usize) -> Vec<(&'static str, State)> {
    let panda = Panda::load(c.urdf_path()).unwrap();
    let base = DAffine3::from_translation(DVec3::from_array(c.robot.base_xyz_m));
    let home_tcp = panda.tcp_pose(base, &c.robot.home);
    let top = c.counter_top_m();
    // "sugar" below is object k (the one handled), "spam" the other one, left alone.
    let other = 1 - k;
    let sugar_h = c.objects[k].size_m[2];
    let sugar = DVec3::new(0.62, 0.15, top + sugar_h / 2.0);
    let spam = DAffine3::from_translation(DVec3::new(
        0.65,
        0.32,
        top + c.objects[other].size_m[2] / 2.0,
    ));
    let down = DMat3::from_cols(DVec3::Y, DVec3::X, DVec3::NEG_Z); // pointing down, closing along x
    let start = || State {
        objects: if k == 0 {
            vec![DAffine3::from_translation(sugar), spam]
        } else {
            vec![spam, DAffine3::from_translation(sugar)]
        },
        tcp: home_tcp,
        drawer_opening_m: 0.0,
        gripper_opening_m: 0.08,
        attached: None,
        seen: Sightings {
            detected: vec![true; 2],
            tracked: vec![true; 2],
        },
        joints: c.robot.home,
        velocities: [0.0; 9],
    };
    let mut out = vec![("start", start())];
    let mut s = start();
    s.velocities[1] = 0.5;
    s.joints[1] += 0.5;
    out.push(("moving away from home", s));
    let mut s = start();
    s.tcp = DAffine3::from_mat3_translation(down, sugar + DVec3::Z * (sugar_h / 2.0 + 0.08));
    out.push(("approaching the sugar", s));
    let grasp_at = sugar + DVec3::Z * (sugar_h / 2.0 - 0.03);
    let mut s = start();
    s.tcp = DAffine3::from_mat3_translation(down, grasp_at);
    out.push(("caging the sugar", s));
    let mut s = start();
    s.tcp = DAffine3::from_mat3_translation(down, grasp_at);
    s.gripper_opening_m = c.objects[k].size_m[0];
    s.attached = Some(k);
    out.push(("holding the sugar", s));
    let mut s = start();
    let lifted = sugar + DVec3::Z * 0.25;
    s.objects[k] = DAffine3::from_translation(lifted);
    s.tcp = DAffine3::from_mat3_translation(down, lifted + DVec3::Z * (sugar_h / 2.0 - 0.03));
    s.gripper_opening_m = c.objects[k].size_m[0];
    s.attached = Some(k);
    out.push(("sugar lifted", s));
    let open = c.drawer.travel_m;
    let drawer = c.drawer_center(open);
    let drawer_top = drawer.z + c.drawer.size_m[2] / 2.0;
    let mut s = start();
    s.drawer_opening_m = open;
    let over = DVec3::new(drawer.x, drawer.y, drawer_top + 0.05 + sugar_h / 2.0);
    s.objects[k] = DAffine3::from_translation(over);
    s.tcp = DAffine3::from_mat3_translation(down, over + DVec3::Z * (sugar_h / 2.0 - 0.03));
    s.attached = Some(k);
    s.gripper_opening_m = c.objects[k].size_m[0];
    out.push(("sugar over the open drawer", s));
    let mut s = start();
    s.drawer_opening_m = open;
    let floor = drawer.z - c.drawer.size_m[2] / 2.0 + c.drawer.wall_m;
    let inside = DVec3::new(drawer.x, drawer.y, floor + sugar_h / 2.0);
    s.objects[k] = DAffine3::from_translation(inside);
    s.tcp = DAffine3::from_mat3_translation(down, DVec3::new(drawer.x, drawer.y, drawer_top));
    out.push(("sugar in the drawer, hand in it", s));
    let handle = c.handle_center(0.0);
    let mut s = start();
    s.tcp = DAffine3::from_mat3_translation(down, handle - DVec3::X * 0.08);
    out.push(("in front of the drawer", s));
    let mut s = start();
    s.tcp = DAffine3::from_mat3_translation(down, handle + DVec3::Z * 0.08);
    out.push((
        "above the handle (its pre-grasp region, also in front of the drawer)",
        s,
    ));
    let mut s = start();
    s.tcp = DAffine3::from_mat3_translation(down, handle);
    out.push(("caging the handle", s));
    let mut s = start();
    s.tcp = DAffine3::from_mat3_translation(down, handle - DVec3::X * 0.2);
    s.drawer_opening_m = 0.2;
    s.attached = Some(c.objects.len());
    s.gripper_opening_m = c.drawer.handle_diameter_m;
    out.push(("pulling the handle", s));
    let mut s = start();
    let along_bar = DMat3::from_cols(DVec3::X, DVec3::Y, DVec3::Z).mul_mat3(&DMat3::from_quat(
        DQuat::from_rotation_x(std::f64::consts::PI),
    ));
    s.tcp = DAffine3::from_mat3_translation(along_bar, handle);
    out.push(("misaligned on the handle", s));
    let mut s = start();
    s.drawer_opening_m = 0.22;
    s.tcp = DAffine3::from_mat3_translation(down, DVec3::new(0.7, 0.0, top + 0.1));
    s.objects[k] = DAffine3::from_translation(DVec3::new(-3.0, 4.0, 0.0));
    s.gripper_opening_m = 0.0;
    s.seen.detected[k] = false;
    s.seen.tracked[k] = false;
    out.push(("drawer open, can gone from view, gripper shut", s));
    out
}

#[test]
fn every_ground_predicate_is_defined_and_takes_both_values() {
    let c = KitchenConfig::load(root().join("config/kitchen.toml")).unwrap();
    let d = Domain::load(root().join("config/domain/kitchen.pddl")).unwrap();
    let t = Task::load(root().join("config/tasks/put-away-both.toml"), &d).unwrap();
    let g = GroundTask::new(&d, &t.problem).unwrap();
    let mut seen: HashMap<String, (bool, bool)> = HashMap::new();
    for (name, s) in states(&c, 0).into_iter().chain(states(&c, 1)) {
        for f in &g.facts {
            let args: Vec<&str> = f.args.iter().map(|a| a.as_str()).collect();
            let v = c
                .evaluate(&f.predicate, &args, &s.obs(), &c.predicates)
                .unwrap_or_else(|| panic!("{f} is not defined"));
            let e = seen.entry(f.to_string()).or_default();
            if v {
                e.0 = true
            } else {
                e.1 = true
            }
            if name == "start" {
                let expected_true = [
                    "(gripper-open)",
                    "(arm-free)",
                    "(arm-in-driving-posture)",
                    "(drawer-closed)",
                    "(obj-on-counter sugar_box)",
                    "(obj-on-counter potted_meat_can)",
                    "(obj-detected sugar_box)",
                    "(obj-detected potted_meat_can)",
                ];
                if expected_true.contains(&f.to_string().as_str()) {
                    assert!(v, "{f} in the start state");
                }
            }
        }
    }
    let mut missing = Vec::new();
    for f in &g.facts {
        let (t, fl) = seen[&f.to_string()];
        if !(t && fl) {
            missing.push(format!("{f}: true {t}, false {fl}"));
        }
    }
    assert!(missing.is_empty(), "{missing:#?}");
    assert_eq!(
        c.evaluate(
            "drawer-open",
            &["x"],
            &states(&c, 0)[0].1.obs(),
            &c.predicates
        ),
        None
    );
    assert_eq!(
        c.evaluate(
            "obj-in-drawer",
            &["drawer_handle"],
            &states(&c, 0)[0].1.obs(),
            &c.predicates
        ),
        None
    );
}

#[test]
fn a_fact_table_resolves_the_wire_names_once_and_agrees_with_evaluate() {
    let c = KitchenConfig::load(root().join("config/kitchen.toml")).unwrap();
    let d = Domain::load(root().join("config/domain/kitchen.pddl")).unwrap();
    let t = Task::load(root().join("config/tasks/put-away-both.toml"), &d).unwrap();
    let g = GroundTask::new(&d, &t.problem).unwrap();
    // The names as the wire's fact table (and a recording) writes them.
    let names: Vec<String> = g.facts.iter().map(|f| f.to_string()).collect();
    let table = FactTable::from_names(c.clone(), &names).unwrap();
    assert_eq!(table.len(), g.facts.len());
    for (name, s) in states(&c, 0).into_iter().chain(states(&c, 1)) {
        let by_name: Vec<bool> = g
            .facts
            .iter()
            .map(|f| {
                let args: Vec<&str> = f.args.iter().map(|a| a.as_str()).collect();
                c.evaluate(&f.predicate, &args, &s.obs(), &c.predicates)
                    .unwrap()
            })
            .collect();
        assert_eq!(table.eval(&s.obs()), by_name, "{name}");
    }
    // A name the kitchen cannot compute is refused, named.
    let e = FactTable::from_names(c.clone(), &["(arm-free)", "(obj-in-drawer toaster)"])
        .unwrap_err()
        .to_string();
    assert!(e.contains("(obj-in-drawer toaster)"), "{e}");
    let e = FactTable::from_names(c, &["(drawer-open x)"])
        .unwrap_err()
        .to_string();
    assert!(e.contains("(drawer-open x)"), "{e}");
}
