//! The kitchen scene (`config/kitchen.toml`) and its seeded randomization.
//!
//! World frame: z up, metres, origin on the floor. The robot stands on a pedestal in front
//! of the counter and looks along +x; the drawer is in the counter's front face (the face
//! towards the robot) and slides out along -x.

use crate::KitchenError;
use glam::{DAffine3, DQuat, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The robot's placement and posture.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// URDF, relative to the scene file's directory.
    pub urdf: PathBuf,
    /// Nominal base position (the pedestal top), m, world frame.
    pub base_xyz_m: [f64; 3],
    /// Nominal base heading about z, rad.
    pub base_yaw_rad: f64,
    /// Nominal joint vector at reset: 7 arm joints (rad), 2 fingers (m).
    pub home: [f64; 9],
}

/// A fixed box (counter, cabinet, pedestal).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BoxConfig {
    /// Centre, m, world frame.
    pub center_m: [f64; 3],
    /// Full side lengths, m.
    pub size_m: [f64; 3],
    /// Colour, linear RGB 0..1.
    pub color: [f32; 3],
}

/// The drawer: a box open at the top that slides out of the counter along -x.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DrawerConfig {
    /// Centre of the drawer box when shut, m, world frame.
    pub closed_center_m: [f64; 3],
    /// Outer size of the drawer box, m.
    pub size_m: [f64; 3],
    /// Wall thickness, m.
    pub wall_m: f64,
    /// How far it slides out, m (the prismatic joint's upper limit; 0 is shut).
    pub travel_m: f64,
    /// Handle bar on the front face: length along y, diameter, and standoff from the face, m.
    pub handle_length_m: f64,
    /// Handle bar diameter, m.
    pub handle_diameter_m: f64,
    /// Handle standoff from the drawer's front face, m.
    pub handle_standoff_m: f64,
    /// Colour, linear RGB 0..1.
    pub color: [f32; 3],
}

/// Object shapes.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum ObjectShape {
    /// A box of `size_m`.
    Box,
    /// A cylinder along z: diameter `size_m[0]`, height `size_m[2]`.
    Cylinder,
}

/// A graspable object.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ObjectConfig {
    /// Name, as in the planning domain (`sugar_box`).
    pub name: String,
    /// Shape.
    pub shape: ObjectShape,
    /// Size, m: box sides x, y, z (x is the side the gripper closes across).
    pub size_m: [f64; 3],
    /// Mass, kg.
    pub mass_kg: f64,
    /// Colour, linear RGB 0..1.
    pub color: [f32; 3],
    /// Segmentation id (1..=255; 0 is background).
    pub seg_id: u8,
}

/// The camera.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Eye position, m, world frame.
    pub eye_m: [f64; 3],
    /// Point looked at, m, world frame.
    pub target_m: [f64; 3],
    /// Vertical field of view, rad.
    pub fov_y_rad: f64,
    /// Near clipping distance, m.
    pub near_m: f64,
    /// Far clipping distance, m.
    pub far_m: f64,
}

/// The paper's randomization, driven by a seed.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RandomizeConfig {
    /// Objects on the counter are placed in this x-y rectangle: min corner, m.
    pub counter_area_min_m: [f64; 2],
    /// ... max corner, m.
    pub counter_area_max_m: [f64; 2],
    /// Smallest distance between two objects' centres, m.
    pub min_separation_m: f64,
    /// Probability that an object starts in the drawer instead of on the counter.
    pub in_drawer_probability: f64,
    /// Probability that the drawer starts open (fully).
    pub drawer_open_probability: f64,
    /// Uniform noise added to each arm joint of `home`, rad.
    pub joint_noise_rad: f64,
    /// Uniform noise added to the base x and y, m.
    pub base_offset_m: f64,
    /// Uniform noise added to the base heading, rad.
    pub base_yaw_noise_rad: f64,
}

/// The whole of `config/kitchen.toml`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct KitchenConfig {
    /// The robot.
    pub robot: RobotConfig,
    /// The robot's pedestal.
    pub pedestal: BoxConfig,
    /// The counter (its top is where objects stand).
    pub counter: BoxConfig,
    /// The drawer.
    pub drawer: DrawerConfig,
    /// Objects, in the order of `WorldTruth::object_pose` slots.
    pub objects: Vec<ObjectConfig>,
    /// The camera.
    pub camera: CameraConfig,
    /// Randomization.
    pub randomize: RandomizeConfig,
    /// Thresholds of the ground-truth predicates.
    pub predicates: crate::predicates::PredicateThresholds,
    /// Directory of the file (relative paths resolve against it).
    #[serde(skip)]
    pub dir: PathBuf,
}

/// Where everything starts in one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneState {
    /// The seed it was drawn from.
    pub seed: u64,
    /// Robot base pose, world frame.
    pub base: DAffine3,
    /// Joint vector: 7 arm joints (rad), 2 fingers (m).
    pub joints: [f64; 9],
    /// Drawer opening, m (0 = shut).
    pub drawer_opening_m: f64,
    /// Each object's pose (centre), world frame, in config order.
    pub objects: Vec<DAffine3>,
    /// Whether each object starts in the drawer.
    pub in_drawer: Vec<bool>,
}

impl KitchenConfig {
    /// Reads and checks a scene file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, KitchenError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| KitchenError::Config {
            file: file.clone(),
            message: e.to_string(),
        })?;
        let mut c: KitchenConfig =
            dpdl_toml::from_str(&text, &file).map_err(|e| KitchenError::Config {
                file: format!("{file}:{}:{}", e.line, e.column),
                message: e.what(),
            })?;
        c.dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        c.validate()
            .map_err(|message| KitchenError::Config { file, message })?;
        Ok(c)
    }

    fn validate(&self) -> Result<(), String> {
        let mut ids = Vec::new();
        for o in &self.objects {
            if o.seg_id == 0 || ids.contains(&o.seg_id) {
                return Err(format!(
                    "objects: `{}` needs a unique seg_id in 1..=255",
                    o.name
                ));
            }
            ids.push(o.seg_id);
            // Written so that NaN fails too.
            let positive = |v: f64| v.is_finite() && v > 0.0;
            if !o.size_m.iter().all(|s| positive(*s)) || !positive(o.mass_kg) {
                return Err(format!(
                    "objects: `{}` needs positive size_m and mass_kg",
                    o.name
                ));
            }
        }
        if self.objects.len() > 4 {
            return Err(format!(
                "objects: at most 4 (the wire's WorldTruth slots), found {}",
                self.objects.len()
            ));
        }
        let r = &self.randomize;
        for (key, p) in [
            ("in_drawer_probability", r.in_drawer_probability),
            ("drawer_open_probability", r.drawer_open_probability),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(format!("randomize.{key}: expected 0..=1, got {p}"));
            }
        }
        if r.counter_area_min_m[0] >= r.counter_area_max_m[0]
            || r.counter_area_min_m[1] >= r.counter_area_max_m[1]
        {
            return Err("randomize.counter_area_min_m must be below counter_area_max_m".into());
        }
        if !(self.drawer.travel_m.is_finite() && self.drawer.travel_m > 0.0) {
            return Err("drawer.travel_m must be positive".into());
        }
        let th = &self.predicates;
        if !(0.0..=1.0).contains(&th.detected_min_fraction) {
            return Err(format!(
                "predicates.detected_min_fraction: expected 0..=1, got {}",
                th.detected_min_fraction
            ));
        }
        if !(th.tracked_hold_s.is_finite() && th.tracked_hold_s >= 0.0) {
            return Err(format!(
                "predicates.tracked_hold_s: expected a duration >= 0 s, got {}",
                th.tracked_hold_s
            ));
        }
        Ok(())
    }

    /// The URDF's absolute path.
    pub fn urdf_path(&self) -> PathBuf {
        self.dir.join(&self.robot.urdf)
    }

    /// Height of the counter top, m.
    pub fn counter_top_m(&self) -> f64 {
        self.counter.center_m[2] + self.counter.size_m[2] / 2.0
    }

    /// Centre of the drawer box at `opening` m, world frame.
    pub fn drawer_center(&self, opening_m: f64) -> DVec3 {
        DVec3::from_array(self.drawer.closed_center_m) - DVec3::X * opening_m
    }

    /// Centre of the handle bar at `opening` m, world frame.
    pub fn handle_center(&self, opening_m: f64) -> DVec3 {
        let d = &self.drawer;
        self.drawer_center(opening_m) - DVec3::X * (d.size_m[0] / 2.0 + d.handle_standoff_m)
    }

    /// The counter as axis-aligned boxes `(centre, full size)` around the drawer's cavity
    /// (the drawer's shut volume plus `clearance_m`), so that the drawer slides in and out
    /// of a hole, not through a solid block. Used by the physics and the renderer alike.
    pub fn counter_boxes(&self, clearance_m: f64) -> Vec<(DVec3, DVec3)> {
        let c_min =
            DVec3::from_array(self.counter.center_m) - DVec3::from_array(self.counter.size_m) / 2.0;
        let c_max =
            DVec3::from_array(self.counter.center_m) + DVec3::from_array(self.counter.size_m) / 2.0;
        let d = DVec3::from_array(self.drawer.size_m) / 2.0 + DVec3::splat(clearance_m);
        let k_min = (self.drawer_center(0.0) - d).max(c_min);
        let k_max = (self.drawer_center(0.0) + d).min(c_max);
        let mut out = Vec::new();
        let mut push = |lo: DVec3, hi: DVec3| {
            if (hi - lo).min_element() > 1e-6 {
                out.push(((lo + hi) / 2.0, hi - lo));
            }
        };
        push(c_min, DVec3::new(c_max.x, c_max.y, k_min.z));
        push(DVec3::new(c_min.x, c_min.y, k_max.z), c_max);
        push(
            DVec3::new(c_min.x, c_min.y, k_min.z),
            DVec3::new(c_max.x, k_min.y, k_max.z),
        );
        push(
            DVec3::new(c_min.x, k_max.y, k_min.z),
            DVec3::new(c_max.x, c_max.y, k_max.z),
        );
        push(
            DVec3::new(c_min.x, k_min.y, k_min.z),
            DVec3::new(k_min.x, k_max.y, k_max.z),
        );
        push(
            DVec3::new(k_max.x, k_min.y, k_min.z),
            DVec3::new(c_max.x, k_max.y, k_max.z),
        );
        out
    }

    /// A seeded scene: the same seed always gives the same state.
    pub fn sample(&self, seed: u64) -> SceneState {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let r = &self.randomize;
        let mut sym = |a: f64| {
            if a > 0.0 {
                rng.random_range(-a..=a)
            } else {
                0.0
            }
        };
        let base_xyz = DVec3::from_array(self.robot.base_xyz_m)
            + DVec3::new(sym(r.base_offset_m), sym(r.base_offset_m), 0.0);
        let base = DAffine3::from_rotation_translation(
            DQuat::from_rotation_z(self.robot.base_yaw_rad + sym(r.base_yaw_noise_rad)),
            base_xyz,
        );
        let mut joints = self.robot.home;
        for j in joints.iter_mut().take(7) {
            *j += sym(r.joint_noise_rad);
        }
        let drawer_open = rng.random_bool(r.drawer_open_probability);
        let drawer_opening_m = if drawer_open {
            self.drawer.travel_m
        } else {
            0.0
        };
        let mut objects = Vec::new();
        let mut in_drawer = Vec::new();
        let mut placed: Vec<DVec3> = Vec::new();
        let top = self.counter_top_m();
        for (k, o) in self.objects.iter().enumerate() {
            let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let inside = rng.random_bool(r.in_drawer_probability);
            let center = if inside {
                // Side by side along y inside the drawer, standing on its floor.
                let d = &self.drawer;
                let c = self.drawer_center(drawer_opening_m);
                let floor = c.z - d.size_m[2] / 2.0 + d.wall_m;
                let slot = (k as f64 + 0.5) / self.objects.len() as f64 - 0.5;
                DVec3::new(
                    c.x,
                    c.y + slot * (d.size_m[1] - 2.0 * d.wall_m),
                    floor + o.size_m[2] / 2.0,
                )
            } else {
                // Rejection sampling keeps objects apart; after 100 tries take the last one.
                let mut p = DVec3::ZERO;
                for _ in 0..100 {
                    p = DVec3::new(
                        rng.random_range(r.counter_area_min_m[0]..r.counter_area_max_m[0]),
                        rng.random_range(r.counter_area_min_m[1]..r.counter_area_max_m[1]),
                        top + o.size_m[2] / 2.0,
                    );
                    if placed
                        .iter()
                        .all(|q| (q.truncate() - p.truncate()).length() >= r.min_separation_m)
                    {
                        break;
                    }
                }
                p
            };
            placed.push(center);
            objects.push(DAffine3::from_rotation_translation(
                DQuat::from_rotation_z(yaw),
                center,
            ));
            in_drawer.push(inside);
        }
        SceneState {
            seed,
            base,
            joints,
            drawer_opening_m,
            objects,
            in_drawer,
        }
    }
}
