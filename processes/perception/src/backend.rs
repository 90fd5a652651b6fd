//! Perception backends: what turns a camera frame (and, for the oracle, privileged truth)
//! into predicate probabilities. The process does not know which backend it runs.

use dpdl_kitchen::{KitchenConfig, Observation};
use glam::DAffine3;
use shm_types::{JointState, Pose, WorldTruth};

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

fn affine(p: &Pose) -> DAffine3 {
    dpdl_kitchen::pose_from_parts(p.position_m, p.orientation_xyzw)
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
        let t = input.truth;
        let n = (t.object_count as usize)
            .min(t.object_pose.len())
            .min(self.scene.objects.len());
        let objects: Vec<DAffine3> = t.object_pose[..n].iter().map(affine).collect();
        let obs = Observation {
            objects: &objects,
            tcp: affine(&t.tcp_pose),
            drawer_opening_m: t.drawer_opening_m,
            gripper_opening_m: t.gripper_opening_m,
            attached: (t.attached_object != shm_types::NO_OBJECT)
                .then_some(t.attached_object as usize),
            joints: input.joints.position,
            joint_velocities: input.joints.velocity,
        };
        self.facts
            .iter()
            .map(|(p, args)| {
                let a: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
                // Objects missing from the truth (fewer than the scene has) read as false.
                let v = if n == self.scene.objects.len() {
                    self.scene.evaluate(p, &a, &obs, &self.scene.predicates)
                } else {
                    None
                };
                if v == Some(true) { 1.0 } else { 0.0 }
            })
            .collect()
    }
}
