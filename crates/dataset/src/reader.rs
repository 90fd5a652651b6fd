//! Reading one episode back: [`Episode`], its training [`Sample`]s, and the split of many
//! episodes into training and validation sets.

use crate::writer::{ImageKind, wire_topic};
use crate::{Camera, DatasetError, from_wire_bytes, topics};
use foxglove::Decode;
use foxglove::messages::RawImage;
use shm_types::{
    ImageHeader, JointState, Message, NO_OPERATOR, OperatorCommand, OperatorStatus, PredicateState,
    WorldTruth, service,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One camera frame: the three images of one frame sequence number.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The RGB image's header (sequence number, sim time, trace, size).
    pub header: ImageHeader,
    /// RGB8 pixels, rows top to bottom, `header.row_stride_bytes` apart.
    pub rgb: Vec<u8>,
    /// Depth, little-endian f32 metres, if recorded.
    pub depth: Option<Vec<u8>>,
    /// Segmentation ids (u8), if recorded.
    pub seg: Option<Vec<u8>>,
}

/// A recorded episode, all in memory (an episode at 5 Hz is a few tens of MB).
#[derive(Debug, Clone)]
pub struct Episode {
    /// The file it came from.
    pub path: PathBuf,
    /// `dpdl.episode` metadata (task, seed, ... and the tables as JSON).
    pub info: BTreeMap<String, String>,
    /// Ground facts in wire order.
    pub facts: Vec<String>,
    /// Ground operators in index order.
    pub operators: Vec<String>,
    /// The camera.
    pub camera: Camera,
    /// Frames in sequence order.
    pub frames: Vec<Frame>,
    /// Joint states in order.
    pub joint_states: Vec<JointState>,
    /// World truths in order.
    pub truths: Vec<WorldTruth>,
    /// Predicate states in order.
    pub predicates: Vec<PredicateState>,
    /// Operator decisions in order.
    pub decisions: Vec<OperatorCommand>,
    /// Messages written, per topic (`dpdl.counts`).
    pub counts: BTreeMap<String, u64>,
    /// Messages the recorder dropped, per topic (`dpdl.drops`).
    pub drops: BTreeMap<String, u64>,
}

/// One training sample, as the paper's V-TCN takes it.
#[derive(Debug, Clone)]
pub struct Sample<'a> {
    /// The last N frames, oldest first (the first frame repeated at the episode's start).
    pub frames: Vec<&'a Frame>,
    /// Joint positions at those frames.
    pub joints: Vec<[f64; shm_types::JOINTS]>,
    /// Predicate labels of the newest frame, in wire fact order.
    pub labels: Vec<bool>,
    /// The operator being executed at the newest frame (its name), if any.
    pub operator: Option<&'a str>,
    /// Its index in the episode's ground operator table ([`Episode::operators`]).
    pub operator_index: Option<usize>,
    /// The joint configuration reached when that operator ended: the low-level target.
    pub target_joints: Option<[f64; shm_types::JOINTS]>,
    /// When that operator ended, sim ns (`None`: it was still running when the recording
    /// ended, and the target is the last joint state).
    pub target_time_ns: Option<u64>,
    /// The joint state and world truth of the newest frame's tick, as the oracle saw them
    /// (`None` when the recording lacks that tick's messages): ground truth to label the
    /// frame with, whichever perception ran when it was recorded.
    pub truth: Option<(&'a JointState, &'a WorldTruth)>,
}

fn list(
    info: &BTreeMap<String, String>,
    key: &str,
    path: &Path,
) -> Result<Vec<String>, DatasetError> {
    let text = info.get(key).ok_or_else(|| DatasetError::Foreign {
        path: path.to_path_buf(),
        why: format!("dpdl.episode has no `{key}`"),
    })?;
    serde_json::from_str(text).map_err(|e| DatasetError::Corrupt {
        path: path.to_path_buf(),
        what: format!("dpdl.episode `{key}`: {e}"),
    })
}

fn numbers(m: &BTreeMap<String, String>) -> BTreeMap<String, u64> {
    m.iter()
        .filter_map(|(k, v)| Some((k.clone(), v.parse().ok()?)))
        .collect()
}

impl Episode {
    /// Reads an episode file. A file that is not MCAP, or MCAP not written by the
    /// recorder, is [`DatasetError::Foreign`]; one cut short is [`DatasetError::Truncated`].
    pub fn open(path: impl AsRef<Path>) -> Result<Self, DatasetError> {
        let path = path.as_ref().to_path_buf();
        let buf = std::fs::read(&path).map_err(|source| DatasetError::Io {
            path: path.clone(),
            source,
        })?;
        const MAGIC: &[u8] = b"\x89MCAP0\r\n";
        if !buf.starts_with(MAGIC) {
            return Err(DatasetError::Foreign {
                path,
                why: "it does not start with the MCAP magic".into(),
            });
        }
        let corrupt = |what: String| DatasetError::Corrupt {
            path: path.clone(),
            what,
        };
        let summary = if buf.len() >= 2 * MAGIC.len() && buf.ends_with(MAGIC) {
            mcap::Summary::read(&buf).map_err(|e| corrupt(format!("summary: {e}")))?
        } else {
            None
        };
        let Some(summary) = summary else {
            let readable = Messages::new(&buf).take_while(|m| m.is_ok()).count();
            return Err(DatasetError::Truncated { path, readable });
        };
        let mut meta: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
        for index in &summary.metadata_indexes {
            let m =
                mcap::read::metadata(&buf, index).map_err(|e| corrupt(format!("metadata: {e}")))?;
            meta.insert(m.name, m.metadata);
        }
        let info = meta
            .remove("dpdl.episode")
            .ok_or_else(|| DatasetError::Foreign {
                path: path.clone(),
                why: "no `dpdl.episode` metadata".into(),
            })?;
        if info.get("format").map(String::as_str) != Some(topics::FORMAT) {
            return Err(DatasetError::Foreign {
                path,
                why: format!(
                    "format {:?}, expected {:?}",
                    info.get("format"),
                    topics::FORMAT
                ),
            });
        }
        let facts = list(&info, "facts", &path)?;
        let operators = list(&info, "operators", &path)?;
        let camera: Camera = serde_json::from_str(info.get("camera").map_or("", String::as_str))
            .map_err(|e| corrupt(format!("dpdl.episode `camera`: {e}")))?;

        let mut ep = Episode {
            path: path.clone(),
            info,
            facts,
            operators,
            camera,
            frames: Vec::new(),
            joint_states: Vec::new(),
            truths: Vec::new(),
            predicates: Vec::new(),
            decisions: Vec::new(),
            counts: numbers(&meta.remove("dpdl.counts").unwrap_or_default()),
            drops: numbers(&meta.remove("dpdl.drops").unwrap_or_default()),
        };
        // Images arrive as a viewer message (pixels) and a wire message (header) each;
        // they pair up by kind and frame sequence number.
        let mut headers: BTreeMap<(ImageKind, u64), ImageHeader> = BTreeMap::new();
        let mut pixels: BTreeMap<(ImageKind, u64), Vec<u8>> = BTreeMap::new();
        let wire = |s: &str| wire_topic(s);
        let (w_joint, w_truth, w_pred, w_op) = (
            wire(service::JOINT_STATE),
            wire(service::WORLD_TRUTH),
            wire(service::PREDICATES),
            wire(service::OPERATOR),
        );
        for m in Messages::new(&buf) {
            let m = m.map_err(|e| corrupt(format!("message: {e}")))?;
            let topic = m.channel.topic.as_str();
            let bad = |what: &str| corrupt(format!("{topic}: {what}"));
            fn decode<T: Message>(data: &[u8]) -> Option<T> {
                from_wire_bytes(data)
            }
            if topic == w_joint {
                ep.joint_states
                    .push(decode(&m.data).ok_or_else(|| bad("wrong size"))?);
            } else if topic == w_truth {
                ep.truths
                    .push(decode(&m.data).ok_or_else(|| bad("wrong size"))?);
            } else if topic == w_pred {
                ep.predicates
                    .push(decode(&m.data).ok_or_else(|| bad("wrong size"))?);
            } else if topic == w_op {
                ep.decisions
                    .push(decode(&m.data).ok_or_else(|| bad("wrong size"))?);
            } else if let Some(kind) = ImageKind::ALL.into_iter().find(|k| k.topic() == topic) {
                let img = RawImage::decode(&m.data[..]).map_err(|e| bad(&e.to_string()))?;
                pixels.insert((kind, m.sequence as u64), img.data.to_vec());
            } else if let Some(kind) = ImageKind::ALL
                .into_iter()
                .find(|k| wire(k.service()) == topic)
            {
                let h: ImageHeader = decode(&m.data).ok_or_else(|| bad("wrong size"))?;
                headers.insert((kind, h.header.seq), h);
            }
        }
        for ((kind, seq), header) in &headers {
            if *kind != ImageKind::Rgb {
                continue;
            }
            // The viewer message's sequence is the wire's, truncated to 32 bits.
            let key = |k| (k, *seq as u32 as u64);
            let Some(rgb) = pixels.remove(&key(ImageKind::Rgb)) else {
                continue;
            };
            if rgb.len() < header.payload_len() {
                return Err(corrupt(format!(
                    "RGB frame {seq}: {} bytes, header says {}",
                    rgb.len(),
                    header.payload_len()
                )));
            }
            ep.frames.push(Frame {
                header: *header,
                rgb,
                depth: pixels.remove(&key(ImageKind::Depth)),
                seg: pixels.remove(&key(ImageKind::Seg)),
            });
        }
        Ok(ep)
    }

    /// The name of a decision's operator, or `None` when it is not a running operator.
    pub fn operator_name(&self, o: &OperatorCommand) -> Option<&str> {
        (o.status() == Some(OperatorStatus::Running) && o.operator_index != NO_OPERATOR)
            .then(|| {
                self.operators
                    .get(o.operator_index as usize)
                    .map(String::as_str)
            })
            .flatten()
    }

    /// The operators in the order they were chosen (consecutive repeats merged).
    pub fn operator_sequence(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for d in &self.decisions {
            let name = match (self.operator_name(d), d.status()) {
                (Some(n), _) => n.to_string(),
                (None, Some(s)) => format!("{s:?}"),
                (None, None) => format!("status {}", d.status),
            };
            if out.last() != Some(&name) {
                out.push(name);
            }
        }
        out
    }

    /// Training samples, one per frame that has its predicate labels: the last `history`
    /// frames (the paper uses 3) with their joint positions, the labels, the operator
    /// being executed, and the joint positions reached when it ended.
    pub fn samples(&self, history: usize) -> Vec<Sample<'_>> {
        let history = history.max(1);
        let joints_at = |tick: u64| {
            // The joint state of the frame's tick, else the latest before it.
            let i = self
                .joint_states
                .partition_point(|j| j.header.trace.sim_tick <= tick);
            i.checked_sub(1).map(|i| self.joint_states[i].position)
        };
        let state_of: BTreeMap<u64, &JointState> = self
            .joint_states
            .iter()
            .map(|j| (j.header.trace.sim_tick, j))
            .collect();
        let truth_of: BTreeMap<u64, &WorldTruth> = self
            .truths
            .iter()
            .map(|t| (t.header.trace.sim_tick, t))
            .collect();
        let labels_of: BTreeMap<u64, &PredicateState> = self
            .predicates
            .iter()
            .map(|p| (p.header.trace.frame_seq, p))
            .collect();
        let mut out = Vec::new();
        for (i, f) in self.frames.iter().enumerate() {
            let Some(p) = labels_of.get(&f.header.header.seq) else {
                continue;
            };
            let frames: Vec<&Frame> = (0..history)
                .rev()
                .map(|k| &self.frames[i.saturating_sub(k)])
                .collect();
            let Some(joints) = frames
                .iter()
                .map(|f| joints_at(f.header.header.trace.sim_tick))
                .collect::<Option<Vec<_>>>()
            else {
                continue;
            };
            let target = self.operator_and_target(f.header.header.sim_time_ns);
            let tick = f.header.header.trace.sim_tick;
            let truth = state_of.get(&tick).zip(truth_of.get(&tick));
            out.push(Sample {
                frames,
                joints,
                labels: (0..self.facts.len()).map(|k| p.get(k)).collect(),
                operator: target.operator,
                operator_index: target.index,
                target_joints: target.joints,
                target_time_ns: target.end_ns,
                truth: truth.map(|(j, t)| (*j, *t)),
            });
        }
        out
    }

    /// The operator running at `t_ns`, its index, the joint positions when it stopped
    /// running and when that was.
    fn operator_and_target(&self, t_ns: u64) -> Target<'_> {
        let none = Target {
            operator: None,
            index: None,
            joints: None,
            end_ns: None,
        };
        let i = self
            .decisions
            .partition_point(|d| d.header.sim_time_ns <= t_ns);
        let Some(current) = i.checked_sub(1).map(|i| &self.decisions[i]) else {
            return none;
        };
        let Some(name) = self.operator_name(current) else {
            return none;
        };
        let same = |d: &OperatorCommand| {
            d.operator_index == current.operator_index && d.status == current.status
        };
        let end_ns = self.decisions[i..]
            .iter()
            .find(|d| !same(d))
            .map(|d| d.header.sim_time_ns);
        let joints = match end_ns {
            Some(end) => {
                let k = self
                    .joint_states
                    .partition_point(|j| j.header.sim_time_ns <= end);
                k.checked_sub(1).map(|k| self.joint_states[k].position)
            }
            None => self.joint_states.last().map(|j| j.position),
        };
        Target {
            operator: Some(name),
            index: Some(current.operator_index as usize),
            joints,
            end_ns,
        }
    }
}

/// The operator running at a time and where it ended ([`Episode::samples`]).
struct Target<'a> {
    operator: Option<&'a str>,
    index: Option<usize>,
    joints: Option<[f64; shm_types::JOINTS]>,
    end_ns: Option<u64>,
}

/// The longest record an episode file may hold (its chunks are a few MB): a damaged length
/// beyond it is an error, not a reservation of that much memory.
const MAX_RECORD_BYTES: usize = 256 << 20;

/// The messages of an MCAP file in order. `mcap::MessageStream` bounds no record length
/// inside a chunk, so a flipped bit in one made it reserve 2^62 bytes and abort the process
/// (mcap 0.26); this drives the sans-io reader with a record length limit instead.
struct Messages<'a> {
    reader: mcap::sans_io::MessageReader,
    buf: &'a [u8],
}

impl<'a> Messages<'a> {
    fn new(buf: &'a [u8]) -> Self {
        let options = mcap::sans_io::LinearReaderOptions::default()
            .with_record_length_limit(MAX_RECORD_BYTES);
        Messages {
            reader: mcap::sans_io::MessageReader::new_with_options(options),
            buf,
        }
    }
}

impl Iterator for Messages<'_> {
    type Item = mcap::McapResult<mcap::Message<'static>>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            match self.reader.next_event()? {
                Ok(mcap::sans_io::MessageReadEvent::ReadRequest(need)) => {
                    let n = need.min(self.buf.len());
                    self.reader.insert(n).copy_from_slice(&self.buf[..n]);
                    self.reader.notify_read(n);
                    self.buf = &self.buf[n..];
                }
                Ok(mcap::sans_io::MessageReadEvent::Message(m)) => return Some(Ok(m)),
                Err(e) => return Some(Err(e)),
            }
        }
    }
}

/// Splits episode files into training and validation sets by episode (never a frame of one
/// episode in both): a seeded shuffle of the sorted paths, the first
/// `round(validation_fraction * n)` (at least one when the fraction is above 0, never all:
/// a single episode stays in training) to validation.
pub fn split_by_episode(
    paths: &[PathBuf],
    validation_fraction: f64,
    seed: u64,
) -> (Vec<PathBuf>, Vec<PathBuf>) {
    let mut sorted = paths.to_vec();
    sorted.sort();
    shuffle(&mut sorted, seed);
    let k = held_out(validation_fraction, sorted.len());
    let train = sorted.split_off(k);
    (train, sorted)
}

/// Splits episodes into training and validation sets by **scene**: every episode of a
/// held-out scene seed goes to validation, so validation measures scenes the model never
/// saw (several tasks are demonstrated in one scene; a split by episode would leak its
/// layout). `scene_seeds[i]` is episode `i`'s seed; a seeded shuffle of the distinct seeds,
/// the first `round(validation_fraction * scenes)` (at least one when the fraction is above 0
/// and there are two or more scenes) held out. Returns episode indices, in order.
pub fn split_by_scene(
    scene_seeds: &[u64],
    validation_fraction: f64,
    seed: u64,
) -> (Vec<usize>, Vec<usize>) {
    let mut scenes = scene_seeds.to_vec();
    scenes.sort_unstable();
    scenes.dedup();
    shuffle(&mut scenes, seed);
    let held: std::collections::HashSet<u64> = scenes
        [..held_out(validation_fraction, scenes.len())]
        .iter()
        .copied()
        .collect();
    (0..scene_seeds.len()).partition(|&i| !held.contains(&scene_seeds[i]))
}

/// How many of `n` items a validation share holds out.
fn held_out(validation_fraction: f64, n: usize) -> usize {
    let k = (validation_fraction.clamp(0.0, 1.0) * n as f64).round() as usize;
    match n {
        0 | 1 => 0,
        _ if validation_fraction > 0.0 => k.clamp(1, n - 1),
        _ => k.min(n - 1),
    }
}

/// Fisher-Yates with splitmix64: no dependency for one shuffle.
fn shuffle<T>(items: &mut [T], seed: u64) {
    let mut state = seed;
    let mut next = || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    for i in (1..items.len()).rev() {
        let j = (next() % (i as u64 + 1)) as usize;
        items.swap(i, j);
    }
}
