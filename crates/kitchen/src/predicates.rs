//! Ground-truth predicates: every predicate of `config/domain/kitchen.pddl`, computed from
//! privileged world state (the paper's "ground-truth predicate implementation", and the
//! labels a learned perception is trained on). Each definition is written next to its
//! code; every distance and angle is a key of `[predicates]` in `config/kitchen.toml`.
//!
//! The fact order on the wire belongs to the symbolic layer's grounding; this module
//! answers by name (`evaluate("obj-in-drawer", &["sugar_box"])`), so the two never have to
//! agree on anything but the domain's vocabulary. Per-frame users resolve the names once
//! into a [`FactTable`].

use crate::panda::Panda;
use crate::scene::{KitchenConfig, SceneState};
use crate::sightings::Sightings;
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
    /// `obj-detected ?o`: at least this fraction of the frame's pixels show `?o` in the
    /// rendered segmentation (0..1).
    pub detected_min_fraction: f64,
    /// `obj-tracked ?o`: `?o` was detected at most this long ago, s of sim time.
    pub tracked_hold_s: f64,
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
    /// What the camera saw of each object at this frame (`obj-detected`, `obj-tracked`);
    /// `None` without a camera frame, where neither holds.
    pub sightings: Option<&'a Sightings>,
}

impl<'a> Observation<'a> {
    /// A sampled scene as it starts, before any physics: the arm at its sampled joints and
    /// at rest, nothing held, no camera frame. (Whether a task's goal already holds there:
    /// such a scene tests nothing, and evaluations skip it.)
    pub fn at_start(s: &'a SceneState, panda: &Panda) -> Self {
        Observation {
            objects: &s.objects,
            tcp: panda.tcp_pose(s.base, &s.joints),
            drawer_opening_m: s.drawer_opening_m,
            gripper_opening_m: s.joints[7] + s.joints[8],
            attached: None,
            joints: s.joints,
            joint_velocities: [0.0; 9],
            sightings: None,
        }
    }
}

/// A thing a predicate can be about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Thing {
    /// An object, by scene index.
    Object(usize),
    /// The drawer's handle.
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
    /// the kitchen domain's. Resolves the name on every call: code that evaluates the
    /// same facts on every frame resolves them once with [`FactTable`].
    pub fn evaluate(
        &self,
        predicate: &str,
        args: &[&str],
        obs: &Observation,
        th: &PredicateThresholds,
    ) -> Option<bool> {
        Some(self.holds(self.fact(predicate, args)?, obs, th))
    }

    /// A ground predicate resolved against this scene's things, or `None` if the name or
    /// arguments are not the kitchen domain's.
    pub fn fact(&self, predicate: &str, args: &[&str]) -> Option<Fact> {
        let one = || match args {
            [a] => self.thing(a),
            _ => None,
        };
        let object = || match one() {
            Some(Thing::Object(i)) => Some(i),
            _ => None,
        };
        Some(match (predicate, args.len()) {
            ("gripper-open", 0) => Fact::GripperOpen,
            ("arm-free", 0) => Fact::ArmFree,
            ("arm-moving", 0) => Fact::ArmMoving,
            ("arm-in-driving-posture", 0) => Fact::ArmInDrivingPosture,
            ("arm-above-counter", 0) => Fact::ArmAboveCounter,
            ("arm-in-front-of-drawer", 0) => Fact::ArmInFrontOfDrawer,
            ("arm-near-handle", 0) => Fact::ArmNearHandle,
            ("arm-in-approach-region", 1) => Fact::ArmInApproachRegion(one()?),
            ("arm-around", 1) => Fact::ArmAround(one()?),
            ("arm-near", 1) => Fact::ArmNear(object()?),
            ("arm-around-handle-loose", 0) => Fact::ArmAroundHandleLoose,
            ("attached", 1) => Fact::Attached(one()?),
            ("arm-clear-above-counter", 0) => Fact::ArmClearAboveCounter,
            ("obj-clear-above-counter", 1) => Fact::ObjClearAboveCounter(object()?),
            ("arm-over-drawer", 0) => Fact::ArmOverDrawer,
            ("arm-in-drawer", 0) => Fact::ArmInDrawer,
            ("obj-over-drawer", 1) => Fact::ObjOverDrawer(object()?),
            ("obj-in-drawer", 1) => Fact::ObjInDrawer(object()?),
            ("obj-on-counter", 1) => Fact::ObjOnCounter(object()?),
            ("obj-detected", 1) => Fact::ObjDetected(object()?),
            ("obj-tracked", 1) => Fact::ObjTracked(object()?),
            ("drawer-open", 0) => Fact::DrawerOpen,
            ("drawer-closed", 0) => Fact::DrawerClosed,
            ("drawer-open-and-detached", 0) => Fact::DrawerOpenAndDetached,
            _ => return None,
        })
    }

    /// Whether a resolved fact holds in `obs`.
    pub fn holds(&self, fact: Fact, obs: &Observation, th: &PredicateThresholds) -> bool {
        let tcp = obs.tcp.translation;
        let handle = self.handle_center(obs.drawer_opening_m);
        let top = self.counter_top_m();
        match fact {
            Fact::GripperOpen => obs.gripper_opening_m >= th.gripper_open_min_m,
            Fact::ArmFree => obs.attached.is_none(),
            Fact::ArmMoving => obs.joint_velocities[..7]
                .iter()
                .any(|v| v.abs() > th.moving_min_rad_s),
            Fact::ArmInDrivingPosture => obs.joints[..7]
                .iter()
                .zip(&self.robot.home[..7])
                .all(|(q, h)| (q - h).abs() <= th.driving_posture_tolerance_rad),
            Fact::ArmAboveCounter => self.over_counter(tcp) && tcp.z > top,
            // In front of the drawer: the volume before its front, from the bar's plane out
            // to `handle_approach_max_m`, from the bar's height up as far, and no wider than
            // the bar's reach sideways.
            Fact::ArmInFrontOfDrawer => {
                let dx = handle.x - tcp.x;
                let dz = tcp.z - handle.z;
                (-th.handle_lateral_m..=th.handle_approach_max_m).contains(&dx)
                    && (-th.handle_lateral_m..=th.handle_approach_max_m).contains(&dz)
                    && (tcp.y - handle.y).abs() <= th.handle_lateral_m
            }
            Fact::ArmNearHandle => (tcp - handle).length() <= th.near_handle_m,
            // The handle's pre-grasp region: above the bar (it is grasped from above).
            Fact::ArmInApproachRegion(Thing::Handle) => {
                (th.handle_approach_min_m..=th.handle_approach_max_m).contains(&(tcp.z - handle.z))
                    && (tcp - handle).truncate().length() <= th.handle_lateral_m
            }
            Fact::ArmInApproachRegion(Thing::Object(i)) => {
                let o = obs.objects[i].translation;
                let above = tcp.z - (o.z + self.objects[i].size_m[2] / 2.0);
                (th.approach_height_min_m..=th.approach_height_max_m).contains(&above)
                    && (tcp - o).truncate().length() <= th.approach_lateral_m
            }
            Fact::ArmAround(thing) => self.around(thing, obs, th),
            // Over the object: from its pre-grasp region down to around it.
            Fact::ArmNear(i) => {
                let o = obs.objects[i].translation;
                let top = o.z + self.objects[i].size_m[2] / 2.0;
                (tcp - o).truncate().length() <= th.near_object_m
                    && tcp.z >= o.z
                    && tcp.z <= top + th.approach_height_max_m
            }
            // Around the handle, but the fingers close along the bar instead of across it.
            Fact::ArmAroundHandleLoose => {
                let close = obs.tcp.matrix3 * DVec3::Y;
                (tcp - handle).length() <= 0.03 && close.dot(DVec3::Y).abs() > 0.5
            }
            Fact::Attached(thing) => {
                obs.attached
                    == Some(match thing {
                        Thing::Object(i) => i,
                        Thing::Handle => self.objects.len(),
                    })
            }
            Fact::ArmClearAboveCounter => {
                self.over_counter(tcp) && tcp.z >= top + th.arm_clear_height_m
            }
            Fact::ObjClearAboveCounter(i) => {
                let o = obs.objects[i].translation;
                self.over_counter(o)
                    && !self.over_drawer_interior(o, obs.drawer_opening_m)
                    && self.bottom_m(i, obs) >= top + th.obj_clear_height_m
            }
            Fact::ArmOverDrawer => {
                self.over_drawer_interior(tcp, obs.drawer_opening_m)
                    && tcp.z > self.drawer_top_m(obs.drawer_opening_m) + 0.03
            }
            Fact::ArmInDrawer => {
                self.over_drawer_interior(tcp, obs.drawer_opening_m)
                    && tcp.z <= self.drawer_top_m(obs.drawer_opening_m) + 0.03
            }
            Fact::ObjOverDrawer(i) => {
                self.over_drawer_interior(obs.objects[i].translation, obs.drawer_opening_m)
                    && self.bottom_m(i, obs) > self.drawer_top_m(obs.drawer_opening_m)
            }
            Fact::ObjInDrawer(i) => {
                let bottom = self.bottom_m(i, obs);
                self.over_drawer_interior(obs.objects[i].translation, obs.drawer_opening_m)
                    && bottom >= self.drawer_floor_m(obs.drawer_opening_m) - th.rest_tolerance_m
                    && bottom <= self.drawer_top_m(obs.drawer_opening_m)
            }
            Fact::ObjOnCounter(i) => {
                self.over_counter(obs.objects[i].translation)
                    && (self.bottom_m(i, obs) - top).abs() <= th.rest_tolerance_m
            }
            // From the rendered segmentation (crate::sightings): occlusion counts.
            Fact::ObjDetected(i) => obs
                .sightings
                .is_some_and(|s| s.detected.get(i) == Some(&true)),
            Fact::ObjTracked(i) => obs
                .sightings
                .is_some_and(|s| s.tracked.get(i) == Some(&true)),
            Fact::DrawerOpen => obs.drawer_opening_m >= th.drawer_open_min_m,
            Fact::DrawerClosed => obs.drawer_opening_m <= th.drawer_closed_max_m,
            Fact::DrawerOpenAndDetached => {
                obs.drawer_opening_m >= th.drawer_open_min_m
                    && obs.attached != Some(self.objects.len())
            }
        }
    }
}

/// A ground fact of the kitchen domain, resolved against a scene: the predicate, and its
/// argument as an object index or the handle. Made by [`KitchenConfig::fact`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fact {
    GripperOpen,
    ArmFree,
    ArmMoving,
    ArmInDrivingPosture,
    ArmAboveCounter,
    ArmInFrontOfDrawer,
    ArmNearHandle,
    ArmInApproachRegion(Thing),
    ArmAround(Thing),
    ArmNear(usize),
    ArmAroundHandleLoose,
    Attached(Thing),
    ArmClearAboveCounter,
    ObjClearAboveCounter(usize),
    ArmOverDrawer,
    ArmInDrawer,
    ObjOverDrawer(usize),
    ObjInDrawer(usize),
    ObjOnCounter(usize),
    ObjDetected(usize),
    ObjTracked(usize),
    DrawerOpen,
    DrawerClosed,
    DrawerOpenAndDetached,
}

/// A ground fact the kitchen cannot compute.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the kitchen cannot compute {0}")]
pub struct UnknownFact(pub String);

/// The ground-truth evaluator of a fixed list of ground facts (the wire's fact order):
/// names resolved once at start, one [`FactTable::eval`] per frame.
#[derive(Debug, Clone)]
pub struct FactTable {
    scene: KitchenConfig,
    facts: Vec<Fact>,
}

impl FactTable {
    /// Resolves `(predicate, args)` facts; the first one the kitchen cannot compute is
    /// refused.
    pub fn new<S: AsRef<str>>(
        scene: KitchenConfig,
        facts: &[(S, Vec<S>)],
    ) -> Result<Self, UnknownFact> {
        let facts = facts
            .iter()
            .map(|(p, args)| {
                let a: Vec<&str> = args.iter().map(AsRef::as_ref).collect();
                scene.fact(p.as_ref(), &a).ok_or_else(|| {
                    UnknownFact(format!("({} {})", p.as_ref(), a.join(" ")).replace(" )", ")"))
                })
            })
            .collect::<Result<_, _>>()?;
        Ok(Self { scene, facts })
    }

    /// Resolves facts written as the wire's fact table writes them: `(attached sugar_box)`.
    pub fn from_names<S: AsRef<str>>(
        scene: KitchenConfig,
        names: &[S],
    ) -> Result<Self, UnknownFact> {
        let parsed: Vec<(&str, Vec<&str>)> = names
            .iter()
            .map(|n| {
                let inner = n
                    .as_ref()
                    .trim()
                    .trim_start_matches('(')
                    .trim_end_matches(')');
                let mut words = inner.split_whitespace();
                (words.next().unwrap_or(""), words.collect())
            })
            .collect();
        Self::new(scene, &parsed)
    }

    /// The scene the facts were resolved against.
    pub fn scene(&self) -> &KitchenConfig {
        &self.scene
    }

    /// How many facts.
    pub fn len(&self) -> usize {
        self.facts.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.facts.is_empty()
    }

    /// Every fact's truth value in `obs`, in table order, with the scene's thresholds.
    pub fn eval(&self, obs: &Observation) -> Vec<bool> {
        self.facts
            .iter()
            .map(|&f| self.scene.holds(f, obs, &self.scene.predicates))
            .collect()
    }
}

/// A conjunction of ground literals (a task's goal), checked against the truth.
#[derive(Debug, Clone)]
pub struct GoalLiterals {
    table: FactTable,
    /// Each literal as a reader writes it: `(obj-in-drawer sugar_box)`, `not (...)`.
    names: Vec<String>,
    positive: Vec<bool>,
}

impl GoalLiterals {
    /// Resolves `(predicate, args, must hold)` literals.
    pub fn new(
        scene: KitchenConfig,
        literals: &[(String, Vec<String>, bool)],
    ) -> Result<Self, UnknownFact> {
        let facts: Vec<(&str, Vec<&str>)> = literals
            .iter()
            .map(|(p, args, _)| (p.as_str(), args.iter().map(String::as_str).collect()))
            .collect();
        Ok(Self {
            table: FactTable::new(scene, &facts)?,
            names: literals
                .iter()
                .map(|(p, args, positive)| {
                    format!(
                        "{}({p} {})",
                        if *positive { "" } else { "not " },
                        args.join(" ")
                    )
                })
                .collect(),
            positive: literals.iter().map(|l| l.2).collect(),
        })
    }

    /// The literals that do not hold in `obs`, as a reader writes them.
    pub fn unmet(&self, obs: &Observation) -> Vec<String> {
        self.table
            .eval(obs)
            .into_iter()
            .zip(&self.positive)
            .zip(&self.names)
            .filter(|((v, positive), _)| v != *positive)
            .map(|(_, name)| name.clone())
            .collect()
    }
}
