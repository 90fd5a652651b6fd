//! Perception backends: what turns a camera frame (and, for the oracle, privileged truth)
//! into predicate probabilities. The process does not know which backend it runs.

use dpdl_kitchen::wire::WireState;
use dpdl_kitchen::{KitchenConfig, Observation};
use glam::DAffine3;
use shm_types::{JointState, WorldTruth};

/// What a backend sees of one camera frame.
#[allow(dead_code)] // the pixels are for learned backends; the oracle reads only the truth
pub struct Input<'a> {
    /// RGB8 pixels of the frame, rows top to bottom.
    pub rgb: &'a [u8],
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// The joint state of the frame's tick.
    pub joints: &'a JointState,
    /// The world truth of the frame's tick (privileged: only the oracle may use it).
    pub truth: &'a WorldTruth,
}

/// A perception backend: one probability per ground fact, in the domain's fact order.
pub trait Backend {
    /// Short name for logs.
    fn name(&self) -> &'static str;
    /// Probabilities that each fact holds, `facts.len()` of them.
    fn predicates(&mut self, input: &Input) -> Vec<f32>;
}

/// The paper's oracle: the ground-truth predicates of the frame's world truth, as 0 or 1.
pub struct Oracle {
    scene: KitchenConfig,
    /// `(predicate, args)` of every ground fact, in wire order.
    facts: Vec<(String, Vec<String>)>,
}

impl Oracle {
    /// An oracle for the ground facts `facts` of the kitchen domain. Fails if one of them
    /// is not a predicate the kitchen knows how to compute.
    pub fn new(scene: KitchenConfig, facts: Vec<(String, Vec<String>)>) -> anyhow::Result<Self> {
        let objects = vec![DAffine3::IDENTITY; scene.objects.len()];
        let probe = Observation {
            objects: &objects,
            tcp: DAffine3::IDENTITY,
            drawer_opening_m: 0.0,
            gripper_opening_m: 0.0,
            attached: None,
            joints: [0.0; 9],
            joint_velocities: [0.0; 9],
        };
        for (p, args) in &facts {
            let a: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
            if scene.evaluate(p, &a, &probe, &scene.predicates).is_none() {
                anyhow::bail!("the oracle cannot compute ({p} {})", args.join(" "));
            }
        }
        Ok(Self { scene, facts })
    }
}

impl Backend for Oracle {
    fn name(&self) -> &'static str {
        "oracle"
    }

    fn predicates(&mut self, input: &Input) -> Vec<f32> {
        let state = WireState::new(input.joints, input.truth);
        let obs = state.observation();
        // Objects missing from the truth (fewer than the scene has) read as false.
        let complete = state.objects().len() >= self.scene.objects.len();
        self.facts
            .iter()
            .map(|(p, args)| {
                let a: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
                let v = if complete {
                    self.scene.evaluate(p, &a, &obs, &self.scene.predicates)
                } else {
                    None
                };
                if v == Some(true) { 1.0 } else { 0.0 }
            })
            .collect()
    }
}
