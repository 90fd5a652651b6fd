//! The paper's *Pose estimation* baseline, its kitchen half: what a pose network estimates
//! (a fixed vector of numbers, [`PoseLayout`]), the targets it is trained on (from a tick's
//! world truth), and how an estimate becomes the [`Observation`] that the ground-truth
//! predicate code reads, so that the baseline's predicates are the oracle's code on
//! estimated poses.
//!
//! What is estimated, each in units that put it near [-1, 1] for the network:
//! - the robot base's offset from its nominal pose (x, y and heading, in units of the
//!   scene's randomization): the joints give the hand's pose relative to the base only, and
//!   the base moves by up to `base_offset_m` from scene to scene;
//! - the drawer's opening (share of its travel); the handle's pose follows from it;
//! - each object's centre (dm from the nominal base) and heading about z, as
//!   `cos 2ψ, sin 2ψ` (a box looks the same turned by half a turn); objects are taken to
//!   stand upright (the demonstrations' objects never tip over);
//! - each object's detection (0 or 1: `obj-detected`, occlusion counting), the last
//!   [`PoseLayout::binary`] entries.
//!
//! Stated rules for what no pose gives:
//! - **attachment**: an object (then the handle) is held when the fingers are not open
//!   (`gripper_open_min_m`) and its estimated centre is between the finger pads
//!   (`arm-around` on the estimate);
//! - **detection and tracking**: `obj-detected` is the detection output above 0.5,
//!   `obj-tracked` the oracle's tracker over those detections.

use crate::predicates::{Fact, Observation, Thing};
use crate::scene::KitchenConfig;
use crate::sightings::Sightings;
use crate::{Panda, pose_from_parts};
use glam::{DAffine3, DQuat, DVec3};
use shm_types::{JointState, WorldTruth};

/// Object centres are estimated in decimetres from the nominal base.
const POSITION_UNIT_M: f64 = 0.1;
/// Entries per object before the detection bits: x, y, z, cos 2ψ, sin 2ψ.
const PER_OBJECT: usize = 5;
/// Entries before the objects: base dx, dy, dyaw, drawer opening.
const SCENE_ENTRIES: usize = 4;

/// The layout of a pose estimate for one scene.
#[derive(Debug, Clone)]
pub struct PoseLayout {
    scene: KitchenConfig,
}

/// One decoded estimate, in world units.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseEstimate {
    /// The robot base, world frame.
    pub base: DAffine3,
    /// The drawer's opening, m.
    pub drawer_opening_m: f64,
    /// Each object's pose (upright), scene order.
    pub objects: Vec<DAffine3>,
    /// Each object's detection, scene order.
    pub detected: Vec<bool>,
}

impl PoseLayout {
    pub fn new(scene: KitchenConfig) -> Self {
        Self { scene }
    }

    /// The scene it was made for.
    pub fn scene(&self) -> &KitchenConfig {
        &self.scene
    }

    /// Entries of the vector.
    pub fn len(&self) -> usize {
        SCENE_ENTRIES + (PER_OBJECT + 1) * self.scene.objects.len()
    }

    /// Never empty (the base and the drawer are always there).
    pub fn is_empty(&self) -> bool {
        false
    }

    /// The last entries that are 0/1 (the detections), trained as logits.
    pub fn binary(&self) -> usize {
        self.scene.objects.len()
    }

    /// Each entry's name, in order (what a pose model's manifest lists).
    pub fn names(&self) -> Vec<String> {
        let mut v: Vec<String> = ["base.dx", "base.dy", "base.dyaw", "drawer.opening"]
            .map(str::to_string)
            .into();
        for o in &self.scene.objects {
            for c in ["x_dm", "y_dm", "z_dm", "cos2yaw", "sin2yaw"] {
                v.push(format!("{}.{c}", o.name));
            }
        }
        v.extend(
            self.scene
                .objects
                .iter()
                .map(|o| format!("{}.detected", o.name)),
        );
        v
    }

    fn offset_unit_m(&self) -> f64 {
        self.scene.randomize.base_offset_m.max(1e-3)
    }

    fn yaw_unit_rad(&self) -> f64 {
        self.scene.randomize.base_yaw_noise_rad.max(1e-3)
    }

    fn nominal_base(&self) -> DVec3 {
        DVec3::from_array(self.scene.robot.base_xyz_m)
    }

    /// The targets of one tick: the base from the truth's hand pose and the joints
    /// (`panda`'s kinematics), the drawer and the objects from the truth, and `detected`
    /// (the tick's `obj-detected` truth, scene order). `None` when the truth lacks objects.
    pub fn targets(
        &self,
        panda: &Panda,
        js: &JointState,
        wt: &WorldTruth,
        detected: &[bool],
    ) -> Option<Vec<f32>> {
        let objects = crate::wire::objects(wt);
        if objects.len() < self.scene.objects.len() {
            return None;
        }
        let tcp = pose_from_parts(wt.tcp_pose.position_m, wt.tcp_pose.orientation_xyzw);
        let base = panda.base_from_tcp(&tcp, &js.position);
        let offset = base.translation - self.nominal_base();
        let mut v = vec![
            offset.x / self.offset_unit_m(),
            offset.y / self.offset_unit_m(),
            wrap(yaw_of(&base) - self.scene.robot.base_yaw_rad) / self.yaw_unit_rad(),
            wt.drawer_opening_m / self.scene.drawer.travel_m.max(1e-6),
        ];
        for o in &objects[..self.scene.objects.len()] {
            let p = (o.translation - self.nominal_base()) / POSITION_UNIT_M;
            let twice = 2.0 * yaw_of(o);
            v.extend([p.x, p.y, p.z, twice.cos(), twice.sin()]);
        }
        v.extend((0..self.scene.objects.len()).map(|i| {
            if detected.get(i) == Some(&true) {
                1.0
            } else {
                0.0
            }
        }));
        Some(v.into_iter().map(|x| x as f32).collect())
    }

    /// A network's output (detections as probabilities) in world units. Missing entries
    /// read as 0.
    pub fn decode(&self, v: &[f32]) -> PoseEstimate {
        let at = |i: usize| v.get(i).copied().unwrap_or(0.0) as f64;
        let n = self.scene.objects.len();
        let base = DAffine3::from_rotation_translation(
            DQuat::from_rotation_z(self.scene.robot.base_yaw_rad + at(2) * self.yaw_unit_rad()),
            self.nominal_base() + DVec3::new(at(0), at(1), 0.0) * self.offset_unit_m(),
        );
        let objects = (0..n)
            .map(|i| {
                let k = SCENE_ENTRIES + PER_OBJECT * i;
                let p = DVec3::new(at(k), at(k + 1), at(k + 2)) * POSITION_UNIT_M;
                let yaw = at(k + 4).atan2(at(k + 3)) / 2.0;
                DAffine3::from_rotation_translation(
                    DQuat::from_rotation_z(yaw),
                    self.nominal_base() + p,
                )
            })
            .collect();
        let first_bit = SCENE_ENTRIES + PER_OBJECT * n;
        PoseEstimate {
            base,
            drawer_opening_m: (at(3) * self.scene.drawer.travel_m)
                .clamp(0.0, self.scene.drawer.travel_m),
            objects,
            detected: (0..n).map(|i| at(first_bit + i) >= 0.5).collect(),
        }
    }
}

/// An estimate and a joint state, as the predicates read them (owned; an
/// [`Observation`] borrows from it).
#[derive(Debug, Clone)]
pub struct EstimatedState {
    objects: Vec<DAffine3>,
    tcp: DAffine3,
    drawer_opening_m: f64,
    attached: Option<usize>,
    js: JointState,
}

impl EstimatedState {
    /// The state `estimate` and `js` describe: the hand from the estimated base and the
    /// joints, attachment by the rule of the module's doc.
    pub fn new(
        scene: &KitchenConfig,
        panda: &Panda,
        estimate: &PoseEstimate,
        js: &JointState,
    ) -> Self {
        let mut s = Self {
            objects: estimate.objects.clone(),
            tcp: panda.tcp_pose(estimate.base, &js.position),
            drawer_opening_m: estimate.drawer_opening_m,
            attached: None,
            js: *js,
        };
        s.attached = held(scene, &s.observation(None));
        s
    }

    /// The held thing (object index, or the number of objects for the handle).
    pub fn attached(&self) -> Option<usize> {
        self.attached
    }

    /// As the predicates read it, with what the camera saw.
    pub fn observation<'a>(&'a self, sightings: Option<&'a Sightings>) -> Observation<'a> {
        Observation {
            objects: &self.objects,
            tcp: self.tcp,
            drawer_opening_m: self.drawer_opening_m,
            gripper_opening_m: self.js.position[7] + self.js.position[8],
            attached: self.attached,
            joints: self.js.position,
            joint_velocities: self.js.velocity,
            sightings,
        }
    }
}

/// The attachment rule: the thing (object index, or the number of objects for the
/// handle) whose estimated centre is between the finger pads of a hand whose fingers are
/// not open; objects before the handle. `obs.attached` is not read.
pub fn held(scene: &KitchenConfig, obs: &Observation) -> Option<usize> {
    let th = &scene.predicates;
    if obs.gripper_opening_m >= th.gripper_open_min_m {
        return None;
    }
    (0..scene.objects.len())
        .map(Thing::Object)
        .chain([Thing::Handle])
        .find(|&t| scene.holds(Fact::ArmAround(t), obs, th))
        .map(|t| match t {
            Thing::Object(i) => i,
            Thing::Handle => scene.objects.len(),
        })
}

/// Heading about z of a pose's rotation (its x axis projected on the ground).
fn yaw_of(a: &DAffine3) -> f64 {
    let x = a.matrix3 * DVec3::X;
    x.y.atan2(x.x)
}

/// An angle in (-π, π].
fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let r = a.rem_euclid(t);
    if r > std::f64::consts::PI { r - t } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::pose;
    use glam::DMat3;

    fn scene() -> KitchenConfig {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        KitchenConfig::load(dir.join("../../config/kitchen.toml")).expect("the kitchen loads")
    }

    /// A sampled scene's start as the sim would publish it.
    fn truth_of(s: &crate::SceneState, panda: &Panda) -> (JointState, WorldTruth) {
        let mut wt = WorldTruth::default();
        for (slot, o) in wt.object_pose.iter_mut().zip(&s.objects) {
            *slot = pose(o);
        }
        wt.object_count = s.objects.len() as u32;
        wt.tcp_pose = pose(&panda.tcp_pose(s.base, &s.joints));
        wt.drawer_opening_m = s.drawer_opening_m;
        wt.gripper_opening_m = s.joints[7] + s.joints[8];
        wt.attached_object = shm_types::NO_OBJECT;
        let js = JointState {
            position: s.joints,
            ..Default::default()
        };
        (js, wt)
    }

    #[test]
    fn targets_decode_back_to_the_truth_and_give_the_oracles_predicates() {
        let scene = scene();
        let panda = Panda::load(scene.urdf_path()).expect("the URDF loads");
        let layout = PoseLayout::new(scene.clone());
        assert_eq!(layout.names().len(), layout.len());
        let mut facts: Vec<(String, Vec<String>)> = [
            "gripper-open",
            "arm-free",
            "arm-moving",
            "arm-in-driving-posture",
            "arm-above-counter",
            "arm-in-front-of-drawer",
            "arm-near-handle",
            "arm-around-handle-loose",
            "arm-clear-above-counter",
            "arm-over-drawer",
            "arm-in-drawer",
            "drawer-open",
            "drawer-closed",
            "drawer-open-and-detached",
        ]
        .iter()
        .map(|p| (p.to_string(), vec![]))
        .collect();
        let things = (scene.objects.iter().map(|o| o.name.clone())).chain(["drawer_handle".into()]);
        for t in things {
            for p in ["arm-in-approach-region", "arm-around", "attached"] {
                facts.push((p.into(), vec![t.clone()]));
            }
        }
        for o in &scene.objects {
            let each = [
                "arm-near",
                "obj-clear-above-counter",
                "obj-over-drawer",
                "obj-in-drawer",
                "obj-on-counter",
            ];
            for p in each {
                facts.push((p.into(), vec![o.name.clone()]));
            }
        }
        let table = crate::FactTable::new(scene.clone(), &facts).expect("kitchen facts");
        for seed in 0..12 {
            let s = scene.sample(seed);
            let (js, wt) = truth_of(&s, &panda);
            let detected = vec![true, seed % 2 == 0];
            let v = layout
                .targets(&panda, &js, &wt, &detected)
                .expect("both objects");
            assert_eq!(v.len(), layout.len());
            assert!(v[..4].iter().all(|x| x.abs() <= 1.01), "seed {seed}: {v:?}");
            let est = layout.decode(&v);
            assert_eq!(est.detected, detected);
            assert!((est.base.translation - s.base.translation).length() < 1e-5);
            for (a, b) in est.objects.iter().zip(&s.objects) {
                assert!(
                    (a.translation - b.translation).length() < 1e-5,
                    "seed {seed}"
                );
                // Upright boxes: the same up to half a turn.
                let d = wrap(2.0 * (yaw_of(a) - yaw_of(b)));
                assert!(d.abs() < 1e-4, "seed {seed}: yaw off by {d}");
            }
            let state = EstimatedState::new(&scene, &panda, &est, &js);
            let truth = crate::wire::WireState::new(&js, &wt);
            let got = table.eval(&state.observation(None));
            let want = table.eval(&truth.observation());
            assert_eq!(got, want, "seed {seed}");
        }
    }

    #[test]
    fn a_closed_hand_around_an_object_holds_it_and_an_open_one_does_not() {
        let scene = scene();
        let top = scene.counter_top_m();
        let size = scene.objects[0].size_m;
        let centre = DVec3::new(0.6, 0.1, top + size[2] / 2.0);
        let objects = vec![
            DAffine3::from_translation(centre),
            DAffine3::from_translation(DVec3::new(0.6, 0.4, top + 0.05)),
        ];
        // Pointing down, closing along world x, at the object's centre.
        let down = DMat3::from_cols(DVec3::Y, DVec3::X, DVec3::NEG_Z);
        let obs = |gap: f64, at: DVec3| Observation {
            objects: &objects,
            tcp: DAffine3::from_mat3_translation(down, at),
            drawer_opening_m: 0.0,
            gripper_opening_m: gap,
            attached: None,
            joints: [0.0; 9],
            joint_velocities: [0.0; 9],
            sightings: None,
        };
        assert_eq!(held(&scene, &obs(size[0], centre)), Some(0));
        assert_eq!(
            held(&scene, &obs(0.08, centre)),
            None,
            "open fingers hold nothing"
        );
        let away = centre + DVec3::new(0.0, 0.0, 0.2);
        assert_eq!(
            held(&scene, &obs(size[0], away)),
            None,
            "nothing between the pads"
        );
    }
}
