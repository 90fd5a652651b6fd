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
