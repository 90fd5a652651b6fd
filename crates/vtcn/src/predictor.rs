//! Inference at camera rate: each new frame is encoded once and its encoding kept; the
//! temporal head then takes the encodings nearest to `t`, `t - spacing`, `t - 2 spacing`
//! (the paper's 5 Hz history from a 30 Hz camera), so a prediction costs one encoder pass
//! plus the head, not `history` encoder passes.

use crate::frame::{joints_input, resample_rgb};
use crate::{Vtcn, VtcnConfig};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor, TensorData};
use std::collections::VecDeque;

/// A running V-TCN over a stream of frames.
pub struct Predictor {
    model: Vtcn,
    device: Device,
    spacing_ns: u64,
    /// `(sim_time_ns, encoding [1, E])`, oldest first.
    encodings: VecDeque<(u64, Tensor<2>)>,
}

/// One frame as it arrives on the wire.
pub struct FrameIn<'a> {
    /// RGB8 pixels, rows `stride` bytes apart.
    pub rgb: &'a [u8],
    pub width: usize,
    pub height: usize,
    pub stride: usize,
    /// Joint positions (7 arm rad, 2 finger m).
    pub joints: &'a [f64; 9],
    /// The frame's sim time, ns since the episode's reset.
    pub sim_time_ns: u64,
}

impl Predictor {
    /// A predictor over `model`, with input frames `spacing_s` apart.
    pub fn new(model: Vtcn, device: Device, spacing_s: f64) -> Self {
        Self {
            model,
            device,
            spacing_ns: (spacing_s * 1e9).round() as u64,
            encodings: VecDeque::new(),
        }
    }

    /// The network's shape.
    pub fn config(&self) -> &VtcnConfig {
        self.model.config()
    }

    /// Forgets the history (a new episode).
    pub fn reset(&mut self) {
        self.encodings.clear();
    }

    /// Encodes `frame`, keeps it, and returns one probability per fact. A frame older than
    /// the last one (a new episode) clears the history first.
    pub fn predict(&mut self, frame: &FrameIn) -> Vec<f32> {
        let mean = self.latent_of(frame, None);
        let p = sigmoid(self.model.predicate_logits(mean));
        p.into_data().try_to_vec::<f32>().unwrap_or_default()
    }

    /// The pose estimator: encodes `frame` as [`Predictor::predict`] does and returns its
    /// pose vector, the detections (the last `pose_binary` entries) as probabilities.
    pub fn predict_pose(&mut self, frame: &FrameIn) -> Vec<f32> {
        let mean = self.latent_of(frame, None);
        let mut v = (self.model.predicate_logits(mean).into_data())
            .try_to_vec::<f32>()
            .unwrap_or_default();
        let first_bit = v.len().saturating_sub(self.model.config().pose_binary);
        for x in &mut v[first_bit..] {
            *x = 1.0 / (1.0 + (-*x).exp());
        }
        v
    }

    /// The low level: encodes `frame` as [`Predictor::predict`] does and returns the joints
    /// (7 arm rad, 2 fingers m) at the end of ground operator `operator` (its index in the
    /// model's operator table).
    pub fn predict_target(&mut self, frame: &FrameIn, operator: usize) -> [f64; 9] {
        let mut onehot = vec![0f32; self.model.config().operators];
        if let Some(x) = onehot.get_mut(operator) {
            *x = 1.0;
        }
        self.predict_joints(frame, onehot)
    }

    /// The single V-TCN: the joints at the end of the task's current step, for the goal
    /// whose facts are `goal` (one bit per fact of the model's fact table).
    pub fn predict_for_goal(&mut self, frame: &FrameIn, goal: &[bool]) -> [f64; 9] {
        let bits = (0..self.model.config().goal_facts)
            .map(|k| goal.get(k).copied().unwrap_or(false) as u8 as f32)
            .collect();
        self.predict_joints(frame, bits)
    }

    /// The joints out of a joint-predicting model for `frame` and the condition vector.
    fn predict_joints(&mut self, frame: &FrameIn, condition: Vec<f32>) -> [f64; 9] {
        let n = condition.len();
        let c = Tensor::<2>::from_data(TensorData::new(condition, [1, n]), &self.device);
        let mean = self.latent_of(frame, Some(c));
        let q = self.model.predicate_logits(mean);
        let q = q.into_data().try_to_vec::<f32>().unwrap_or_default();
        self.model.config().joints_from_head(&q, frame.joints)
    }

    /// Encodes and keeps `frame`, then the latent mean of the history ending there.
    fn latent_of(&mut self, frame: &FrameIn, condition: Option<Tensor<2>>) -> Tensor<2> {
        if self
            .encodings
            .back()
            .is_some_and(|(t, _)| *t > frame.sim_time_ns)
        {
            self.reset();
        }
        let (s, crop) = (self.model.config().input_px, self.model.config().crop);
        let pixels = resample_rgb(frame.rgb, frame.width, frame.height, frame.stride, &crop, s);
        let rgb: Vec<f32> = pixels.into_iter().map(|v| v as f32 / 255.0).collect();
        let rgb = Tensor::<4>::from_data(TensorData::new(rgb, [1, 3, s, s]), &self.device);
        let joints = Tensor::<2>::from_data(
            TensorData::new(joints_input(frame.joints).to_vec(), [1, 9]),
            &self.device,
        );
        let e = self.model.encode(rgb, joints);
        self.encodings.push_back((frame.sim_time_ns, e));
        let h = self.model.config().history;
        // Keep what the oldest slice can still need, plus a frame of slack.
        let horizon = self.spacing_ns * h as u64 + self.spacing_ns / 2;
        while self
            .encodings
            .front()
            .is_some_and(|(t, _)| frame.sim_time_ns.saturating_sub(*t) > horizon)
        {
            self.encodings.pop_front();
        }
        let slices: Vec<Tensor<2>> = (0..h)
            .rev()
            .map(|k| self.nearest(frame.sim_time_ns as i128 - (k as u64 * self.spacing_ns) as i128))
            .collect();
        let len = self.model.config().encoding_len();
        let x = Tensor::cat(slices, 0).reshape([1, h, len]);
        self.model.latent(x, condition).0
    }

    /// The whole network on `history` frames at once (oldest first), without the kept
    /// encodings and without touching them: what a prediction costs with no cache.
    pub fn predict_cold(&self, frames: &[FrameIn]) -> Vec<f32> {
        let (s, crop) = (self.model.config().input_px, self.model.config().crop);
        let h = frames.len();
        let mut rgb = Vec::with_capacity(h * 3 * s * s);
        let mut joints = Vec::with_capacity(h * 9);
        for f in frames {
            rgb.extend(
                resample_rgb(f.rgb, f.width, f.height, f.stride, &crop, s)
                    .into_iter()
                    .map(|v| v as f32 / 255.0),
            );
            joints.extend(joints_input(f.joints));
        }
        let rgb = Tensor::<4>::from_data(TensorData::new(rgb, [h, 3, s, s]), &self.device);
        let joints = Tensor::<2>::from_data(TensorData::new(joints, [h, 9]), &self.device);
        let e = self.model.encode(rgb, joints);
        let len = self.model.config().encoding_len();
        let (mean, _) = self.model.latent(e.reshape([1, h, len]), None);
        let p = sigmoid(self.model.predicate_logits(mean));
        p.into_data().try_to_vec::<f32>().unwrap_or_default()
    }

    /// The kept encoding nearest in time to `t_ns`; before the first one, the first one
    /// (the episode's first frame repeated, as in training).
    fn nearest(&self, t_ns: i128) -> Tensor<2> {
        let mut best = &self.encodings[0];
        for e in &self.encodings {
            if (e.0 as i128 - t_ns).abs() < (best.0 as i128 - t_ns).abs() {
                best = e;
            }
        }
        best.1.clone()
    }
}
