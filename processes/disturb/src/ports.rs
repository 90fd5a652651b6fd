//! The tool's ports and its two waits: for the sim's world truth, and for the sim to
//! apply what was sent (the disturbance id in its world truth's trace).

use anyhow::{Context, Result};
use dpdl_disturb::Resolved;
use dpdl_kitchen::KitchenConfig;
use iceoryx2::prelude::*;
use shm_types::{Disturbance, JointState, OperatorCommand, WorldTruth};
use std::time::{Duration, Instant};

pub struct Ports {
    pub truths: dpdl_rt::Reader<WorldTruth>,
    pub operators: dpdl_rt::Reader<OperatorCommand>,
    /// With the truth's operator triggers: the joints, for the predicates.
    pub joints: dpdl_rt::Reader<JointState>,
    pub out: dpdl_rt::Writer<Disturbance>,
    pub waitset: WaitSet<ipc::Service>,
}

pub fn describe(scene: &KitchenConfig, r: &Resolved) -> String {
    match r {
        Resolved::Teleport(i, p) => format!(
            "teleport {} to ({:.3}, {:.3}, {:.3})",
            scene.objects[*i].name, p.translation.x, p.translation.y, p.translation.z
        ),
        Resolved::SetDrawer(o) if *o <= 0.0 => "close the drawer".into(),
        Resolved::SetDrawer(o) => format!("open the drawer to {o:.3} m"),
        Resolved::Drop => "drop what the gripper holds".into(),
    }
}

/// The newest world truth, waiting up to `wait` for one (a sim must be running).
pub fn truth(p: &Ports, wait: Duration, prefix: &str) -> Result<WorldTruth> {
    let deadline = Instant::now() + wait;
    dpdl_rt::wait_until(&p.waitset, deadline, || p.truths.latest())?.with_context(|| {
        format!(
            "no sim is running with prefix {prefix:?} (no world truth within {wait:?}); nothing was sent"
        )
    })
}

/// Sends one disturbance and waits until the sim has applied it; returns the sim time.
pub fn send(p: &Ports, d: &Disturbance, wait: Duration) -> Result<f64> {
    p.out.publish(d)?;
    let deadline = Instant::now() + wait;
    let applied = dpdl_rt::wait_until(&p.waitset, deadline, || {
        let mut applied = None;
        p.truths.drain(|t| {
            if t.header.trace.disturbance_id >= d.id {
                applied = Some(t.header.sim_time_ns as f64 / 1e9);
            }
        })?;
        anyhow::Ok(applied)
    })?;
    applied.with_context(|| {
        format!(
            "the sim did not apply disturbance {} within {wait:?} (its log says why: it refuses what it cannot apply)",
            d.id
        )
    })
}
