//! The V-TCN (Kase et al. 2020, Fig. 3), as the paper describes it and with the sizes chosen
//! here by measurement (README, "The learned perception"):
//!
//! 1. each frame: strided 3x3 convolutions, no pooling, the first two CoordConv (two
//!    coordinate channels added to their input);
//! 2. the 9 joint positions through one dense layer to the feature maps' channel count,
//!    tiled over the map and concatenated, then more strided convolutions: the frame's
//!    encoding;
//! 3. a convolution over the `history` encodings (the time slices), then dense layers;
//! 4. a Gaussian latent (mean, log-variance; sampled when training, the mean at run time);
//! 5. heads: one logit per ground predicate, and deconvolution decoders for depth and
//!    segmentation (auxiliary outputs, trained only).
//!
//! The low-level V-TCN (the paper's π_ll, [`ModelKind::Motion`]) is the same network with
//! the ground operator as one more input (one-hot, beside the time slices into the dense
//! layer) and the 9 joints at the operator's end as its output (in `frame::JOINT_SCALE`
//! units); its decoders reconstruct depth and segmentation at the operator's end.
//!
//! The paper's single V-TCN ([`ModelKind::Single`], the baseline with no planning domain)
//! is the low level without the operator input: the task's goal (one bit per ground fact
//! of the goal) takes the operator's place, and the network must tell from the frames
//! which step of the task it is at.
//!
//! The frame encoder is separate from the temporal head so that a running perception
//! encodes each new frame once and keeps the encoding ([`crate::Predictor`]).

use burn::module::{Module, ModuleMapper, Param};
use burn::nn::conv::{
    Conv1d, Conv1dConfig, Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig,
};
use burn::nn::{Initializer, Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::activation::{leaky_relu, log_softmax, relu, softmax};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::frame::{Crop, JOINT_SCALE, SEG_CLASSES};

/// What a V-TCN predicts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// The high level: one logit per ground predicate.
    #[default]
    Perception,
    /// The low level (π_ll): the 9 joints at the end of the given operator.
    Motion,
    /// The single V-TCN: the 9 joints at the end of the step the demonstration was at,
    /// from the frames and the task's goal alone (no operator, no arbiter).
    Single,
    /// The pose estimator of the paper's *Pose estimation* baseline: the robot base's
    /// offset, the drawer's opening, each object's centre and heading, and each object's
    /// detection (`dpdl_kitchen::pose_estimate` gives the vector's meaning), from the same
    /// frames.
    Pose,
}

impl ModelKind {
    /// Whether it predicts joints (the low level and the single V-TCN).
    pub fn predicts_joints(self) -> bool {
        matches!(self, ModelKind::Motion | ModelKind::Single)
    }

    /// The name in manifests and messages.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Perception => "perception",
            ModelKind::Motion => "motion",
            ModelKind::Single => "single",
            ModelKind::Pose => "pose",
        }
    }
}

/// Joints the low level predicts (7 arm, 2 fingers).
pub const JOINTS: usize = 9;
/// Index of the last arm joint (the wrist's turn about the hand's axis) in the joints.
pub const WRIST: usize = 6;

/// The network's shape. Stored in every model's manifest: a model is loaded by building
/// this architecture and filling in its weights. A field this build does not know is
/// refused: read without it, a newer model (a crop, say) would run as another network.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VtcnConfig {
    /// Square input size, px (the camera image is area-resampled to it).
    pub input_px: usize,
    /// Channels of the five strided convolutions (each halves the size).
    pub conv_channels: [usize; 5],
    /// Width of the dense layers after the temporal convolution.
    pub dense: usize,
    /// Size of the Gaussian latent.
    pub latent: usize,
    /// Frames in the input (the paper's N = 3).
    pub history: usize,
    /// Ground predicates (the output logits).
    pub facts: usize,
    /// Leaky ReLU (slope 0.1) in the frame encoder instead of ReLU. Measured: with ReLU
    /// the trained encoder's image path died (its encoding was the same for any image and
    /// depended on the joints alone), and a dead ReLU gets no gradient to recover. Models
    /// from before this field read it as false.
    #[serde(default)]
    pub leaky_encoder: bool,
    /// What it predicts (models from before the low level: perception).
    #[serde(default)]
    pub kind: ModelKind,
    /// Ground operators of the one-hot operator input (0: no such input, the high level).
    #[serde(default)]
    pub operators: usize,
    /// Ground facts of the goal input, one bit each (the single V-TCN; 0: no such input).
    #[serde(default)]
    pub goal_facts: usize,
    /// A joint-predicting model's head gives the target's offset from the newest frame's
    /// joints instead of the target itself, so the answer shrinks to zero as the arm
    /// arrives (the paper predicts the pose; this is measured against it in the README).
    #[serde(default)]
    pub residual: bool,
    /// The pose estimator's outputs, of which the last `pose_binary` are logits (the
    /// objects' detections) and the others regressed values (0: not a pose estimator).
    #[serde(default)]
    pub pose_outputs: usize,
    #[serde(default)]
    pub pose_binary: usize,
    /// Spatial-softmax keypoints (Levine et al. 2016) beside the frame's encoding: a 3x3
    /// convolution of the second convolution's map (the image alone, at a quarter of the
    /// input) to this many channels, each softmaxed over the map, and its expected x and y
    /// appended to the encoding. Why: five strided convolutions end in a 3x3 map, which
    /// keeps where a thing is only coarsely, and the low level must put the hand within
    /// about 3 cm of an object (README, "Keypoints"). 0: none (every model before them).
    #[serde(default)]
    pub keypoints: usize,
    /// A joint-predicting model answers the last arm joint twice: as `q7` itself and as
    /// `(cos 2q7, sin 2q7)`; the answer is the angle of the pair at the half turn nearest
    /// the plain `q7`. Why: the fingers are symmetric, so the wrist turned half a turn is
    /// the same grasp, and the expert takes whichever is nearer the hand: a jump of π in
    /// the target at one heading of the object, which a regression of `q7` alone averages
    /// into a grasp off by up to a quarter turn. The plain `q7` keeps the half turn the
    /// demonstrations took (the one nearest the arm's own wrist led the arm where no
    /// demonstration went; README, "The wrist modulo a half turn"). false: every model
    /// before it.
    #[serde(default)]
    pub wrist_symmetric: bool,
    /// A joint-predicting model's head answers each joint twice: a target `a` and a gate
    /// `g`, and the answer is `(1 - s) a + s q_now` with `s = sigmoid(g)` and `q_now` the
    /// newest frame's joints. Why: the operators that keep the arm where it is while the
    /// fingers close or open (grasp, release) or move it a little (cage) must hold the
    /// hand within a centimetre, and an absolute answer carries the whole pose through the
    /// latent (its error, 0.03 rad a joint, is 2-3 cm at the hand, enough to knock the
    /// handle out of the fingers); a residual answer is worse on the long moves
    /// (README). The gate is learned per sample: the network picks which it needs.
    /// false: every model before it.
    #[serde(default)]
    pub hold_gate: bool,
    /// A joint-predicting model's auxiliary head: from the joint head's hidden layer, the
    /// newest frame's first `pose_aux` pose-vector entries (`dpdl_kitchen::pose_estimate`:
    /// the base's, the drawer's opening, each object's position and heading), trained
    /// beside the joints and never read at run time. Why: the low level's moves to an
    /// object follow half of where the objects stand (README, "Where the objects are"),
    /// and the joints' loss says where an object is only through the arm's redundancy; a
    /// loss on the object's pose itself asks the layer the joints are read from to carry
    /// it. Measured (p1, README): two epochs of it from a trained low level made every
    /// operator worse and localized no better than the pose estimator. 0: none (every
    /// model before it).
    #[serde(default)]
    pub pose_aux: usize,
    /// The part of the camera image resampled to the input ([`Crop`]; default the whole
    /// image, every model before it). The cache is built with the same crop, and `--init`
    /// may change it: the weights keep their shapes, and fine-tuning relearns what the
    /// pixels now show.
    #[serde(default)]
    pub crop: Crop,
    /// Supervised object points: for each segmentation class here (`frame::SEG_IDS` order
    /// plus one: 1 and 2 the kitchen's objects, 5 the drawer's handle), one channel of a
    /// 3x3 convolution of the first convolution's map (half the input: the size of the
    /// cache's segmentation targets), softmaxed over the map and trained to be where that
    /// class is drawn in its own frame (cross-entropy against the class's pixels, spread
    /// evenly). The frame's encoding gets, per class, the distribution's mean (x, y in
    /// [-1, 1], CoordConv's) and its elongation's direction in the image,
    /// `((σxx - σyy), 2 σxy) / (σxx + σyy)`, a cos 2θ and sin 2θ of the drawn blob. Why:
    /// neither unsupervised keypoints nor a pose loss behind the 3x3 map taught the
    /// networks where the objects are to a grasp's centimetres, or their heading at all
    /// (README, "Supervised object points"); the segmentation says both per pixel. Empty:
    /// none (every model before them).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub object_points: Vec<u8>,
    /// The object points at the input's resolution: softmaxed over the map of a
    /// convolution of the input itself (two 3x3 layers, [`FINE_POINT_CHANNELS`] between
    /// them) instead of the first convolution's half-size map, and trained on the cache's
    /// segmentation at the input's size (`CacheHeader::points_px`). Why: the heading the
    /// points' spread gives is that of the drawn blob, and at half the input a box of 8 by
    /// 4 px is 4 by 2 cells; the segmentation's own moments give the kitchen's objects'
    /// heading to 9 degrees (median) at 48 px and 4 at 96 (README, "Object points at the
    /// input's resolution"). false: on the first map (every model before it).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub fine_object_points: bool,
}

impl VtcnConfig {
    /// The shipped size (chosen by measurement, README).
    pub fn shipped(facts: usize) -> Self {
        Self {
            input_px: 96,
            conv_channels: [32, 32, 64, 64, 64],
            dense: 256,
            latent: 64,
            history: 3,
            facts,
            leaky_encoder: true,
            kind: ModelKind::Perception,
            operators: 0,
            goal_facts: 0,
            residual: false,
            pose_outputs: 0,
            pose_binary: 0,
            keypoints: 0,
            wrist_symmetric: false,
            hold_gate: false,
            pose_aux: 0,
            crop: Crop::WHOLE,
            object_points: Vec::new(),
            fine_object_points: false,
        }
    }

    /// A tiny network for tests (seconds to train on a few episodes).
    pub fn tiny(facts: usize) -> Self {
        Self {
            input_px: 32,
            conv_channels: [8, 8, 16, 16, 16],
            dense: 32,
            latent: 16,
            history: 3,
            facts,
            leaky_encoder: true,
            kind: ModelKind::Perception,
            operators: 0,
            goal_facts: 0,
            residual: false,
            pose_outputs: 0,
            pose_binary: 0,
            keypoints: 0,
            wrist_symmetric: false,
            hold_gate: false,
            pose_aux: 0,
            crop: Crop::WHOLE,
            object_points: Vec::new(),
            fine_object_points: false,
        }
    }

    /// This shape as the low level over `operators` ground operators (no facts out).
    pub fn motion(self, operators: usize) -> Self {
        Self {
            kind: ModelKind::Motion,
            operators,
            facts: 0,
            ..self
        }
    }

    /// This shape as the single V-TCN, its goal input over `facts` ground facts.
    pub fn single(self, facts: usize) -> Self {
        Self {
            kind: ModelKind::Single,
            goal_facts: facts,
            operators: 0,
            facts: 0,
            ..self
        }
    }

    /// This shape as the pose estimator of `outputs` values, the last `binary` of them
    /// logits.
    pub fn pose(self, outputs: usize, binary: usize) -> Self {
        Self {
            kind: ModelKind::Pose,
            pose_outputs: outputs,
            pose_binary: binary,
            operators: 0,
            goal_facts: 0,
            facts: 0,
            ..self
        }
    }

    /// Whether `target` is this shape with one addition that a trained network of this
    /// shape can be given with its weights kept ([`Vtcn::widened_to`]): the symmetric
    /// wrist, the hold gate, or keypoints, object points or the pose head where it had
    /// none; or the same network on one frame instead of several ([`Vtcn::on_one_frame`]).
    pub fn widens_to(&self, target: &VtcnConfig) -> bool {
        let with = |c: VtcnConfig| *target == c && c != *self;
        with(VtcnConfig {
            wrist_symmetric: true,
            ..self.clone()
        }) || with(VtcnConfig {
            hold_gate: true,
            ..self.clone()
        }) || (self.keypoints == 0
            && with(VtcnConfig {
                keypoints: target.keypoints,
                ..self.clone()
            }))
            || (self.pose_aux == 0
                && with(VtcnConfig {
                    pose_aux: target.pose_aux,
                    ..self.clone()
                }))
            || (self.object_points.is_empty()
                && with(VtcnConfig {
                    object_points: target.object_points.clone(),
                    fine_object_points: target.fine_object_points,
                    ..self.clone()
                }))
            || (self.history > 1
                && with(VtcnConfig {
                    history: 1,
                    ..self.clone()
                }))
            || with(VtcnConfig {
                crop: target.crop,
                ..self.clone()
            })
    }

    /// Width of the output head: the facts, the joints, or the pose vector.
    pub fn outputs(&self) -> usize {
        match self.kind {
            ModelKind::Perception => self.facts,
            ModelKind::Motion | ModelKind::Single if self.hold_gate => 2 * JOINTS,
            ModelKind::Motion | ModelKind::Single => self.joint_targets(),
            ModelKind::Pose => self.pose_outputs,
        }
    }

    /// Width of a joint-predicting model's training target (what
    /// [`Self::joint_head_targets`] gives): the joints, and the wrist's pair if
    /// `wrist_symmetric`; with `hold_gate` the answer after the gate, compared with the
    /// joints.
    pub fn joint_targets(&self) -> usize {
        JOINTS + 2 * self.wrist_symmetric as usize
    }

    /// A joint-predicting model's head values for the target joints `q` (rad, fingers m),
    /// given the newest frame's joints `now`: the network's units (`JOINT_SCALE`), offsets
    /// from `now` when residual, and with `wrist_symmetric` the wrist's `(cos 2q7,
    /// sin 2q7)` after the arm's seven.
    pub fn joint_head_targets(&self, q: &[f64; JOINTS], now: &[f64; JOINTS]) -> Vec<f32> {
        let base = |k: usize| if self.residual { now[k] } else { 0.0 };
        let scaled = |k: usize| (q[k] - base(k)) as f32 * JOINT_SCALE[k];
        let mut out: Vec<f32> = (0..=WRIST).map(scaled).collect();
        if self.wrist_symmetric {
            let (s, c) = (2.0 * q[WRIST]).sin_cos();
            out.extend([c as f32, s as f32]);
        }
        out.extend((WRIST + 1..JOINTS).map(scaled));
        out
    }

    /// The joints a joint-predicting model's head values `out` answer, given the newest
    /// frame's joints `now` (the inverse of [`Self::joint_head_targets`]; with
    /// `wrist_symmetric` the wrist is the pair's angle at the half turn nearest the plain
    /// answer). A missing value is NaN, which the motion executor refuses.
    pub fn joints_from_head(&self, out: &[f32], now: &[f64; JOINTS]) -> [f64; JOINTS] {
        let at = |i: usize| out.get(i).map_or(f64::NAN, |v| *v as f64);
        if self.hold_gate {
            return std::array::from_fn(|k| {
                let s = 1.0 / (1.0 + (-at(JOINTS + k)).exp());
                (1.0 - s) * at(k) / JOINT_SCALE[k] as f64 + s * now[k]
            });
        }
        let joint = |k: usize, i: usize| {
            let base = if self.residual { now[k] } else { 0.0 };
            base + at(i) / JOINT_SCALE[k] as f64
        };
        if !self.wrist_symmetric {
            return std::array::from_fn(|k| joint(k, k));
        }
        std::array::from_fn(|k| match k {
            WRIST => {
                let half = 0.5 * at(WRIST + 2).atan2(at(WRIST + 1));
                let turns = ((joint(WRIST, WRIST) - half) / std::f64::consts::PI).round();
                half + turns * std::f64::consts::PI
            }
            k if k < WRIST => joint(k, k),
            k => joint(k, k + 2),
        })
    }

    /// Width of the conditioning input beside the time slices: the operator one-hot, or
    /// the goal's bits (0 for the high level).
    pub fn conditions(&self) -> usize {
        self.operators + self.goal_facts
    }

    /// Length of the table the manifest's `facts` names: the outputs of the high level,
    /// the goal input of the single V-TCN, the pose vector's entries of the pose
    /// estimator, none for the low level.
    pub fn fact_table_len(&self) -> usize {
        self.facts + self.goal_facts + self.pose_outputs
    }

    /// Side of the map after all five convolutions.
    pub fn final_px(&self) -> usize {
        self.input_px >> 5
    }

    /// Floats in one frame's encoding: the last map, each keypoint's x and y, then each
    /// object point's x, y and direction pair.
    pub fn encoding_len(&self) -> usize {
        self.conv_channels[4] * self.final_px() * self.final_px()
            + 2 * self.keypoints
            + OBJECT_POINT_FEATURES * self.object_points.len()
    }

    /// Side of the depth and segmentation targets (half the input).
    pub fn target_px(&self) -> usize {
        self.input_px / 2
    }

    /// Side of the map the object points are softmaxed over, and of their targets: the
    /// input's with [`Self::fine_object_points`], else the targets'.
    pub fn points_px(&self) -> usize {
        if self.fine_object_points {
            self.input_px
        } else {
            self.target_px()
        }
    }

    /// Checks that the sizes fit together.
    pub fn validate(&self) -> Result<(), String> {
        self.crop.check()?;
        if self.input_px < 32 || !self.input_px.is_multiple_of(32) {
            return Err(format!(
                "input_px {} must be a multiple of 32",
                self.input_px
            ));
        }
        if self.history == 0 || self.outputs() == 0 || self.latent == 0 || self.dense == 0 {
            return Err("history, facts, latent and dense must be at least 1".into());
        }
        if (self.kind == ModelKind::Motion) != (self.operators > 0) {
            return Err("the low level (kind motion) and only it has an operator input".into());
        }
        if (self.kind == ModelKind::Single) != (self.goal_facts > 0) {
            return Err("the single V-TCN (kind single) and only it has a goal input".into());
        }
        if (self.kind == ModelKind::Pose) != (self.pose_outputs > 0)
            || self.pose_binary > self.pose_outputs
        {
            return Err("the pose estimator (kind pose) and only it has pose outputs, at least as many as its binary ones".into());
        }
        if self.residual && !self.kind.predicts_joints() {
            return Err("only a joint-predicting model (motion, single) can be residual".into());
        }
        if self.wrist_symmetric && (!self.kind.predicts_joints() || self.residual) {
            return Err(
                "only an absolute joint-predicting model (motion, single, not residual) can answer the wrist modulo a half turn".into(),
            );
        }
        if self.hold_gate && (!self.kind.predicts_joints() || self.residual || self.wrist_symmetric)
        {
            return Err(
                "only an absolute joint-predicting model (motion, single, not residual, not wrist_symmetric) can have a hold gate".into(),
            );
        }
        if self.pose_aux > 0 && !self.kind.predicts_joints() {
            return Err(
                "only a joint-predicting model (motion, single) has an auxiliary pose head".into(),
            );
        }
        if self.conv_channels.contains(&0) {
            return Err("every conv_channels entry must be at least 1".into());
        }
        for (k, &class) in self.object_points.iter().enumerate() {
            if class == 0 || class as usize >= SEG_CLASSES {
                return Err(format!(
                    "object point class {class} is not a segmentation class (1 to {})",
                    SEG_CLASSES - 1
                ));
            }
            if self.object_points[..k].contains(&class) {
                return Err(format!("object point class {class} is given twice"));
            }
        }
        if self.fine_object_points && self.object_points.is_empty() {
            return Err("object points at the input's resolution need object points".into());
        }
        Ok(())
    }
}

/// A widened network's gate bias ([`Vtcn::with_hold_gate`]): the answer starts 12 % of
/// the way to the newest joints (sigmoid(-2)), near the absolute model it came from, and
/// the gate's gradient (sigmoid' = 0.10) is not yet vanishing.
pub const HOLD_GATE_INIT: f32 = -2.0;

/// A hold-gated head's answer in the network's units (the tensor form of
/// [`VtcnConfig::joints_from_head`]): `head` `[B, 2 * JOINTS]` (targets, then gates) and
/// the newest frame's joints `now` `[B, JOINTS]`, both scaled by `JOINT_SCALE`.
pub fn hold_gated(head: Tensor<2>, now: Tensor<2>) -> Tensor<2> {
    let [b, _] = head.dims();
    let a = head.clone().slice([0..b, 0..JOINTS]);
    let s = burn::tensor::activation::sigmoid(head.slice([0..b, JOINTS..2 * JOINTS]));
    a * (s.clone().neg() + 1.0) + now * s
}

/// He (Kaiming) initialization for layers followed by a (leaky) ReLU, zero biases. burn's
/// default (gain 1/sqrt(3)) shrinks the signal about 2.5x a layer: measured, five such
/// convolutions left the image's part of an encoding at about 1 % (black and white frames
/// encoded nearly alike), the joints, one layer deep, dominated, and training never
/// learned to look at the image.
fn he() -> Initializer {
    Initializer::KaimingNormal {
        gain: std::f64::consts::SQRT_2,
        fan_out_only: false,
    }
}

/// The centre of cell `i` of `n` along one side of a map, in [-1, 1] (CoordConv's and
/// the keypoints' coordinates).
fn centre(i: usize, n: usize) -> f32 {
    2.0 * (i as f32 + 0.5) / n as f32 - 1.0
}

/// Each cell's centre (x, y) of an `h x w` map, one row per cell in the map's order
/// `[h * w, 2]`: a distribution over the map times this is its mean.
pub(crate) fn cell_centres(h: usize, w: usize, device: &Device) -> Tensor<2> {
    let mut cells = Vec::with_capacity(2 * h * w);
    for y in 0..h {
        for x in 0..w {
            cells.extend([centre(x, w), centre(y, h)]);
        }
    }
    Tensor::from_data(TensorData::new(cells, [h * w, 2]), device)
}

fn conv(c_in: usize, c_out: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([c_in, c_out], [3, 3])
        .with_stride([2, 2])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .with_initializer(he())
        .init(device)
}

/// The auxiliary pose head ([`VtcnConfig::pose_aux`]), on the joint head's hidden layer.
fn pose_aux_head(config: &VtcnConfig, device: &Device) -> Linear {
    LinearConfig::new(config.dense, config.pose_aux).init(device)
}

/// The keypoints' 3x3 convolution of the second convolution's map ([`VtcnConfig::keypoints`]
/// channels, not strided).
fn keypoint_conv(config: &VtcnConfig, device: &Device) -> Conv2d {
    Conv2dConfig::new([config.conv_channels[1], config.keypoints], [3, 3])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .with_initializer(he())
        .init(device)
}

/// Each object point's features from its distribution over the map `probs` `[N, P, side
/// * side]`: `[N, 4P]`, per point x, y (CoordConv's [-1, 1]) and the direction pair of its
/// spread ([`VtcnConfig::object_points`]). Validation reads the targets' own the same way.
pub(crate) fn blob_features(probs: Tensor<3>, side: usize) -> Tensor<2> {
    let [n, p, cells] = probs.dims();
    // Each cell's x, y, x², xy, y²: the distribution's moments are one product.
    let c = cell_centres(side, side, &probs.device());
    let (cx, cy) = (c.clone().slice([0..cells, 0..1]), c.slice([0..cells, 1..2]));
    let moments = Tensor::cat(
        vec![
            cx.clone(),
            cy.clone(),
            cx.clone().square(),
            cx * cy.clone(),
            cy.square(),
        ],
        1,
    );
    let m = probs.reshape([n * p, cells]).matmul(moments);
    let col = |k: usize| m.clone().slice([0..n * p, k..k + 1]);
    let (x, y) = (col(0), col(1));
    let xx = col(2) - x.clone().square();
    let xy = col(3) - x.clone() * y.clone();
    let yy = col(4) - y.clone().square();
    let spread = xx.clone() + yy.clone() + SPREAD_FLOOR;
    let c2 = (xx - yy) / spread.clone();
    let s2 = xy * 2.0 / spread;
    Tensor::cat(vec![x, y, c2, s2], 1).reshape([n, p * OBJECT_POINT_FEATURES])
}

/// Floats an object point adds to a frame's encoding ([`VtcnConfig::object_points`]):
/// x, y and the direction pair.
pub const OBJECT_POINT_FEATURES: usize = 4;

/// Added to a blob's spread before it divides its direction pair, in CoordConv's units²
/// (about a twentieth of a cell at 48 px): a point-like blob's direction is then near
/// zero, not noise divided by noise.
const SPREAD_FLOOR: f32 = 1e-4;

/// The object points' logits are their convolution's output times this. Why: a point's
/// mean is pulled towards the map's centre by whatever share of its mass lies off its
/// object, so the softmax must be sharp (logit gaps of ten and more over 2,304 cells);
/// Adam moves each weight about the learning rate a step whatever the gradient, and at
/// gain 1 two epochs left the points 2.4-3.1 px of 96 off their classes (README,
/// "Supervised object points").
const OBJECT_POINT_GAIN: f32 = 10.0;

/// Channels of the first layer of the object points at the input's resolution
/// ([`VtcnConfig::fine_object_points`]): enough for a colour and an edge or two per
/// class. At every pixel of the input it costs twice the (strided) first convolution;
/// training ran at about half its speed without them (README).
pub const FINE_POINT_CHANNELS: usize = 16;

/// The object points' 3x3 convolution (one channel per class of
/// [`VtcnConfig::object_points`], not strided) of the first convolution's map, or at the
/// input's resolution of [`fine_point_conv`]'s, starting at zero: every point at first
/// the map's centre, no cell preferred (at [`OBJECT_POINT_GAIN`], a random start would
/// pick cells at random).
fn object_point_conv(config: &VtcnConfig, device: &Device) -> Conv2d {
    let input = if config.fine_object_points {
        FINE_POINT_CHANNELS
    } else {
        config.conv_channels[0]
    };
    Conv2dConfig::new([input, config.object_points.len()], [3, 3])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .with_initializer(Initializer::Zeros)
        .init(device)
}

/// The first layer of the object points at the input's resolution: a 3x3 convolution of
/// the input and its coordinates, not strided.
fn fine_point_conv(device: &Device) -> Conv2d {
    Conv2dConfig::new([3 + 2, FINE_POINT_CHANNELS], [3, 3])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .with_initializer(he())
        .init(device)
}

fn linear(d_in: usize, d_out: usize, device: &Device) -> Linear {
    LinearConfig::new(d_in, d_out)
        .with_initializer(he())
        .init(device)
}

fn deconv(c_in: usize, c_out: usize, device: &Device) -> ConvTranspose2d {
    // Kernel 4, stride 2, padding 1: exactly doubles the size.
    ConvTranspose2dConfig::new([c_in, c_out], [4, 4])
        .with_stride([2, 2])
        .with_padding([1, 1])
        .init(device)
}

/// A temporal layer given `count` more inputs at input `at`, their weights zero (a
/// widened encoding answers as before), and the device its weights are on.
trait WithZeroInputs: Sized {
    fn with_zero_inputs(self, at: usize, count: usize) -> (Self, Device);
}

impl WithZeroInputs for Conv1d {
    fn with_zero_inputs(mut self, at: usize, count: usize) -> (Self, Device) {
        let weight = self.weight.val();
        let [out, inputs, kernel] = weight.dims();
        let device = weight.device();
        let mut parts = vec![
            weight.clone().slice([0..out, 0..at, 0..kernel]),
            Tensor::zeros([out, count, kernel], &device),
        ];
        // No empty slice: a tensor of no elements is not every backend's.
        if at < inputs {
            parts.push(weight.slice([0..out, at..inputs, 0..kernel]));
        }
        let weight = Tensor::cat(parts, 1);
        self.weight = Param::from_tensor(weight);
        (self, device)
    }
}

/// The network. Build with [`Vtcn::new`]; weights load through burn-store.
#[derive(Module, Debug)]
pub struct Vtcn {
    conv1: Conv2d,
    conv2: Conv2d,
    conv3: Conv2d,
    joints: Linear,
    conv4: Conv2d,
    conv5: Conv2d,
    temporal: Conv1d,
    dense: Linear,
    mean: Linear,
    log_var: Linear,
    pred_hidden: Linear,
    pred_out: Linear,
    dec_in: Linear,
    dec1: ConvTranspose2d,
    dec2: ConvTranspose2d,
    dec3: ConvTranspose2d,
    depth_out: Conv2d,
    seg_out: Conv2d,
    /// The keypoints' convolution (`VtcnConfig::keypoints`; none when 0).
    keypoints: Option<Conv2d>,
    /// The auxiliary pose head (`VtcnConfig::pose_aux`; none when 0).
    pose_aux: Option<Linear>,
    /// The object points' convolution (`VtcnConfig::object_points`; none when empty).
    object_points: Option<Conv2d>,
    /// Their first layer at the input's resolution (`VtcnConfig::fine_object_points`).
    fine_points: Option<Conv2d>,
    #[module(skip)]
    config: VtcnConfig,
}

/// Zeroes every parameter and sets the output head's bias to `bias` ([`Vtcn::constant`]).
struct Constant {
    path: Vec<String>,
    bias: Vec<f32>,
}

impl ModuleMapper for Constant {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let head_bias = self.path.len() >= 2
            && self.path[self.path.len() - 2] == "pred_out"
            && self.path[self.path.len() - 1] == "bias";
        param.map(|t| {
            let (dims, device) = (t.dims(), t.device());
            if head_bias && D == 1 && dims.iter().product::<usize>() == self.bias.len() {
                Tensor::from_data(TensorData::new(self.bias.clone(), dims), &device)
            } else {
                Tensor::zeros(dims, &device)
            }
        })
    }
}

/// Everything the network outputs for a batch (training).
pub struct VtcnOutput {
    /// Predicate logits `[B, facts]` (the low level: scaled joints `[B, 9]`).
    pub logits: Tensor<2>,
    /// Latent mean and log-variance `[B, latent]`.
    pub mean: Tensor<2>,
    pub log_var: Tensor<2>,
    /// Depth in [0, 1] of `DEPTH_MAX_M`, `[B, 1, T, T]` (before the sigmoid: logits).
    pub depth_logits: Tensor<4>,
    /// Segmentation class logits `[B, SEG_CLASSES, T, T]`.
    pub seg_logits: Tensor<4>,
    /// The auxiliary pose head's entries `[B, pose_aux]` (none without one).
    pub pose_aux: Option<Tensor<2>>,
    /// Each frame's object points' log-probabilities over the first map `[B * history,
    /// P, H * W]` (none without them): what their cross-entropy is taken of.
    pub object_log_probs: Option<Tensor<3>>,
}

impl Vtcn {
    /// A freshly initialized network of shape `config` on `device`.
    pub fn new(config: &VtcnConfig, device: &Device) -> Self {
        let c = config.conv_channels;
        let f = config.final_px();
        // Decoder starts at the map size after conv4 (twice the final one).
        let d0 = 2 * f;
        Self {
            conv1: conv(3 + 2, c[0], device),
            conv2: conv(c[0] + 2, c[1], device),
            conv3: conv(c[1], c[2], device),
            joints: linear(9, c[2], device),
            conv4: conv(2 * c[2], c[3], device),
            conv5: conv(c[3], c[4], device),
            temporal: Conv1dConfig::new(config.encoding_len(), config.dense, config.history)
                .with_initializer(he())
                .init(device),
            dense: linear(config.dense + config.conditions(), config.dense, device),
            mean: LinearConfig::new(config.dense, config.latent).init(device),
            log_var: LinearConfig::new(config.dense, config.latent).init(device),
            pred_hidden: linear(config.latent, config.dense, device),
            pred_out: LinearConfig::new(config.dense, config.outputs()).init(device),
            dec_in: LinearConfig::new(config.latent, c[3] * d0 * d0).init(device),
            dec1: deconv(c[3], c[2], device),
            dec2: deconv(c[2], c[1], device),
            dec3: deconv(c[1], c[0], device),
            depth_out: Conv2dConfig::new([c[0], 1], [1, 1]).init(device),
            seg_out: Conv2dConfig::new([c[0], SEG_CLASSES], [1, 1]).init(device),
            keypoints: (config.keypoints > 0).then(|| keypoint_conv(config, device)),
            pose_aux: (config.pose_aux > 0).then(|| pose_aux_head(config, device)),
            object_points: (!config.object_points.is_empty())
                .then(|| object_point_conv(config, device)),
            fine_points: config.fine_object_points.then(|| fine_point_conv(device)),
            config: config.clone(),
        }
    }

    /// A network of shape `config` whose head answers `outputs` whatever it is shown
    /// (before any activation: logits, scaled joints, pose entries): every weight zero and
    /// the head's bias set. For tests of the processes that run a model, which must know
    /// its answer.
    pub fn constant(config: &VtcnConfig, outputs: Vec<f32>, device: &Device) -> Self {
        Self::new(config, device).map(&mut Constant {
            path: Vec::new(),
            bias: outputs,
        })
    }

    /// This absolute joint-predicting network with its head answering the wrist modulo a
    /// half turn as well ([`VtcnConfig::wrist_symmetric`]): every weight kept, the
    /// `(cos 2q7, sin 2q7)` pair added after the arm's joints starting at zero, to
    /// fine-tune a model trained before the pair existed. `None` for any other network.
    pub fn with_symmetric_wrist(self) -> Option<Self> {
        let c = &self.config;
        if c.wrist_symmetric || c.residual || c.hold_gate || !c.kind.predicts_joints() {
            return None;
        }
        let config = VtcnConfig {
            wrist_symmetric: true,
            ..c.clone()
        };
        let widen = |t: Tensor<2>| {
            let [rows, _] = t.dims();
            let pair = Tensor::<2>::zeros([rows, 2], &t.device());
            Tensor::cat(
                vec![
                    t.clone().slice([0..rows, 0..WRIST + 1]),
                    pair,
                    t.slice([0..rows, WRIST + 1..JOINTS]),
                ],
                1,
            )
        };
        let weight = widen(self.pred_out.weight.val());
        let bias =
            (self.pred_out.bias.as_ref()).map(|b| widen(b.val().unsqueeze::<2>()).squeeze::<1>());
        Some(self.with_head(config, weight, bias))
    }

    /// This absolute joint-predicting network with a hold gate ([`VtcnConfig::hold_gate`]):
    /// every weight kept, each joint's gate added after the joints with zero weights and
    /// the bias [`HOLD_GATE_INIT`], to fine-tune a model trained without it. `None` for
    /// any other network.
    pub fn with_hold_gate(self) -> Option<Self> {
        let c = &self.config;
        if c.hold_gate || c.residual || c.wrist_symmetric || !c.kind.predicts_joints() {
            return None;
        }
        let config = VtcnConfig {
            hold_gate: true,
            ..c.clone()
        };
        let weight = self.pred_out.weight.val();
        let [rows, _] = weight.dims();
        let device = weight.device();
        let weight = Tensor::cat(vec![weight, Tensor::zeros([rows, JOINTS], &device)], 1);
        let bias = (self.pred_out.bias.as_ref()).map(|b| {
            Tensor::cat(
                vec![b.val(), Tensor::full([JOINTS], HOLD_GATE_INIT, &device)],
                0,
            )
        });
        Some(self.with_head(config, weight, bias))
    }

    /// This network with `keypoints` spatial-softmax keypoints ([`VtcnConfig::keypoints`])
    /// where it had none: every weight kept, the keypoints' convolution new, and the
    /// temporal layer's weights on their coordinates zero, so it answers as before until
    /// training finds a use for them (to fine-tune a model trained without them). `None`
    /// if it has keypoints already or `keypoints` is 0.
    pub fn with_keypoints(self, keypoints: usize) -> Option<Self> {
        if self.config.keypoints > 0 || keypoints == 0 {
            return None;
        }
        let config = VtcnConfig {
            keypoints,
            ..self.config.clone()
        };
        // The keypoints' coordinates follow the last map, before any object points.
        let map = self.config.encoding_len() - OBJECT_POINT_FEATURES * config.object_points.len();
        let (temporal, device) = self.temporal.with_zero_inputs(map, 2 * keypoints);
        Some(Self {
            temporal,
            keypoints: Some(keypoint_conv(&config, &device)),
            config,
            ..self
        })
    }

    /// This network with supervised object points of `classes`
    /// ([`VtcnConfig::object_points`]) where it had none: every weight kept, their
    /// convolution new, and the temporal layer's weights on their features zero, so it
    /// answers as before until training finds a use for them. `fine`: at the input's
    /// resolution ([`VtcnConfig::fine_object_points`]). `None` if it has object points
    /// already or `classes` is empty.
    pub fn with_object_points(self, classes: &[u8], fine: bool) -> Option<Self> {
        if !self.config.object_points.is_empty() || classes.is_empty() {
            return None;
        }
        let config = VtcnConfig {
            object_points: classes.to_vec(),
            fine_object_points: fine,
            ..self.config.clone()
        };
        let (temporal, device) = (self.temporal).with_zero_inputs(
            self.config.encoding_len(),
            OBJECT_POINT_FEATURES * classes.len(),
        );
        Some(Self {
            temporal,
            object_points: Some(object_point_conv(&config, &device)),
            fine_points: fine.then(|| fine_point_conv(&device)),
            config,
            ..self
        })
    }

    /// This joint-predicting network with an auxiliary pose head of `entries` outputs
    /// ([`VtcnConfig::pose_aux`]) where it had none: every weight kept and the head new,
    /// so its joints answer exactly as before. `None` for any other network or 0.
    pub fn with_pose_aux(self, entries: usize) -> Option<Self> {
        let c = &self.config;
        if c.pose_aux > 0 || entries == 0 || !c.kind.predicts_joints() {
            return None;
        }
        let config = VtcnConfig {
            pose_aux: entries,
            ..c.clone()
        };
        let device = self.pred_out.weight.val().device();
        Some(Self {
            pose_aux: Some(pose_aux_head(&config, &device)),
            config,
            ..self
        })
    }

    /// This network on the newest frame alone (`history` 1): the temporal layer's kernel
    /// the sum of its slices, so that it answers a still scene (every frame of the history
    /// alike) exactly as before. Why: over several frames a low level sees where its own
    /// arm is going, and the demonstrations make that a good answer (the arm goes straight
    /// to its end); in closed loop the answer ran a little ahead of the arm and the arm
    /// crept after it (README, "Where the objects are"). One frame shows no motion
    /// (measured, f1: the creep stopped, the arm came to rest short of the object
    /// instead). `None` if it has one frame already.
    pub fn on_one_frame(self) -> Option<Self> {
        if self.config.history == 1 {
            return None;
        }
        let config = VtcnConfig {
            history: 1,
            ..self.config.clone()
        };
        let weight = self.temporal.weight.val();
        let [out, input, _] = weight.dims();
        let summed = weight.sum_dim(2).reshape([out, input, 1]);
        let mut temporal = self.temporal;
        temporal.weight = Param::from_tensor(summed);
        temporal.kernel_size = 1;
        Some(Self {
            temporal,
            config,
            ..self
        })
    }

    /// This network grown to `target` ([`VtcnConfig::widens_to`]), its weights kept;
    /// `None` if `target` is not such a shape.
    pub fn widened_to(self, target: &VtcnConfig) -> Option<Self> {
        let c = self.config.clone();
        if !c.widens_to(target) {
            return None;
        }
        if target.crop != c.crop {
            // Same weights, other pixels.
            Some(Self {
                config: target.clone(),
                ..self
            })
        } else if target.history != c.history {
            self.on_one_frame()
        } else if target.keypoints != c.keypoints {
            self.with_keypoints(target.keypoints)
        } else if target.pose_aux != c.pose_aux {
            self.with_pose_aux(target.pose_aux)
        } else if target.object_points != c.object_points {
            self.with_object_points(&target.object_points, target.fine_object_points)
        } else if target.hold_gate != c.hold_gate {
            self.with_hold_gate()
        } else {
            self.with_symmetric_wrist()
        }
    }

    /// This network as `config`, its output layer's weights `[in, out]` and bias replaced.
    fn with_head(self, config: VtcnConfig, weight: Tensor<2>, bias: Option<Tensor<1>>) -> Self {
        Self {
            pred_out: Linear {
                weight: Param::from_tensor(weight),
                bias: bias.map(Param::from_tensor),
            },
            config,
            ..self
        }
    }

    /// The shape this network was built with.
    pub fn config(&self) -> &VtcnConfig {
        &self.config
    }

    /// CoordConv: x and y in [-1, 1] as two more channels.
    fn with_coords(x: Tensor<4>) -> Tensor<4> {
        let [n, _, h, w] = x.dims();
        let mut data = Vec::with_capacity(2 * h * w);
        for y in 0..h {
            for _ in 0..w {
                data.push(centre(y, h));
            }
        }
        for _ in 0..h {
            for xx in 0..w {
                data.push(centre(xx, w));
            }
        }
        let coords = Tensor::<4>::from_data(TensorData::new(data, [1, 2, h, w]), &x.device())
            .expand([n, 2, h, w]);
        Tensor::cat(vec![x, coords], 1)
    }

    /// One encoding per frame: `rgb` `[N, 3, S, S]` in [0, 1], `joints` `[N, 9]` (scaled
    /// by `frame::joints_input`) -> `[N, encoding_len]`.
    pub fn encode(&self, rgb: Tensor<4>, joints: Tensor<2>) -> Tensor<2> {
        self.encode_with_points(rgb, joints).0
    }

    /// [`Vtcn::encode`], and the object points' log-probabilities over the first map
    /// `[N, P, H * W]` if it has any (training's cross-entropy reads them).
    pub fn encode_with_points(
        &self,
        rgb: Tensor<4>,
        joints: Tensor<2>,
    ) -> (Tensor<2>, Option<Tensor<3>>) {
        let act = |x: Tensor<4>| self.activation(x);
        let input = Self::with_coords(rgb);
        let x = act(self.conv1.forward(input.clone()));
        let objects = self.points_of(input, Some(&x));
        let x = act(self.conv2.forward(Self::with_coords(x)));
        let points = self
            .keypoints
            .as_ref()
            .map(|k| Self::spatial_softmax(k.forward(x.clone())));
        let x = act(self.conv3.forward(x));
        let [n, c, h, w] = x.dims();
        let j = act(self.joints.forward(joints).reshape([n, c, 1, 1])).expand([n, c, h, w]);
        let x = Tensor::cat(vec![x, j], 1);
        let x = act(self.conv4.forward(x));
        let x = act(self.conv5.forward(x));
        let [_, c, h, w] = x.dims();
        let mut parts = vec![x.reshape([n, c * h * w])];
        parts.extend(points);
        let side = self.config.points_px();
        parts.extend((objects.clone()).map(|l| blob_features(l.exp(), side)));
        (Tensor::cat(parts, 1), objects)
    }

    /// The encoder's activation (leaky or not, `VtcnConfig::leaky_encoder`).
    fn activation(&self, x: Tensor<4>) -> Tensor<4> {
        if self.config.leaky_encoder {
            leaky_relu(x, 0.1)
        } else {
            relu(x)
        }
    }

    /// The object points' log-probabilities `[N, P, H * W]` of frames `rgb` `[N, 3, S, S]`
    /// alone (none without them): at the input's resolution only their own convolutions
    /// run.
    pub fn object_log_probs(&self, rgb: Tensor<4>) -> Option<Tensor<3>> {
        self.points_of(Self::with_coords(rgb), None)
    }

    /// The object points of `input` (the frames with their coordinates), on the first
    /// convolution's map `first` if it was computed already.
    fn points_of(&self, input: Tensor<4>, first: Option<&Tensor<4>>) -> Option<Tensor<3>> {
        let k = self.object_points.as_ref()?;
        let act = |x: Tensor<4>| self.activation(x);
        let map = match (&self.fine_points, first) {
            (Some(fine), _) => act(fine.forward(input)),
            (None, Some(x)) => x.clone(),
            (None, None) => act(self.conv1.forward(input)),
        };
        let logits = k.forward(map) * OBJECT_POINT_GAIN;
        let [n, p, h, w] = logits.dims();
        Some(log_softmax(logits.reshape([n * p, h * w]), 1).reshape([n, p, h * w]))
    }

    /// Each channel of `x` `[N, K, H, W]` softmaxed over the map, and the expected position
    /// under it: `[N, 2K]`, every keypoint's x then y in [-1, 1] (CoordConv's coordinates).
    fn spatial_softmax(x: Tensor<4>) -> Tensor<2> {
        let [n, k, h, w] = x.dims();
        let weights = softmax(x.reshape([n * k, h * w]), 1);
        let cells = cell_centres(h, w, &weights.device());
        weights
            .matmul(cells)
            .reshape([n, k, 2])
            .swap_dims(1, 2)
            .reshape([n, 2 * k])
    }

    /// The temporal head: encodings `[B, history, E]`, oldest first, and the condition
    /// `[B, conditions]` (the low level's operator one-hot, the single V-TCN's goal bits)
    /// -> latent mean and log-variance `[B, latent]`.
    pub fn latent(
        &self,
        encodings: Tensor<3>,
        condition: Option<Tensor<2>>,
    ) -> (Tensor<2>, Tensor<2>) {
        let [b, _, _] = encodings.dims();
        // Conv1d wants [B, channels, time].
        let x = relu(self.temporal.forward(encodings.swap_dims(1, 2)));
        let x = x.reshape([b, self.config.dense]);
        let x = match condition {
            Some(c) if self.config.conditions() > 0 => Tensor::cat(vec![x, c], 1),
            _ => x,
        };
        let x = relu(self.dense.forward(x));
        (self.mean.forward(x.clone()), self.log_var.forward(x))
    }

    /// The output head on a latent sample `[B, latent]`: predicate logits `[B, facts]`,
    /// or for the low level the scaled joints `[B, 9]`.
    pub fn predicate_logits(&self, z: Tensor<2>) -> Tensor<2> {
        self.pred_out.forward(self.head_hidden(z))
    }

    /// The output head's hidden layer on a latent sample (read by the head and by the
    /// auxiliary pose head).
    fn head_hidden(&self, z: Tensor<2>) -> Tensor<2> {
        relu(self.pred_hidden.forward(z))
    }

    /// Depth and segmentation logits at `target_px` from a latent sample.
    pub fn decode(&self, z: Tensor<2>) -> (Tensor<4>, Tensor<4>) {
        let [b, _] = z.dims();
        let d0 = 2 * self.config.final_px();
        let x = relu(self.dec_in.forward(z)).reshape([b, self.config.conv_channels[3], d0, d0]);
        let x = relu(self.dec1.forward(x));
        let x = relu(self.dec2.forward(x));
        let x = relu(self.dec3.forward(x));
        (self.depth_out.forward(x.clone()), self.seg_out.forward(x))
    }

    /// The whole network for training: frames `[B * history, 3, S, S]` and joints
    /// `[B * history, 9]` grouped by sample (oldest first), `noise` `[B, latent]` for the
    /// reparameterization (zeros: the mean), and the condition `[B, conditions]` (see
    /// [`Vtcn::latent`]).
    pub fn forward(
        &self,
        rgb: Tensor<4>,
        joints: Tensor<2>,
        condition: Option<Tensor<2>>,
        noise: Tensor<2>,
    ) -> VtcnOutput {
        let (e, object_log_probs) = self.encode_with_points(rgb, joints);
        let [bh, len] = e.dims();
        let b = bh / self.config.history;
        let (mean, log_var) = self.latent(e.reshape([b, self.config.history, len]), condition);
        let z = mean.clone() + (log_var.clone() * 0.5).exp() * noise;
        let hidden = self.head_hidden(z.clone());
        let logits = self.pred_out.forward(hidden.clone());
        let pose_aux = self.pose_aux.as_ref().map(|head| head.forward(hidden));
        let (depth_logits, seg_logits) = self.decode(z);
        VtcnOutput {
            logits,
            mean,
            log_var,
            depth_logits,
            seg_logits,
            pose_aux,
            object_log_probs,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn an_architecture_reads_back_and_an_unknown_field_is_refused() {
        let arch = VtcnConfig {
            crop: Crop::parse("0.1,0.2,0.9,1").unwrap(),
            ..VtcnConfig::tiny(0).motion(3)
        };
        let mut text = serde_json::to_value(&arch).unwrap();
        assert_eq!(
            serde_json::from_value::<VtcnConfig>(text.clone()).unwrap(),
            arch
        );
        // A model from before the crop reads as the whole image.
        text.as_object_mut().unwrap().remove("crop");
        let old: VtcnConfig = serde_json::from_value(text.clone()).unwrap();
        assert!(old.crop.is_whole());
        text["zoom"] = serde_json::json!(2);
        let err = serde_json::from_value::<VtcnConfig>(text).unwrap_err();
        assert!(err.to_string().contains("zoom"), "{err}");
    }

    #[test]
    fn the_wrist_modulo_a_half_turn_goes_there_and_back() {
        let arch = VtcnConfig {
            wrist_symmetric: true,
            ..VtcnConfig::tiny(0).motion(3)
        };
        assert_eq!(arch.validate(), Ok(()));
        assert_eq!(arch.outputs(), JOINTS + 2);
        let q = [0.1, -0.2, 0.3, -1.5, 0.05, 1.6, 2.4, 0.04, 0.035];
        let mut turned = q;
        turned[WRIST] -= PI;
        let head = arch.joint_head_targets(&q, &[0.0; JOINTS]);
        assert_eq!(head.len(), JOINTS + 2);
        // Half a turn apart, the same grasp: the same pair.
        let other = arch.joint_head_targets(&turned, &[0.0; JOINTS]);
        assert!((head[WRIST + 1] - other[WRIST + 1]).abs() < 1e-6);
        assert!((head[WRIST + 2] - other[WRIST + 2]).abs() < 1e-6);
        // Decoded back whatever the arm's wrist is now.
        let mut now = [0.0; JOINTS];
        now[WRIST] = -0.5;
        let back = arch.joints_from_head(&head, &now);
        for k in 0..JOINTS {
            assert!((back[k] - q[k]).abs() < 1e-5, "joint {k}: {back:?}");
        }
        // The pair's angle, at the half turn nearest the plain answer: a plain answer that
        // averaged the two grasps (a quarter turn off) still gives one of them exactly.
        let mut head = head;
        head[WRIST] = (q[WRIST] - 1.2) as f32;
        let w = arch.joints_from_head(&head, &now)[WRIST];
        assert!((w - q[WRIST]).abs() < 1e-5, "{w}");
        head[WRIST] = (q[WRIST] - 2.0) as f32;
        let w = arch.joints_from_head(&head, &now)[WRIST];
        assert!((w - turned[WRIST]).abs() < 1e-5, "{w}");
        // A missing value is NaN (refused downstream), not a guess.
        assert!(arch.joints_from_head(&head[..5], &[0.0; JOINTS])[WRIST].is_nan());
        // Not with a residual head, and not for the high level.
        let residual = VtcnConfig {
            residual: true,
            ..arch.clone()
        };
        assert!(residual.validate().is_err());
        let perception = VtcnConfig {
            wrist_symmetric: true,
            ..VtcnConfig::tiny(4)
        };
        assert!(perception.validate().is_err());
        // Without it, the head is the scaled joints themselves.
        let plain = VtcnConfig::tiny(0).motion(3);
        let head = plain.joint_head_targets(&q, &[0.0; JOINTS]);
        assert_eq!(head.len(), JOINTS);
        assert_eq!(head[WRIST], q[WRIST] as f32);
        assert!((plain.joints_from_head(&head, &[0.0; JOINTS])[7] - q[7]).abs() < 1e-6);
    }

    #[test]
    fn a_hold_gate_answers_its_target_when_shut_and_the_joints_now_when_open() {
        let gated = VtcnConfig {
            hold_gate: true,
            ..VtcnConfig::tiny(0).motion(3)
        };
        assert_eq!(gated.validate(), Ok(()));
        assert_eq!(
            (gated.outputs(), gated.joint_targets()),
            (2 * JOINTS, JOINTS)
        );
        let q = [0.1, -0.2, 0.3, -1.5, 0.05, 1.6, 2.4, 0.04, 0.035];
        let now = [0.5, 0.0, -0.3, -2.0, 0.0, 1.0, 0.5, 0.0, 0.0];
        let target = gated.joint_head_targets(&q, &now);
        for (gate, want) in [(-30.0, q), (30.0, now)] {
            let mut head = target.clone();
            head.extend([gate; JOINTS]);
            let got = gated.joints_from_head(&head, &now);
            for k in 0..JOINTS {
                assert!((got[k] - want[k]).abs() < 1e-6, "gate {gate}: {got:?}");
            }
        }
        // Halfway: the mean of the two.
        let mut head = target;
        head.extend([0.0; JOINTS]);
        let got = gated.joints_from_head(&head, &now);
        assert!((got[3] - (-1.75)).abs() < 1e-6, "{got:?}");
        // Only on an absolute joint-predicting head.
        for other in [
            VtcnConfig {
                residual: true,
                ..gated.clone()
            },
            VtcnConfig {
                wrist_symmetric: true,
                ..gated.clone()
            },
            VtcnConfig {
                hold_gate: true,
                ..VtcnConfig::tiny(4)
            },
        ] {
            assert!(other.validate().is_err(), "{other:?}");
        }
    }

    #[test]
    fn a_keypoint_lies_where_its_channel_peaks() {
        let device = crate::device();
        // Two channels of an 8x4 map (H = 8, W = 4): the first peaks at row 2, column 3;
        // the second is flat, so its keypoint is the map's centre.
        let mut data = vec![0.0f32; 2 * 8 * 4];
        data[2 * 4 + 3] = 50.0;
        let x = Tensor::<4>::from_data(TensorData::new(data, [1, 2, 8, 4]), &device);
        let p: Vec<f32> = Vtcn::spatial_softmax(x).into_data().try_to_vec().unwrap();
        let want = [
            2.0 * 3.5 / 4.0 - 1.0, // first x: column 3 of 4
            0.0,                   // second x
            2.0 * 2.5 / 8.0 - 1.0, // first y: row 2 of 8
            0.0,                   // second y
        ];
        for (got, want) in p.iter().zip(want) {
            assert!((got - want).abs() < 1e-4, "{p:?}");
        }
    }

    #[test]
    fn an_object_point_lies_on_its_blob_and_points_along_it() {
        let device = crate::device();
        let side = 8;
        // Blobs of cells (column, row) on an 8x8 map, each as log-probabilities (its
        // cells alike, the others impossible).
        let blob = |cells: &[(usize, usize)]| {
            let mut l = vec![-1e4f32; side * side];
            for &(x, y) in cells {
                l[y * side + x] = 0.0;
            }
            let l = Tensor::<1>::from_data(TensorData::new(l, [side * side]), &device);
            burn::tensor::activation::log_softmax(l.unsqueeze::<2>(), 1).unsqueeze::<3>()
        };
        let features = |cells: &[(usize, usize)]| -> Vec<f32> {
            (blob_features(blob(cells).exp(), side).into_data())
                .try_to_vec()
                .unwrap()
        };
        // Along x: at the mean of its cells, cos 2θ near 1.
        let f = features(&[(1, 2), (2, 2), (3, 2), (4, 2)]);
        let cell = |i: f32| 2.0 * (i + 0.5) / side as f32 - 1.0;
        assert!((f[0] - cell(2.5)).abs() < 1e-4 && (f[1] - cell(2.0)).abs() < 1e-4);
        assert!(f[2] > 0.95 && f[3].abs() < 1e-3, "{f:?}");
        // Along y: cos 2θ near -1.
        let f = features(&[(5, 1), (5, 2), (5, 3), (5, 4)]);
        assert!(f[2] < -0.95 && f[3].abs() < 1e-3, "{f:?}");
        // The diagonals (y grows downwards): sin 2θ near 1 and -1.
        let f = features(&[(1, 1), (2, 2), (3, 3), (4, 4)]);
        assert!(f[2].abs() < 1e-3 && f[3] > 0.95, "{f:?}");
        let f = features(&[(4, 1), (3, 2), (2, 3), (1, 4)]);
        assert!(f[2].abs() < 1e-3 && f[3] < -0.95, "{f:?}");
        // A single cell has no direction (the spread's floor, not noise over noise).
        let f = features(&[(6, 6)]);
        assert!(f[2].abs() < 1e-3 && f[3].abs() < 1e-3, "{f:?}");
    }
}
