//! `dpdl-train cache --targets expert` on a real demonstration (the sim, oracle, arbiter and
//! expert of `dpdl-run collect`): each frame's low-level target is the expert's plan for its
//! operator from the frame's recorded truth, planned as the expert plans in closed loop,
//! from where the expert's own plans would have left the arm. On the expert's own
//! demonstration that plan holds still through each operator (nothing it goes to moves),
//! a fingers-only operator keeps the arm where the plan before it ended, and the arm, when
//! the operator ended, had gone most of the way to it.

use dpdl_test_support::{collect_demonstrations, run_release as run};
use dpdl_vtcn::cache::Cache;
use std::collections::BTreeMap;
use std::path::Path;

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn the_experts_targets_of_its_own_demonstration_follow_its_operators() {
    let dir = std::env::temp_dir().join(format!("dpdl-train-targets-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("data");
    collect_demonstrations(&data, 1, "open-drawer");
    for targets in ["expert", "reached"] {
        let cache = [
            "cache",
            "--data",
            path(&data),
            "--input-px",
            "32",
            "--targets",
            targets,
        ];
        assert_eq!(run("dpdl-train", &cache), Some(0), "--targets {targets}");
    }
    let expert = Cache::open(data.join("cache-32px-expert-chained")).unwrap();
    let reached = Cache::open(data.join("cache-32px")).unwrap();
    assert_eq!(expert.header.targets, "expert-chained");
    assert_eq!(reached.header.targets, "reached");
    let frames = expert.header.frames();
    assert_eq!(frames, reached.header.frames());
    assert!(frames >= 10, "{frames} frames");

    // Each operator run (its frames with the same end record): the expert's targets, and
    // the reached joints.
    let mut runs: BTreeMap<(usize, usize), Vec<usize>> = BTreeMap::new();
    for i in 0..frames {
        let (e, r) = (expert.frame(i), reached.frame(i));
        assert_eq!(
            e.target.map(|(op, _)| op),
            r.target.map(|(op, _)| op),
            "frame {i}: the same operator both ways"
        );
        if let Some((op, _)) = e.target {
            runs.entry((e.target_record, op)).or_default().push(i);
        }
    }
    let operators = &expert.header.operators;
    let mut names = Vec::new();
    // The target of the operator run before (the runs are in the episode's order).
    let mut previous: Option<[f64; 9]> = None;
    for ((_, op), frames) in &runs {
        let name = operators[*op].as_str();
        names.push(name);
        let first = expert.frame(frames[0]);
        let (_, target) = first.target.unwrap();
        assert!(target.iter().all(|q| q.is_finite()), "{name}: {target:?}");
        for &i in frames {
            assert_eq!(
                expert.frame(i).target.unwrap().1,
                target,
                "{name}: the plan changed at frame {i} though nothing it goes to moved"
            );
        }
        if name == "(grasp-handle)" {
            // Planned from where the expert's plan for the operator before left the arm
            // (the recorded arm stops a little short of it).
            let before = previous.expect("an operator before grasp-handle");
            assert_eq!(
                target[..7],
                before[..7],
                "shutting the fingers keeps the arm"
            );
        }
        previous = Some(target);
        // Where the demonstration's arm was when the operator ended: on its way to the
        // plan's end, most of the way there (the arbiter switches as soon as the effect
        // holds, often before the arm arrives: 0.15 rad short for approach-drawer, 0.22
        // for back-off on this seed, so the two targets are not the same).
        let (_, end) = reached.frame(frames[0]).target.unwrap();
        let dist =
            |a: &[f64; 9], b: &[f64; 9]| (0..7).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max);
        let (left, whole) = (dist(&end, &target), dist(&first.joints, &target));
        if whole > 0.1 {
            assert!(
                left < 0.5 * whole,
                "{name}: the arm ended {left} rad from the expert's target, its first frame {whole}"
            );
        }
    }
    for op in ["(approach-drawer)", "(grasp-handle)", "(pull-drawer)"] {
        assert!(names.contains(&op), "{op} not in {names:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
