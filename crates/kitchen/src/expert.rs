//! Expert operator policies: for each operator of `config/domain/kitchen.pddl`, the joint
//! configurations a manually engineered policy drives the arm through, from privileged
//! state (the paper's demonstrator and its "oracle low level").
//!
//! A policy answers with waypoints: tool poses (TCP, world frame) and a finger opening,
//! each turned into joints by inverse kinematics seeded with the previous one, so the arm
//! stays in one IK branch. The last waypoint is the operator's target; the ones before it
//! keep the hand clear of the furniture in transit (up, across, down).
//!
//! Grasps are all from above: objects with the fingers closing across the object's x side
//! (see `config/kitchen.toml`), the handle with the fingers closing across the bar (along
//! x). Pushing the drawer shut uses the hand's side. Every distance is a constant below,
//! with its reason.

use crate::predicates::Observation;
use crate::scene::KitchenConfig;
use crate::{IkOptions, Panda};
use glam::{DAffine3, DMat3, DVec3};

/// Fingers fully open (each finger), m.
pub const FINGERS_OPEN_M: f64 = 0.04;
/// Fingers commanded shut (they stop at what they hold), m.
pub const FINGERS_CLOSED_M: f64 = 0.0;

/// Pre-grasp height of the TCP above an object's top, m (inside the approach region,
/// 0.03..0.15 m in `[predicates]`).
const APPROACH_ABOVE_TOP_M: f64 = 0.08;
/// A retried approach (`retry_waypoints`) rests this much lower or higher, m (inside
/// `approach_height_min_m..approach_height_max_m` of the shipped scene, 0.03..0.15).
const RETRY_HEIGHT_STEP_M: f64 = 0.025;
/// How far below an object's top the pads close, m: deep enough to hold, shallow enough
/// that the hand's body stays above the object.
const GRASP_BELOW_TOP_M: f64 = 0.02;
/// Pre-grasp height of the TCP above the handle, m (region 0.04..0.15 m).
const HANDLE_APPROACH_M: f64 = 0.08;
/// The drawer is pulled to this opening, m (open from 0.18 m; its travel is 0.25 m).
const PULL_TO_OPENING_M: f64 = 0.23;
/// Pushing: the shut fingers push the bar (the world's push model); they reach this far
/// from the TCP towards the drawer, m ...
const FINGER_REACH_M: f64 = 0.01;
/// ... start this far in front of the bar, m ...
const PUSH_START_GAP_M: f64 = 0.03;
/// ... and push this far past the shut position, into the drawer's end stop, m.
const PUSH_OVERTRAVEL_M: f64 = 0.005;
/// Lifted: the TCP this high above the counter top, m (arm clear from 0.20 m).
const LIFT_TCP_ABOVE_COUNTER_M: f64 = 0.22;
/// Carried over the drawer: the object's bottom this high above the drawer's top, m.
const OVER_DRAWER_CLEARANCE_M: f64 = 0.05;
/// Set down: the object's bottom this high above the surface when the fingers open, m.
const SET_DOWN_GAP_M: f64 = 0.005;
/// Transit height of the TCP above the counter top, m: the fingertips clear both objects
/// (the taller stands 87 mm) and the far corner of the counter stays within reach.
const TRANSIT_ABOVE_COUNTER_M: f64 = 0.17;
/// Clearance of an object set into the drawer from the counter's front, m.
const SLOT_CLEARANCE_M: f64 = 0.03;
/// Where a lifted object goes over the counter when it came out of the drawer (x, y), m.
const COUNTER_HANDOVER_XY_M: [f64; 2] = [0.60, -0.05];

/// What a policy can fail at.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
pub enum PolicyError {
    /// The operator is not one of the kitchen domain's.
    #[error("no expert policy for operator `{0}`")]
    UnknownOperator(String),
    /// An argument names nothing in the scene, or the wrong kind of thing.
    #[error("operator `{op}`: `{arg}` is not {expected}")]
    BadArgument {
        /// Operator.
        op: String,
        /// The argument.
        arg: String,
        /// What it should be.
        expected: &'static str,
    },
    /// No joint configuration reaches a waypoint.
    #[error("operator `{op}`: no joint configuration reaches {what} at {at_m:?}")]
    Unreachable {
        /// Operator.
        op: String,
        /// Which waypoint.
        what: &'static str,
        /// Its TCP position, m.
        at_m: [f64; 3],
    },
    /// The policy plans from the sim's privileged state and was given none.
    #[error("the expert policy needs the world truth, and this tick has none")]
    NoTruth,
    /// A learned policy plans from camera frames and none has come yet.
    #[error("the learned policy needs a camera frame, and none has come")]
    NoCamera,
    /// A learned policy's model has no input for this operator.
    #[error("the learned policy's model has no operator `{0}`")]
    UnknownToModel(String),
}

/// One waypoint: joints (7 arm rad, 2 fingers m) and what it is, for logs.
#[derive(Debug, Clone, PartialEq)]
pub struct Waypoint {
    /// Joint target, wire order.
    pub joints: [f64; 9],
    /// What the waypoint is ("above the object", "at the handle").
    pub what: &'static str,
}

/// A tool pose to reach: TCP pose, finger opening (each finger, m), and its name.
struct Goal {
    tcp: Option<DAffine3>,
    fingers_m: f64,
    what: &'static str,
}

/// The expert: the scene and the robot model.
pub struct ExpertPolicy {
    scene: KitchenConfig,
    panda: Panda,
}

/// `q` (wire order) with each finger at `fingers_m`.
fn with_fingers(mut q: [f64; 9], fingers_m: f64) -> [f64; 9] {
    q[7] = fingers_m;
    q[8] = fingers_m;
    q
}

/// Top-down tool orientation whose fingers close along the horizontal axis `close`.
fn top_down(close: DVec3) -> DMat3 {
    let y = close.normalize();
    let z = DVec3::NEG_Z;
    DMat3::from_cols(y.cross(z), y, z)
}

/// The handle grasp: from above, closing across the bar (along x).
fn across_bar() -> DMat3 {
    top_down(DVec3::X)
}

impl ExpertPolicy {
    /// The expert for `scene`'s kitchen and robot.
    pub fn new(scene: KitchenConfig, panda: Panda) -> Self {
        Self { scene, panda }
    }

    /// The scene.
    pub fn scene(&self) -> &KitchenConfig {
        &self.scene
    }

    fn object(&self, op: &str, arg: Option<&&str>) -> Result<usize, PolicyError> {
        let name = arg.copied().unwrap_or("");
        self.scene
            .objects
            .iter()
            .position(|o| o.name == name)
            .ok_or_else(|| PolicyError::BadArgument {
                op: op.into(),
                arg: name.into(),
                expected: "an object of the scene",
            })
    }

    /// The grasp orientation for object `i`: closing across its narrowest level side,
    /// turned the way that needs the least wrist rotation from the current hand.
    fn grasp_rotation(&self, i: usize, obs: &Observation) -> DMat3 {
        self.grasp_rotations(i, obs)[0]
    }

    /// The two grasps across object `i`'s narrowest level side, the one nearer the current
    /// hand's orientation first (the other is it turned half a turn about the vertical).
    fn grasp_rotations(&self, i: usize, obs: &Observation) -> [DMat3; 2] {
        // Close across the narrowest of the object's sides that lie level: it may rest on
        // any face (the sugar box lies on its side in the drawer, where its x axis, the
        // narrowest, points up and its level projection is noise in a random direction).
        let m = obs.objects[i].matrix3;
        let size = self.scene.objects[i].size_m;
        let mut close = (0..3)
            .map(|k| (m.col(k), size[k]))
            .filter(|(axis, _)| axis.truncate().length() > 0.7)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(DVec3::Y, |(axis, _)| {
                axis.with_z(0.0).normalize_or(DVec3::Y)
            });
        if close.dot(obs.tcp.matrix3 * DVec3::Y) < 0.0 {
            close = -close;
        }
        [top_down(close), top_down(-close)]
    }

    /// Where object `i` goes in the drawer, x-y, m: its slot along the drawer's width, as
    /// far in as the part of the drawer out of the counter allows (so nothing is set down
    /// under the counter top).
    fn drawer_slot(&self, i: usize, opening_m: f64) -> DVec3 {
        let d = &self.scene.drawer;
        let c = self.scene.drawer_center(opening_m);
        let n = self.scene.objects.len() as f64;
        let slot = (i as f64 + 0.5) / n - 0.5;
        let counter_front_x = self.scene.counter.center_m[0] - self.scene.counter.size_m[0] / 2.0;
        let half_x = self.scene.objects[i].size_m[0] / 2.0;
        let x = c.x.min(counter_front_x - half_x - SLOT_CLEARANCE_M);
        DVec3::new(x, c.y + slot * (d.size_m[1] - 2.0 * d.wall_m), 0.0)
    }

    /// Transit from wherever the hand is to `end`: up to a safe height, across, down.
    fn transit(
        &self,
        obs: &Observation,
        end: DAffine3,
        fingers_m: f64,
        what: &'static str,
    ) -> Vec<Goal> {
        let safe_z = self.scene.counter_top_m() + TRANSIT_ABOVE_COUNTER_M;
        let now = obs.tcp;
        let mut goals = Vec::new();
        if now.translation.z < safe_z - 0.02 {
            let mut up = now;
            up.translation.z = safe_z;
            goals.push(Goal {
                tcp: Some(up),
                fingers_m,
                what: "up, clear of where the hand was",
            });
        }
        if end.translation.z < safe_z - 0.02 {
            let mut above = end;
            above.translation.z = safe_z;
            goals.push(Goal {
                tcp: Some(above),
                fingers_m,
                what: "above the target",
            });
        }
        goals.push(Goal {
            tcp: Some(end),
            fingers_m,
            what,
        });
        goals
    }

    /// The waypoints of operator `op` with arguments `args`, from the observation and the
    /// current joints. Fingers-only operators keep the arm where it is.
    pub fn waypoints(
        &self,
        op: &str,
        args: &[&str],
        obs: &Observation,
    ) -> Result<Vec<Waypoint>, PolicyError> {
        let keep = |fingers_m: f64, what| {
            vec![Goal {
                tcp: None,
                fingers_m,
                what,
            }]
        };
        let at = |r: DMat3, p: DVec3| DAffine3::from_mat3_translation(r, p);
        // Holding: the fingers stay commanded shut (they rest on what they hold).
        let held_fingers = FINGERS_CLOSED_M;
        let opening = obs.drawer_opening_m;
        let handle = self.scene.handle_center(opening);
        let goals = match op {
            "open-gripper" | "release-handle" | "release-obj" => {
                keep(FINGERS_OPEN_M, "fingers open")
            }
            "grasp-handle" => keep(FINGERS_CLOSED_M, "fingers shut"),
            "grasp-obj" => {
                self.object(op, args.first())?;
                // Around it by the world's own `arm-around` (what the oracle perception
                // reads before the arbiter chooses grasp-obj): shut the fingers there.
                let th = &self.scene.predicates;
                if self.scene.evaluate("arm-around", args, obs, th) == Some(true) {
                    keep(FINGERS_CLOSED_M, "fingers shut")
                } else {
                    // The hand is not around the object (a learned perception read it caged
                    // from the pre-grasp pose, or the object was moved while the fingers
                    // shut): cage it first, as the operator's end is the object between the
                    // shut fingers, not shut fingers wherever the hand is.
                    let mut out = self.waypoints("cage-obj", args, obs)?;
                    if let Some(last) = out.last() {
                        out.push(Waypoint {
                            joints: with_fingers(last.joints, FINGERS_CLOSED_M),
                            what: "fingers shut",
                        });
                    }
                    return Ok(out);
                }
            }
            "approach-drawer" => self.transit(
                obs,
                at(across_bar(), handle + DVec3::Z * HANDLE_APPROACH_M),
                FINGERS_OPEN_M,
                "above the handle",
            ),
            "cage-handle" => vec![Goal {
                tcp: Some(at(across_bar(), handle)),
                fingers_m: FINGERS_OPEN_M,
                what: "around the handle",
            }],
            "pull-drawer" => {
                // In steps, so the hand's path is near the rail's straight line.
                let to = self.scene.handle_center(PULL_TO_OPENING_M);
                (1..=3)
                    .map(|k| Goal {
                        tcp: Some(at(across_bar(), handle.lerp(to, k as f64 / 3.0))),
                        fingers_m: FINGERS_CLOSED_M,
                        what: "pulling the handle",
                    })
                    .collect()
            }
            "push-drawer" => {
                // Out in front of the bar, down to its height, then in with the shut
                // fingers (reaching 1 cm beyond the TCP) to where the bar is when the drawer is shut.
                let radius = self.scene.drawer.handle_diameter_m / 2.0;
                let face_x = handle.x - radius;
                let shut_face_x = self.scene.handle_center(0.0).x - radius;
                let start_x = face_x - FINGER_REACH_M - PUSH_START_GAP_M;
                let end_x = shut_face_x - FINGER_REACH_M + PUSH_OVERTRAVEL_M;
                let mut goals = vec![
                    Goal {
                        tcp: Some(at(
                            across_bar(),
                            DVec3::new(start_x, handle.y, handle.z + HANDLE_APPROACH_M),
                        )),
                        fingers_m: FINGERS_CLOSED_M,
                        what: "in front of the drawer",
                    },
                    Goal {
                        tcp: Some(at(across_bar(), DVec3::new(start_x, handle.y, handle.z))),
                        fingers_m: FINGERS_CLOSED_M,
                        what: "down to the bar",
                    },
                ];
                goals.extend((1..=3).map(|k| Goal {
                    tcp: Some(at(
                        across_bar(),
                        DVec3::new(
                            start_x + (end_x - start_x) * k as f64 / 3.0,
                            handle.y,
                            handle.z,
                        ),
                    )),
                    fingers_m: FINGERS_CLOSED_M,
                    what: "pushing the drawer shut",
                }));
                goals
            }
            "back-off" => {
                let mut goals = Vec::new();
                if obs.tcp.translation.z
                    < self.scene.counter_top_m() + TRANSIT_ABOVE_COUNTER_M - 0.02
                {
                    let mut g = self.transit(obs, obs.tcp, FINGERS_OPEN_M, "");
                    g.truncate(1);
                    goals.extend(g);
                }
                let mut out = self.solve(op, obs, goals)?;
                out.push(Waypoint {
                    joints: with_fingers(self.scene.robot.home, FINGERS_OPEN_M),
                    what: "driving posture",
                });
                return Ok(out);
            }
            "approach-obj" | "approach-obj-in-drawer" => {
                let i = self.object(op, args.first())?;
                let top = self.scene.top_m(i, obs);
                let o = obs.objects[i].translation;
                let above = DVec3::new(o.x, o.y, top + APPROACH_ABOVE_TOP_M);
                // The fingers are symmetric: when the wrist cannot turn to the nearer of the
                // two grasps (its last joint's range), the other one holds the object as well.
                let [near, far] = self.grasp_rotations(i, obs);
                let transit_to =
                    |r| self.transit(obs, at(r, above), FINGERS_OPEN_M, "above the object");
                return self
                    .solve(op, obs, transit_to(near))
                    .or_else(|e| self.solve(op, obs, transit_to(far)).map_err(|_| e));
            }
            "cage-obj" => {
                let i = self.object(op, args.first())?;
                let top = self.scene.top_m(i, obs);
                let o = obs.objects[i].translation;
                let around = |r| Goal {
                    tcp: Some(at(r, DVec3::new(o.x, o.y, top - GRASP_BELOW_TOP_M))),
                    fingers_m: FINGERS_OPEN_M,
                    what: "around the object",
                };
                // Straight down from anywhere in the approach region (where the arbiter
                // enters the cage, often before approach-obj's move has ended).
                let off_m = (obs.tcp.translation - o).truncate().length();
                if off_m <= self.scene.predicates.approach_lateral_m {
                    vec![around(self.grasp_rotation(i, obs))]
                } else {
                    // The hand is not over the object (it was moved while being caged, or a
                    // learned belief entered the cage early): over it first and then down,
                    // as approach-obj does; a straight line there sweeps the open fingers
                    // low across the counter into the object's side.
                    let above = DVec3::new(o.x, o.y, top + APPROACH_ABOVE_TOP_M);
                    let [near, far] = self.grasp_rotations(i, obs);
                    let via = |r| {
                        let mut goals =
                            self.transit(obs, at(r, above), FINGERS_OPEN_M, "above the object");
                        goals.push(around(r));
                        goals
                    };
                    return self
                        .solve(op, obs, via(near))
                        .or_else(|e| self.solve(op, obs, via(far)).map_err(|_| e));
                }
            }
            "lift-obj" => {
                let i = self.object(op, args.first())?;
                let o = obs.objects[i].translation;
                let lift_z = self.scene.counter_top_m() + LIFT_TCP_ABOVE_COUNTER_M;
                let r = obs.tcp.matrix3;
                // Over the drawer's interior, the object is not clear above the counter
                // however high it is lifted (obj-clear-above-counter): carry it across to
                // the counter. Asking "not over the counter" instead missed an object in a
                // drawer opened only part way, whose x-y is still inside the counter's
                // footprint: the lift then ended above the drawer and never held.
                let in_drawer = self.scene.over_drawer_interior(o, opening);
                let mut goals = Vec::new();
                let mut xy = DVec3::new(o.x, o.y, 0.0) + (obs.tcp.translation - o).with_z(0.0);
                if in_drawer {
                    goals.push(Goal {
                        tcp: Some(at(r, obs.tcp.translation.with_z(lift_z))),
                        fingers_m: held_fingers,
                        what: "up out of the drawer",
                    });
                    xy = DVec3::new(COUNTER_HANDOVER_XY_M[0], COUNTER_HANDOVER_XY_M[1], 0.0);
                }
                goals.push(Goal {
                    tcp: Some(at(r, xy.with_z(lift_z))),
                    fingers_m: held_fingers,
                    what: "lifted above the counter",
                });
                goals
            }
            "place-obj-on-counter" => {
                let i = self.object(op, args.first())?;
                let offset = obs.tcp.translation.z - self.scene.bottom_m(i, obs);
                let z = self.scene.counter_top_m() + SET_DOWN_GAP_M + offset;
                vec![Goal {
                    tcp: Some(at(obs.tcp.matrix3, obs.tcp.translation.with_z(z))),
                    fingers_m: held_fingers,
                    what: "set down on the counter",
                }]
            }
            "move-obj-over-drawer" => {
                let i = self.object(op, args.first())?;
                let offset = obs.tcp.translation.z - self.scene.bottom_m(i, obs);
                let z = self.scene.drawer_top_m(opening) + OVER_DRAWER_CLEARANCE_M + offset;
                let slot = self.drawer_slot(i, opening);
                let r = self.carry_rotation(obs);
                // Across at the height it was lifted to, then down: a straight joint-space
                // line from the lift would sweep the object through the drawer's walls.
                let high = obs.tcp.translation.z.max(z);
                vec![
                    Goal {
                        tcp: Some(at(r, slot.with_z(high))),
                        fingers_m: held_fingers,
                        what: "high over the drawer",
                    },
                    Goal {
                        tcp: Some(at(r, slot.with_z(z))),
                        fingers_m: held_fingers,
                        what: "over the drawer",
                    },
                ]
            }
            "lower-obj-into-drawer" => {
                let i = self.object(op, args.first())?;
                let offset = obs.tcp.translation.z - self.scene.bottom_m(i, obs);
                let z = self.scene.drawer_floor_m(opening) + SET_DOWN_GAP_M + offset;
                let slot = self.drawer_slot(i, opening);
                let r = self.carry_rotation(obs);
                // Straight down over the slot (first over it, if the hand is not yet).
                let mut goals = Vec::new();
                if (obs.tcp.translation - slot).truncate().length() > 0.01 {
                    goals.push(Goal {
                        tcp: Some(at(r, slot.with_z(obs.tcp.translation.z))),
                        fingers_m: held_fingers,
                        what: "over the slot",
                    });
                }
                goals.push(Goal {
                    tcp: Some(at(r, slot.with_z(z))),
                    fingers_m: held_fingers,
                    what: "in the drawer",
                });
                goals
            }
            other => return Err(PolicyError::UnknownOperator(other.into())),
        };
        self.solve(op, obs, goals)
    }

    /// Carrying into the drawer: the fingers close along x, so the object's narrow side
    /// lies along the drawer's depth and its long side along the drawer's width.
    fn carry_rotation(&self, obs: &Observation) -> DMat3 {
        let mut close = DVec3::X;
        if close.dot(obs.tcp.matrix3 * DVec3::Y) < 0.0 {
            close = -close;
        }
        top_down(close)
    }

    /// Another way to the end of operator `op` (arguments `args`), for when the arm has
    /// rested at the end of its plan and the arbiter still asks for it: its effect holds in
    /// the world but was not perceived (a learned perception can misread one resting pose
    /// for good, as it sees the same frames on and on). `attempt` counts from 1; `None`:
    /// the operator has no other way (all but approach-obj).
    ///
    /// approach-obj's other ways, from where its plan left the hand (over the object): on
    /// every odd attempt the wrist turns half a turn in place (its last joint alone, where
    /// its range allows: the fingers are symmetric), then the hand moves straight up or
    /// down to one of three heights inside the approach region. Never a transit: from the
    /// pre-grasp height a joint-space move to the other wrist solution dips the hand into
    /// the object (it tipped the sugar box over in put-away-sugar seed 9).
    pub fn retry_waypoints(
        &self,
        op: &str,
        args: &[&str],
        obs: &Observation,
        attempt: u32,
    ) -> Result<Option<Vec<Waypoint>>, PolicyError> {
        if op != "approach-obj" {
            return Ok(None);
        }
        let i = self.object(op, args.first())?;
        let top = self.scene.top_m(i, obs);
        let o = obs.objects[i].translation;
        let heights_m = [
            APPROACH_ABOVE_TOP_M,
            APPROACH_ABOVE_TOP_M - RETRY_HEIGHT_STEP_M,
            APPROACH_ABOVE_TOP_M + RETRY_HEIGHT_STEP_M,
        ];
        let above = DVec3::new(o.x, o.y, top + heights_m[(attempt as usize / 2) % 3]);
        let mut out = Vec::new();
        let mut from = obs.clone();
        if attempt % 2 == 1 {
            let (lower, upper) = self.panda.position_limits();
            let q = obs.joints[6];
            let turned = [q - std::f64::consts::PI, q + std::f64::consts::PI]
                .into_iter()
                .find(|t| (lower[6]..=upper[6]).contains(t));
            if let Some(t) = turned {
                from.joints[6] = t;
                from.tcp = DAffine3::from_mat3_translation(
                    obs.tcp.matrix3 * DMat3::from_rotation_z(std::f64::consts::PI),
                    obs.tcp.translation,
                );
                out.push(Waypoint {
                    joints: from.joints,
                    what: "the wrist turned half a turn",
                });
            }
        }
        let end = DAffine3::from_mat3_translation(from.tcp.matrix3, above);
        out.extend(self.solve(
            op,
            &from,
            vec![Goal {
                tcp: Some(end),
                fingers_m: FINGERS_OPEN_M,
                what: "above the object, again",
            }],
        )?);
        Ok(Some(out))
    }

    /// Joints for each goal, by IK seeded with the previous solution (the current joints
    /// first); a seed that does not converge is retried from the driving posture.
    fn solve(
        &self,
        op: &str,
        obs: &Observation,
        goals: Vec<Goal>,
    ) -> Result<Vec<Waypoint>, PolicyError> {
        let base = self.panda.base_from_tcp(&obs.tcp, &obs.joints);
        let opts = IkOptions {
            max_iterations: 400,
            ..Default::default()
        };
        let mut seed = obs.joints;
        let mut out = Vec::new();
        for g in goals {
            let mut q = seed;
            if let Some(tcp) = g.tcp {
                let reach = |tcp: &DAffine3| {
                    self.panda
                        .inverse_kinematics(base, tcp, &seed, opts)
                        .or_else(|| {
                            // The driving posture turned towards the target: the same branch
                            // as every other solution, from a seed with the base joint right.
                            let mut home = self.scene.robot.home;
                            home[7..].copy_from_slice(&seed[7..]);
                            let local = base.inverse().transform_point3(tcp.translation);
                            home[0] = local.y.atan2(local.x);
                            self.panda.inverse_kinematics(
                                base,
                                tcp,
                                &home,
                                IkOptions {
                                    max_iterations: 1500,
                                    ..opts
                                },
                            )
                        })
                };
                // Every goal is a top-down hand and the fingers are symmetric: turned half a
                // turn about the vertical it is the same grasp, which the wrist's last joint
                // may reach when it cannot reach the first (pick-spam 500038's lift).
                let half_turned = || {
                    DAffine3::from_mat3_translation(
                        DMat3::from_rotation_z(std::f64::consts::PI) * tcp.matrix3,
                        tcp.translation,
                    )
                };
                q = reach(&tcp)
                    .or_else(|| reach(&half_turned()))
                    .ok_or_else(|| PolicyError::Unreachable {
                        op: op.into(),
                        what: g.what,
                        at_m: tcp.translation.to_array(),
                    })?;
            }
            q = with_fingers(q, g.fingers_m);
            seed = q;
            out.push(Waypoint {
                joints: q,
                what: g.what,
            });
        }
        Ok(out)
    }
}
