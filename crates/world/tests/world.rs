//! The kitchen physics: determinism, teleports, the drawer's limits, grasping and
//! releasing, and joint tracking.

use dpdl_kitchen::KitchenConfig;
use dpdl_world::World;
use glam::{DAffine3, DQuat, DVec3};
use std::path::PathBuf;

const RATE_HZ: f64 = 240.0;

fn config() -> KitchenConfig {
    KitchenConfig::load(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/kitchen.toml"))
        .unwrap()
}

/// A world whose robot stands close enough to the counter that its home TCP is above it.
fn near_counter(seed: u64) -> (KitchenConfig, World) {
    let mut c = config();
    // (Off to the side of the drawer, which would hit the pedestal when pulled out.)
    c.robot.base_xyz_m = [0.25, 0.2, 0.75];
    c.pedestal.center_m = [0.25, 0.2, 0.375];
    let mut s = c.sample(seed);
    s.base = DAffine3::from_translation(DVec3::from_array(c.robot.base_xyz_m));
    s.joints = c.robot.home;
    s.drawer_opening_m = 0.0;
    let w = World::new(&c, &s, RATE_HZ).unwrap();
    (c, w)
}

fn run(w: &mut World, steps: usize) {
    for _ in 0..steps {
        w.step();
    }
}

#[test]
fn the_same_seed_gives_the_same_world_and_different_seeds_differ() {
    let c = config();
    let truth_after = |seed: u64| {
        let mut w = World::new(&c, &c.sample(seed), RATE_HZ).unwrap();
        let mut target = c.robot.home;
        target[0] = 0.4;
        w.command(&target);
        run(&mut w, 240);
        w.truth()
    };
    assert_eq!(truth_after(5), truth_after(5), "bit-identical for one seed");
    assert_ne!(truth_after(5), truth_after(6));
}

#[test]
fn a_teleport_lands_exactly_and_at_rest() {
    let (c, mut w) = near_counter(1);
    run(&mut w, 10);
    let target = DAffine3::from_rotation_translation(
        DQuat::from_rotation_z(0.3),
        DVec3::new(0.7, 0.2, c.counter_top_m() + 0.2),
    );
    w.teleport(1, &target).unwrap();
    let got = w.truth().objects[1];
    assert!(
        (got.translation - target.translation).length() < 1e-6,
        "{got:?}"
    );
    assert!(got.matrix3.abs_diff_eq(target.matrix3, 1e-6));
    assert_eq!(w.object_speed(1), (0.0, 0.0));
    assert!(
        w.teleport(7, &target).is_err(),
        "an unknown object is refused"
    );
    // It falls from there and settles on the counter.
    run(&mut w, 480);
    let z = w.truth().objects[1].translation.z;
    let half = c.objects[1].size_m.map(|s| s / 2.0);
    assert!(
        z > c.counter_top_m() + half.iter().cloned().fold(f64::MAX, f64::min) - 1e-3,
        "{z}"
    );
    assert!(
        z < c.counter_top_m() + half.iter().cloned().fold(0.0, f64::max) + 1e-3,
        "{z}"
    );
    assert!(w.object_speed(1).0 < 0.01);
}

#[test]
fn the_drawer_stops_at_its_limits() {
    let (c, mut w) = near_counter(2);
    // Pulled out at 0.5 m/s for a second (twice its travel), it stops at the open limit ...
    for _ in 0..240 {
        w.kick_drawer(0.5);
        w.step();
    }
    run(&mut w, 60);
    let open = w.truth().drawer_opening_m;
    assert!(
        (open - c.drawer.travel_m).abs() < 1e-3,
        "pulled out to {open}"
    );
    // ... and pushed in as hard, at the shut one.
    for _ in 0..240 {
        w.kick_drawer(-0.5);
        w.step();
    }
    run(&mut w, 60);
    let shut = w.truth().drawer_opening_m;
    assert!(shut.abs() < 1e-3, "pushed in to {shut}");
    // Left alone it stays where it is.
    w.set_drawer(0.1);
    run(&mut w, 240);
    assert!((w.truth().drawer_opening_m - 0.1).abs() < 2e-3);
    // A nudge (an object knocking it, the hand letting go of it while it moves) barely
    // moves it: its rails hold it. Sliding back 2 cm after a pull once left it neither
    // open nor shut, and no operator applies to that (put-away-both seed 510022).
    w.kick_drawer(-0.1);
    run(&mut w, 240);
    let nudged = w.truth().drawer_opening_m;
    assert!((nudged - 0.1).abs() < 3e-3, "nudged to {nudged}");
}

/// Shuts the fingers with the arm in its home posture and waits half a second; returns
/// that command, for the test to change.
fn close_fingers(w: &mut World, c: &KitchenConfig) -> [f64; 9] {
    let mut target = c.robot.home;
    target[7] = 0.0;
    target[8] = 0.0;
    w.command(&target);
    run(w, 120);
    target
}

#[test]
fn grasp_attaches_carries_and_releases_and_the_object_falls_onto_the_counter() {
    let (c, mut w) = near_counter(3);
    w.set_gravity(false);
    let tcp = w.truth().tcp;
    let closing_axis = tcp.matrix3 * DVec3::Y;
    let yaw = closing_axis.y.atan2(closing_axis.x);
    // The fingers hold it 3 cm below its top, so the hand stays clear of it.
    let center = tcp.translation - DVec3::Z * (c.objects[0].size_m[2] / 2.0 - 0.03);
    let pose = DAffine3::from_rotation_translation(DQuat::from_rotation_z(yaw), center);
    w.teleport(0, &pose).unwrap();
    let mut target = close_fingers(&mut w, &c);
    let t = w.truth();
    assert_eq!(t.attached, Some(0), "the sugar box is held");
    assert!(
        (t.gripper_opening_m - c.objects[0].size_m[0]).abs() < 1e-3,
        "fingers stop at the box: {}",
        t.gripper_opening_m
    );
    // Carry it: turn the first joint.
    target[0] = 0.3;
    w.command(&target);
    run(&mut w, 120);
    let t = w.truth();
    let offset = t.tcp.inverse().transform_point3(t.objects[0].translation);
    let grasped_at = tcp.inverse().transform_point3(center);
    assert!(
        (offset - grasped_at).length() < 1e-4,
        "it rides with the hand"
    );
    // Open the gripper with gravity back on: it is released and falls onto the counter.
    w.set_gravity(true);
    target[7] = 0.04;
    target[8] = 0.04;
    w.command(&target);
    run(&mut w, 5);
    assert_eq!(w.truth().attached, None);
    let z0 = w.truth().objects[0].translation.z;
    run(&mut w, 600);
    let z = w.truth().objects[0].translation.z;
    assert!(z < z0 - 0.1, "it fell ({z0} -> {z})");
    assert!(
        z > c.counter_top_m(),
        "onto the counter, not through it ({z})"
    );
    assert!(w.object_speed(0).0 < 0.01, "and settled");
}

/// A can lying across the fingers (its 7.75 cm height along the closing axis) is held with
/// the fingers 1.25 mm short of fully open: asking them to open fully lets go of it. (They
/// cannot open the 3 mm past it that a narrower thing needs; put-away-both seed 500031
/// held the can that way until the episode's end.)
#[test]
fn a_thing_nearly_as_wide_as_the_open_fingers_is_let_go_when_they_open_fully() {
    let (c, mut w) = near_counter(3);
    w.set_gravity(false);
    let can = c
        .objects
        .iter()
        .position(|o| o.name == "potted_meat_can")
        .unwrap();
    let tcp = w.truth().tcp;
    let closing_axis = tcp.matrix3 * DVec3::Y;
    let pose = DAffine3::from_rotation_translation(
        DQuat::from_rotation_arc(DVec3::Z, closing_axis),
        tcp.translation,
    );
    w.teleport(can, &pose).unwrap();
    let mut target = close_fingers(&mut w, &c);
    let t = w.truth();
    assert_eq!(t.attached, Some(can));
    let height = c.objects[can].size_m[2];
    assert!(
        (t.gripper_opening_m - height).abs() < 1e-3 && height > 0.08 - 0.006,
        "held across its height, nearly fully open: {}",
        t.gripper_opening_m
    );
    target[7] = 0.04;
    target[8] = 0.04;
    w.command(&target);
    run(&mut w, 5);
    assert_eq!(w.truth().attached, None, "fully open fingers hold nothing");
}

#[test]
fn commanded_joints_are_tracked_exactly_within_velocity_limits() {
    let (c, mut w) = near_counter(4);
    let mut target = c.robot.home;
    target[0] += 0.5;
    target[3] += 0.3;
    target[7] = 0.02;
    w.command(&target);
    let vmax = w.panda().velocity_limits();
    for _ in 0..240 {
        w.step();
        let t = w.truth();
        for (i, (v, limit)) in t.joint_velocities.iter().zip(&vmax).enumerate() {
            assert!(v.abs() <= limit + 1e-9, "joint {i} too fast");
        }
    }
    let q = w.truth().joints;
    for i in 0..9 {
        assert!(
            (q[i] - target[i]).abs() < 1e-12,
            "joint {i}: {} vs {}",
            q[i],
            target[i]
        );
    }
    // Targets beyond the limits are clamped, NaNs ignored.
    let mut bad = target;
    bad[3] = 1.0;
    bad[1] = f64::NAN;
    w.command(&bad);
    run(&mut w, 240);
    let q = w.truth().joints;
    assert!((q[3] - -0.0698).abs() < 1e-9 && (q[1] - target[1]).abs() < 1e-12);
}

/// Drives the arm to the TCP pose `target` (IK from the current joints) and waits there.
fn reach(w: &mut World, c: &KitchenConfig, target: &DAffine3, fingers_m: f64) {
    let t = w.truth();
    let base = DAffine3::from_translation(DVec3::from_array(c.robot.base_xyz_m));
    let q = w
        .panda()
        .inverse_kinematics(
            base,
            target,
            &t.joints,
            dpdl_kitchen::IkOptions {
                max_iterations: 3000,
                ..Default::default()
            },
        )
        .expect("reachable");
    let mut cmd = q;
    cmd[7] = fingers_m;
    cmd[8] = fingers_m;
    w.command(&cmd);
    run(w, 480);
}

#[test]
fn pulling_the_grasped_handle_opens_the_drawer_within_its_travel() {
    let c = config();
    let mut s = c.sample(11);
    s.base = DAffine3::from_translation(DVec3::from_array(c.robot.base_xyz_m));
    s.joints = c.robot.home;
    s.drawer_opening_m = 0.0;
    let mut w = World::new(&c, &s, RATE_HZ).unwrap();
    // From above, pointing down, the fingers closing along x around the bar (along y).
    let rot = glam::DMat3::from_cols(DVec3::Y, DVec3::X, DVec3::NEG_Z);
    let handle = c.handle_center(0.0);
    let at = |p: DVec3| DAffine3::from_mat3_translation(rot, p);
    reach(&mut w, &c, &at(handle + DVec3::Z * 0.08), 0.04);
    assert_eq!(w.truth().attached, None);
    reach(&mut w, &c, &at(handle), 0.04);
    assert!(
        (w.truth().tcp.translation - handle).length() < 2e-3,
        "at the handle"
    );
    let mut close = w.truth().joints;
    close[7] = 0.0;
    close[8] = 0.0;
    w.command(&close);
    run(&mut w, 120);
    let t = w.truth();
    assert_eq!(
        t.attached,
        Some(c.objects.len()),
        "the handle is held (index after the objects)"
    );
    assert!((t.gripper_opening_m - c.drawer.handle_diameter_m).abs() < 1e-3);
    // (Coming down from above, the hand's palm brushes the drawer's front wall and may
    // already have nudged it open a few millimetres.)
    let opening_at_grasp = t.drawer_opening_m;
    assert!(opening_at_grasp < 0.02, "{opening_at_grasp}");
    // Pull 15 cm: the drawer follows.
    reach(&mut w, &c, &at(handle - DVec3::X * 0.15), 0.0);
    let open = w.truth().drawer_opening_m;
    assert!(
        (open - opening_at_grasp - 0.15).abs() < 2e-3,
        "opened by {}",
        open - opening_at_grasp
    );
    // Pulling further than its travel stops it at the limit.
    reach(
        &mut w,
        &c,
        &at(handle - DVec3::X * (c.drawer.travel_m + 0.05)),
        0.0,
    );
    let open = w.truth().drawer_opening_m;
    assert!((open - c.drawer.travel_m).abs() < 1e-3, "stopped at {open}");
    // Letting go and lifting the hand away leaves the drawer where it is (the palm may push
    // it a little on the way), and it stays put.
    let pulled_to = w.truth().tcp.translation;
    reach(&mut w, &c, &at(pulled_to + DVec3::Z * 0.12), 0.04);
    let t = w.truth();
    assert_eq!(t.attached, None);
    let left_at = t.drawer_opening_m;
    assert!(
        left_at > 0.15 && left_at <= c.drawer.travel_m + 1e-3,
        "{left_at}"
    );
    run(&mut w, 240);
    assert!(
        (w.truth().drawer_opening_m - left_at).abs() < 1e-3,
        "it stays put"
    );
}

#[test]
fn shut_fingertips_push_the_open_drawer_shut_and_open_fingers_pass_through() {
    let c = config();
    let mut s = c.sample(11);
    s.base = DAffine3::from_translation(DVec3::from_array(c.robot.base_xyz_m));
    s.joints = c.robot.home;
    s.drawer_opening_m = 0.2;
    let mut w = World::new(&c, &s, RATE_HZ).unwrap();
    let rot = glam::DMat3::from_cols(DVec3::Y, DVec3::X, DVec3::NEG_Z);
    let at = |p: DVec3| DAffine3::from_mat3_translation(rot, p);
    let bar = c.handle_center(0.2);
    let shut_bar = c.handle_center(0.0);
    // Open fingers through the bar's place: nothing moves (the hand does not touch the drawer).
    reach(&mut w, &c, &at(bar - DVec3::X * 0.05), 0.04);
    reach(&mut w, &c, &at(bar + DVec3::X * 0.03), 0.04);
    assert!((w.truth().drawer_opening_m - 0.2).abs() < 1e-3);
    reach(
        &mut w,
        &c,
        &at(bar - DVec3::X * 0.05 + DVec3::Z * 0.1),
        0.04,
    );
    // Shut fingers, in from the front to where the bar is when shut: it follows the tips.
    reach(&mut w, &c, &at(bar - DVec3::X * 0.05), 0.0);
    reach(&mut w, &c, &at(shut_bar - DVec3::X * 0.04), 0.0);
    let half_way = w.truth().drawer_opening_m;
    assert!((half_way - 0.04 + 0.0175).abs() < 3e-3, "{half_way}");
    reach(&mut w, &c, &at(shut_bar - DVec3::X * 0.012), 0.0);
    let shut = w.truth().drawer_opening_m;
    assert!(shut < 0.005, "{shut}");
    // Backing off leaves it shut.
    reach(&mut w, &c, &at(shut_bar - DVec3::X * 0.1), 0.0);
    run(&mut w, 120);
    assert!((w.truth().drawer_opening_m - shut).abs() < 1e-3);
}

#[test]
fn joint_velocity_is_the_mean_over_the_command_period() {
    let c = config();
    let s = c.sample(3);
    let mut w = World::new(&c, &s, RATE_HZ).unwrap();
    // A ramp at 1 rad/s on joint 0, commanded at 120 Hz: two physics steps per command,
    // the first of which already reaches it.
    let mut q = s.joints;
    for _ in 0..30 {
        q[0] += 1.0 / 120.0;
        w.command(&q);
        w.step();
        w.step();
        let v = w.truth().joint_velocities;
        assert!((v[0] - 1.0).abs() < 1e-6, "{}", v[0]);
    }
    // At rest, it is 0 again.
    run(&mut w, 10);
    assert_eq!(w.truth().joint_velocities[0], 0.0);
}

#[test]
fn a_wire_command_the_arm_cannot_follow_is_refused_whole() {
    use dpdl_world::{CommandRefusal, MAX_COMMAND_JUMP_S};
    let (c, mut w) = near_counter(4);
    let home = c.robot.home;
    let vmax = w.panda().velocity_limits();
    // A small continuous step is taken.
    let mut step = home;
    step[0] += 0.5 * vmax[0] * MAX_COMMAND_JUMP_S;
    w.accept_command(&step).unwrap();
    run(&mut w, 60);
    assert!((w.truth().joints[0] - step[0]).abs() < 1e-9);
    // NaN, infinite, beyond the limits, or a jump: refused, and the target stays.
    let cases: [(usize, f64); 5] = [
        (1, f64::NAN),
        (2, f64::INFINITY),
        (3, 1.0e9),
        (3, 1.0),
        (0, step[0] + 2.0 * vmax[0] * MAX_COMMAND_JUMP_S),
    ];
    for (i, v) in cases {
        let mut bad = step;
        bad[i] = v;
        let err = w.accept_command(&bad).unwrap_err();
        match (i, err) {
            (1 | 2, CommandRefusal::NotFinite { index, .. }) => assert_eq!(index, i),
            (3, CommandRefusal::OutOfLimits { index, .. }) => assert_eq!(index, 3),
            (0, CommandRefusal::Jump { index, .. }) => assert_eq!(index, 0),
            other => panic!("{v}: {other:?}"),
        }
        assert!(err.to_string().contains(&format!("joint {i}")), "{err}");
        run(&mut w, 60);
        let q = w.truth().joints;
        for j in 0..9 {
            assert!((q[j] - step[j]).abs() < 1e-9, "joint {j} moved after {err}");
        }
    }
}

#[test]
fn the_truth_on_the_wire_reads_back_as_it_was() {
    let c = config();
    let mut w = World::new(&c, &c.sample(3), RATE_HZ).unwrap();
    run(&mut w, 10);
    let t = w.truth();
    let header = shm_types::Header {
        sim_time_ns: 41_666_666,
        ..Default::default()
    };
    let (js, wt) = t.to_wire(header);
    assert_eq!(
        (js.header.sim_time_ns, wt.header.sim_time_ns),
        (41_666_666, 41_666_666)
    );
    let state = dpdl_kitchen::wire::WireState::new(&js, &wt);
    let obs = state.observation();
    assert_eq!(obs.objects.len(), t.objects.len());
    for (a, b) in obs.objects.iter().zip(&t.objects) {
        // The physics is f32: a pose's rotation is orthonormal to about 1e-7.
        assert!(a.abs_diff_eq(*b, 1e-6), "{a:?} vs {b:?}");
    }
    assert!(obs.tcp.abs_diff_eq(t.tcp, 1e-6));
    assert_eq!(obs.drawer_opening_m, t.drawer_opening_m);
    assert_eq!(obs.gripper_opening_m, t.gripper_opening_m);
    assert_eq!(obs.attached, t.attached);
    assert_eq!(obs.joints, t.joints);
    assert_eq!(obs.joint_velocities, t.joint_velocities);
}
