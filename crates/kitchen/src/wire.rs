//! The kitchen's state as the sim publishes it (`WorldTruth`, `JointState`), turned into the
//! [`Observation`] the predicates and the expert read. One place for the conversion that
//! perception, motion and the supervisor all need.

use crate::pose_from_parts;
use crate::predicates::Observation;
use crate::sightings::Sightings;
use glam::DAffine3;
use shm_types::{JointState, NO_OBJECT, Pose, WorldTruth};

/// A pose as the wire carries it (the inverse of [`crate::pose_from_parts`]).
pub fn pose(a: &DAffine3) -> Pose {
    let (_, r, t) = a.to_scale_rotation_translation();
    Pose {
        position_m: t.to_array(),
        orientation_xyzw: r.to_array(),
    }
}

/// The object poses of a world truth, scene order (as many as it carries).
pub fn objects(wt: &WorldTruth) -> Vec<DAffine3> {
    let n = (wt.object_count as usize).min(wt.object_pose.len());
    wt.object_pose[..n]
        .iter()
        .map(|p| pose_from_parts(p.position_m, p.orientation_xyzw))
        .collect()
}

/// A world truth and joint state of one tick, owned, from which an [`Observation`] borrows.
#[derive(Debug, Clone)]
pub struct WireState {
    objects: Vec<DAffine3>,
    wt: WorldTruth,
    js: JointState,
}

impl WireState {
    /// The state of one tick.
    pub fn new(js: &JointState, wt: &WorldTruth) -> Self {
        Self {
            objects: objects(wt),
            wt: *wt,
            js: *js,
        }
    }

    /// Object poses, scene order.
    pub fn objects(&self) -> &[DAffine3] {
        &self.objects
    }

    /// As the predicates and the expert read it (without sightings: `obj-detected` and
    /// `obj-tracked` need the camera's frame, [`Observation::sightings`]).
    pub fn observation(&self) -> Observation<'_> {
        let wt = &self.wt;
        Observation {
            objects: &self.objects,
            tcp: pose_from_parts(wt.tcp_pose.position_m, wt.tcp_pose.orientation_xyzw),
            drawer_opening_m: wt.drawer_opening_m,
            gripper_opening_m: wt.gripper_opening_m,
            attached: (wt.attached_object != NO_OBJECT).then_some(wt.attached_object as usize),
            joints: self.js.position,
            joint_velocities: self.js.velocity,
            sightings: None,
        }
    }
}

impl crate::predicates::FactTable {
    /// Every fact's truth value at one tick of the wire's state and what the camera saw
    /// then (the paper's Oracle), or `None` when the truth carries fewer objects than the
    /// scene has (nothing to judge the missing ones by). Without `sightings` no object is
    /// detected or tracked.
    pub fn eval_wire(
        &self,
        js: &JointState,
        wt: &WorldTruth,
        sightings: Option<&Sightings>,
    ) -> Option<Vec<bool>> {
        let state = WireState::new(js, wt);
        (state.objects().len() >= self.scene().objects.len()).then(|| {
            self.eval(&Observation {
                sightings,
                ..state.observation()
            })
        })
    }
}
