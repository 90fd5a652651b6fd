//! DPDL-RT kitchen: the scene the other processes share (objects, drawer, camera, seeded
//! randomization), the Panda's kinematics from its URDF, and the domain's ground-truth
//! predicates. Pure: no IPC, no physics.

pub mod expert;
pub mod grip_gap;
pub mod panda;
pub mod permanence;
pub mod pose_estimate;
pub mod predicates;
pub mod scene;
pub mod sightings;
pub mod wire;

pub use expert::{ExpertPolicy, PolicyError, Waypoint};
pub use grip_gap::GripGap;
pub use panda::{IkOptions, JointKind, LinkShape, Panda};
pub use permanence::ObjectPermanence;
pub use predicates::{
    Fact, FactTable, GoalLiterals, Observation, PredicateThresholds, Thing, UnknownFact,
};
pub use scene::{KitchenConfig, ObjectShape, SceneState};
pub use sightings::{SegImage, Sightings, Tracker, visible_pixels};

/// What the kitchen crate can fail at.
#[derive(Debug, thiserror::Error)]
pub enum KitchenError {
    /// The URDF could not be read or lacks what the Panda needs.
    #[error("{file}: {message}")]
    Urdf {
        /// The file.
        file: String,
        /// What is wrong.
        message: String,
    },
    /// The scene file could not be read or is inconsistent.
    #[error("{file}: {message}")]
    Config {
        /// The file (with `:line` where known).
        file: String,
        /// What is wrong and what was expected.
        message: String,
    },
    /// A joint value is NaN, infinite or outside its limits.
    #[error("joint {index}: {value} is outside [{lower}, {upper}] (or not a number)")]
    JointLimit {
        /// Wire index of the joint.
        index: usize,
        /// The value.
        value: f64,
        /// Lower limit.
        lower: f64,
        /// Upper limit.
        upper: f64,
    },
}

/// A pose from the wire's position (m) and quaternion (x, y, z, w); the quaternion is
/// normalized, and a zero one reads as no rotation.
pub fn pose_from_parts(position_m: [f64; 3], orientation_xyzw: [f64; 4]) -> glam::DAffine3 {
    let q = glam::DQuat::from_array(orientation_xyzw);
    let q = if q.length_squared() > 1e-12 {
        q.normalize()
    } else {
        glam::DQuat::IDENTITY
    };
    glam::DAffine3::from_rotation_translation(q, glam::DVec3::from_array(position_m))
}
