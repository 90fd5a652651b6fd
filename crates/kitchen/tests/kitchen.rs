//! The scene file, its randomization and the Panda's kinematics from the shipped URDF.

use dpdl_kitchen::{KitchenConfig, Panda};
use glam::{DAffine3, DVec3};
use std::path::PathBuf;

fn config() -> KitchenConfig {
    KitchenConfig::load(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/kitchen.toml"))
        .unwrap()
}

const HOME: [f64; 9] = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
    0.04,
    0.04,
];

#[test]
fn forward_kinematics_from_the_urdf_matches_the_pandas_known_home_pose() {
    let p = Panda::load(config().urdf_path()).unwrap();
    let tcp = p.tcp_pose(DAffine3::IDENTITY, &HOME);
    // The Panda's documented TCP at home (docs/dependencies.md): (0.3069, 0, 0.4869), pointing down.
    let t = tcp.translation;
    assert!((t - DVec3::new(0.3069, 0.0, 0.4869)).length() < 1e-3, "{t}");
    let z = tcp.matrix3 * DVec3::Z;
    assert!((z - DVec3::NEG_Z).length() < 1e-6, "tool axis {z}");
    // The path to the TCP composes to the same pose (the learned policy's hand loss
    // reads it): revolute arm joints 1 to 7 and fixed links, no finger.
    let path = p.path_to_tcp();
    let q = [0.3, -0.9, 0.2, -2.1, 0.4, 1.7, -0.6, 0.02, 0.03];
    let composed = path.iter().fold(DAffine3::IDENTITY, |t, j| {
        let v = j.wire_index.map_or(0.0, |i| q[i]);
        let motion = match j.kind {
            dpdl_kitchen::JointKind::Revolute => {
                DAffine3::from_quat(glam::DQuat::from_axis_angle(j.axis, v))
            }
            dpdl_kitchen::JointKind::Prismatic => DAffine3::from_translation(j.axis * v),
            dpdl_kitchen::JointKind::Fixed => DAffine3::IDENTITY,
        };
        t * j.origin * motion
    });
    let want = p.tcp_pose(DAffine3::IDENTITY, &q).translation;
    assert!((composed.translation - want).length() < 1e-9);
    let moving: Vec<usize> = path.iter().filter_map(|j| j.wire_index).collect();
    assert_eq!(moving, [0, 1, 2, 3, 4, 5, 6]);
    // Moving the base moves the TCP with it.
    let base = DAffine3::from_translation(DVec3::new(0.0, 0.0, 0.75));
    assert!((p.tcp_pose(base, &HOME).translation.z - (0.4869 + 0.75)).abs() < 1e-3);
    // Every link has collision geometry whose mesh files exist.
    for l in &p.links {
        for (_, s) in &l.shapes {
            if let dpdl_kitchen::LinkShape::Mesh { path, .. } = s {
                assert!(path.exists(), "{}", path.display());
            }
        }
    }
}

#[test]
fn joint_limits_come_from_the_urdf_and_refuse_bad_targets() {
    let p = Panda::load(config().urdf_path()).unwrap();
    let (lo, hi) = p.position_limits();
    assert_eq!((lo[3], hi[3]), (-3.0718, -0.0698));
    assert_eq!((lo[7], hi[7]), (0.0, 0.04));
    assert_eq!(p.velocity_limits()[0], 2.175);
    assert!(p.check(&HOME).is_ok());
    let mut bad = HOME;
    bad[2] = f64::NAN;
    assert!(
        p.check(&bad)
            .unwrap_err()
            .to_string()
            .starts_with("joint 2: NaN")
    );
    bad[2] = 0.0;
    bad[3] = 0.1;
    assert!(p.check(&bad).is_err());
}

#[test]
fn scenes_are_a_pure_function_of_the_seed() {
    let c = config();
    assert_eq!(c.sample(3), c.sample(3));
    assert_ne!(c.sample(3), c.sample(4));
    let top = c.counter_top_m();
    let mut opened = 0;
    let mut in_drawer = 0;
    for seed in 0..200 {
        let s = c.sample(seed);
        opened += (s.drawer_opening_m > 0.0) as usize;
        for (k, o) in s.objects.iter().enumerate() {
            in_drawer += s.in_drawer[k] as usize;
            if !s.in_drawer[k] {
                // Standing on the counter, inside the randomization area.
                let t = o.translation;
                assert!((t.z - (top + c.objects[k].size_m[2] / 2.0)).abs() < 1e-9);
                assert!(
                    t.x >= c.randomize.counter_area_min_m[0]
                        && t.x <= c.randomize.counter_area_max_m[0]
                );
            }
        }
        let p = Panda::load(c.urdf_path()).unwrap();
        assert!(
            p.check(&s.joints).is_ok(),
            "seed {seed}: random joints stay within limits"
        );
    }
    // Both drawer states and both object placements occur.
    assert!(opened > 50 && opened < 150, "{opened}");
    assert!(in_drawer > 10, "{in_drawer}");
}

#[test]
fn a_bad_scene_file_is_refused_with_its_name() {
    let dir = std::env::temp_dir().join(format!("dpdl-kitchen-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/kitchen.toml"),
    )
    .unwrap();
    let path = dir.join("k.toml");
    std::fs::write(&path, text.replace("seg_id = 2", "seg_id = 1")).unwrap();
    let e = KitchenConfig::load(&path).unwrap_err().to_string();
    assert!(e.contains("k.toml") && e.contains("unique seg_id"), "{e}");
    std::fs::write(
        &path,
        text.replace("wall_m = 0.01", "wall_m = 0.01\nwal_m = 1"),
    )
    .unwrap();
    let e = KitchenConfig::load(&path).unwrap_err().to_string();
    assert!(
        e.contains("k.toml:") && e.contains("unknown field `wal_m`"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn inverse_kinematics_reaches_poses_the_arm_can_reach() {
    use dpdl_kitchen::IkOptions;
    let p = Panda::load(config().urdf_path()).unwrap();
    let base = DAffine3::from_translation(DVec3::new(0.0, 0.0, 0.75));
    // Targets: the TCP poses of joint vectors around home; IK starts from home.
    let mut solved = 0;
    for k in 0..20 {
        let mut q = HOME;
        for (i, v) in q.iter_mut().take(7).enumerate() {
            *v += 0.4 * (((k * 7 + i) as f64 * 1.618).fract() - 0.5);
        }
        let (lo, hi) = p.position_limits();
        for i in 0..7 {
            q[i] = q[i].clamp(lo[i] + 0.05, hi[i] - 0.05);
        }
        let target = p.tcp_pose(base, &q);
        let sol = p
            .inverse_kinematics(base, &target, &HOME, IkOptions::default())
            .unwrap_or_else(|| panic!("target {k}"));
        assert!(p.check(&sol).is_ok(), "within limits");
        let got = p.tcp_pose(base, &sol);
        assert!((got.translation - target.translation).length() < 1e-4);
        assert!(got.matrix3.abs_diff_eq(target.matrix3, 2e-3));
        solved += 1;
    }
    assert_eq!(solved, 20);
    // Far out of reach: no solution.
    let far = DAffine3::from_translation(DVec3::new(3.0, 0.0, 0.75));
    assert!(
        p.inverse_kinematics(base, &far, &HOME, IkOptions::default())
            .is_none()
    );
}
