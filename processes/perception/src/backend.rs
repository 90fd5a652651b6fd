//! Perception backends: what turns a camera frame (and, for the oracle alone, privileged
//! truth) into predicate probabilities.

use anyhow::{Context, Result, bail};
use dpdl_kitchen::pose_estimate::{EstimatedState, PoseLayout};
use dpdl_kitchen::{FactTable, GripGap, KitchenConfig, ObjectPermanence, Panda, Tracker};
use dpdl_rt::PipelineConfig;
use dpdl_symbolic::ArbiterSettings;
use shm_types::MAX_PREDICATES;
use shm_types::{ImageHeader, JointState, PredicateState, WorldTruth};
use std::path::Path;

/// The domain's ground facts in wire order: predicate and arguments of each.
pub type GroundFacts = Vec<(String, Vec<String>)>;

/// The backends `dpdl-perception --backend` offers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BackendKind {
    /// Ground truth from the sim's privileged world state (the paper's Oracle).
    Oracle,
    /// The learned high-level V-TCN: pixels and joints only.
    Vtcn,
    /// The paper's *Pose estimation* baseline: a network estimates the poses (robot base,
    /// drawer, objects) and detections from pixels and joints, and the ground-truth
    /// predicate code reads them (`dpdl_kitchen::pose_estimate`).
    Pose,
}

impl BackendKind {
    /// Its shipped model, relative to the configuration file's directory (the oracle has
    /// none).
    pub fn shipped_model(self) -> &'static str {
        match self {
            BackendKind::Oracle | BackendKind::Vtcn => "../models/vtcn-perception",
            BackendKind::Pose => "../models/pose",
        }
    }
}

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

impl FrameInput<'_> {
    /// The frame as a network's predictor takes it.
    fn network_input(&self) -> dpdl_vtcn::FrameIn<'_> {
        let h = self.header;
        dpdl_vtcn::FrameIn {
            rgb: self.rgb,
            width: h.width as usize,
            height: h.height as usize,
            stride: h.row_stride_bytes as usize,
            joints: &self.joints.position,
            sim_time_ns: h.header.sim_time_ns,
        }
    }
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
    /// The backend `kind` for the domain's ground `facts` (wire order); a learned one
    /// loads its model from `model` and computes on `threads` CPU threads.
    pub fn open(
        kind: BackendKind,
        scene: &KitchenConfig,
        facts: &[(String, Vec<String>)],
        model: &Path,
        threads: usize,
    ) -> anyhow::Result<Self> {
        Ok(match kind {
            BackendKind::Oracle => Backend::Oracle(Box::new(Oracle::new(scene.clone(), facts)?)),
            BackendKind::Vtcn => {
                // Before burn's first use: its thread pool reads this once.
                // SAFETY: no other thread exists yet.
                unsafe { std::env::set_var("RAYON_NUM_THREADS", threads.max(1).to_string()) };
                let names: Vec<String> = facts.iter().map(|(p, a)| fact_name(p, a)).collect();
                let vtcn = Vtcn::load(model, &names)
                    .with_context(|| format!("loading the V-TCN from {}", model.display()))?;
                Backend::Learned(Box::new(vtcn))
            }
            BackendKind::Pose => {
                // SAFETY: as above, no other thread exists yet.
                unsafe { std::env::set_var("RAYON_NUM_THREADS", threads.max(1).to_string()) };
                let pose = PoseEstimation::load(model, scene, facts).with_context(|| {
                    format!("loading the pose estimator from {}", model.display())
                })?;
                Backend::Learned(Box::new(pose))
            }
        })
    }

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
        self.predictor.predict(&frame.network_input())
    }
}

/// The paper's *Pose estimation* baseline: a network's pose estimate, read by the
/// ground-truth predicate code (the oracle's, on estimated poses instead of the truth).
pub struct PoseEstimation {
    predictor: dpdl_vtcn::Predictor,
    layout: PoseLayout,
    panda: Panda,
    facts: FactTable,
    tracker: Tracker,
}

impl PoseEstimation {
    /// Loads the pose model in `dir`, refused unless its outputs are the entries `scene`'s
    /// pose layout has; the predicates are the domain's ground `facts` (wire order).
    pub fn load(
        dir: &Path,
        scene: &KitchenConfig,
        facts: &[(String, Vec<String>)],
    ) -> anyhow::Result<Self> {
        let device = dpdl_vtcn::device();
        let (manifest, model) = dpdl_vtcn::load_model(dir, &device)?;
        if manifest.architecture.kind != dpdl_vtcn::ModelKind::Pose {
            bail!(
                "{} holds a {} model, not a pose estimator (scripts/train pose makes one)",
                dir.display(),
                manifest.kind
            );
        }
        let layout = PoseLayout::new(scene.clone());
        manifest.check_facts(&layout.names(), dir)?;
        let urdf = scene.urdf_path();
        let panda = Panda::load(&urdf).with_context(|| format!("loading {}", urdf.display()))?;
        Ok(Self {
            predictor: dpdl_vtcn::Predictor::new(model, device, manifest.frame_spacing_s),
            layout,
            panda,
            facts: FactTable::new(scene.clone(), facts)?,
            tracker: Tracker::new(scene),
        })
    }
}

impl Learned for PoseEstimation {
    fn name(&self) -> &'static str {
        "pose"
    }

    fn predicates(&mut self, frame: &FrameInput) -> Vec<f32> {
        let h = frame.header;
        let v = self.predictor.predict_pose(&frame.network_input());
        let estimate = self.layout.decode(&v);
        let state = EstimatedState::new(self.layout.scene(), &self.panda, &estimate, frame.joints);
        let seen = (self.tracker).see_detections(h.header.sim_time_ns, &estimate.detected);
        (self.facts.eval(&state.observation(Some(&seen))).into_iter())
            .map(|v| if v { 1.0 } else { 0.0 })
            .collect()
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
    pub fn new(scene: KitchenConfig, facts: &[(String, Vec<String>)]) -> anyhow::Result<Self> {
        Ok(Self {
            tracker: Tracker::new(&scene),
            facts: FactTable::new(scene, facts)?,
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

/// A ground fact's name as the grounding prints it (`dpdl_symbolic::Atom`): `(pred a b)`.
fn fact_name(predicate: &str, args: &[String]) -> String {
    let mut name = format!("({predicate}");
    for a in args {
        name.push(' ');
        name.push_str(a);
    }
    name + ")"
}

/// What is applied to a backend's beliefs before they are published (never to the
/// oracle's).
#[derive(Debug, Clone, Copy)]
pub struct Filters {
    /// Keep an object the backend stops seeing where it was last seen.
    pub permanence: bool,
    /// Clear an object's cage and hold when the fingers are too close to have it between
    /// them.
    pub gap_rule: bool,
}

/// Perception's step: a frame in, the `PredicateState` that answers it out (the backend,
/// then, for a learned one, the fingers' gap rule and object permanence, then the wire
/// encoding).
pub struct Perceiver {
    backend: Backend,
    gap_rule: Option<GripGap>,
    permanence: Option<ObjectPermanence>,
    hash: u64,
}

impl Perceiver {
    /// Over `backend`, for the ground facts `facts` of the table `hash` in `scene`;
    /// `filters` for a learned backend (the oracle's predicates pass as they are).
    pub fn new(
        backend: Backend,
        scene: &KitchenConfig,
        facts: &[(String, Vec<String>)],
        hash: u64,
        filters: Filters,
    ) -> Self {
        let learned = !backend.needs_truth();
        let gap_rule = (filters.gap_rule && learned).then(|| GripGap::new(scene, facts));
        let permanence = (filters.permanence && learned).then(|| ObjectPermanence::new(facts));
        Self {
            backend,
            gap_rule,
            permanence,
            hash,
        }
    }

    pub fn backend(&self) -> &Backend {
        &self.backend
    }

    /// Objects kept by object permanence (0 without it).
    pub fn permanent_objects(&self) -> usize {
        self.permanence.as_ref().map_or(0, |k| k.objects())
    }

    /// The fingers' gap below which no object is read as caged or held, m (`None`: no
    /// such rule).
    pub fn gap_rule_below_m(&self) -> Option<f64> {
        self.gap_rule.as_ref().map(GripGap::empty_below_m)
    }

    /// The answer to `frame` (`truth`: the oracle's privileged input).
    pub fn answer(&mut self, frame: &FrameInput, truth: Option<&Privileged>) -> PredicateState {
        let started = std::time::Instant::now();
        let mut probs = self.backend.predicates(frame, truth);
        // Before permanence, which remembers an object while it is held.
        if let Some(rule) = &self.gap_rule {
            let q = &frame.joints.position;
            rule.apply(q[7] + q[8], &mut probs);
        }
        if let Some(k) = self.permanence.as_mut() {
            k.apply(frame.header.header.sim_time_ns, &mut probs);
        }
        let compute_us = started.elapsed().as_micros().min(u32::MAX as u128) as u32;
        dpdl_codec::predicate_state(self.hash, &probs, compute_us, frame.header)
    }
}

/// The domain's ground facts in wire order and their table's hash. They do not depend on
/// the task (the kitchen's things are domain constants): the configured task's grounding
/// gives them.
pub fn ground_facts(config: &PipelineConfig) -> Result<(GroundFacts, u64)> {
    let arbiter: ArbiterSettings = config.section()?;
    let ground = arbiter.task_world(&config.dir, &arbiter.task)?.ground;
    if ground.facts.len() > MAX_PREDICATES {
        bail!(
            "the domain has {} ground facts; the wire carries at most {MAX_PREDICATES}",
            ground.facts.len()
        );
    }
    let facts = (ground.facts.iter())
        .map(|f| (f.predicate.clone(), f.args.clone()))
        .collect();
    Ok((facts, ground.table_hash()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A learned backend that sees every fact with the same probability.
    struct Constant(f32, usize);

    impl Learned for Constant {
        fn name(&self) -> &'static str {
            "constant"
        }
        fn predicates(&mut self, _: &FrameInput) -> Vec<f32> {
            vec![self.0; self.1]
        }
    }

    #[test]
    fn a_frame_is_answered_in_the_tables_order_with_its_trace() {
        let facts = vec![
            ("arm-is-free".to_string(), vec![]),
            ("cage-obj".to_string(), vec!["sugar_box".to_string()]),
        ];
        let backend = Backend::Learned(Box::new(Constant(0.8, facts.len())));
        let off = Filters {
            permanence: false,
            gap_rule: false,
        };
        let mut perceiver = Perceiver::new(backend, &scene(), &facts, 0xfeed, off);
        assert_eq!(perceiver.permanent_objects(), 0);
        assert_eq!(perceiver.gap_rule_below_m(), None);
        let mut header = ImageHeader::default();
        header.header.seq = 5;
        header.header.trace.sim_tick = 150;
        let joints = JointState::default();
        let frame = FrameInput {
            header: &header,
            rgb: &[],
            joints: &joints,
        };
        let msg = perceiver.answer(&frame, None);
        assert_eq!(msg.checked(0xfeed, 2).unwrap(), &[0.8, 0.8]);
        assert_eq!(msg.header.trace.sim_tick, 150);
        assert_eq!(msg.header.trace.frame_seq, 5, "it answers frame 5");
    }

    fn scene() -> KitchenConfig {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        KitchenConfig::load(dir.join("../../config/kitchen.toml")).expect("the kitchen loads")
    }

    #[test]
    fn shut_fingers_clear_a_learned_backends_cage_and_hold_of_an_object() {
        let facts: Vec<(String, Vec<String>)> = [
            ("arm-free", vec![]),
            ("arm-around", vec!["sugar_box"]),
            ("attached", vec!["sugar_box"]),
            ("attached", vec!["drawer_handle"]),
        ]
        .into_iter()
        .map(|(p, a)| (p.to_string(), a.into_iter().map(String::from).collect()))
        .collect();
        let on = Filters {
            permanence: false,
            gap_rule: true,
        };
        let backend = Backend::Learned(Box::new(Constant(0.2, facts.len())));
        let mut perceiver = Perceiver::new(backend, &scene(), &facts, 0xfeed, on);
        assert!(perceiver.gap_rule_below_m().is_some());
        let header = ImageHeader::default();
        let mut joints = JointState::default();
        for (gap_m, expected) in [(0.0, [0.8, 0.0, 0.0, 0.2]), (0.039, [0.2; 4])] {
            joints.position[7] = gap_m / 2.0;
            joints.position[8] = gap_m / 2.0;
            let frame = FrameInput {
                header: &header,
                rgb: &[],
                joints: &joints,
            };
            let msg = perceiver.answer(&frame, None);
            assert_eq!(msg.checked(0xfeed, 4).unwrap(), &expected, "gap {gap_m} m");
        }
    }

    #[test]
    fn fact_names_are_the_groundings() {
        assert_eq!(fact_name("arm-is-free", &[]), "(arm-is-free)");
        let args = ["sugar_box".to_string(), "drawer".to_string()];
        assert_eq!(fact_name("in", &args), "(in sugar_box drawer)");
    }
}
