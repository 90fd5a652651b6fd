//! The camera against the scene it renders: ids where objects project, metric depth,
//! determinism.

use dpdl_kitchen::{KitchenConfig, Panda};
use dpdl_render::{Renderer, SEG_COUNTER, SceneView};
use std::path::PathBuf;

fn config() -> KitchenConfig {
    KitchenConfig::load(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/kitchen.toml"))
        .unwrap()
}

fn frame(r: &mut Renderer, c: &KitchenConfig, seed: u64) -> dpdl_render::Frame {
    let s = c.sample(seed);
    let links = Panda::load(c.urdf_path())
        .unwrap()
        .link_poses(s.base, &s.joints);
    r.render(&SceneView {
        links: &links,
        objects: &s.objects,
        drawer_opening_m: s.drawer_opening_m,
    })
    .unwrap()
}

#[test]
fn objects_show_their_ids_where_they_project_at_the_right_depth() {
    let c = config();
    let mut r = Renderer::new(&c, 256, 256).unwrap();
    eprintln!("adapter: {}", r.adapter());
    let mut checked = 0;
    for seed in 0..6 {
        let s = c.sample(seed);
        let f = frame(&mut r, &c, seed);
        assert_eq!(
            (f.rgb.len(), f.seg.len(), f.depth_m.len()),
            (256 * 256 * 3, 256 * 256, 256 * 256)
        );
        for (k, o) in s.objects.iter().enumerate() {
            if s.in_drawer[k] && s.drawer_opening_m == 0.0 {
                continue; // hidden in the shut drawer
            }
            // The centre of the object's top face is visible from this camera above.
            let top = o.translation + glam::DVec3::Z * (c.objects[k].size_m[2] / 2.0 - 0.005);
            let (x, y) = r.project(top).expect("in view");
            let i = (y * 256 + x) as usize;
            assert_eq!(
                f.seg[i], c.objects[k].seg_id,
                "seed {seed}: object {k} at ({x}, {y})"
            );
            let expected = r.view_depth(top);
            assert!(
                (f.depth_m[i] as f64 - expected).abs() < 0.02,
                "seed {seed}: depth {} vs {expected}",
                f.depth_m[i]
            );
            checked += 1;
        }
        assert!(f.seg.contains(&SEG_COUNTER));
        assert!(f.seg.contains(&0), "some background");
    }
    assert!(checked >= 6, "{checked}");
}

#[test]
fn the_same_seed_renders_byte_identical_images() {
    let c = config();
    let mut r = Renderer::new(&c, 128, 96).unwrap();
    let a = frame(&mut r, &c, 3);
    let b = frame(&mut r, &c, 3);
    assert_eq!(a, b);
    let mut r2 = Renderer::new(&c, 128, 96).unwrap();
    assert_eq!(frame(&mut r2, &c, 3), a, "and across renderers");
    assert_ne!(frame(&mut r, &c, 4), a, "different seeds differ");
}

#[test]
fn an_object_hidden_behind_another_is_not_detected() {
    use dpdl_kitchen::{FactTable, Observation, SegImage, Tracker, visible_pixels};
    use glam::{DAffine3, DVec3};
    let c = config();
    let (w, h) = (256u32, 256u32);
    let mut r = Renderer::new(&c, w, h).unwrap();
    let s = c.sample(0);
    let panda = Panda::load(c.urdf_path()).unwrap();
    let links = panda.link_poses(s.base, &s.joints);
    let tcp = panda.tcp_pose(s.base, &s.joints);
    let (sugar, can) = (0, 1);
    assert_eq!(c.objects[can].name, "potted_meat_can");
    // The can stands on the counter; the sugar box floats halfway between it and the
    // camera, on the line of sight to the can's centre, so it covers the can in the image.
    let can_at = DVec3::new(
        0.62,
        0.15,
        c.counter_top_m() + c.objects[can].size_m[2] / 2.0,
    );
    let eye = DVec3::from_array(c.camera.eye_m);
    let table = FactTable::from_names(
        c.clone(),
        &["(obj-detected sugar_box)", "(obj-detected potted_meat_can)"],
    )
    .unwrap();
    let detected = |box_at: DVec3, r: &mut Renderer| {
        let mut objects = vec![DAffine3::IDENTITY; 2];
        objects[can] = DAffine3::from_translation(can_at);
        objects[sugar] = DAffine3::from_translation(box_at);
        let f = r
            .render(&SceneView {
                links: &links,
                objects: &objects,
                drawer_opening_m: 0.0,
            })
            .unwrap();
        let px = visible_pixels(
            &c,
            &SegImage {
                ids: &f.seg,
                width: w as usize,
                height: h as usize,
                stride: w as usize,
            },
        );
        let seen = Tracker::new(&c).see(0, &px, (w * h) as usize);
        let obs = Observation {
            objects: &objects,
            tcp,
            drawer_opening_m: 0.0,
            gripper_opening_m: 0.08,
            attached: None,
            joints: s.joints,
            joint_velocities: [0.0; 9],
            sightings: Some(&seen),
        };
        (table.eval(&obs), px)
    };
    assert!(r.project(can_at).is_some(), "the can's centre is in view");
    let (hidden, px) = detected(can_at + (eye - can_at) * 0.5, &mut r);
    eprintln!("pixels (sugar box, can), the can hidden: {px:?}");
    assert_eq!(hidden, vec![true, false], "behind the box: {px:?} px");
    // The same can with the box set down beside it is detected.
    let beside = DVec3::new(
        0.62,
        -0.02,
        c.counter_top_m() + c.objects[sugar].size_m[2] / 2.0,
    );
    let (shown, px) = detected(beside, &mut r);
    eprintln!("pixels (sugar box, can), in plain view: {px:?}");
    assert_eq!(shown, vec![true, true], "in plain view: {px:?} px");
}
