//! Training the V-TCN on a [`Cache`]: the paper's loss
//! (`λ_depth·L2(depth) + λ_seg·CE(seg) + λ_pred·BCE(predicates) + λ_kl·KL`, with 1, 0.1, 10
//! and 1e-6; for the low level `λ_q·MSE(q at t')` in place of the predicates' term, and
//! depth and segmentation at t', the operator's end), Adam, validation after every epoch (per-fact accuracy, precision, recall, F1),
//! and a checkpoint after every epoch (weights, optimizer state, epoch and history), so a
//! stopped run resumes where it was. The shuffle and the latent noise of epoch `k` derive
//! from `(seed, k)` alone, so a resumed run takes the same batches as an unbroken one.

use crate::cache::Cache;
use crate::frame::{JOINT_SCALE, SEG_CLASSES};
use crate::kinematics::{ArmChain, grasp_angle_deg};
use crate::manifest::{load_weights, save_weights};
use crate::model::{WRIST, hold_gated};
use crate::{ModelKind, Vtcn, VtcnConfig, VtcnError};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::{log_softmax, relu, sigmoid, softplus};
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Each task's goal as bits over the cache's fact table (the single V-TCN's input).
pub type TaskGoals = BTreeMap<String, Vec<bool>>;

/// The paper's loss weights.
pub const LAMBDA_DEPTH: f32 = 1.0;
pub const LAMBDA_SEG: f32 = 0.1;
pub const LAMBDA_PRED: f32 = 10.0;
pub const LAMBDA_KL: f32 = 1e-6;
/// The low level's joint term: the paper gives none; the predicates' weight, so that the
/// auxiliary terms weigh the same against the main one in both networks.
pub const LAMBDA_JOINTS: f32 = 10.0;
/// The pose estimator's regression term (its entries are in units near [-1, 1], as the
/// low level's scaled joints): the same weight.
pub const LAMBDA_POSE: f32 = 10.0;

/// What a training run does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    /// The network's shape (its `facts` must match the cache's).
    pub architecture: VtcnConfig,
    pub epochs: usize,
    pub batch: usize,
    /// Adam's learning rate.
    pub lr: f64,
    /// Seeds the split, the shuffles, the initial weights and the latent noise.
    pub seed: u64,
    /// Share of episodes held out for validation.
    pub validation_fraction: f64,
    /// Cap of the weight on a fact's positive frames in the cross-entropy: each fact's
    /// positives weigh `sqrt(negatives / positives)` of the training set, clamped to
    /// `[1, pos_weight_max]` (1: unweighted). Some facts hold for a few frames only (the
    /// arm passes through an approach region in a fraction of a second) and would
    /// otherwise be learned as "never".
    pub pos_weight_max: f64,
    /// Start from these weights (a `.bpk` of the same architecture) instead of random
    /// ones: fine-tuning a shipped model on new demonstrations.
    #[serde(default)]
    pub init: Option<PathBuf>,
    /// Share of training samples whose joint input is zeroed (modality dropout), so that
    /// what the image shows is learned from the image: without it the network read the
    /// drawer's state off the arm's pose, and at the start pose (where the drawer is open
    /// or shut by chance) answered 0.5 whatever the image showed.
    #[serde(default)]
    pub joint_dropout: f64,
    /// Standard deviation of a Gaussian offset added to each training sample's arm joints
    /// (the same offset on its three frames, so it adds no motion), rad. The start pose is
    /// the scene's home pose plus seeded noise and every scene is demonstrated for several
    /// tasks, so without it the start pose identifies the scene and the network learned
    /// the scene's drawer state from it instead of from the image.
    #[serde(default)]
    pub joint_noise_rad: f64,
    /// The low level's (and the single V-TCN's) training frames where the arm has
    /// arrived are left out: a frame whose arm is within this distance of its operator's
    /// end (the largest of the 7 arm joints' differences, rad) and has covered more than
    /// half of the distance its operator started at. Every frame of an operator pairs
    /// with its end configuration, so the frames of the arm arriving and resting (the
    /// dwell) teach "where the arm is, is where it should be", and in closed loop the
    /// answer converged onto the arm's own pose short of the object. 0 keeps every frame;
    /// validation always keeps every frame.
    #[serde(default)]
    pub arrived_rad: f64,
    /// The low level's (and the single V-TCN's) joint loss per sample weighted by its
    /// ground operator's share of the training samples to the power `-operator_balance`
    /// (mean weight 1): 0 weighs every frame alike, 1 every operator alike. Data added
    /// for one skill (a pick-only collection) otherwise takes the others' share of the
    /// loss, and a long move's many frames outweigh a short grasp's few.
    #[serde(default)]
    pub operator_balance: f64,
    /// A joint-predicting model trains and validates on the frames whose arm has covered
    /// at most this share of its operator's move ([`early_in_their_run`]; 1: every
    /// frame). Why: later in a move the arm's own progress tells where it is going (the
    /// demonstrations go straight to the target), and the networks trained on every
    /// frame learned that instead of where the object is: before the arm has moved,
    /// their reaches to an object follow at most a quarter of where the objects stand
    /// (README, "Before the arm moves").
    #[serde(default = "every_frame")]
    pub max_progress: f64,
    /// The low level's hand loss: beside the joints' squared error, the squared distance
    /// between where the answer and where the target put the hand, through the arm's
    /// kinematics. Why: the joints' error weighs every joint alike, but the hand moves
    /// most with the shoulder's (the arm's lever), and a move to an object must end within
    /// about 3 cm of it; measured (README, "The hand's error"), the shipped model's moves
    /// to an object end 10 cm (median) from the demonstration's. None: no such term.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hand_loss: Option<HandLoss>,
    /// The weight of the auxiliary pose head's MSE ([`VtcnConfig::pose_aux`]; the pose
    /// vector's entries are dm and shares of a range, about 1 each; the joints' term
    /// weighs [`LAMBDA_JOINTS`]). 0: the head, if any, is not trained.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub pose_aux: f64,
    /// The weight of the object points' cross-entropy ([`VtcnConfig::object_points`],
    /// [`Loss::object_points`]; the joints' term weighs [`LAMBDA_JOINTS`]). 0: the points,
    /// if any, are learned through the main loss alone.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub object_points: f64,
    /// Train the object points alone ([`VtcnConfig::object_points`]): each step's loss is
    /// their divergence and nothing else of the network runs or changes, and every epoch
    /// is kept as the best (the heads answer as they did, so validation's score cannot
    /// choose). Why: trained with the heads, the points at the input's resolution still
    /// lay 2 px off after an epoch; alone, a step costs about half of the whole
    /// network's (40 against 19 samples/s, README).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub points_only: bool,
    /// The single V-TCN's goal input: each task's goal facts (every cache episode's task
    /// must be here); empty for the other kinds.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub task_goals: TaskGoals,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

/// The hand loss's weight and the chain it goes through ([`TrainOptions::hand_loss`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HandLoss {
    /// The term's weight in the total loss, per m² of mean squared distance (the joints'
    /// term weighs [`LAMBDA_JOINTS`] per scaled rad²).
    pub weight_per_m2: f64,
    /// Base to tool centre point, reading the answer's arm joints (rad).
    pub chain: ArmChain,
    /// The grasp's orientation counts too: two more points of the hand, this far from
    /// the tool centre point along the tool's z (the approach) and its y (the fingers'
    /// line, either way: the fingers are symmetric), m. Why: a move must end with the
    /// fingers across the handle or the object, not only at its place. 0: the tool
    /// centre point alone.
    #[serde(default)]
    pub lever_m: f64,
}

impl HandLoss {
    /// Whether it fits a network of shape `arch`: an absolute joint answer (motion or
    /// single, not residual; the first 7 columns of every such head are the arm's joints,
    /// rad) and a chain of those joints alone.
    pub fn check(&self, arch: &VtcnConfig) -> Result<(), String> {
        if !arch.kind.predicts_joints() || arch.residual || self.chain.joints_read() > 7 {
            return Err("a hand loss needs an absolute joint-predicting model (motion, single, not residual) and a chain of its arm joints".into());
        }
        Ok(())
    }
}

/// The loss and its terms (means over a batch or an epoch).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Loss {
    pub total: f64,
    pub depth: f64,
    pub seg: f64,
    pub pred: f64,
    pub kl: f64,
    /// The low level's joint MSE (scaled units; 0 for the high level).
    #[serde(default)]
    pub joints: f64,
    /// The pose estimator's regression MSE (its detections are in `pred`).
    #[serde(default)]
    pub pose: f64,
    /// The low level's hand loss: the mean squared distance between the hands of the
    /// answer and of the target (the tool centre point's, plus two more points' with a
    /// lever, [`HandLoss::lever_m`]), m² ([`TrainOptions::hand_loss`]; 0 without it).
    #[serde(default)]
    pub hand: f64,
    /// The low level's auxiliary pose head's MSE over the entries the frames have
    /// ([`VtcnConfig::pose_aux`]; 0 without one).
    #[serde(default)]
    pub pose_aux: f64,
    /// The object points' cross-entropy less their targets' entropy (the KL divergence of
    /// the points' distributions from the classes' drawn pixels, 0 a perfect fit), over
    /// the frames where the class is drawn ([`VtcnConfig::object_points`]; 0 without them).
    #[serde(default)]
    pub object_points: f64,
    /// How far each object point's mean lies from the centre of its class's drawn pixels,
    /// px of the network's input, over the same frames: validation's (0 in training's
    /// and without object points).
    #[serde(default)]
    pub object_points_px: f64,
}

impl Loss {
    fn add(&mut self, o: &Loss, w: f64) {
        self.total += o.total * w;
        self.depth += o.depth * w;
        self.seg += o.seg * w;
        self.pred += o.pred * w;
        self.kl += o.kl * w;
        self.joints += o.joints * w;
        self.pose += o.pose * w;
        self.hand += o.hand * w;
        self.pose_aux += o.pose_aux * w;
        self.object_points += o.object_points * w;
        self.object_points_px += o.object_points_px * w;
    }
}

/// The low level's validation: how far its joints at the operator's end are from the
/// demonstration's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MotionMetrics {
    /// Mean absolute error over the 7 arm joints, rad.
    pub arm_mean_abs_rad: f64,
    /// Mean absolute error of each joint (7 arm rad, 2 fingers m).
    pub per_joint_abs: Vec<f64>,
    /// The arm's mean absolute error per operator (the action schema, arguments merged).
    pub per_operator: Vec<OperatorError>,
    /// How far the answer puts the hand from where the demonstration's puts it (only
    /// when the validation was given the arm's kinematics, an [`ArmChain`]). Why beside
    /// the joints' error: a move to an object must end within centimetres of it, and a
    /// joint error says that only through the arm's redundancy.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hand: Option<HandError>,
    /// The auxiliary pose head's error per entry ([`VtcnConfig::pose_aux`]; none
    /// without one): how well the layer the joints are read from knows where things are.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_aux: Option<PoseMetrics>,
}

/// Over a set of samples, how far the hand where the answer puts it is from where the
/// demonstration's target puts it: the tool centre point's distance, m, and the angle
/// between the two grasps (a half turn about the tool's axis is the same grasp), degrees.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HandError {
    pub mean_m: f64,
    pub p50_m: f64,
    pub p90_m: f64,
    #[serde(default)]
    pub angle_mean_deg: f64,
    #[serde(default)]
    pub angle_p50_deg: f64,
    #[serde(default)]
    pub angle_p90_deg: f64,
    /// How far the targets' hands lie from their mean, root mean square, m: the spread
    /// an answer must follow (for a move to an object, where the objects stand).
    #[serde(default)]
    pub target_spread_m: f64,
    /// The share of that spread the answers follow: 1 - (mean squared distance) /
    /// (mean squared spread). 1 is a perfect answer; 0 is an answer no better than
    /// always the targets' mean hand, as a network that does not see the object gives.
    /// None where the targets do not spread (one scene): nothing to explain.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub explained: Option<f64>,
}

/// One sample's hand: where the answer puts the tool centre point and where the
/// demonstration's target does (m, in the arm's base), and the grasps' angle (deg).
#[derive(Debug, Clone, Copy)]
struct HandSample {
    said_m: [f64; 3],
    truth_m: [f64; 3],
    angle_deg: f64,
}

impl HandSample {
    fn distance_m(&self) -> f64 {
        distance_m(&self.said_m, &self.truth_m)
    }
}

fn distance_m(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
}

impl HandError {
    fn of(errors: &[HandSample]) -> Option<Self> {
        if errors.is_empty() {
            return None;
        }
        let n = errors.len() as f64;
        let mean: [f64; 3] =
            std::array::from_fn(|k| errors.iter().map(|e| e.truth_m[k]).sum::<f64>() / n);
        let spread_sq = errors
            .iter()
            .map(|e| distance_m(&e.truth_m, &mean).powi(2))
            .sum::<f64>()
            / n;
        let distances: Vec<f64> = errors.iter().map(HandSample::distance_m).collect();
        let error_sq = distances.iter().map(|d| d * d).sum::<f64>() / n;
        let stats = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
            (v.iter().sum::<f64>() / v.len() as f64, at(0.5), at(0.9))
        };
        let (mean_m, p50_m, p90_m) = stats(distances);
        let (angle_mean_deg, angle_p50_deg, angle_p90_deg) =
            stats(errors.iter().map(|e| e.angle_deg).collect());
        Some(Self {
            mean_m,
            p50_m,
            p90_m,
            angle_mean_deg,
            angle_p50_deg,
            angle_p90_deg,
            target_spread_m: spread_sq.sqrt(),
            explained: (spread_sq > 0.0).then(|| 1.0 - error_sq / spread_sq),
        })
    }
}

/// One operator's share of [`MotionMetrics`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorError {
    pub operator: String,
    pub samples: usize,
    pub arm_mean_abs_rad: f64,
    /// Mean absolute error of each arm joint, rad (empty in metrics written before it).
    #[serde(default)]
    pub per_joint_abs_rad: Vec<f64>,
    /// The hand's error (see [`MotionMetrics::hand`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hand: Option<HandError>,
}

/// The pose estimator's validation: each entry's mean absolute error in the vector's units
/// (the entries' names say them: `_dm`, shares of a range), and the detections' accuracy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseMetrics {
    /// Mean over the regressed entries of their mean absolute error.
    pub regression_mean_abs: f64,
    /// Share of right detections (logit >= 0 against the 0/1 target), all objects.
    pub detection_accuracy: f64,
    pub per_entry: Vec<EntryError>,
}

/// One pose entry's share of [`PoseMetrics`] (for a detection: its error rate).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EntryError {
    pub entry: String,
    pub mean_abs: f64,
}

/// One fact's validation figures (threshold 0.5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FactMetrics {
    pub fact: String,
    pub accuracy: f64,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
    /// Validation frames where the fact holds.
    pub positives: usize,
}

/// Validation after one epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Validation {
    pub loss: Loss,
    /// Mean over facts of the per-fact accuracy.
    pub accuracy: f64,
    /// Mean F1 over the facts that hold in at least one validation frame.
    pub mean_f1: f64,
    /// Share of frames with every fact right.
    pub frame_accuracy: f64,
    pub frames: usize,
    pub per_fact: Vec<FactMetrics>,
    /// The low level's figures (`None` for the high level).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motion: Option<MotionMetrics>,
    /// The pose estimator's figures (`None` for the V-TCNs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<PoseMetrics>,
    /// Per object point ([`VtcnConfig::object_points`], in its order), how far its mean
    /// lies from its class's drawn centre, px of the input, over every frame the class is
    /// drawn in (each sample's history included).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub object_points_px: Vec<f64>,
    /// Per object point, the median angle, degrees, between the direction of its spread
    /// and that of its class's drawn pixels, over the frames where the drawn blob is
    /// elongated ([`ELONGATED`]): how well the point's direction pair shows a box's heading
    /// in the image. `None` where no such frame was seen.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub object_points_heading_deg: Vec<Option<f64>>,
}

/// A drawn blob whose direction pair ([`crate::model::blob_features`]) is at least this
/// long counts as elongated (a 2:1 ellipse's is 0.6).
pub const ELONGATED: f32 = 0.3;

impl Validation {
    /// Higher is better: the mean F1 of the high level, minus the arm's mean error of the
    /// low level. The best epoch is the one with the highest.
    pub fn score(&self) -> f64 {
        match (&self.motion, &self.pose) {
            (Some(m), _) => -m.arm_mean_abs_rad,
            (_, Some(p)) => -p.regression_mean_abs,
            _ => self.mean_f1,
        }
    }

    /// The `n` facts with the lowest F1 (accuracy for those never true), worst first.
    pub fn worst(&self, n: usize) -> Vec<&FactMetrics> {
        let mut v: Vec<&FactMetrics> = self.per_fact.iter().collect();
        let score = |m: &FactMetrics| if m.positives > 0 { m.f1 } else { m.accuracy };
        v.sort_by(|a, b| score(a).total_cmp(&score(b)));
        v.truncate(n);
        v
    }
}

/// One finished epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// 1-based.
    pub epoch: usize,
    pub train: Loss,
    pub validation: Validation,
    pub wall_s: f64,
    pub samples_per_s: f64,
}

/// What a run has done so far (`checkpoint/state.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    pub options: TrainOptions,
    /// Validation episodes (indices into the cache's episodes).
    pub validation_episodes: Vec<usize>,
    pub history: Vec<EpochRecord>,
    /// The epoch whose weights are `best.bpk` (best [`Validation::score`]).
    pub best_epoch: usize,
}

/// Progress reports to the caller (a progress bar, a log).
pub enum Event<'a> {
    /// A run starts (or resumes) at `epoch` with `steps` batches an epoch.
    Start {
        epoch: usize,
        steps: usize,
        train_samples: usize,
        validation_samples: usize,
    },
    /// One batch done.
    Step {
        epoch: usize,
        step: usize,
        loss: &'a Loss,
        samples: usize,
    },
    /// Validation running.
    Validating { epoch: usize },
    /// An epoch finished (checkpoint written).
    Epoch(&'a EpochRecord),
}

/// splitmix64: one seeded stream for shuffles, no dependency.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box-Muller).
    fn normal(&mut self) -> f64 {
        let u = 1.0 - self.unit();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * self.unit()).cos()
    }
}

/// A batch as tensors.
struct Batch {
    rgb: Tensor<4>,
    joints: Tensor<2>,
    labels: Tensor<2>,
    label_bits: Vec<u8>,
    depth: Tensor<4>,
    seg_onehot: Tensor<4>,
    size: usize,
    /// The joint-predicting kinds': the condition `[B, conditions]` (operators one-hot,
    /// or the goal's bits), the scaled target joints `[B, 9]`, and each sample's
    /// operator index, raw target and the newest frame's joints.
    conditions: Option<Tensor<2>>,
    targets: Option<Tensor<2>>,
    target_raw: Vec<(usize, [f64; 9], [f64; 9])>,
    /// The pose estimator's targets `[B, pose_outputs]` and the same as numbers.
    pose: Option<Tensor<2>>,
    pose_raw: Vec<f32>,
    /// A hold-gated head's ([`VtcnConfig::hold_gate`]): each sample's newest frame's
    /// joints as recorded (not augmented), scaled `[B, 9]`.
    now: Option<Tensor<2>>,
    /// Each sample's weight in the joint loss `[B, 1]` ([`TrainOptions::operator_balance`];
    /// none: all alike).
    joint_weights: Option<Tensor<2>>,
    /// An auxiliary pose head's targets ([`VtcnConfig::pose_aux`]): the newest frame's
    /// first entries `[B, pose_aux]` and their mask (1 where the frame has the truth, the
    /// entry there 0 otherwise), and the same as numbers (NaN where the frame has none).
    pose_aux: Option<(Tensor<2>, Tensor<2>)>,
    aux_raw: Vec<f32>,
    /// The object points' targets ([`VtcnConfig::object_points`]), one row per frame as
    /// `rgb`'s.
    object_masks: Option<ObjectMasks>,
}

/// Where each object point's class is drawn in each frame of a batch.
struct ObjectMasks {
    /// The class's pixels of the segmentation target, each `1 / count`: `[N, P, T * T]`.
    spread: Tensor<3>,
    /// 1 where the frame shows the class at all: `[N, P]`.
    drawn: Tensor<2>,
    /// The mean entropy of `spread` over the drawn rows (its cross-entropy's floor), nats.
    entropy: f32,
    /// The targets' side, cells.
    side: usize,
}

impl ObjectMasks {
    /// The targets of `classes` in `frames` (the records' segmentation targets, `t x t`
    /// classes each).
    fn of(frames: &[&[u8]], classes: &[u8], t: usize, device: &Device) -> Self {
        let (n, p) = (frames.len(), classes.len());
        let mut spread = vec![0f32; n * p * t * t];
        let mut drawn = vec![0f32; n * p];
        let mut entropy = 0f64;
        for (f, seg) in frames.iter().enumerate() {
            for (k, &class) in classes.iter().enumerate() {
                let count = seg.iter().filter(|&&c| c == class).count();
                if count == 0 {
                    continue;
                }
                let row = &mut spread[(f * p + k) * t * t..(f * p + k + 1) * t * t];
                for (x, &c) in row.iter_mut().zip(seg.iter()) {
                    if c == class {
                        *x = 1.0 / count as f32;
                    }
                }
                drawn[f * p + k] = 1.0;
                entropy += (count as f64).ln();
            }
        }
        let rows = drawn.iter().sum::<f32>().max(1.0);
        Self {
            spread: Tensor::from_data(TensorData::new(spread, [n, p, t * t]), device),
            drawn: Tensor::from_data(TensorData::new(drawn, [n, p]), device),
            entropy: (entropy / rows as f64) as f32,
            side: t,
        }
    }

    /// The points' mean cross-entropy less [`ObjectMasks::entropy`] (their KL divergence
    /// from the targets) over the drawn rows, from `log_probs` `[N, P, T * T]`.
    fn divergence(&self, log_probs: Tensor<3>) -> Tensor<1> {
        let [n, p, _] = log_probs.dims();
        let ce = (self.spread.clone() * log_probs)
            .sum_dim(2)
            .reshape([n, p])
            .neg();
        let rows = self.drawn.clone().sum().clamp_min(1.0);
        (ce * self.drawn.clone()).sum() / rows - self.entropy
    }

    /// Per row (row-major `[N, P]`), how the point of `log_probs` lies against its class's
    /// drawn pixels, from the same features the encoding reads: the distance between the
    /// point's mean and the pixels' centre in CoordConv's units (meaningless where the
    /// class is not drawn), and the angle, degrees, between the directions of their
    /// spreads where the class is drawn elongated ([`ELONGATED`]; `None` elsewhere).
    fn apart(&self, log_probs: Tensor<3>) -> Vec<(f32, Option<f32>)> {
        let [n, p, _] = log_probs.dims();
        let features = |probs: Tensor<3>| -> Vec<f32> {
            (crate::model::blob_features(probs, self.side).into_data())
                .try_to_vec()
                .unwrap_or_default()
        };
        let (said, drawn) = (features(log_probs.exp()), features(self.spread.clone()));
        let shown: Vec<f32> = (self.drawn.clone().into_data().try_to_vec()).unwrap_or_default();
        let width = crate::model::OBJECT_POINT_FEATURES;
        (said.chunks_exact(width).zip(drawn.chunks_exact(width)))
            .take(n * p)
            .enumerate()
            .map(|(i, (a, b))| {
                let distance = (a[0] - b[0]).hypot(a[1] - b[1]);
                let heading =
                    (shown.get(i) == Some(&1.0) && b[2].hypot(b[3]) >= ELONGATED).then(|| {
                        // The pairs are of 2θ: half their angle apart is the blobs'.
                        let d =
                            (a[3].atan2(a[2]) - b[3].atan2(b[2])).rem_euclid(std::f32::consts::TAU);
                        d.min(std::f32::consts::TAU - d).to_degrees() / 2.0
                    });
                (distance, heading)
            })
            .collect()
    }
}

/// How a training sample's joint input is altered (none for validation).
#[derive(Debug, Clone, Copy, Default)]
struct JointAugment {
    /// Zero the joint input.
    drop: bool,
    /// Added to the 7 arm joints, rad.
    offset_rad: [f32; 7],
}

/// The samples `items` as tensors, each's joints altered by `augment[n]` if given, each's
/// joint loss weighted by `operator_weights[its operator]` if given.
fn make_batch(
    cache: &Cache,
    items: &[(usize, usize)],
    arch: &VtcnConfig,
    augment: &[JointAugment],
    operator_weights: Option<&[f32]>,
    goals: &TaskGoals,
    device: &Device,
) -> Batch {
    let history = arch.history;
    let motion = arch.kind.predicts_joints();
    let h = &cache.header;
    let (s, t, f) = (h.input_px, h.target_px, h.facts.len());
    let width = arch.conditions();
    let mut condition = vec![0f32; items.len() * width];
    let mut targets = Vec::with_capacity(items.len() * 9);
    let mut target_raw = Vec::new();
    let b = items.len();
    let mut rgb = Vec::with_capacity(b * history * 3 * s * s);
    let mut joints = Vec::with_capacity(b * history * 9);
    let mut labels = Vec::with_capacity(b * f);
    let mut label_bits = Vec::with_capacity(b * f);
    let mut depth = Vec::with_capacity(b * t * t);
    let mut seg = vec![0f32; b * SEG_CLASSES * t * t];
    let pose = arch.kind == ModelKind::Pose;
    let mut pose_raw = Vec::new();
    let aux = if motion { arch.pose_aux } else { 0 };
    let mut aux_raw = Vec::new();
    let mut frame_segs: Vec<&[u8]> = Vec::new();
    for (n, &(e, i)) in items.iter().enumerate() {
        for r in cache.history(e, i, history) {
            let v = cache.frame(r);
            rgb.extend(v.rgb.iter().map(|&p| p as f32 / 255.0));
            if arch.fine_object_points {
                frame_segs.push(v.points_seg);
            } else if !arch.object_points.is_empty() {
                frame_segs.push(v.seg);
            }
            let a = augment.get(n).copied().unwrap_or_default();
            joints.extend((0..9).map(|k| {
                let q = v.joints[k] as f32 + if k < 7 { a.offset_rad[k] } else { 0.0 };
                if a.drop { 0.0 } else { q * JOINT_SCALE[k] }
            }));
        }
        let first = cache.header.episodes[e].first;
        let v = cache.frame(first + i);
        labels.extend(v.labels.iter().map(|&l| l as f32));
        label_bits.extend_from_slice(v.labels);
        if pose {
            // Only samples with finite targets are given to it (`samples_of`).
            pose_raw.extend(&v.pose);
        }
        if aux > 0 {
            // `train` checked that the cache has this many entries.
            aux_raw.extend((0..aux).map(|k| v.pose.get(k).copied().unwrap_or(f32::NAN)));
        }
        // Only samples with a target are given to the low level (`samples_of`).
        let (op, q) = v.target.unwrap_or((0, v.joints));
        let now = v.joints;
        // The low level reconstructs the scene at its operator's end.
        let aux = if motion {
            cache.frame(first + v.target_record)
        } else {
            v
        };
        depth.extend(aux.depth.iter().map(|&d| d as f32 / 255.0));
        for (p, &c) in aux.seg.iter().enumerate() {
            seg[n * SEG_CLASSES * t * t + c as usize * t * t + p] = 1.0;
        }
        if motion {
            let row = &mut condition[n * width..(n + 1) * width];
            match arch.kind {
                ModelKind::Single => {
                    // `train` checked that every episode's task has its goal here.
                    let goal = goals.get(&cache.header.episodes[e].task);
                    for (x, &bit) in row.iter_mut().zip(goal.into_iter().flatten()) {
                        *x = bit as u8 as f32;
                    }
                }
                _ => {
                    if let Some(x) = row.get_mut(op) {
                        *x = 1.0;
                    }
                }
            }
            targets.extend(arch.joint_head_targets(&q, &now));
            target_raw.push((op, q, now));
        }
    }
    let joint_weights = operator_weights.filter(|_| motion).map(|w| {
        let per_sample: Vec<f32> = target_raw
            .iter()
            .map(|&(op, _, _)| w.get(op).copied().unwrap_or(1.0))
            .collect();
        Tensor::from_data(TensorData::new(per_sample, [b, 1]), device)
    });
    Batch {
        rgb: Tensor::from_data(TensorData::new(rgb, [b * history, 3, s, s]), device),
        joints: Tensor::from_data(TensorData::new(joints, [b * history, 9]), device),
        labels: Tensor::from_data(TensorData::new(labels, [b, f]), device),
        label_bits,
        depth: Tensor::from_data(TensorData::new(depth, [b, 1, t, t]), device),
        seg_onehot: Tensor::from_data(TensorData::new(seg, [b, SEG_CLASSES, t, t]), device),
        size: b,
        conditions: motion
            .then(|| Tensor::from_data(TensorData::new(condition, [b, width]), device)),
        targets: motion.then(|| {
            Tensor::from_data(TensorData::new(targets, [b, arch.joint_targets()]), device)
        }),
        now: (motion && arch.hold_gate).then(|| {
            let now: Vec<f32> = target_raw
                .iter()
                .flat_map(|(_, _, now)| (0..9).map(|k| now[k] as f32 * JOINT_SCALE[k]))
                .collect();
            Tensor::from_data(TensorData::new(now, [b, 9]), device)
        }),
        target_raw,
        pose_aux: (aux > 0).then(|| {
            let known = |x: &f32| x.is_finite();
            let values = aux_raw.iter().map(|x| if known(x) { *x } else { 0.0 });
            let mask = aux_raw.iter().map(|x| known(x) as u8 as f32);
            (
                Tensor::from_data(TensorData::new(values.collect(), [b, aux]), device),
                Tensor::from_data(TensorData::new(mask.collect(), [b, aux]), device),
            )
        }),
        aux_raw,
        object_masks: (!arch.object_points.is_empty())
            .then(|| ObjectMasks::of(&frame_segs, &arch.object_points, arch.points_px(), device)),
        pose: pose.then(|| {
            let width = arch.pose_outputs;
            Tensor::from_data(TensorData::new(pose_raw.clone(), [b, width]), device)
        }),
        pose_raw,
        joint_weights,
    }
}

/// The object points' divergence alone ([`TrainOptions::points_only`]), its terms.
fn points_loss(model: &Vtcn, batch: &Batch) -> (Tensor<1>, Loss) {
    let device = batch.rgb.device();
    let points = match (
        model.object_log_probs(batch.rgb.clone()),
        &batch.object_masks,
    ) {
        (Some(said), Some(masks)) => masks.divergence(said),
        _ => Tensor::<1>::zeros([1], &device),
    };
    let value = points.clone().into_scalar::<f32>() as f64;
    let terms = Loss {
        total: value,
        object_points: value,
        ..Loss::default()
    };
    (points, terms)
}

/// The loss of `model` on `batch` (`noise`: the latent's reparameterization noise;
/// `pos_weight` `[1, facts]`: the weight of each fact's positives; `pose_aux_weight`: the
/// auxiliary pose head's, [`TrainOptions::pose_aux`]), as a tensor (for the backward
/// pass), its terms, the predicate probabilities (the low level: its scaled joints), and
/// the auxiliary pose head's answers and the object points' log-probabilities if it has
/// them.
fn loss(
    model: &Vtcn,
    batch: &Batch,
    noise: Tensor<2>,
    pos_weight: &Tensor<2>,
    hand_loss: Option<&HandLoss>,
    pose_aux_weight: f32,
    object_points_weight: f32,
) -> (Tensor<1>, Loss, Tensor<2>, Heads) {
    let out = model.forward(
        batch.rgb.clone(),
        batch.joints.clone(),
        batch.conditions.clone(),
        noise,
    );
    let x = out.logits;
    let device = x.device();
    let zero = || Tensor::<1>::zeros([1], &device);
    let mut hand = zero();
    // The auxiliary pose head's MSE over the entries the frames have.
    let aux = match (&out.pose_aux, &batch.pose_aux) {
        (Some(said), Some((truth, mask))) => {
            let known = mask.clone().sum().clamp_min(1.0);
            ((said.clone() - truth.clone()).square() * mask.clone()).sum() / known
        }
        _ => zero(),
    };
    let points = match (&out.object_log_probs, &batch.object_masks) {
        (Some(said), Some(masks)) => masks.divergence(said.clone()),
        _ => zero(),
    };
    let (pred, joints, pose) = match (&batch.targets, &batch.pose) {
        // The low level: the joints at the operator's end.
        (Some(q), _) => {
            let answer = match &batch.now {
                Some(now) => hold_gated(x.clone(), now.clone()),
                None => x.clone(),
            };
            let weighed = |t: Tensor<2>| match &batch.joint_weights {
                Some(w) => t * w.clone(),
                None => t,
            };
            if let Some(h) = hand_loss {
                // An absolute answer's arm joints are in rad (their scale is 1; `train`
                // refuses a residual head with a hand loss).
                let [b, _] = answer.dims();
                let (said, said_r) =
                    (h.chain).poses(answer.clone().slice([0..b, 0..h.chain.joints_read()]));
                let (mut truth, mut truth_r) = (Vec::new(), Vec::new());
                for (_, q, _) in &batch.target_raw {
                    let (p, r) = h.chain.pose(q);
                    truth.extend(p.map(|v| v as f32));
                    truth_r.extend(r.iter().flatten().map(|&v| v as f32));
                }
                let truth = Tensor::<2>::from_data(TensorData::new(truth, [b, 3]), &device);
                let mut squared = (said - truth).square().sum_dim(1);
                if h.lever_m > 0.0 {
                    let truth_r =
                        Tensor::<3>::from_data(TensorData::new(truth_r, [b, 3, 3]), &device);
                    // Column k of a rotation is the tool's k-th axis; a point `lever_m`
                    // along it moves by lever_m times the axis' change.
                    let axis = |r: &Tensor<3>, k: usize| r.clone().slice([0..b, 0..3, k..k + 1]);
                    let apart = |a: Tensor<3>, c: Tensor<3>| {
                        (a - c).square().sum_dim(1).reshape([b, 1]) * (h.lever_m * h.lever_m) as f32
                    };
                    let approach = apart(axis(&said_r, 2), axis(&truth_r, 2));
                    let (said_y, truth_y) = (axis(&said_r, 1), axis(&truth_r, 1));
                    let fingers = apart(said_y.clone(), truth_y.clone())
                        .min_pair(apart(said_y, truth_y.neg()));
                    squared = squared + approach + fingers;
                }
                hand = weighed(squared).mean();
            }
            let squared = weighed((answer - q.clone()).square());
            (zero(), squared.mean(), zero())
        }
        // The pose estimator: MSE on the regressed entries, cross-entropy on the
        // detections (the last `pose_binary`).
        (_, Some(y)) => {
            let [b, width] = x.dims();
            let c = width - model.config().pose_binary;
            let mse = (x.clone().slice([0..b, 0..c]) - y.clone().slice([0..b, 0..c]))
                .square()
                .mean();
            let bce = if c < width {
                bce(
                    x.clone().slice([0..b, c..width]),
                    y.clone().slice([0..b, c..width]),
                    None,
                )
            } else {
                zero()
            };
            (bce, zero(), mse)
        }
        _ => (
            bce(x.clone(), batch.labels.clone(), Some(pos_weight)),
            zero(),
            zero(),
        ),
    };
    let depth = (sigmoid(out.depth_logits) - batch.depth.clone())
        .square()
        .mean();
    let seg = (batch.seg_onehot.clone() * log_softmax(out.seg_logits, 1))
        .sum_dim(1)
        .mean()
        .neg();
    let kl = ((out.log_var.clone() + 1.0) - out.mean.clone().square() - out.log_var.exp())
        .sum_dim(1)
        .mean()
        * -0.5;
    let total = depth.clone() * LAMBDA_DEPTH
        + seg.clone() * LAMBDA_SEG
        + pred.clone() * LAMBDA_PRED
        + joints.clone() * LAMBDA_JOINTS
        + pose.clone() * LAMBDA_POSE
        + hand.clone() * hand_loss.map_or(0.0, |h| h.weight_per_m2 as f32)
        + aux.clone() * pose_aux_weight
        + points.clone() * object_points_weight
        + kl.clone() * LAMBDA_KL;
    let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>() as f64;
    let terms = Loss {
        total: scalar(&total),
        depth: scalar(&depth),
        seg: scalar(&seg),
        pred: scalar(&pred),
        kl: scalar(&kl),
        joints: scalar(&joints),
        pose: scalar(&pose),
        hand: scalar(&hand),
        pose_aux: scalar(&aux),
        object_points: scalar(&points),
        // Validation's alone, from its per-point sums.
        object_points_px: 0.0,
    };
    let answers = if batch.targets.is_some() || batch.pose.is_some() {
        x
    } else {
        sigmoid(x)
    };
    let heads = Heads {
        pose_aux: out.pose_aux,
        object_log_probs: out.object_log_probs,
    };
    (total, terms, answers, heads)
}

/// The outputs of a network's auxiliary parts that validation measures.
struct Heads {
    pose_aux: Option<Tensor<2>>,
    object_log_probs: Option<Tensor<3>>,
}

/// Binary cross-entropy of logits `x` against 0/1 targets `y`, positives weighted by
/// `pos_weight` `[1, width]` if given, in the stable form: w y log(1 + e^-x) + (1 - y)
/// log(1 + e^x), log(1 + e^±x) = log(1 + e^-|x|) + max(±x, 0).
fn bce(x: Tensor<2>, y: Tensor<2>, pos_weight: Option<&Tensor<2>>) -> Tensor<1> {
    let tail = softplus(x.clone().abs().neg(), 1.0);
    let positive = y.clone() * (tail.clone() + relu(x.clone().neg()));
    let positive = match pos_weight {
        Some(w) => w.clone() * positive,
        None => positive,
    };
    (positive + (y.neg() + 1.0) * (tail + relu(x))).mean()
}

/// All `(episode, frame)` samples of the given episodes; for the low level, those where
/// an operator runs (the only ones with a target).
pub fn samples_of(cache: &Cache, episodes: &[usize], kind: ModelKind) -> Vec<(usize, usize)> {
    let all = episodes
        .iter()
        .flat_map(|&e| (0..cache.header.episodes[e].len).map(move |i| (e, i)));
    match kind {
        ModelKind::Perception => all.collect(),
        ModelKind::Motion | ModelKind::Single => all
            .filter(|&(e, i)| {
                let v = cache.frame(cache.header.episodes[e].first + i);
                v.target
                    .is_some_and(|(_, q)| q.iter().all(|x| x.is_finite()))
            })
            .collect(),
        ModelKind::Pose => all
            .filter(|&(e, i)| {
                let v = cache.frame(cache.header.episodes[e].first + i);
                !v.pose.is_empty() && v.pose.iter().all(|x| x.is_finite())
            })
            .collect(),
    }
}

/// Each ground operator's weight in the joint loss (indexed as the cache's operator
/// table): its count among `samples` to the power `-balance`, scaled so that the weights'
/// mean over `samples` is 1 (see [`TrainOptions::operator_balance`]).
pub fn operator_weights(cache: &Cache, samples: &[(usize, usize)], balance: f64) -> Vec<f32> {
    let mut count = vec![0usize; cache.header.operators.len()];
    for &(e, i) in samples {
        let v = cache.frame(cache.header.episodes[e].first + i);
        if let Some(c) = v.target.and_then(|(op, _)| count.get_mut(op)) {
            *c += 1;
        }
    }
    let raw: Vec<f64> = count
        .iter()
        .map(|&n| {
            if n == 0 {
                0.0
            } else {
                (n as f64).powf(-balance)
            }
        })
        .collect();
    let total: f64 = count.iter().zip(&raw).map(|(&n, &w)| n as f64 * w).sum();
    let seen: usize = count.iter().sum();
    let scale = if total > 0.0 {
        seen as f64 / total
    } else {
        1.0
    };
    raw.iter().map(|&w| (w * scale) as f32).collect()
}

fn every_frame() -> f64 {
    1.0
}

/// `samples` less those whose arm has arrived at its operator's end (see
/// [`TrainOptions::arrived_rad`]; `arrived_rad <= 0` keeps all). An operator's run is its
/// episode's frames with the same end record; its start distance is that of its first
/// frame in `samples`.
pub fn leave_out_arrived(
    cache: &Cache,
    samples: &[(usize, usize)],
    arrived_rad: f64,
) -> Vec<(usize, usize)> {
    low_level_frames(cache, samples, arrived_rad, 1.0)
}

/// `samples` whose arm has covered at most `max_progress` of the way its operator's run
/// started at (the distance left at least `1 - max_progress` of the first frame's; runs
/// as in [`leave_out_arrived`]): 0 keeps each run's frames before the arm has moved
/// towards its end, which show where the target is only in the image; 1 keeps all.
pub fn early_in_their_run(
    cache: &Cache,
    samples: &[(usize, usize)],
    max_progress: f64,
) -> Vec<(usize, usize)> {
    low_level_frames(cache, samples, 0.0, max_progress)
}

/// [`leave_out_arrived`] and [`early_in_their_run`] in one pass over the cache (the
/// distances read once); either off (`arrived_rad <= 0`, `max_progress >= 1`) keeps what
/// it would, both off copies `samples`.
fn low_level_frames(
    cache: &Cache,
    samples: &[(usize, usize)],
    arrived_rad: f64,
    max_progress: f64,
) -> Vec<(usize, usize)> {
    if arrived_rad <= 0.0 && max_progress >= 1.0 {
        return samples.to_vec();
    }
    let arrived = |d: f64, start: f64| d < arrived_rad && d < 0.5 * start;
    let early = |d: f64, start: f64| d >= (1.0 - max_progress) * start;
    (samples.iter().zip(distances_left(cache, samples)))
        .filter(|&(_, (d, start))| !arrived(d, start) && early(d, start))
        .map(|(&s, _)| s)
        .collect()
}

/// Per sample: the arm's distance left to its operator's end (the largest of the 7 arm
/// joints' differences, rad; 0 without a target) and that of its run's first sample.
fn distances_left(cache: &Cache, samples: &[(usize, usize)]) -> Vec<(f64, f64)> {
    let left: Vec<(usize, f64)> = samples
        .iter()
        .map(|&(e, i)| {
            let v = cache.frame(cache.header.episodes[e].first + i);
            let d = v.target.map_or(0.0, |(_, q)| {
                (0..7)
                    .map(|k| (q[k] - v.joints[k]).abs())
                    .fold(0.0, f64::max)
            });
            (v.target_record, d)
        })
        .collect();
    let mut start: BTreeMap<(usize, usize), f64> = BTreeMap::new();
    for (&(e, _), &(run, d)) in samples.iter().zip(&left) {
        start.entry((e, run)).or_insert(d);
    }
    (samples.iter().zip(&left))
        .map(|(&(e, _), &(run, d))| (d, start[&(e, run)]))
        .collect()
}

/// Each fact's weight on its positives: `sqrt(negatives / positives)` over `samples`,
/// clamped to `[1, max]`.
pub fn positive_weights(cache: &Cache, samples: &[(usize, usize)], max: f64) -> Vec<f32> {
    let f = cache.header.facts.len();
    let mut pos = vec![0usize; f];
    for &(e, i) in samples {
        let v = cache.frame(cache.header.episodes[e].first + i);
        for (k, &l) in v.labels.iter().enumerate() {
            pos[k] += (l != 0) as usize;
        }
    }
    let n = samples.len().max(1) as f64;
    pos.iter()
        .map(|&p| {
            let p = (p as f64).max(1.0);
            ((n - p).max(0.0) / p).sqrt().clamp(1.0, max.max(1.0)) as f32
        })
        .collect()
}

/// The validation split: by scene (the dataset's `split_by_scene`), so no scene has
/// frames on both sides and validation measures scenes the model never saw.
pub fn split(cache: &Cache, fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    // Within each group (data directory) on its own: adding a directory of new episodes
    // leaves the split of the old ones as it was, so a model fine-tuned on both is not
    // validated on scenes its starting point was trained on.
    let eps = &cache.header.episodes;
    let mut groups: Vec<usize> = eps.iter().map(|e| e.group).collect();
    groups.sort_unstable();
    groups.dedup();
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for g in groups {
        let members: Vec<usize> = (0..eps.len()).filter(|&i| eps[i].group == g).collect();
        let seeds: Vec<u64> = members.iter().map(|&i| eps[i].seed).collect();
        let (t, v) = dpdl_dataset::split_by_scene(&seeds, fraction, seed);
        train.extend(t.into_iter().map(|k| members[k]));
        val.extend(v.into_iter().map(|k| members[k]));
    }
    train.sort_unstable();
    val.sort_unstable();
    (train, val)
}

/// Validates `model` (no autodiff) on `samples`: the mean of the latent, as at run time.
pub fn validate(
    model: &Vtcn,
    cache: &Cache,
    samples: &[(usize, usize)],
    batch: usize,
    pos_weight: &[f32],
    goals: &TaskGoals,
    hand: Option<&ArmChain>,
) -> Validation {
    let device = crate::device();
    let weights = Tensor::<2>::from_data(
        TensorData::new(pos_weight.to_vec(), [1, pos_weight.len()]),
        &device,
    );
    let f = cache.header.facts.len();
    let arch = model.config().clone();
    let latent = arch.latent;
    let motion = arch.kind.predicts_joints();
    let mut joint_err = MotionSums::new(cache.header.operators.len(), hand);
    let mut pose_err = PoseSums::new(arch.pose_outputs, arch.pose_binary);
    let mut aux_err = PoseSums::new(arch.pose_aux, 0);
    let (mut tp, mut fp, mut tn, mut fneg) = (
        vec![0usize; f],
        vec![0usize; f],
        vec![0usize; f],
        vec![0usize; f],
    );
    let mut all_right = 0usize;
    let mut sum = Loss::default();
    // Per object point: the distance sum, px, and the frames drawn; the heading angles.
    let mut points_px = vec![(0f64, 0f64); arch.object_points.len()];
    let mut headings = vec![Vec::<f32>::new(); arch.object_points.len()];
    for chunk in samples.chunks(batch.max(1)) {
        let b = make_batch(cache, chunk, &arch, &[], None, goals, &device);
        let noise = Tensor::<2>::zeros([b.size, latent], &device);
        let (_, terms, probs, heads) = loss(model, &b, noise, &weights, None, 0.0, 0.0);
        sum.add(&terms, b.size as f64);
        let p = probs.into_data().try_to_vec::<f32>().unwrap_or_default();
        if let Some(aux) = heads.pose_aux {
            let said = aux.into_data().try_to_vec::<f32>().unwrap_or_default();
            aux_err.add(&said, &b.aux_raw);
        }
        if let (Some(l), Some(masks)) = (heads.object_log_probs, &b.object_masks) {
            let drawn = (masks.drawn.clone().into_data().try_to_vec::<f32>()).unwrap_or_default();
            let classes = points_px.len();
            for (i, ((d, a), w)) in masks.apart(l).into_iter().zip(&drawn).enumerate() {
                // CoordConv's [-1, 1] spans the input.
                points_px[i % classes].0 += (d * w) as f64 * arch.input_px as f64 / 2.0;
                points_px[i % classes].1 += *w as f64;
                headings[i % classes].extend(a);
            }
        }
        if motion {
            let width = arch.outputs();
            for (n, (op, q, now)) in b.target_raw.iter().enumerate() {
                let said = arch.joints_from_head(&p[n * width..(n + 1) * width], now);
                joint_err.add(*op, &said, q);
            }
            continue;
        }
        if arch.kind == ModelKind::Pose {
            pose_err.add(&p, &b.pose_raw);
            continue;
        }
        for n in 0..b.size {
            let mut right = true;
            for k in 0..f {
                let truth = b.label_bits[n * f + k] != 0;
                let said = p[n * f + k] >= 0.5;
                match (said, truth) {
                    (true, true) => tp[k] += 1,
                    (true, false) => fp[k] += 1,
                    (false, false) => tn[k] += 1,
                    (false, true) => fneg[k] += 1,
                }
                right &= said == truth;
            }
            all_right += right as usize;
        }
    }
    let frames = samples.len().max(1);
    let per_fact: Vec<FactMetrics> = (0..f)
        .map(|k| {
            let ratio = |a: usize, b: usize| if b == 0 { 1.0 } else { a as f64 / b as f64 };
            let precision = ratio(tp[k], tp[k] + fp[k]);
            let recall = ratio(tp[k], tp[k] + fneg[k]);
            FactMetrics {
                fact: cache.header.facts[k].clone(),
                accuracy: (tp[k] + tn[k]) as f64 / frames as f64,
                precision,
                recall,
                f1: if precision + recall > 0.0 {
                    2.0 * precision * recall / (precision + recall)
                } else {
                    0.0
                },
                positives: tp[k] + fneg[k],
            }
        })
        .collect();
    let with_positives: Vec<&FactMetrics> = per_fact.iter().filter(|m| m.positives > 0).collect();
    let mut mean = Loss::default();
    mean.add(&sum, 1.0 / frames as f64);
    // Every point's distance over every frame its class is drawn in.
    let (apart, drawn) = (points_px.iter()).fold((0.0, 0.0), |(a, n), (d, k)| (a + d, n + k));
    mean.object_points_px = apart / f64::max(drawn, 1.0);
    Validation {
        loss: mean,
        accuracy: per_fact.iter().map(|m| m.accuracy).sum::<f64>() / f.max(1) as f64,
        mean_f1: with_positives.iter().map(|m| m.f1).sum::<f64>()
            / with_positives.len().max(1) as f64,
        frame_accuracy: all_right as f64 / frames as f64,
        frames: samples.len(),
        per_fact,
        motion: motion.then(|| MotionMetrics {
            pose_aux: (arch.pose_aux > 0).then(|| aux_err.metrics(&cache.header.pose)),
            ..joint_err.metrics(&cache.header.operators)
        }),
        pose: (arch.kind == ModelKind::Pose).then(|| pose_err.metrics(&cache.header.pose)),
        object_points_px: points_px.iter().map(|(d, n)| d / n.max(1.0)).collect(),
        object_points_heading_deg: (headings.iter_mut())
            .map(|a| {
                a.sort_by(f32::total_cmp);
                a.get(a.len() / 2).map(|&d| d as f64)
            })
            .collect(),
    }
}

/// Sums of the pose estimator's absolute errors per entry (detections: wrong ones), over
/// the frames that have each entry's truth.
struct PoseSums {
    width: usize,
    binary: usize,
    per_entry: Vec<f64>,
    /// Per entry, the frames with its truth.
    counts: Vec<usize>,
}

impl PoseSums {
    /// For `width` entries, the last `binary` of them detections.
    fn new(width: usize, binary: usize) -> Self {
        Self {
            width,
            binary,
            per_entry: vec![0.0; width],
            counts: vec![0; width],
        }
    }

    /// A batch's outputs (detections as logits) and targets, row after row.
    fn add(&mut self, said: &[f32], truth: &[f32]) {
        let c = self.width - self.binary;
        for (s, t) in said
            .chunks_exact(self.width)
            .zip(truth.chunks_exact(self.width))
        {
            for k in (0..self.width).filter(|&k| t[k].is_finite()) {
                self.per_entry[k] += if k < c {
                    (s[k] - t[k]).abs() as f64
                } else {
                    ((s[k] >= 0.0) != (t[k] >= 0.5)) as u8 as f64
                };
                self.counts[k] += 1;
            }
        }
    }

    fn metrics(&self, names: &[String]) -> PoseMetrics {
        let c = self.width - self.binary;
        let mean: Vec<f64> = (self.per_entry.iter().zip(&self.counts))
            .map(|(s, &n)| s / n.max(1) as f64)
            .collect();
        PoseMetrics {
            regression_mean_abs: mean[..c].iter().sum::<f64>() / c.max(1) as f64,
            detection_accuracy: 1.0 - mean[c..].iter().sum::<f64>() / self.binary.max(1) as f64,
            per_entry: mean
                .iter()
                .enumerate()
                .map(|(k, &m)| EntryError {
                    entry: names.get(k).cloned().unwrap_or_else(|| format!("#{k}")),
                    mean_abs: m,
                })
                .collect(),
        }
    }
}

/// The distance of an angle difference (rad) to the nearest whole number of half turns.
fn off_half_turns(diff_rad: f64) -> f64 {
    let pi = std::f64::consts::PI;
    (diff_rad - pi * (diff_rad / pi).round()).abs()
}

/// Sums of the low level's absolute joint errors, overall and per operator, and the
/// hand's errors when the kinematics are known.
struct MotionSums<'a> {
    per_joint: [f64; 9],
    samples: usize,
    /// Per ground operator: (samples, sum of each arm joint's absolute error).
    per_operator: Vec<(usize, [f64; 7])>,
    hand: Option<&'a ArmChain>,
    /// Per ground operator: its samples' hand errors (empty without `hand`).
    hand_errors: Vec<HandErrors>,
}

/// Each sample's hands.
type HandErrors = Vec<HandSample>;

impl<'a> MotionSums<'a> {
    fn new(operators: usize, hand: Option<&'a ArmChain>) -> Self {
        Self {
            per_joint: [0.0; 9],
            samples: 0,
            per_operator: vec![(0, [0.0; 7]); operators],
            hand,
            hand_errors: vec![Vec::new(); operators],
        }
    }

    fn add(&mut self, op: usize, said: &[f64; 9], truth: &[f64; 9]) {
        let mut abs: [f64; 9] = std::array::from_fn(|k| (said[k] - truth[k]).abs());
        // The fingers are symmetric: the wrist half a turn off is the same grasp.
        abs[WRIST] = off_half_turns(abs[WRIST]);
        for (sum, a) in self.per_joint.iter_mut().zip(abs) {
            *sum += a;
        }
        self.samples += 1;
        if let Some(o) = self.per_operator.get_mut(op) {
            o.0 += 1;
            for (sum, a) in o.1.iter_mut().zip(abs) {
                *sum += a;
            }
        }
        if let (Some(chain), Some(e)) = (self.hand, self.hand_errors.get_mut(op)) {
            let ((said_m, ra), (truth_m, rb)) = (chain.pose(said), chain.pose(truth));
            e.push(HandSample {
                said_m,
                truth_m,
                angle_deg: grasp_angle_deg(&ra, &rb),
            });
        }
    }

    /// The figures, operators grouped by their action schema (`approach-obj` for
    /// `(approach-obj sugar_box)` and `(approach-obj potted_meat_can)`).
    fn metrics(&self, operators: &[String]) -> MotionMetrics {
        let n = self.samples.max(1) as f64;
        let per_joint_abs: Vec<f64> = self.per_joint.iter().map(|s| s / n).collect();
        let mut schemas: Vec<(String, usize, [f64; 7], HandErrors)> = Vec::new();
        for ((name, &(count, sum)), hand) in operators
            .iter()
            .zip(&self.per_operator)
            .zip(&self.hand_errors)
        {
            if count == 0 {
                continue;
            }
            let schema = name
                .trim_start_matches('(')
                .split([' ', ')'])
                .next()
                .unwrap_or(name)
                .to_string();
            match schemas.iter_mut().find(|s| s.0 == schema) {
                Some(s) => {
                    s.1 += count;
                    for (total, add) in s.2.iter_mut().zip(sum) {
                        *total += add;
                    }
                    s.3.extend(hand);
                }
                None => schemas.push((schema, count, sum, hand.clone())),
            }
        }
        MotionMetrics {
            hand: HandError::of(&self.hand_errors.concat()),
            pose_aux: None,
            arm_mean_abs_rad: per_joint_abs[..7].iter().sum::<f64>() / 7.0,
            per_joint_abs,
            per_operator: schemas
                .into_iter()
                .map(|(operator, samples, sum, hand)| {
                    let per_joint_abs_rad: Vec<f64> =
                        sum.iter().map(|s| s / samples.max(1) as f64).collect();
                    OperatorError {
                        operator,
                        samples,
                        arm_mean_abs_rad: per_joint_abs_rad.iter().sum::<f64>() / 7.0,
                        per_joint_abs_rad,
                        hand: HandError::of(&hand),
                    }
                })
                .collect(),
        }
    }
}

fn json_io<T: Serialize>(value: &T, path: &Path) -> Result<(), VtcnError> {
    let text = serde_json::to_string_pretty(value).map_err(|e| VtcnError::Format {
        path: path.to_path_buf(),
        why: e.to_string(),
    })?;
    // Write then rename: a run stopped mid-write leaves the previous state whole.
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text)
        .and_then(|_| std::fs::rename(&tmp, path))
        .map_err(|source| VtcnError::Io {
            path: path.to_path_buf(),
            source,
        })
}

/// Trains on `cache`, writing `out/checkpoint/` after every epoch and `out/best.bpk` (the
/// weights of the epoch with the best validation mean F1). With `resume` and a
/// checkpoint in `out`, continues after its last epoch (the options must be the same).
pub fn train(
    cache: &Cache,
    out: &Path,
    options: &TrainOptions,
    resume: bool,
    on: &mut dyn FnMut(Event),
) -> Result<TrainState, VtcnError> {
    let arch = &options.architecture;
    arch.validate().map_err(VtcnError::Model)?;
    if let Some(h) = &options.hand_loss {
        h.check(arch).map_err(VtcnError::Model)?;
    }
    let (theirs, ours) = match arch.kind {
        ModelKind::Perception => (cache.header.facts.len(), arch.facts),
        ModelKind::Motion => (cache.header.operators.len(), arch.operators),
        ModelKind::Single => (cache.header.facts.len(), arch.goal_facts),
        ModelKind::Pose => (cache.header.pose.len(), arch.pose_outputs),
    };
    if theirs != ours {
        return Err(VtcnError::FactTable {
            what: "the cache".into(),
            theirs,
            ours,
        });
    }
    if arch.pose_aux > cache.header.pose.len() {
        return Err(VtcnError::Model(format!(
            "the auxiliary pose head has {} entries; the cache's frames have {} pose entries",
            arch.pose_aux,
            cache.header.pose.len()
        )));
    }
    if options.points_only && (arch.object_points.is_empty() || options.object_points <= 0.0) {
        return Err(VtcnError::Model(
            "training the object points alone needs a network with them and their loss".into(),
        ));
    }
    if options.object_points > 0.0 && arch.object_points.is_empty() {
        return Err(VtcnError::Model(
            "an object points' loss needs a network with object points".into(),
        ));
    }
    if arch.fine_object_points && cache.header.points_px != arch.input_px {
        return Err(VtcnError::Model(format!(
            "object points at the input's resolution are learned from a segmentation of {} px; the cache's is {} px (0: none)",
            arch.input_px, cache.header.points_px
        )));
    }
    if !arch.object_points.is_empty()
        && !arch.fine_object_points
        && cache.header.target_px != arch.target_px()
    {
        return Err(VtcnError::Model(format!(
            "object points are learned from segmentation targets of {} px (half the input); the cache's are {} px",
            arch.target_px(),
            cache.header.target_px
        )));
    }
    if options.pose_aux > 0.0 && arch.pose_aux == 0 {
        return Err(VtcnError::Model(
            "an auxiliary pose loss needs a network with an auxiliary pose head".into(),
        ));
    }
    if arch.kind == ModelKind::Single {
        let f = cache.header.facts.len();
        for e in &cache.header.episodes {
            match options.task_goals.get(&e.task) {
                Some(g) if g.len() == f => {}
                Some(g) => {
                    return Err(VtcnError::Model(format!(
                        "the goal of task {} has {} bits; the cache's fact table has {f} facts",
                        e.task,
                        g.len()
                    )));
                }
                None => {
                    return Err(VtcnError::Model(format!(
                        "no goal given for task {} (episode {})",
                        e.task, e.file
                    )));
                }
            }
        }
    }
    if arch.input_px != cache.header.input_px
        || arch.target_px() != cache.header.target_px
        || arch.crop != cache.header.crop
    {
        return Err(VtcnError::Model(format!(
            "the cache holds {} px frames of {:?} with {} px targets; the network wants {} of {:?} and {}",
            cache.header.input_px,
            cache.header.crop,
            cache.header.target_px,
            arch.input_px,
            arch.crop,
            arch.target_px()
        )));
    }
    let ckpt = out.join("checkpoint");
    std::fs::create_dir_all(&ckpt).map_err(|source| VtcnError::Io {
        path: ckpt.clone(),
        source,
    })?;
    let device = crate::device().autodiff();
    device.seed(options.seed);
    let mut model = Vtcn::new(arch, &device);
    let mut optim: ModuleOptimizer = AdamConfig::new().init();
    let state_path = ckpt.join("state.json");
    let (train_eps, val_eps) = split(cache, options.validation_fraction, options.seed);
    let mut state = TrainState {
        options: options.clone(),
        validation_episodes: val_eps.clone(),
        history: Vec::new(),
        best_epoch: 0,
    };
    if let Some(init) = &options.init {
        load_weights(&mut model, init)?;
    }
    if resume && state_path.exists() {
        let saved: TrainState = crate::read_json(&state_path)?;
        let same = TrainOptions {
            epochs: options.epochs,
            ..saved.options.clone()
        };
        if &same != options {
            return Err(VtcnError::Model(format!(
                "{} was trained with other options ({:?}); resume with the same ones (only --epochs may grow)",
                state_path.display(),
                saved.options
            )));
        }
        load_weights(&mut model, &ckpt.join("model.bpk"))?;
        optim = optim
            .load(ckpt.join("optim.bpk"))
            .map_err(|e| VtcnError::Format {
                path: ckpt.join("optim.bpk"),
                why: format!("{e:?}"),
            })?;
        state = TrainState {
            options: options.clone(),
            ..saved
        };
    }
    let mut train_samples = samples_of(cache, &train_eps, arch.kind);
    let mut val_samples = samples_of(cache, &val_eps, arch.kind);
    if arch.kind.predicts_joints() {
        let (arrived, early) = (options.arrived_rad, options.max_progress);
        train_samples = low_level_frames(cache, &train_samples, arrived, early);
        // Validation keeps the arrived frames, but not the late ones of a model that is
        // asked only early.
        val_samples = early_in_their_run(cache, &val_samples, early);
    }
    let operator_weights = (arch.kind.predicts_joints() && options.operator_balance > 0.0)
        .then(|| operator_weights(cache, &train_samples, options.operator_balance));
    let pos_weight = positive_weights(cache, &train_samples, options.pos_weight_max);
    let weights = Tensor::<2>::from_data(
        TensorData::new(pos_weight.clone(), [1, pos_weight.len()]),
        &device,
    );
    let steps = train_samples.len().div_ceil(options.batch.max(1));
    let first = state.history.len() + 1;
    on(Event::Start {
        epoch: first,
        steps,
        train_samples: train_samples.len(),
        validation_samples: val_samples.len(),
    });
    for epoch in first..=options.epochs {
        let t0 = std::time::Instant::now();
        let mut order = train_samples.clone();
        let mut rng = SplitMix(options.seed ^ (epoch as u64).wrapping_mul(0xA076_1D64_78BD_642F));
        for i in (1..order.len()).rev() {
            let j = (rng.next() % (i as u64 + 1)) as usize;
            order.swap(i, j);
        }
        device.seed(options.seed.wrapping_add(epoch as u64));
        let mut sum = Loss::default();
        for (step, chunk) in order.chunks(options.batch.max(1)).enumerate() {
            let augment: Vec<JointAugment> = chunk
                .iter()
                .map(|_| JointAugment {
                    drop: rng.unit() < options.joint_dropout,
                    offset_rad: std::array::from_fn(|_| {
                        (rng.normal() * options.joint_noise_rad) as f32
                    }),
                })
                .collect();
            let b = make_batch(
                cache,
                chunk,
                arch,
                &augment,
                operator_weights.as_deref(),
                &options.task_goals,
                &device,
            );
            let noise = Tensor::<2>::random(
                [b.size, arch.latent],
                Distribution::Normal(0.0, 1.0),
                &device,
            );
            let (total, terms) = if options.points_only {
                points_loss(&model, &b)
            } else {
                let (total, terms, _, _) = loss(
                    &model,
                    &b,
                    noise,
                    &weights,
                    options.hand_loss.as_ref(),
                    options.pose_aux as f32,
                    options.object_points as f32,
                );
                (total, terms)
            };
            let grads = GradientsParams::from_grads(total.backward(), &model);
            model = optim.step(options.lr, model, grads);
            sum.add(&terms, b.size as f64);
            on(Event::Step {
                epoch,
                step: step + 1,
                loss: &terms,
                samples: b.size,
            });
        }
        let train_s = t0.elapsed().as_secs_f64();
        on(Event::Validating { epoch });
        let validation = validate(
            &model.valid(),
            cache,
            &val_samples,
            options.batch.max(1) * 2,
            &pos_weight,
            &options.task_goals,
            // With a hand loss the chain is known: the validation says the hand's error.
            options.hand_loss.as_ref().map(|h| &h.chain),
        );
        let mut train = Loss::default();
        train.add(&sum, 1.0 / train_samples.len().max(1) as f64);
        let record = EpochRecord {
            epoch,
            train,
            wall_s: t0.elapsed().as_secs_f64(),
            samples_per_s: train_samples.len() as f64 / train_s.max(1e-9),
            validation,
        };
        let best_so_far = options.points_only
            || (state.history.iter()).all(|r| r.validation.score() < record.validation.score());
        if best_so_far {
            save_weights(&model, &out.join("best.bpk"))?;
            state.best_epoch = epoch;
        }
        save_weights(&model, &ckpt.join("model.bpk"))?;
        optim
            .save(ckpt.join("optim.bpk"))
            .map_err(|e| VtcnError::Format {
                path: ckpt.join("optim.bpk"),
                why: format!("{e:?}"),
            })?;
        state.history.push(record);
        json_io(&state, &state_path)?;
        on(Event::Epoch(state.history.last().expect("just pushed")));
    }
    Ok(state)
}

/// The training curves (loss terms and validation F1, or the low level's joint error, per
/// epoch) as an SVG.
pub fn plot_curves(history: &[EpochRecord], path: &Path) -> Result<(), VtcnError> {
    use plotters::prelude::*;
    let err = |e: String| VtcnError::Format {
        path: path.to_path_buf(),
        why: e,
    };
    let root = SVGBackend::new(path, (900, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let (left, right) = root.split_horizontally(450);
    let n = history.len().max(2) as f64;
    let max_loss = history
        .iter()
        .flat_map(|r| [r.train.total, r.validation.loss.total])
        .fold(1e-3f64, f64::max)
        * 1.1;
    let mut chart = ChartBuilder::on(&left)
        .caption("loss (weighted total)", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(1f64..n, 0f64..max_loss)
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("epoch")
        .draw()
        .map_err(|e| err(e.to_string()))?;
    let series = |f: &dyn Fn(&EpochRecord) -> f64| -> Vec<(f64, f64)> {
        history.iter().map(|r| (r.epoch as f64, f(r))).collect()
    };
    chart
        .draw_series(LineSeries::new(
            series(&|r| r.train.total),
            BLUE.stroke_width(2),
        ))
        .map_err(|e| err(e.to_string()))?
        .label("train")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    chart
        .draw_series(LineSeries::new(
            series(&|r| r.validation.loss.total),
            RED.stroke_width(2),
        ))
        .map_err(|e| err(e.to_string()))?
        .label("validation")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(e.to_string()))?;
    let mut chart = ChartBuilder::on(&right)
        .caption("validation", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(1f64..n, 0f64..1.0)
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("epoch")
        .draw()
        .map_err(|e| err(e.to_string()))?;
    type Line<'a> = (&'a str, RGBColor, &'a dyn Fn(&EpochRecord) -> f64);
    let motion = history.iter().any(|r| r.validation.motion.is_some());
    let pose = history.iter().any(|r| r.validation.pose.is_some());
    let lines: Vec<Line> = if pose {
        vec![
            ("mean |error| of the poses", RGBColor(214, 39, 40), &|r| {
                r.validation
                    .pose
                    .as_ref()
                    .map_or(0.0, |p| p.regression_mean_abs)
            }),
            ("detection accuracy", RGBColor(44, 160, 44), &|r| {
                r.validation
                    .pose
                    .as_ref()
                    .map_or(0.0, |p| p.detection_accuracy)
            }),
        ]
    } else if motion {
        vec![("arm mean |error|, rad", RGBColor(214, 39, 40), &|r| {
            r.validation
                .motion
                .as_ref()
                .map_or(0.0, |m| m.arm_mean_abs_rad)
        })]
    } else {
        vec![
            ("mean F1", RGBColor(44, 160, 44), &|r| r.validation.mean_f1),
            ("mean accuracy", RGBColor(31, 119, 180), &|r| {
                r.validation.accuracy
            }),
            ("frames all right", RGBColor(214, 39, 40), &|r| {
                r.validation.frame_accuracy
            }),
        ]
    };
    for (name, color, f) in lines {
        chart
            .draw_series(LineSeries::new(series(f), color.stroke_width(2)))
            .map_err(|e| err(e.to_string()))?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(said_x: f64, truth_x: f64) -> HandSample {
        HandSample {
            said_m: [said_x, 0.0, 0.5],
            truth_m: [truth_x, 0.0, 0.5],
            angle_deg: 0.0,
        }
    }

    #[test]
    fn the_share_followed_is_one_for_exact_answers_and_zero_for_the_targets_mean() {
        // Two targets 0.2 m apart: they spread 0.1 m about their mean.
        let exact = HandError::of(&[at(0.0, 0.0), at(0.2, 0.2)]).unwrap();
        assert!((exact.target_spread_m - 0.1).abs() < 1e-12);
        assert!((exact.explained.unwrap() - 1.0).abs() < 1e-12);
        // Always the mean hand: no better than not looking.
        let mean = HandError::of(&[at(0.1, 0.0), at(0.1, 0.2)]).unwrap();
        assert!(mean.explained.unwrap().abs() < 1e-12);
        assert!((mean.mean_m - 0.1).abs() < 1e-12);
        // Half the way from the mean to each target: three quarters of the spread.
        let half = HandError::of(&[at(0.05, 0.0), at(0.15, 0.2)]).unwrap();
        assert!((half.explained.unwrap() - 0.75).abs() < 1e-12);
        // One target (one scene): nothing to explain.
        assert_eq!(HandError::of(&[at(0.3, 0.0)]).unwrap().explained, None);
        assert_eq!(HandError::of(&[]), None);
    }

    #[test]
    fn a_points_heading_is_measured_against_its_drawn_elongated_blob_only() {
        let device = crate::device();
        let side = 8;
        // Frame 0: a bar along x (row 3, columns 1 to 6); frame 1: a single cell (no
        // direction); frame 2: the class not drawn.
        let mut seg = vec![vec![0u8; side * side]; 3];
        (1..7).for_each(|x| seg[0][3 * side + x] = 1);
        seg[1][2 * side + 2] = 1;
        let frames: Vec<&[u8]> = seg.iter().map(|s| s.as_slice()).collect();
        let masks = ObjectMasks::of(&frames, &[1], side, &device);
        // Points: along the bar's diagonal (45 degrees off it), then anything.
        let mut l = vec![-1e4f32; 3 * side * side];
        (1..5).for_each(|k| l[k * side + k] = 0.0);
        l[side * side..].iter_mut().for_each(|x| *x = 0.0);
        let l = Tensor::<3>::from_data(TensorData::new(l, [3, 1, side * side]), &device);
        let said: Vec<Option<f32>> = (masks.apart(burn::tensor::activation::log_softmax(l, 2)))
            .into_iter()
            .map(|(_, heading)| heading)
            .collect();
        assert_eq!(said.len(), 3);
        assert!((said[0].unwrap() - 45.0).abs() < 0.5, "{said:?}");
        assert_eq!(&said[1..], &[None, None]);
    }
}
