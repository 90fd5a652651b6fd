//! Write an episode, read it back: what was written is what is read; cut or foreign files
//! are refused with a clear error.

use dpdl_dataset::{
    Camera, DatasetError, Episode, EpisodeInfo, EpisodeWriter, ImageKind, split_by_episode,
    split_by_scene,
};
use shm_types::{
    ImageEncoding, ImageHeader, JointState, OperatorCommand, OperatorStatus, PredicateState,
    WorldTruth,
};
use std::collections::BTreeMap;
use std::path::PathBuf;

fn info() -> EpisodeInfo {
    EpisodeInfo {
        facts: vec!["(arm-free)".into(), "(drawer-open)".into()],
        operators: vec!["(approach-drawer)".into(), "(pull-drawer)".into()],
        objects: vec!["sugar_box".into(), "drawer_handle".into()],
        joint_names: (1..=9).map(|i| format!("j{i}")).collect(),
        scene_objects: vec!["sugar_box".into()],
        camera: Camera {
            width: 4,
            height: 2,
            fov_y_rad: 0.9,
            eye_m: [-0.3, -1.3, 1.7],
            target_m: [0.5, 0.0, 0.75],
        },
        robot_base: ([0.0, 0.0, 0.75], [0.0, 0.0, 0.0, 1.0]),
        run: BTreeMap::from([("task".to_string(), "open-drawer".to_string())]),
        attachments: vec![(
            "config/pipeline.toml".into(),
            "application/toml".into(),
            b"prefix = \"x\"\n".to_vec(),
        )],
    }
}

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("dpdl-dataset-{}-{name}.mcap", std::process::id()))
}

/// Ten ticks: a joint state and truth each, a frame every other tick with its predicates,
/// and a decision that changes from approach to pull at tick 6.
fn write_episode(path: &PathBuf) -> BTreeMap<String, u64> {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = EpisodeWriter::create(file, path, info()).unwrap();
    for tick in 0..10u64 {
        let t_ns = tick * 10_000_000;
        let mut js = JointState::default();
        js.header.seq = tick;
        js.header.sim_time_ns = t_ns;
        js.header.trace.sim_tick = tick;
        js.position[0] = tick as f64 * 0.1;
        w.joint_state(&js).unwrap();
        let wt = WorldTruth {
            header: js.header,
            object_count: 1,
            drawer_opening_m: tick as f64 * 0.01,
            ..Default::default()
        };
        w.world_truth(&wt).unwrap();
        if tick % 2 == 0 {
            let seq = tick / 2;
            let mut h = ImageHeader::packed(4, 2, ImageEncoding::Rgb8);
            h.header.seq = seq;
            h.header.sim_time_ns = t_ns;
            h.header.trace.sim_tick = tick;
            let rgb: Vec<u8> = (0..24).map(|i| (i as u64 + seq) as u8).collect();
            w.image(ImageKind::Rgb, &h, &rgb).unwrap();
            let mut d = ImageHeader::packed(4, 2, ImageEncoding::DepthF32M);
            d.header = h.header;
            w.image(ImageKind::Depth, &d, &[0u8; 32]).unwrap();
            let mut p = PredicateState {
                count: 2,
                ..Default::default()
            };
            p.header.seq = seq;
            p.header.sim_time_ns = t_ns;
            p.header.trace.frame_seq = seq;
            p.set(0, true);
            p.set(1, tick >= 6);
            p.probability[0] = 1.0;
            w.predicates(&p).unwrap();
            let mut o = OperatorCommand {
                status: OperatorStatus::Running as u32,
                operator_index: if tick >= 6 { 1 } else { 0 },
                ..Default::default()
            };
            o.header = p.header;
            w.operator(&o).unwrap();
        }
    }
    w.finish(&BTreeMap::from([("/camera/seg".to_string(), 3)]))
        .unwrap()
}

#[test]
fn what_is_written_is_read_back() {
    let path = tmp("roundtrip");
    let counts = write_episode(&path);
    let ep = Episode::open(&path).unwrap();
    assert_eq!(ep.joint_states.len(), 10);
    assert_eq!(ep.truths.len(), 10);
    assert_eq!(ep.predicates.len(), 5);
    assert_eq!(ep.decisions.len(), 5);
    assert_eq!(ep.frames.len(), 5);
    assert_eq!(ep.counts, counts);
    assert_eq!(ep.counts["/camera/rgb"], 5);
    assert_eq!(ep.counts["/camera/calibration"], 5);
    assert_eq!(ep.drops["/camera/seg"], 3);
    assert_eq!(ep.info["task"], "open-drawer");
    assert_eq!(ep.facts, info().facts);
    assert_eq!(ep.truths[7].drawer_opening_m, 0.07);
    assert_eq!(ep.joint_states[3].position[0], 3.0 * 0.1);
    let f = &ep.frames[2];
    assert_eq!(f.header.header.seq, 2);
    assert_eq!(f.rgb, (0..24).map(|i| (i + 2) as u8).collect::<Vec<_>>());
    assert_eq!(f.depth.as_deref(), Some(&[0u8; 32][..]));
    assert!(f.seg.is_none());
    assert_eq!(
        ep.operator_sequence(),
        ["(approach-drawer)", "(pull-drawer)"]
    );

    let samples = ep.samples(3);
    assert_eq!(samples.len(), 5);
    // The first sample repeats the first frame; the third sees frames 0, 1, 2.
    let seqs = |s: &dpdl_dataset::Sample| {
        s.frames
            .iter()
            .map(|f| f.header.header.seq)
            .collect::<Vec<_>>()
    };
    assert_eq!(seqs(&samples[0]), [0, 0, 0]);
    assert_eq!(seqs(&samples[2]), [0, 1, 2]);
    assert_eq!(samples[2].joints[2][0], 0.4);
    assert_eq!(samples[2].labels, [true, false]);
    assert_eq!(samples[3].labels, [true, true]);
    // Approach runs until the decision at tick 6: its target is the joints at tick 6.
    assert_eq!(samples[1].operator, Some("(approach-drawer)"));
    assert_eq!(samples[1].target_joints.unwrap()[0], 0.6000000000000001);
    // Pull runs to the end: its target is the last joint state.
    assert_eq!(samples[4].operator, Some("(pull-drawer)"));
    assert_eq!(samples[4].target_joints.unwrap()[0], 0.9);
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn a_truncated_or_foreign_file_is_a_clear_error() {
    let path = tmp("cut");
    write_episode(&path);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let e = Episode::open(&path).unwrap_err();
    assert!(matches!(e, DatasetError::Truncated { .. }), "{e}");
    assert!(e.to_string().contains("truncated"), "{e}");

    std::fs::write(&path, b"prefix = \"dpdl\"\n").unwrap();
    let e = Episode::open(&path).unwrap_err();
    assert!(matches!(e, DatasetError::Foreign { .. }), "{e}");

    // MCAP, but not an episode.
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(&path).unwrap(),
    ))
    .unwrap();
    w.finish().unwrap();
    drop(w);
    let e = Episode::open(&path).unwrap_err();
    assert!(e.to_string().contains("no `dpdl.episode` metadata"), "{e}");
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn the_split_is_by_episode_and_seeded() {
    let paths: Vec<PathBuf> = (0..10)
        .map(|i| PathBuf::from(format!("ep{i:02}.mcap")))
        .collect();
    let (train, val) = split_by_episode(&paths, 0.2, 7);
    assert_eq!((train.len(), val.len()), (8, 2));
    assert!(val.iter().all(|v| !train.contains(v)));
    assert_eq!(split_by_episode(&paths, 0.2, 7), (train, val));
    let (train, val) = split_by_episode(&paths[..2], 0.01, 1);
    assert_eq!((train.len(), val.len()), (1, 1));
}

#[test]
fn the_scene_split_keeps_every_scene_on_one_side() {
    // Three tasks demonstrated in each of ten scenes.
    let seeds: Vec<u64> = (0..30).map(|i| 1_000_000 + i / 3).collect();
    let (train, val) = split_by_scene(&seeds, 0.2, 7);
    assert_eq!((train.len(), val.len()), (24, 6));
    let held: std::collections::HashSet<u64> = val.iter().map(|&i| seeds[i]).collect();
    assert_eq!(held.len(), 2);
    assert!(train.iter().all(|&i| !held.contains(&seeds[i])));
    assert_eq!(split_by_scene(&seeds, 0.2, 7), (train, val));
    let splits: std::collections::HashSet<Vec<usize>> =
        (0..5).map(|s| split_by_scene(&seeds, 0.2, s).1).collect();
    assert!(splits.len() > 1, "the shuffle seed changes the split");
    // One scene: nothing to hold out without emptying training.
    assert_eq!(split_by_scene(&[5, 5], 0.5, 1), (vec![0, 1], vec![]));
}

#[test]
fn a_damaged_episode_file_is_an_error_never_a_panic() {
    use rand::{Rng, SeedableRng};
    let path = tmp("damaged");
    write_episode(&path);
    let bytes = std::fs::read(&path).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut refused = 0;
    for k in 0..200 {
        let mut b = bytes.clone();
        if k % 2 == 0 {
            b.truncate(rng.random_range(0..b.len()));
        } else {
            for _ in 0..rng.random_range(1..8) {
                let i = rng.random_range(0..b.len());
                b[i] ^= 1 << rng.random_range(0..8);
            }
        }
        std::fs::write(&path, &b).unwrap();
        match std::panic::catch_unwind(|| Episode::open(&path)) {
            Ok(Ok(_)) => {}
            Ok(Err(e)) => {
                assert!(e.to_string().contains("damaged"), "mutation {k}: {e}");
                refused += 1;
            }
            Err(_) => panic!("mutation {k} panicked the reader"),
        }
    }
    // Every cut is refused; a flipped bit inside an image's pixels may go unnoticed.
    assert!(refused >= 100, "{refused}");
    std::fs::remove_file(&path).unwrap();
}
