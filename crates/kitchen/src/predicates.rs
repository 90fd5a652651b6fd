//! Ground-truth predicates: every predicate of `config/domain/kitchen.pddl`, computed from
//! privileged world state (the paper's "ground-truth predicate implementation", and the
//! labels a learned perception is trained on). Each definition is written next to its
//! code; every distance and angle is a key of `[predicates]` in `config/kitchen.toml`.
//!
//! The fact order on the wire belongs to the symbolic layer's grounding; this module
//! answers by name (`evaluate("obj-in-drawer", &["sugar_box"])`), so the two never have to
//! agree on anything but the domain's vocabulary.

use crate::scene::KitchenConfig;
use glam::{DAffine3, DQuat, DVec3};
use serde::Deserialize;

/// Thresholds of the geometric definitions (m, rad, rad/s).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredicateThresholds {
    /// `gripper-open`: finger gap at least this, m.
    pub gripper_open_min_m: f64,
    /// `arm-moving`: some arm joint faster than this, rad/s.
    pub moving_min_rad_s: f64,
    /// `arm-in-driving-posture`: every arm joint within this of `robot.home`, rad.
    pub driving_posture_tolerance_rad: f64,
    /// `arm-in-approach-region ?o`: TCP this high above the object's top, at least, m ...
    pub approach_height_min_m: f64,
    /// ... and at most, m ...
    pub approach_height_max_m: f64,
    /// ... and at most this far from the object's axis horizontally, m.
    pub approach_lateral_m: f64,
    /// `arm-in-approach-region drawer_handle`: TCP this high above the handle, at least,
    /// m ...
    pub handle_approach_min_m: f64,
    /// ... and at most, m (also how far `arm-in-front-of-drawer` reaches out and up) ...
    pub handle_approach_max_m: f64,
    /// ... and within this of the bar horizontally, m (`arm-in-front-of-drawer`: this far
    /// sideways, and this far behind the bar's plane or below it).
    pub handle_lateral_m: f64,
    /// `arm-near-handle`: TCP within this of the handle centre, m.
    pub near_handle_m: f64,
    /// `arm-near ?o`: TCP within this of the object's vertical axis, m (and between the
    /// object's centre height and `approach_height_max_m` above its top).
    pub near_object_m: f64,
    /// `arm-around ?x`: slack around the thing inside the finger region, m.
    pub around_slack_m: f64,
    /// `arm-clear-above-counter`: TCP this high above the counter top, m.
    pub arm_clear_height_m: f64,
    /// `obj-clear-above-counter`: object's bottom this high above the counter top, m.
    pub obj_clear_height_m: f64,
    /// `obj-on-counter`, `obj-in-drawer`: bottom within this of the surface, m.
    pub rest_tolerance_m: f64,
    /// `drawer-open`: opening at least this, m.
    pub drawer_open_min_m: f64,
    /// `drawer-closed`: opening at most this, m.
    pub drawer_closed_max_m: f64,
}

/// Privileged state, as the sim publishes it in `WorldTruth` and `JointState`.
#[derive(Debug, Clone)]
pub struct Observation<'a> {
    /// Object poses (centres), scene order.
    pub objects: &'a [DAffine3],
    /// TCP pose.
    pub tcp: DAffine3,
    /// Drawer opening, m.
    pub drawer_opening_m: f64,
    /// Finger gap, m.
    pub gripper_opening_m: f64,
    /// Held thing: object index, or the number of objects for the handle.
    pub attached: Option<usize>,
    /// Joint positions.
    pub joints: [f64; 9],
    /// Joint velocities.
    pub joint_velocities: [f64; 9],
}

/// A thing a predicate can be about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Thing {
    Object(usize),
    Handle,
}

/// Half of the extent along the unit axis `a` of a box with half-sizes `half` and rotation
/// `r` (how far the box reaches from its centre along `a`). Shared with the physics' grasp
/// test, so "between the fingers" means the same thing in both.
pub fn half_extent_along(half: DVec3, r: DQuat, a: DVec3) -> f64 {
    (0..3)
        .map(|i| (r * DVec3::AXES[i]).dot(a).abs() * half[i])
        .sum()
}

impl KitchenConfig {
    fn thing(&self, name: &str) -> Option<Thing> {
        if name == "drawer_handle" {
            return Some(Thing::Handle);
        }
        self.objects
            .iter()
            .position(|o| o.name == name)
            .map(Thing::Object)
    }

    /// Whether `xy` lies over the counter's top.
    pub(crate) fn over_counter(&self, p: DVec3) -> bool {
        let c = DVec3::from_array(self.counter.center_m);
        let h = DVec3::from_array(self.counter.size_m) / 2.0;
        (p.x - c.x).abs() <= h.x && (p.y - c.y).abs() <= h.y
    }

    /// Whether `p`'s x-y lies inside the drawer's walls at `opening`.
    pub(crate) fn over_drawer_interior(&self, p: DVec3, opening_m: f64) -> bool {
        let c = self.drawer_center(opening_m);
        let inner = DVec3::from_array(self.drawer.size_m) / 2.0 - DVec3::splat(self.drawer.wall_m);
        (p.x - c.x).abs() <= inner.x && (p.y - c.y).abs() <= inner.y
    }

    /// Height of the drawer's rim at `opening`, m.
    pub(crate) fn drawer_top_m(&self, opening_m: f64) -> f64 {
        self.drawer_center(opening_m).z + self.drawer.size_m[2] / 2.0
    }

    /// Height of the drawer's inside floor at `opening`, m.
    pub(crate) fn drawer_floor_m(&self, opening_m: f64) -> f64 {
        self.drawer_center(opening_m).z - self.drawer.size_m[2] / 2.0 + self.drawer.wall_m
    }

    /// Whether the point projects into the camera image (in front of the camera).
    fn in_view(&self, p: DVec3) -> bool {
        let c = &self.camera;
        let eye = DVec3::from_array(c.eye_m);
        let forward = (DVec3::from_array(c.target_m) - eye).normalize();
        let right = forward.cross(DVec3::Z).normalize();
        let up = right.cross(forward);
        let d = p - eye;
        let depth = d.dot(forward);
        if depth < c.near_m || depth > c.far_m {
            return false;
        }
        // The scene's camera images are square or wider: the vertical FOV bounds both axes.
        let t = (c.fov_y_rad / 2.0).tan() * depth;
        d.dot(up).abs() <= t && d.dot(right).abs() <= t
    }

    /// Centre of `thing` now.
    fn center(&self, thing: Thing, obs: &Observation) -> DVec3 {
        match thing {
            Thing::Object(i) => obs.objects[i].translation,
            Thing::Handle => self.handle_center(obs.drawer_opening_m),
        }
    }

    /// Bottom height of object `i`: centre minus its half extent along z.
    pub(crate) fn bottom_m(&self, i: usize, obs: &Observation) -> f64 {
        let (_, r, c) = obs.objects[i].to_scale_rotation_translation();
        c.z - half_extent_along(DVec3::from_array(self.objects[i].size_m) / 2.0, r, DVec3::Z)
    }

    /// Top height of object `i`: centre plus its half extent along z.
    pub(crate) fn top_m(&self, i: usize, obs: &Observation) -> f64 {
        let (_, r, c) = obs.objects[i].to_scale_rotation_translation();
        c.z + half_extent_along(DVec3::from_array(self.objects[i].size_m) / 2.0, r, DVec3::Z)
    }

    /// `arm-around ?x`: the thing's centre is in the region between the finger pads (TCP
    /// frame: within 3 cm along the pads' width, within the thing's half height along the
    /// approach axis) and it fits the current finger gap (plus slack).
    fn around(&self, thing: Thing, obs: &Observation, th: &PredicateThresholds) -> bool {
        let close = obs.tcp.matrix3 * DVec3::Y;
        let local = obs.tcp.inverse().transform_point3(self.center(thing, obs));
        let (half_close, half_depth) = match thing {
            Thing::Object(i) => {
                let (_, r, _) = obs.objects[i].to_scale_rotation_translation();
                let half = DVec3::from_array(self.objects[i].size_m) / 2.0;
                (
                    half_extent_along(half, r, close),
                    half_extent_along(half, r, obs.tcp.matrix3 * DVec3::Z),
                )
            }
            Thing::Handle => (
                self.drawer.handle_diameter_m / 2.0,
                self.drawer.handle_diameter_m / 2.0,
            ),
        };
        local.x.abs() <= 0.03
            && local.y.abs() + half_close <= obs.gripper_opening_m / 2.0 + th.around_slack_m
            && local.z.abs() <= half_depth + th.around_slack_m
    }

    /// The truth value of a ground predicate, or `None` if the name or arguments are not
    /// the kitchen domain's.
    pub fn evaluate(
        &self,
        predicate: &str,
        args: &[&str],
        obs: &Observation,
        th: &PredicateThresholds,
    ) -> Option<bool> {
        let tcp = obs.tcp.translation;
        let handle = self.handle_center(obs.drawer_opening_m);
        let top = self.counter_top_m();
        // In front of the drawer: the volume before its front, from the bar's plane out
        // to `handle_approach_max_m`, from the bar's height up as far, and no wider than
        // the bar's reach sideways.
        let in_front_of_drawer = || {
            let dx = handle.x - tcp.x;
            let dz = tcp.z - handle.z;
            (-th.handle_lateral_m..=th.handle_approach_max_m).contains(&dx)
                && (-th.handle_lateral_m..=th.handle_approach_max_m).contains(&dz)
                && (tcp.y - handle.y).abs() <= th.handle_lateral_m
        };
        // The handle's pre-grasp region: above the bar (it is grasped from above).
        let above_handle = || {
            (th.handle_approach_min_m..=th.handle_approach_max_m).contains(&(tcp.z - handle.z))
                && (tcp - handle).truncate().length() <= th.handle_lateral_m
        };
        let one = |args: &[&str]| match args {
            [a] => self.thing(a),
            _ => None,
        };
        let object = |args: &[&str]| match one(args) {
            Some(Thing::Object(i)) => Some(i),
            _ => None,
        };
        let value = match (predicate, args.len()) {
            ("gripper-open", 0) => obs.gripper_opening_m >= th.gripper_open_min_m,
            ("arm-free", 0) => obs.attached.is_none(),
            ("arm-moving", 0) => obs.joint_velocities[..7]
                .iter()
                .any(|v| v.abs() > th.moving_min_rad_s),
            ("arm-in-driving-posture", 0) => obs.joints[..7]
                .iter()
                .zip(&self.robot.home[..7])
                .all(|(q, h)| (q - h).abs() <= th.driving_posture_tolerance_rad),
            ("arm-above-counter", 0) => self.over_counter(tcp) && tcp.z > top,
            ("arm-in-front-of-drawer", 0) => in_front_of_drawer(),
            ("arm-near-handle", 0) => (tcp - handle).length() <= th.near_handle_m,
            ("arm-in-approach-region", 1) => match one(args)? {
                Thing::Handle => above_handle(),
                Thing::Object(i) => {
                    let o = obs.objects[i].translation;
                    let above = tcp.z - (o.z + self.objects[i].size_m[2] / 2.0);
                    (th.approach_height_min_m..=th.approach_height_max_m).contains(&above)
                        && (tcp - o).truncate().length() <= th.approach_lateral_m
                }
            },
            ("arm-around", 1) => self.around(one(args)?, obs, th),
            // Over the object: from its pre-grasp region down to around it.
            ("arm-near", 1) => {
                let i = object(args)?;
                let o = obs.objects[i].translation;
                let top = o.z + self.objects[i].size_m[2] / 2.0;
                (tcp - o).truncate().length() <= th.near_object_m
                    && tcp.z >= o.z
                    && tcp.z <= top + th.approach_height_max_m
            }
            ("arm-around-handle-loose", 0) => {
                // Around the handle, but the fingers close along the bar instead of across it.
                let close = obs.tcp.matrix3 * DVec3::Y;
                (tcp - handle).length() <= 0.03 && close.dot(DVec3::Y).abs() > 0.5
            }
            ("attached", 1) => {
                let n = self.objects.len();
                obs.attached
                    == Some(match one(args)? {
                        Thing::Object(i) => i,
                        Thing::Handle => n,
                    })
            }
            ("arm-clear-above-counter", 0) => {
                self.over_counter(tcp) && tcp.z >= top + th.arm_clear_height_m
            }
            ("obj-clear-above-counter", 1) => {
                let i = object(args)?;
                let o = obs.objects[i].translation;
                self.over_counter(o)
                    && !self.over_drawer_interior(o, obs.drawer_opening_m)
                    && self.bottom_m(i, obs) >= top + th.obj_clear_height_m
            }
            ("arm-over-drawer", 0) => {
                self.over_drawer_interior(tcp, obs.drawer_opening_m)
                    && tcp.z > self.drawer_top_m(obs.drawer_opening_m) + 0.03
            }
            ("arm-in-drawer", 0) => {
                self.over_drawer_interior(tcp, obs.drawer_opening_m)
                    && tcp.z <= self.drawer_top_m(obs.drawer_opening_m) + 0.03
            }
            ("obj-over-drawer", 1) => {
                let i = object(args)?;
                self.over_drawer_interior(obs.objects[i].translation, obs.drawer_opening_m)
                    && self.bottom_m(i, obs) > self.drawer_top_m(obs.drawer_opening_m)
            }
            ("obj-in-drawer", 1) => {
                let i = object(args)?;
                let bottom = self.bottom_m(i, obs);
                self.over_drawer_interior(obs.objects[i].translation, obs.drawer_opening_m)
                    && bottom >= self.drawer_floor_m(obs.drawer_opening_m) - th.rest_tolerance_m
                    && bottom <= self.drawer_top_m(obs.drawer_opening_m)
            }
            ("obj-on-counter", 1) => {
                let i = object(args)?;
                self.over_counter(obs.objects[i].translation)
                    && (self.bottom_m(i, obs) - top).abs() <= th.rest_tolerance_m
            }
            // The oracle sees an object when its centre is in the camera's view (occlusion is
            // not modelled) and tracks whatever it sees.
            ("obj-detected", 1) | ("obj-tracked", 1) => {
                self.in_view(obs.objects[object(args)?].translation)
            }
            ("drawer-open", 0) => obs.drawer_opening_m >= th.drawer_open_min_m,
            ("drawer-closed", 0) => obs.drawer_opening_m <= th.drawer_closed_max_m,
            ("drawer-open-and-detached", 0) => {
                obs.drawer_opening_m >= th.drawer_open_min_m
                    && obs.attached != Some(self.objects.len())
            }
            _ => return None,
        };
        Some(value)
    }
}
