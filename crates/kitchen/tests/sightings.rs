//! `obj-detected` and `obj-tracked` from segmentation images: pixel counts, the detection
//! threshold, the tracking window and its reset.

use dpdl_kitchen::{KitchenConfig, SegImage, Tracker, visible_pixels};
use dpdl_test_support::root;

fn scene() -> KitchenConfig {
    KitchenConfig::load(root().join("config/kitchen.toml")).unwrap()
}

/// A `w` x `h` image, rows `stride` bytes apart (padding filled with the first object's
/// id, which must not count), with `n[k]` pixels of object k's id.
fn image(c: &KitchenConfig, w: usize, h: usize, stride: usize, n: &[usize]) -> Vec<u8> {
    let mut ids = vec![c.objects[0].seg_id; stride * h];
    for y in 0..h {
        ids[y * stride..y * stride + w].fill(0);
    }
    let mut next = 0;
    for (k, &count) in n.iter().enumerate() {
        for _ in 0..count {
            ids[(next / w) * stride + next % w] = c.objects[k].seg_id;
            next += 1;
        }
    }
    ids
}

#[test]
fn pixels_are_counted_per_object_inside_the_rows_only() {
    let c = scene();
    let ids = image(&c, 20, 10, 24, &[7, 31]);
    let seg = SegImage {
        ids: &ids,
        width: 20,
        height: 10,
        stride: 24,
    };
    assert_eq!(visible_pixels(&c, &seg), vec![7, 31]);
    // A buffer cut short counts what it holds.
    let short = SegImage {
        ids: &ids[..24],
        ..seg
    };
    assert_eq!(visible_pixels(&c, &short), vec![7, 13]);
}

#[test]
fn detection_needs_enough_pixels_and_tracking_holds_for_the_window() {
    let c = scene();
    let px = 256 * 256;
    let min = (c.predicates.detected_min_fraction * px as f64).ceil() as u32;
    assert!(min > 1, "the threshold is more than one pixel: {min}");
    let hold_ns = (c.predicates.tracked_hold_s * 1e9) as u64;
    let mut t = Tracker::new(&c);

    let s = t.see(0, &[min, min - 1], px);
    assert_eq!(s.detected, vec![true, false], "at the threshold, below it");
    assert_eq!(s.tracked, vec![true, false]);

    // The first object leaves the image: no longer detected, still tracked for the window.
    let s = t.see(hold_ns, &[0, min], px);
    assert_eq!(s.detected, vec![false, true]);
    assert_eq!(s.tracked, vec![true, true], "seen exactly one window ago");
    let s = t.see(hold_ns + 1, &[0, 0], px);
    assert_eq!(s.tracked, vec![false, true], "the window has passed");

    // Sim time going back is a new episode: earlier sightings are forgotten.
    let s = t.see(10, &[0, 0], px);
    assert_eq!(s.tracked, vec![false, false]);
    // No counts at all (a frame without segmentation) detects nothing.
    assert_eq!(t.see(20, &[], px).detected, vec![false, false]);
}

#[test]
fn out_of_range_thresholds_are_refused_naming_the_key() {
    let text = std::fs::read_to_string(root().join("config/kitchen.toml")).unwrap();
    let dir = std::env::temp_dir().join(format!("dpdl-sightings-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (from, to, key) in [
        (
            "detected_min_fraction = 0.0005",
            "detected_min_fraction = 2.0",
            "predicates.detected_min_fraction",
        ),
        (
            "tracked_hold_s = 1.0",
            "tracked_hold_s = -1.0",
            "predicates.tracked_hold_s",
        ),
    ] {
        assert!(text.contains(from), "{from}");
        let path = dir.join("k.toml");
        std::fs::write(&path, text.replace(from, to)).unwrap();
        let e = KitchenConfig::load(&path).unwrap_err().to_string();
        assert!(e.contains("k.toml") && e.contains(key), "{e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
