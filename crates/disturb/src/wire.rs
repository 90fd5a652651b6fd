//! Disturbances on the wire: a [`Resolved`] disturbance as the `Disturbance` message the
//! tool (and the soak) send, and a received message back, refusing what is no disturbance
//! (any process may send one). Whether the values fit the scene is
//! [`crate::check_resolved`]'s to say.

use crate::Resolved;
use glam::{DAffine3, DQuat, DVec3};
use shm_types::{Disturbance, DisturbanceKind, NO_OBJECT, Pose};

/// The message that asks for `r`, numbered `id`.
pub fn encode(id: u64, r: &Resolved) -> Disturbance {
    let mut d = Disturbance {
        header: Default::default(),
        id,
        kind: 0,
        object: NO_OBJECT,
        pose: Pose::default(),
        drawer_opening_m: 0.0,
    };
    match r {
        Resolved::Teleport(i, pose) => {
            let (_, q, t) = pose.to_scale_rotation_translation();
            d.kind = DisturbanceKind::Teleport as u32;
            d.object = *i as u32;
            d.pose = Pose {
                position_m: t.to_array(),
                orientation_xyzw: q.to_array(),
            };
        }
        Resolved::SetDrawer(o) => {
            d.kind = DisturbanceKind::SetDrawer as u32;
            d.drawer_opening_m = *o;
        }
        Resolved::Drop => d.kind = DisturbanceKind::DropHeld as u32,
    }
    d
}

/// What a received message asks for, or why it asks for nothing: an unknown kind, or a
/// teleport whose orientation is no unit quaternion.
pub fn decode(d: &Disturbance) -> Result<Resolved, String> {
    match d.kind() {
        Some(DisturbanceKind::Teleport) => {
            let p = &d.pose;
            let q = DQuat::from_array(p.orientation_xyzw);
            if !(q.is_finite() && (q.length() - 1.0).abs() < 0.1) {
                return Err(format!(
                    "disturbance {}: orientation {:?} is not a unit quaternion",
                    d.id, p.orientation_xyzw
                ));
            }
            let pose =
                DAffine3::from_rotation_translation(q.normalize(), DVec3::from_array(p.position_m));
            Ok(Resolved::Teleport(d.object as usize, pose))
        }
        Some(DisturbanceKind::SetDrawer) => Ok(Resolved::SetDrawer(d.drawer_opening_m)),
        Some(DisturbanceKind::DropHeld) => Ok(Resolved::Drop),
        None => Err(format!("disturbance {}: unknown kind {}", d.id, d.kind)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_round_trips() {
        let pose = DAffine3::from_rotation_translation(
            DQuat::from_rotation_z(0.7),
            DVec3::new(0.5, -0.2, 0.9),
        );
        for r in [
            Resolved::Teleport(1, pose),
            Resolved::SetDrawer(0.12),
            Resolved::Drop,
        ] {
            let d = encode(42, &r);
            assert_eq!(d.id, 42);
            match (decode(&d).unwrap(), &r) {
                (Resolved::Teleport(i, p), Resolved::Teleport(j, q)) => {
                    assert_eq!(i, *j);
                    assert!(p.abs_diff_eq(*q, 1e-12), "{p:?} vs {q:?}");
                }
                (back, _) => assert_eq!(back, r),
            }
        }
        assert_eq!(encode(1, &Resolved::Drop).object, NO_OBJECT);
    }

    #[test]
    fn an_unknown_kind_or_a_non_unit_orientation_is_refused() {
        let mut d = encode(7, &Resolved::Drop);
        d.kind = 99;
        assert!(decode(&d).unwrap_err().contains("unknown kind 99"));
        let mut t = encode(8, &Resolved::Teleport(0, DAffine3::IDENTITY));
        t.pose.orientation_xyzw = [0.0; 4];
        assert!(decode(&t).unwrap_err().contains("not a unit quaternion"));
        t.pose.orientation_xyzw = [f64::NAN, 0.0, 0.0, 1.0];
        assert!(decode(&t).is_err());
    }
}
