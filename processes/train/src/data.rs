//! The data sets a training reads: the episodes of the data directories and their
//! training cache, the truth table of recorded labels, and what the manifest says of them.

use anyhow::{Context, Result};
use dpdl_kitchen::FactTable;
use dpdl_rt::Refused;
use dpdl_vtcn::cache::{self, Cache};
use dpdl_vtcn::frame::Crop;
use dpdl_vtcn::train::{self};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

use crate::cli::*;

/// Whether the model of manifest `m` (in `dir`) was trained on this cache's tables: its
/// facts, its operators (the low level) or its pose entries.
pub fn check_tables(
    m: &dpdl_vtcn::Manifest,
    cache: &Cache,
    dir: &Path,
) -> Result<(), dpdl_vtcn::VtcnError> {
    use dpdl_vtcn::ModelKind;
    match m.architecture.kind {
        ModelKind::Perception | ModelKind::Single => m.check_facts(&cache.header.facts, dir),
        ModelKind::Motion => m.check_operators(&cache.header.operators, dir),
        ModelKind::Pose => m.check_facts(&cache.header.pose, dir),
    }
}

/// The cache of one data directory is in it; the cache of several is in the first, named
/// after the others; recorded labels, each crop and a second segmentation (`points_px`,
/// 0: none) are a cache of their own.
pub fn cache_dir(data: &DataArgs, input_px: usize, crop: &Crop, points_px: usize) -> PathBuf {
    let others: String = data
        .data
        .iter()
        .skip(1)
        .map(|d| {
            format!(
                "+{}",
                d.file_name().map_or("".into(), |n| n.to_string_lossy())
            )
        })
        .collect();
    let labels = match data.labels {
        Labels::Truth => "",
        Labels::Recorded => "-recorded",
    };
    let targets = match data.targets {
        Targets::Reached => String::new(),
        Targets::Expert => format!("-{}", data.targets.word()),
    };
    let crop = if crop.is_whole() {
        String::new()
    } else {
        format!(
            "-crop{}-{}-{}-{}",
            crop.left, crop.top, crop.right, crop.bottom
        )
    };
    let points = if points_px > 0 {
        format!("-seg{points_px}")
    } else {
        String::new()
    };
    data.data[0].join(format!(
        "cache-{input_px}px{crop}{points}{others}{labels}{targets}"
    ))
}

/// The episode files of a data directory, sorted, less the failed episodes of an oracle
/// recording (see [`DataArgs::data`]).
pub fn episodes(data: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(data)
        .with_context(|| format!("reading {}", data.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    let index = data.join("index.json");
    if let Ok(text) = std::fs::read_to_string(&index) {
        let v: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("reading {}", index.display()))?;
        // Collections older than the `perception` and `motion` keys were all made with the
        // oracle and the expert.
        let perception = v["perception"].as_str().unwrap_or("oracle");
        let motion = v["motion"].as_str().unwrap_or("expert");
        let failed: Vec<String> = v["episodes"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter(|e| e["success"] == serde_json::Value::Bool(false))
                    .filter_map(|e| e["file"].as_str().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default();
        if perception != "oracle" || motion != "expert" {
            eprintln!(
                "dpdl-train: keeping the {} failed episode(s) of {} (recorded with the {perception} perception and the {motion} policy)",
                failed.len(),
                data.display()
            );
        } else if !failed.is_empty() {
            eprintln!(
                "dpdl-train: leaving out {} failed episode(s) flagged in {}: {}",
                failed.len(),
                index.display(),
                failed.join(", ")
            );
            files.retain(|f| {
                let name = f.file_name().map(|n| n.to_string_lossy().into_owned());
                !name.is_some_and(|n| failed.contains(&n))
            });
        }
    }
    if files.is_empty() {
        return Err(Refused::new(format!(
            "{} has no .mcap episodes (scripts/collect makes them)",
            data.display()
        ))
        .into());
    }
    Ok(files)
}

/// The cache of `data`, built first when it is missing or stale (other episodes, labels or
/// sizes); `points_px`: the side of a second segmentation of each frame (0: none).
pub fn open_cache(
    data: &DataArgs,
    (input_px, target_px, points_px): (usize, usize, usize),
    crop: &Crop,
) -> Result<Cache> {
    let mut files: Vec<(PathBuf, usize)> = Vec::new();
    for (group, dir) in data.data.iter().enumerate() {
        files.extend(episodes(dir)?.into_iter().map(|f| (f, group)));
    }
    let dir = cache_dir(data, input_px, crop, points_px);
    // The pose estimator's targets come from the recorded truth, beside its labels.
    let pose_names = match data.labels {
        Labels::Truth => pose_layout(data)?.names(),
        Labels::Recorded => Vec::new(),
    };
    if let Ok(c) = Cache::open(&dir)
        && c.header.episodes.len() == files.len()
        && c.header.target_px == target_px
        && c.header.points_px == points_px
        && c.header.crop == *crop
        && c.header.labels == data.labels.word()
        && c.header.pose == pose_names
        && c.header.targets == data.targets.word()
    {
        return Ok(c);
    }
    let truth = truth_table(data, &files)?;
    let poses = (truth.as_ref())
        .map(|(_, facts)| PoseTargets::new(data, facts))
        .transpose()?;
    let poser = |s: &dpdl_dataset::Sample<'_>, labels: &[bool]| {
        poses.as_ref().and_then(|p| p.of(s, labels))
    };
    let truth = truth.map(|(table, _)| table);
    // Episodes are read in order, frame after frame: the tracker's window (`obj-tracked`)
    // spans an episode's recorded frames, and each episode's sim time starting again at 0
    // resets it.
    let tracker = truth
        .as_ref()
        .map(|t| std::cell::RefCell::new(dpdl_kitchen::Tracker::new(t.scene())));
    let labeler = |s: &dpdl_dataset::Sample<'_>| match (&truth, &tracker) {
        (Some(t), Some(tracker)) => {
            let (js, wt) = s.truth?;
            let f = s.frames.last()?;
            let h = &f.header;
            let ids = f.seg.as_deref()?;
            let seg = dpdl_kitchen::SegImage {
                ids,
                width: h.width as usize,
                height: h.height as usize,
                stride: ids.len() / (h.height as usize).max(1),
            };
            let seen = tracker.borrow_mut().see_image(h.header.sim_time_ns, &seg);
            t.eval_wire(js, wt, Some(&seen))
        }
        _ => Some(s.labels.clone()),
    };
    let expert = match data.targets {
        Targets::Reached => None,
        Targets::Expert => Some(ExpertTargets::new(data)?),
    };
    let targeter = |samples: &[dpdl_dataset::Sample<'_>]| match &expert {
        Some(e) => e.of(samples),
        None => cache::reached_targets(samples),
    };
    let bar = ProgressBar::new(files.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "cache {bar:30} {pos}/{len} episodes, {elapsed} ({eta} left) {msg}",
        )
        .context("progress style")?,
    );
    let t0 = std::time::Instant::now();
    let header = cache::build(
        &files,
        &dir,
        (input_px, target_px, points_px, *crop),
        (data.labels.word(), &labeler),
        (&pose_names, &poser),
        (data.targets.word(), &targeter),
        |n, p| {
            bar.set_position(n as u64);
            bar.set_message(
                p.file_name()
                    .map_or(String::new(), |f| f.to_string_lossy().into_owned()),
            );
        },
    )?;
    bar.finish_and_clear();
    eprintln!(
        "dpdl-train: cache {} built: {} episodes, {} frames ({} labels, {} frames without them left out), {:.0} MB, {:.1} s",
        dir.display(),
        header.episodes.len(),
        header.frames(),
        header.labels,
        header.unlabelled,
        (header.frames() * header.record_len()) as f64 / 1e6,
        t0.elapsed().as_secs_f64()
    );
    Ok(Cache::open(&dir)?)
}

/// `--targets expert`: each frame's target is the last waypoint of the expert's plan for
/// its operator, planned as `dpdl_motion::Expert` plans in closed loop (on the operator's
/// first frame, again when the thing it goes to has moved) from the recorded truth of the
/// frame's tick, **with the arm where the expert's own plans would have left it**: the
/// episode's first recorded joints, then the end of each operator's plan in turn, and the
/// recorded arm while the hand holds something (the object moves with the real hand, and
/// the plans of lift, place, carry and lower keep it where it is held). Planning
/// from the recorded arm instead (a learned policy's, gone elsewhere) picks the IK branch
/// and the grasp side nearest that arm, which no demonstration shows (the round of
/// 2026-12-21 so labelled did 0 of 30 on the probe). A frame without its tick's truth
/// keeps the plan made before it; one whose operator the expert cannot plan from there
/// (e.g. no IK solution) gets none.
struct ExpertTargets {
    scene: dpdl_kitchen::KitchenConfig,
    panda: dpdl_kitchen::Panda,
}

impl ExpertTargets {
    fn new(data: &DataArgs) -> Result<Self> {
        let scene = scene(data)?;
        let panda = robot(&scene)?;
        Ok(Self { scene, panda })
    }

    fn of(&self, samples: &[dpdl_dataset::Sample<'_>]) -> Vec<Option<[f64; 9]>> {
        use dpdl_motion::{Expert, OperatorKey, Policy, PolicyInput};
        let mut expert = Expert::new(dpdl_kitchen::ExpertPolicy::new(
            self.scene.clone(),
            self.panda.clone(),
        ));
        // The operator run being planned: its ground name and when it ended.
        let mut run: Option<(&str, Option<u64>)> = None;
        let mut goal: Option<[f64; 9]> = None;
        // Where the expert's arm would be: set at the first recorded joints, then at each
        // operator's planned end when the next operator starts.
        let mut expert_arm: Option<[f64; 9]> = None;
        samples
            .iter()
            .map(|s| {
                let Some(op) = s.operator else {
                    run = None;
                    return None;
                };
                let this = Some((op, s.target_time_ns));
                let started = run != this;
                if started {
                    if goal.is_some() {
                        expert_arm = goal;
                    }
                    goal = None;
                }
                let Some((js, wt)) = s.truth else {
                    return goal;
                };
                let key = OperatorKey::parse(op)?;
                let state = dpdl_kitchen::wire::WireState::new(js, wt);
                let mut obs = state.observation();
                if obs.attached.is_some() {
                    // What the hand holds is where the recorded hand is: plan from there.
                    expert_arm = Some(obs.joints);
                } else {
                    let arm = *expert_arm.get_or_insert(obs.joints);
                    // The expert's hand from its arm on the recorded base.
                    let base = self.panda.base_from_tcp(&obs.tcp, &obs.joints);
                    obs.tcp = self.panda.tcp_pose(base, &arm);
                    obs.joints = arm;
                    obs.joint_velocities = [0.0; 9];
                }
                match expert.plan(&key, started, &PolicyInput::with_truth(&obs)) {
                    Ok(Some(waypoints)) => goal = waypoints.last().map(|w| w.joints),
                    Ok(None) => {}
                    Err(_) => goal = None,
                }
                run = this;
                goal
            })
            .collect()
    }
}

/// The kitchen scene of `--scene`.
fn scene(data: &DataArgs) -> Result<dpdl_kitchen::KitchenConfig> {
    dpdl_kitchen::KitchenConfig::load(&data.scene)
        .with_context(|| format!("--scene {}", data.scene.display()))
}

/// The robot of `--scene`.
pub fn robot_of(data: &DataArgs) -> Result<dpdl_kitchen::Panda> {
    robot(&scene(data)?)
}

/// The chain from `panda`'s base to its TCP as the hand loss reads it
/// ([`dpdl_vtcn::kinematics::ArmChain`]).
pub fn arm_chain(panda: &dpdl_kitchen::Panda) -> Result<dpdl_vtcn::kinematics::ArmChain> {
    let mut steps = Vec::new();
    for j in panda.path_to_tcp() {
        let revolute = match (j.kind, j.wire_index) {
            (dpdl_kitchen::JointKind::Fixed, _) => None,
            (dpdl_kitchen::JointKind::Revolute, Some(i)) => Some((i, j.axis.to_array())),
            _ => anyhow::bail!(
                "the joint {} on the way to the TCP is neither a moving revolute nor fixed",
                j.name
            ),
        };
        let m = j.origin.matrix3;
        steps.push(dpdl_vtcn::kinematics::ChainStep {
            // glam's columns, as rows.
            rotation: std::array::from_fn(|r| [m.x_axis[r], m.y_axis[r], m.z_axis[r]]),
            translation_m: j.origin.translation.to_array(),
            revolute,
        });
    }
    Ok(dpdl_vtcn::kinematics::ArmChain { steps })
}

/// The robot of `scene`.
fn robot(scene: &dpdl_kitchen::KitchenConfig) -> Result<dpdl_kitchen::Panda> {
    let urdf = scene.urdf_path();
    dpdl_kitchen::Panda::load(&urdf)
        .with_context(|| format!("loading the robot {}", urdf.display()))
}

/// The kitchen layout of the pose estimator's vector, for the scene of `data`.
pub fn pose_layout(data: &DataArgs) -> Result<dpdl_kitchen::pose_estimate::PoseLayout> {
    let scene = scene(data)?;
    Ok(dpdl_kitchen::pose_estimate::PoseLayout::new(scene))
}

/// What makes a frame's pose-estimation targets: the layout, the arm's kinematics and
/// where each object's `obj-detected` label is in the episodes' fact order.
struct PoseTargets {
    layout: dpdl_kitchen::pose_estimate::PoseLayout,
    panda: dpdl_kitchen::Panda,
    detected_label: Vec<Option<usize>>,
}

impl PoseTargets {
    /// For episodes whose facts are `facts` (wire order).
    fn new(data: &DataArgs, facts: &[String]) -> Result<Self> {
        let layout = pose_layout(data)?;
        let panda = robot(layout.scene())?;
        let detected_label = (layout.scene().objects.iter())
            .map(|o| {
                let name = format!("(obj-detected {})", o.name);
                facts.iter().position(|f| *f == name)
            })
            .collect();
        Ok(Self {
            layout,
            panda,
            detected_label,
        })
    }

    /// The targets of sample `s` (the detections are its `obj-detected` `labels`), `None`
    /// without the tick's truth.
    fn of(&self, s: &dpdl_dataset::Sample<'_>, labels: &[bool]) -> Option<Vec<f32>> {
        let (js, wt) = s.truth?;
        let detected: Vec<bool> = (self.detected_label.iter())
            .map(|i| i.is_some_and(|i| labels.get(i) == Some(&true)))
            .collect();
        self.layout.targets(&self.panda, js, wt, &detected)
    }
}

/// `--labels truth`: the fact table that labels each frame from its recorded truth, and
/// the episodes' fact names it was made from (`None`: the recorded labels are used).
pub fn truth_table(
    data: &DataArgs,
    files: &[(PathBuf, usize)],
) -> Result<Option<(FactTable, Vec<String>)>> {
    Ok(match data.labels {
        Labels::Truth => {
            let scene = scene(data)?;
            let facts = dpdl_dataset::Episode::open(&files[0].0)?.facts;
            let table = FactTable::from_names(scene, &facts).with_context(|| {
                format!(
                    "labelling the facts of {} from the truth",
                    files[0].0.display()
                )
            })?;
            Some((table, facts))
        }
        Labels::Recorded => None,
    })
}

/// What the model was trained on, for its manifest.
pub fn data_summary(
    a: &TrainArgs,
    cache: &Cache,
    state: &train::TrainState,
    seeds: &[u64],
) -> serde_json::Value {
    let mut tasks: Vec<&str> = cache
        .header
        .episodes
        .iter()
        .map(|e| e.task.as_str())
        .collect();
    tasks.sort();
    tasks.dedup();
    let val_frames: usize = state
        .validation_episodes
        .iter()
        .map(|&e| cache.header.episodes[e].len)
        .sum();
    serde_json::json!({
        "seed_range": [seeds.iter().min(), seeds.iter().max()],
        "episodes": cache.header.episodes.len(),
        "validation_episodes": state.validation_episodes.len(),
        "frames": cache.header.frames(),
        "validation_frames": val_frames,
        "tasks": tasks,
        "cache_input_px": cache.header.input_px,
        "dirs": a.data.data,
        "labels": cache.header.labels,
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_hand_losss_chain_puts_the_hand_where_the_robot_model_does() {
        let scene = dpdl_kitchen::KitchenConfig::load(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/kitchen.toml"),
        )
        .unwrap();
        let panda = super::robot(&scene).unwrap();
        let chain = super::arm_chain(&panda).unwrap();
        assert_eq!(chain.joints_read(), 7);
        for q in [
            [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.04, 0.04],
            [0.3, -0.9, 0.2, -2.1, 0.4, 1.7, -0.6, 0.02, 0.03],
        ] {
            let (got, want) = (chain.position(&q), panda.tcp_position_in_base(&q));
            for k in 0..3 {
                assert!((got[k] - want[k]).abs() < 1e-9, "{got:?} {want:?}");
            }
        }
    }
}
