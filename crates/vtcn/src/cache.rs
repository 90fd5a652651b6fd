//! The training cache: recorded MCAP episodes read once into a compact set of fixed-size
//! frame records (the network's input size, labels, joints), so that training never holds
//! gigabytes of full-size episodes in memory and never decodes MCAP twice.
//!
//! A cache is a directory with `cache.json` ([`CacheHeader`]: sizes, the fact table, one
//! entry per episode) and `frames.bin`: records of [`CacheHeader::record_len`] bytes, each
//! RGB (`3 x S x S`, channel-major), depth and segmentation targets (`T x T` u8 each), the
//! segmentation again at `points_px` unless it is 0 (`P x P` u8), the 9 joints (f32 LE,
//! raw units), one label byte per fact, then the low level's targets: the 9 joints reached
//! when the running operator ended (f32 LE; NaN with no operator), the operator's index in
//! the ground operator table (u16 LE, `u16::MAX` for none) and the episode-relative index
//! of the record at the operator's end (u32 LE: its depth and segmentation are the low
//! level's auxiliary targets). Episodes' records are contiguous and in frame order, so a
//! sample's history is the records before it.

use crate::VtcnError;
use crate::frame::{Crop, depth_target, resample_rgb, seg_target};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Version of the layout and labels below; a cache of another version is rebuilt, never
/// misread. (2: `labels` names where the labels came from. 3: truth labels of
/// `obj-detected` and `obj-tracked` come from the recorded segmentation, occlusion
/// counting, no longer from the object's centre being in view. 4: the low level's targets
/// and the operator table. 5: the pose estimator's targets.)
pub const CACHE_VERSION: u32 = 5;

/// The operator field of a record with no operator running.
const NO_OPERATOR: u16 = u16::MAX;

/// Bytes of a record's low-level part: target joints, operator, target record.
const LOW_LEVEL_BYTES: usize = 9 * 4 + 2 + 4;

/// A frame's labels, in the episode's fact order, from the sample the reader gives; `None`
/// leaves the frame out (e.g. its tick's world truth is missing from the recording).
pub type Labeler<'l> = &'l dyn Fn(&dpdl_dataset::Sample<'_>) -> Option<Vec<bool>>;

/// The labels the recording carries: the predicates published when it was recorded (the
/// oracle's, for a demonstration of the expert with the oracle).
pub fn recorded_labels(s: &dpdl_dataset::Sample<'_>) -> Option<Vec<bool>> {
    Some(s.labels.clone())
}

/// A frame's pose-estimation targets from its sample and its labels (in the header's
/// `pose` order); `None` leaves them NaN (no truth for that tick).
pub type PoseLabeler<'l> = &'l dyn Fn(&dpdl_dataset::Sample<'_>, &[bool]) -> Option<Vec<f32>>;

/// The low level's targets of one episode's labelled samples (in order, one each): the
/// joint configuration each frame's operator should end at; `None` leaves the frame out of
/// the low level's training (its operator field says none).
pub type Targeter<'l> = &'l dyn Fn(&[dpdl_dataset::Sample<'_>]) -> Vec<Option<[f64; 9]>>;

/// The joints the recording reached when each frame's operator ended (a demonstration's:
/// where the expert took the arm).
pub fn reached_targets(samples: &[dpdl_dataset::Sample<'_>]) -> Vec<Option<[f64; 9]>> {
    samples.iter().map(|s| s.target_joints).collect()
}

/// The header's word for [`reached_targets`].
pub const REACHED: &str = "reached";

fn reached() -> String {
    REACHED.to_string()
}

/// No pose targets: a cache for the V-TCNs alone.
pub fn no_poses(_: &dpdl_dataset::Sample<'_>, _: &[bool]) -> Option<Vec<f32>> {
    None
}

/// One episode's place in the cache.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CacheEpisode {
    /// The MCAP file's name.
    pub file: String,
    /// Its task and scene seed (`dpdl.episode`).
    pub task: String,
    pub seed: u64,
    /// Index of its first record and how many it has.
    pub first: usize,
    pub len: usize,
    /// Which of the builder's episode groups it came from (one per data directory): the
    /// training split holds out scenes within each group, so a group's split does not move
    /// when another group is added.
    pub group: usize,
}

/// `cache.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CacheHeader {
    /// [`CACHE_VERSION`].
    pub version: u32,
    /// Input side, px, and the depth/segmentation targets' side.
    pub input_px: usize,
    pub target_px: usize,
    /// Side of a second segmentation of each frame, px: the object points' targets when
    /// they are learned at the input's resolution (`VtcnConfig::fine_object_points`); 0:
    /// none (every cache before them).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub points_px: usize,
    /// The part of each image resampled ([`Crop`]; caches before it: the whole image).
    #[serde(default)]
    pub crop: Crop,
    /// Ground facts in wire order (every episode's table must be this one).
    pub facts: Vec<String>,
    /// Ground operators in wire order (likewise).
    pub operators: Vec<String>,
    /// Where the labels came from (the builder's word: `recorded`, `truth`).
    pub labels: String,
    /// Frames left out because their labels could not be made.
    pub unlabelled: usize,
    /// The pose estimator's target entries (`dpdl_kitchen::pose_estimate`), in record
    /// order; empty: none recorded.
    #[serde(default)]
    pub pose: Vec<String>,
    /// Where the low level's targets came from (the builder's word: [`REACHED`], `expert`).
    #[serde(default = "reached")]
    pub targets: String,
    /// Episodes in record order.
    pub episodes: Vec<CacheEpisode>,
}

impl CacheHeader {
    /// Bytes of one frame record.
    pub fn record_len(&self) -> usize {
        3 * self.input_px * self.input_px
            + 2 * self.target_px * self.target_px
            + self.points_px * self.points_px
            + 9 * 4
            + self.facts.len()
            + LOW_LEVEL_BYTES
            + 4 * self.pose.len()
    }

    /// Records in the cache.
    pub fn frames(&self) -> usize {
        self.episodes.iter().map(|e| e.len).sum()
    }
}

/// One frame record, borrowed from the cache.
pub struct FrameView<'a> {
    /// RGB, channel-major, `3 x S x S`.
    pub rgb: &'a [u8],
    /// Depth target, `T x T`, u8 of `frame::DEPTH_MAX_M`.
    pub depth: &'a [u8],
    /// Segmentation classes, `T x T`.
    pub seg: &'a [u8],
    /// Segmentation classes at the header's `points_px` (empty when 0).
    pub points_seg: &'a [u8],
    /// Joint positions, raw units (rad, m).
    pub joints: [f64; 9],
    /// One 0/1 byte per fact.
    pub labels: &'a [u8],
    /// The low level's target: the operator running (its index in the header's
    /// `operators`) and the joints reached when it ended; `None` with no operator.
    pub target: Option<(usize, [f64; 9])>,
    /// Episode-relative index of the record at that operator's end (this record's own
    /// index when there is none).
    pub target_record: usize,
    /// The pose estimator's targets (NaN where the frame has none).
    pub pose: Vec<f32>,
}

/// A cache in memory.
pub struct Cache {
    pub header: CacheHeader,
    data: Vec<u8>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> VtcnError + '_ {
    move |source| VtcnError::Io {
        path: path.to_path_buf(),
        source,
    }
}

impl Cache {
    /// Opens a cache directory.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, VtcnError> {
        let dir = dir.as_ref();
        let json = dir.join("cache.json");
        let header: CacheHeader = crate::read_json(&json)?;
        if header.version != CACHE_VERSION {
            return Err(VtcnError::Format {
                path: json,
                why: format!(
                    "cache version {} (this build reads {CACHE_VERSION})",
                    header.version
                ),
            });
        }
        let bin = dir.join("frames.bin");
        let data = std::fs::read(&bin).map_err(io(&bin))?;
        if data.len() != header.frames() * header.record_len() {
            return Err(VtcnError::Format {
                path: bin,
                why: format!(
                    "{} bytes, but cache.json says {} records of {} bytes",
                    data.len(),
                    header.frames(),
                    header.record_len()
                ),
            });
        }
        Ok(Self { header, data })
    }

    /// Record `i` (0-based over the whole cache).
    pub fn frame(&self, i: usize) -> FrameView<'_> {
        let h = &self.header;
        let len = h.record_len();
        let r = &self.data[i * len..(i + 1) * len];
        let (rgb, r) = r.split_at(3 * h.input_px * h.input_px);
        let (depth, r) = r.split_at(h.target_px * h.target_px);
        let (seg, r) = r.split_at(h.target_px * h.target_px);
        let (points_seg, r) = r.split_at(h.points_px * h.points_px);
        let (j, r) = r.split_at(36);
        let (labels, r) = r.split_at(h.facts.len());
        let (tj, r) = r.split_at(36);
        let f32s = |j: &[u8]| -> [f64; 9] {
            std::array::from_fn(|k| {
                f32::from_le_bytes([j[4 * k], j[4 * k + 1], j[4 * k + 2], j[4 * k + 3]]) as f64
            })
        };
        let operator = u16::from_le_bytes([r[0], r[1]]);
        let target_record = u32::from_le_bytes([r[2], r[3], r[4], r[5]]) as usize;
        let pose = r[6..]
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        FrameView {
            rgb,
            depth,
            seg,
            points_seg,
            joints: f32s(j),
            labels,
            target: (operator != NO_OPERATOR).then(|| (operator as usize, f32s(tj))),
            target_record,
            pose,
        }
    }

    /// The records of one training sample ending at record `i` of episode `e`: the last
    /// `history` frames, oldest first, the episode's first frame repeated at its start (as
    /// `dpdl_dataset::Episode::samples` does).
    pub fn history(&self, e: usize, i: usize, history: usize) -> Vec<usize> {
        let ep = &self.header.episodes[e];
        (0..history)
            .rev()
            .map(|k| ep.first + i.saturating_sub(k))
            .collect()
    }
}

/// Builds a cache at `out` from episode files: every frame that `labeler` labels becomes
/// a record (`labels_from` names the labeler in the header). Each file comes with its
/// group ([`CacheEpisode::group`]). `poses` names the pose targets and makes them (empty
/// names and [`no_poses`]: none). `targeter` makes the low level's targets
/// ([`reached_targets`]: the recording's). Returns the header. Episodes whose fact table
/// differs from the first one's are refused.
#[allow(clippy::too_many_arguments)]
pub fn build(
    episodes: &[(PathBuf, usize)],
    out: impl AsRef<Path>,
    sizes: (usize, usize, usize, Crop),
    (labels_from, labeler): (&str, Labeler),
    (pose_names, poser): (&[String], PoseLabeler),
    (targets_from, targeter): (&str, Targeter),
    mut progress: impl FnMut(usize, &Path),
) -> Result<CacheHeader, VtcnError> {
    let out = out.as_ref();
    std::fs::create_dir_all(out).map_err(io(out))?;
    let bin = out.join("frames.bin");
    let mut w = std::io::BufWriter::new(std::fs::File::create(&bin).map_err(io(&bin))?);
    let (input_px, target_px, points_px, crop) = sizes;
    let mut header = CacheHeader {
        version: CACHE_VERSION,
        input_px,
        target_px,
        points_px,
        crop,
        facts: Vec::new(),
        operators: Vec::new(),
        labels: labels_from.to_string(),
        unlabelled: 0,
        pose: pose_names.to_vec(),
        targets: targets_from.to_string(),
        episodes: Vec::new(),
    };
    let mut first = 0usize;
    for (n, (path, group)) in episodes.iter().enumerate() {
        progress(n, path);
        let ep = dpdl_dataset::Episode::open(path)?;
        if header.episodes.is_empty() && header.facts.is_empty() {
            header.facts = ep.facts.clone();
            header.operators = ep.operators.clone();
        } else if ep.facts != header.facts {
            return Err(VtcnError::FactTable {
                what: path.display().to_string(),
                theirs: ep.facts.len(),
                ours: header.facts.len(),
            });
        } else if ep.operators != header.operators {
            return Err(VtcnError::FactTable {
                what: format!("{} (its operator table)", path.display()),
                theirs: ep.operators.len(),
                ours: header.operators.len(),
            });
        }
        let mut labelled = Vec::new();
        let mut samples = Vec::new();
        for s in ep.samples(1) {
            match labeler(&s) {
                Some(labels) => {
                    labelled.push(labels);
                    samples.push(s);
                }
                None => header.unlabelled += 1,
            }
        }
        let targets = targeter(&samples);
        if targets.len() != samples.len() {
            return Err(VtcnError::Model(format!(
                "{}: the low-level targeter gave {} targets for {} frames",
                path.display(),
                targets.len(),
                samples.len()
            )));
        }
        for (s, t) in samples.iter_mut().zip(targets) {
            s.target_joints = t;
        }
        let labelled: Vec<_> = samples.into_iter().zip(labelled).collect();
        // The record at each operator's end: the last one at or before it.
        let times: Vec<u64> = (labelled.iter())
            .map(|(s, _)| s.frames[s.frames.len() - 1].header.header.sim_time_ns)
            .collect();
        for (k, (s, labels)) in labelled.iter().enumerate() {
            let target_record = match (s.operator_index, s.target_time_ns) {
                (None, _) => k,
                (Some(_), None) => times.len() - 1,
                (Some(_), Some(end)) => times.partition_point(|&t| t <= end).max(1) - 1,
            };
            let mut rec = record(s, labels, sizes, target_record)?;
            let pose = poser(s, labels).filter(|p| p.len() == pose_names.len());
            match pose {
                Some(p) => p.iter().for_each(|x| rec.extend(x.to_le_bytes())),
                None => rec.extend(
                    std::iter::repeat_n(f32::NAN.to_le_bytes(), pose_names.len()).flatten(),
                ),
            }
            w.write_all(&rec).map_err(io(&bin))?;
        }
        let len = labelled.len();
        header.episodes.push(CacheEpisode {
            file: path
                .file_name()
                .map_or(String::new(), |f| f.to_string_lossy().into_owned()),
            task: ep.info.get("task").cloned().unwrap_or_default(),
            seed: ep
                .info
                .get("seed")
                .and_then(|s| s.parse().ok())
                .unwrap_or(0),
            first,
            len,
            group: *group,
        });
        first += len;
    }
    w.flush().map_err(io(&bin))?;
    let json = out.join("cache.json");
    let text = serde_json::to_string_pretty(&header).map_err(|e| VtcnError::Format {
        path: json.clone(),
        why: e.to_string(),
    })?;
    std::fs::write(&json, text).map_err(io(&json))?;
    Ok(header)
}

/// One sample's newest frame with its labels and low-level targets as a cache record
/// (`target_record`: the episode-relative record at its operator's end; `points_px` 0: no
/// second segmentation).
pub fn record(
    s: &dpdl_dataset::Sample<'_>,
    labels: &[bool],
    (input_px, target_px, points_px, crop): (usize, usize, usize, Crop),
    target_record: usize,
) -> Result<Vec<u8>, VtcnError> {
    let f = s.frames[s.frames.len() - 1];
    let (w, h) = (f.header.width as usize, f.header.height as usize);
    let stride = (f.header.row_stride_bytes as usize).max(3 * w);
    let mut rec = resample_rgb(&f.rgb, w, h, stride, &crop, input_px);
    let depth_m: Vec<f32> = f
        .depth
        .as_deref()
        .unwrap_or(&[])
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    rec.extend(depth_target(&depth_m, w, h, &crop, target_px));
    let ids = f.seg.as_deref().unwrap_or(&[]);
    rec.extend(seg_target(ids, w, h, &crop, target_px));
    if points_px > 0 {
        rec.extend(seg_target(ids, w, h, &crop, points_px));
    }
    let joints = s.joints[s.joints.len() - 1];
    for q in joints {
        rec.extend((q as f32).to_le_bytes());
    }
    rec.extend(labels.iter().map(|&l| l as u8));
    let (operator, target) = match (s.operator_index, s.target_joints) {
        (Some(i), Some(t)) if i < NO_OPERATOR as usize => (i as u16, t),
        _ => (NO_OPERATOR, [f64::NAN; 9]),
    };
    for q in target {
        rec.extend((q as f32).to_le_bytes());
    }
    rec.extend(operator.to_le_bytes());
    rec.extend((target_record as u32).to_le_bytes());
    Ok(rec)
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}
