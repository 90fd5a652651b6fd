//! Perception backends: what turns a camera frame (and, for the oracle alone, privileged
//! truth) into predicate probabilities.

use dpdl_kitchen::{FactTable, KitchenConfig, Tracker};
use shm_types::{ImageHeader, JointState, WorldTruth};

/// What every backend sees of one camera frame: its header (sequence number, sim time,
/// trace), its pixels and the joint state of its tick. There is no world truth in it: a
/// learned backend gets only this, so it cannot read the truth by construction.
pub struct FrameInput<'a> {
    /// The frame's header: `header.seq`, `header.sim_time_ns` (0 again after an episode
    /// reset), width, height, row stride.
    pub header: &'a ImageHeader,
    /// RGB8 pixels, rows top to bottom, `header.row_stride_bytes` apart.
    pub rgb: &'a [u8],
    /// The joint state of the frame's tick.
    pub joints: &'a JointState,
}

/// A perception backend. The oracle alone takes the sim's privileged world truth; every
/// other backend is a [`Learned`] one, whose input is the frame alone.
pub enum Backend {
    /// The paper's Oracle: ground truth of the frame's tick.
    Oracle(Box<Oracle>),
    /// A backend that sees only [`FrameInput`].
    Learned(Box<dyn Learned>),
}

/// A backend from pixels and joints: one probability per ground fact, in wire order.
pub trait Learned {
    /// Short name for logs.
    fn name(&self) -> &'static str;
    /// Probabilities that each fact holds.
    fn predicates(&mut self, frame: &FrameInput) -> Vec<f32>;
}

impl Backend {
    /// Short name for logs.
    pub fn name(&self) -> &'static str {
        match self {
            Backend::Oracle(_) => "oracle",
            Backend::Learned(b) => b.name(),
        }
    }

    /// Whether a frame waits for its tick's world truth.
    pub fn needs_truth(&self) -> bool {
        matches!(self, Backend::Oracle(_))
    }

    /// The frame's probabilities; `truth` is read by the oracle only.
    pub fn predicates(&mut self, frame: &FrameInput, truth: Option<&Privileged>) -> Vec<f32> {
        match self {
            Backend::Oracle(o) => o.predicates(frame, truth),
            Backend::Learned(b) => b.predicates(frame),
        }
    }
}

/// The high-level V-TCN of the paper: the last frames 0.2 s apart and their joints in,
/// predicate probabilities out (`crates/vtcn`).
pub struct Vtcn {
    predictor: dpdl_vtcn::Predictor,
}

impl Vtcn {
    /// Loads the model in `dir`, refused unless it was trained for `facts` (the domain's
    /// ground facts in wire order).
    pub fn load(dir: &std::path::Path, facts: &[String]) -> anyhow::Result<Self> {
        let device = dpdl_vtcn::device();
        let (manifest, model) = dpdl_vtcn::load_model(dir, &device)?;
        manifest.check_facts(facts, dir)?;
        Ok(Self {
            predictor: dpdl_vtcn::Predictor::new(model, device, manifest.frame_spacing_s),
        })
    }
}

impl Learned for Vtcn {
    fn name(&self) -> &'static str {
        "vtcn"
    }

    fn predicates(&mut self, frame: &FrameInput) -> Vec<f32> {
        let h = frame.header;
        self.predictor.predict(&dpdl_vtcn::FrameIn {
            rgb: frame.rgb,
            width: h.width as usize,
            height: h.height as usize,
            stride: h.row_stride_bytes as usize,
            joints: &frame.joints.position,
            sim_time_ns: h.header.sim_time_ns,
        })
    }
}

/// What the sim knows of a frame's tick and a camera cannot: the world truth, and how many
/// pixels of each object the frame's rendered segmentation shows (for `obj-detected`).
pub struct Privileged<'a> {
    /// The world truth of the frame's tick.
    pub truth: &'a WorldTruth,
    /// Pixels of each scene object in the frame's segmentation, scene order.
    pub visible_px: &'a [u32],
}

/// The paper's oracle: the ground-truth predicates of the frame's world truth, as 0 or 1.
pub struct Oracle {
    facts: FactTable,
    tracker: Tracker,
}

impl Oracle {
    /// An oracle for the ground facts `facts` of the kitchen domain. Fails if one of them
    /// is not a predicate the kitchen knows how to compute.
    pub fn new(scene: KitchenConfig, facts: Vec<(String, Vec<String>)>) -> anyhow::Result<Self> {
        Ok(Self {
            tracker: Tracker::new(&scene),
            facts: FactTable::new(scene, &facts)?,
        })
    }

    /// The ground truth of the frame's tick as 0 or 1 (all false without a truth, or when
    /// it lacks some of the scene's objects). Frames come in order, so the tracker's
    /// window (`obj-tracked`) spans the frames before this one.
    fn predicates(&mut self, frame: &FrameInput, truth: Option<&Privileged>) -> Vec<f32> {
        let h = frame.header;
        let seen = truth.map(|t| {
            self.tracker.see(
                h.header.sim_time_ns,
                t.visible_px,
                h.width as usize * h.height as usize,
            )
        });
        match truth.and_then(|t| self.facts.eval_wire(frame.joints, t.truth, seen.as_ref())) {
            Some(v) => v.into_iter().map(|v| if v { 1.0 } else { 0.0 }).collect(),
            None => vec![0.0; self.facts.len()],
        }
    }
}
