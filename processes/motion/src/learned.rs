//! The low-level V-TCN as motion's policy (`--policy vtcn`, the paper's π_ll): from the
//! newest camera frames, the joints and the running operator to the joint configuration at
//! the operator's end, which becomes the goal of the executor's limit-respecting
//! trajectory (the paper's GoTo). It never sees the world truth.

use anyhow::{Context, Result};
use dpdl_kitchen::{PolicyError, Waypoint};
use dpdl_motion::{JointLimits, OperatorKey, Policy, PolicyInput};
use dpdl_vtcn::{FrameIn, ModelKind, Predictor};
use std::path::Path;

/// A prediction this close beyond a joint's limit is put on the limit (the network's
/// regression noise around targets that lie on it, e.g. open fingers: measured 2 mm past
/// the open 40 mm); one further out is
/// passed on and the executor refuses it (the arm holds). rad for the arm, m for fingers.
const CLAMP_ARM_RAD: f64 = 0.05;
const CLAMP_FINGER_M: f64 = 0.005;

/// The policy: a predictor over the shipped low-level model.
pub struct VtcnPolicy {
    predictor: Predictor,
    /// The model's operators, in its input order (the domain's ground operators).
    operators: Vec<String>,
    limits: JointLimits,
    /// Sim time of the frame last asked about, ns; a query every `spacing_ns` of frames.
    last_query_ns: Option<u64>,
    spacing_ns: u64,
    /// Wall time of each query (encoder pass and head), said when the process stops.
    inference: dpdl_rt::LatencyHistogram,
}

impl VtcnPolicy {
    /// Loads the model in `dir` and refuses it unless it is a low-level model for exactly
    /// the domain's ground operators `operators` (in wire order).
    pub fn open(dir: &Path, operators: &[String], limits: JointLimits) -> Result<Self> {
        let device = dpdl_vtcn::device();
        let (manifest, model) = dpdl_vtcn::load_model(dir, &device)
            .with_context(|| format!("loading the low-level model {}", dir.display()))?;
        if manifest.architecture.kind != ModelKind::Motion {
            anyhow::bail!(
                "{} is a {} model, not a low-level (motion) one",
                dir.display(),
                manifest.kind
            );
        }
        manifest.check_operators(operators, dir)?;
        let spacing_ns = (manifest.frame_spacing_s * 1e9).round() as u64;
        Ok(Self {
            predictor: Predictor::new(model, device, manifest.frame_spacing_s),
            operators: manifest.operators,
            limits,
            last_query_ns: None,
            spacing_ns,
            inference: dpdl_rt::LatencyHistogram::new(),
        })
    }

    /// `q` with the values just beyond a limit put on it.
    fn clamped(&self, mut q: [f64; 9]) -> [f64; 9] {
        for (k, v) in q.iter_mut().enumerate() {
            let slack = if k < 7 { CLAMP_ARM_RAD } else { CLAMP_FINGER_M };
            let (lo, hi) = (self.limits.lower[k], self.limits.upper[k]);
            if (lo - slack..lo).contains(v) {
                *v = lo;
            } else if (hi..=hi + slack).contains(v) && *v > hi {
                *v = hi;
            }
        }
        q
    }
}

impl Policy for VtcnPolicy {
    fn name(&self) -> &'static str {
        "vtcn"
    }

    /// Plans on the operator's first tick and on each new frame the paper's 5 Hz apart.
    fn plan(
        &mut self,
        op: &OperatorKey,
        started: bool,
        input: &PolicyInput,
    ) -> Result<Option<Vec<Waypoint>>, PolicyError> {
        let Some(cam) = input.camera else {
            return if started {
                Err(PolicyError::NoCamera)
            } else {
                Ok(None)
            };
        };
        let t = cam.sim_time_ns;
        // A frame older than the last one asked about: a new episode.
        if self.last_query_ns.is_some_and(|last| t < last) {
            self.predictor.reset();
            self.last_query_ns = None;
        }
        let due = self
            .last_query_ns
            .is_none_or(|last| t >= last + self.spacing_ns);
        if !started && !due {
            return Ok(None);
        }
        let name = op.to_string();
        let index = (self.operators.iter().position(|o| *o == name))
            .ok_or_else(|| PolicyError::UnknownToModel(name.clone()))?;
        let frame = FrameIn {
            rgb: cam.rgb,
            width: cam.width,
            height: cam.height,
            stride: cam.stride,
            joints: input.joints,
            sim_time_ns: t,
        };
        let t0 = std::time::Instant::now();
        let q = self.predictor.predict_target(&frame, index);
        self.inference.record_ns(t0.elapsed().as_nanos() as u64);
        self.last_query_ns = Some(t);
        Ok(Some(vec![Waypoint {
            joints: self.clamped(q),
            what: "the learned goal",
        }]))
    }
}

impl Drop for VtcnPolicy {
    fn drop(&mut self) {
        if !self.inference.is_empty() {
            eprintln!(
                "dpdl-motion: learned policy: inference per query {}",
                self.inference.summary()
            );
        }
    }
}
