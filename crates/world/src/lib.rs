//! The kitchen's physics: a rapier3d world of the Panda, its pedestal, the counter, the
//! drawer and the objects, stepped at a fixed rate. Pure: no IPC, no rendering.
//!
//! Choices (see README):
//! - **The arm is kinematic.** Every link is a kinematic body placed by forward kinematics
//!   from the joint vector, which moves towards the commanded one at most at the URDF's
//!   velocity limits. It tracks exactly (zero steady-state error), unlike position motors
//!   on a multibody, which gravity pulls off their targets (docs/dependencies.md).
//! - **Grasps are welds.** When the closing fingers reach a thing between them (an object
//!   or the handle), it is attached: an object becomes kinematic and rides with the hand at
//!   the relative pose it was grasped at (exact, where a fixed joint drifts ~0.5 mm); the
//!   drawer follows the hand along its rail, within its limits. Opening the fingers
//!   releases it and it is dynamic again: a released object falls and settles.
//! - **The drawer** is a dynamic body on a prismatic joint (limits 0..travel) to the
//!   counter, held by a zero-velocity motor (friction), and touched only by the objects.
//!   The hand moves it in two geometric ways, like the grasp: the grasped handle drags it
//!   along its rail, and the free hand's shut fingers push its front (the bar) in. The
//!   robot's links pass through it otherwise: a kinematic hand in contact with a jointed
//!   body pushed it open or shut by centimetres whenever the palm brushed its walls.

use dpdl_kitchen::predicates::half_extent_along;
use dpdl_kitchen::{KitchenConfig, KitchenError, LinkShape, ObjectShape, Panda, SceneState};
use glam::{DAffine3, DVec3, Quat, Vec3};
use rapier3d::prelude::*;

/// How far a wire command's target may jump from the previous target: as far as the
/// velocity limits go in this long, s. The expert's trajectories move at half those
/// limits, so this leaves room for a motion process that stalled for 0.2 s.
pub const MAX_COMMAND_JUMP_S: f64 = 0.1;
/// A target this far outside a position limit is still taken (and clamped): rounding.
const LIMIT_TOLERANCE: f64 = 1e-6;

/// Why the world refused a joint command ([`World::accept_command`]).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum CommandRefusal {
    #[error("joint {index} target {value} is not finite")]
    NotFinite { index: usize, value: f64 },
    #[error("joint {index} target {value} is outside its limits [{lower}, {upper}]")]
    OutOfLimits {
        index: usize,
        value: f64,
        lower: f64,
        upper: f64,
    },
    #[error(
        "joint {index} target jumps from {from:.4} to {to:.4}, more than the {max:.4} its velocity limit allows in {MAX_COMMAND_JUMP_S} s"
    )]
    Jump {
        index: usize,
        from: f64,
        to: f64,
        max: f64,
    },
}

/// What the world can fail at.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// The scene or robot description.
    #[error(transparent)]
    Kitchen(#[from] KitchenError),
    /// A mesh file of the robot.
    #[error("{file}: {message}")]
    Mesh {
        /// The file.
        file: String,
        /// What went wrong.
        message: String,
    },
    /// An object index that the scene does not have.
    #[error("no object {0} in the scene")]
    NoObject(usize),
}

/// What the gripper holds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Held {
    /// Object `i` of the scene, at this pose relative to the TCP.
    Object(usize, DAffine3),
    /// The drawer handle; the drawer opening and TCP x when grasped.
    Handle {
        /// Opening when grasped, m.
        opening_m: f64,
        /// TCP position along the drawer's rail (world x) when grasped, m.
        tcp_x_m: f64,
    },
}

/// Privileged state of the world, in the scene's units (m, rad, world frame).
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    /// Each object's pose, in scene order.
    pub objects: Vec<DAffine3>,
    /// Handle bar centre pose.
    pub handle: DAffine3,
    /// Tool centre point pose.
    pub tcp: DAffine3,
    /// Drawer opening, m.
    pub drawer_opening_m: f64,
    /// Distance between the finger pads, m.
    pub gripper_opening_m: f64,
    /// Index of the held thing in the planning domain's object table: objects in scene
    /// order, then the handle (= number of objects); `None` when the gripper is free.
    pub attached: Option<usize>,
    /// Joint positions (7 arm rad, 2 fingers m).
    pub joints: [f64; 9],
    /// Joint velocities over the last step.
    pub joint_velocities: [f64; 9],
}

impl Truth {
    /// The state as the sim publishes it: the joint state and the world truth of one
    /// tick, both with `header` (read back with `dpdl_kitchen::wire::WireState`).
    pub fn to_wire(
        &self,
        header: shm_types::Header,
    ) -> (shm_types::JointState, shm_types::WorldTruth) {
        use dpdl_kitchen::wire::pose;
        let js = shm_types::JointState {
            header,
            position: self.joints,
            velocity: self.joint_velocities,
            ..Default::default()
        };
        let mut wt = shm_types::WorldTruth {
            header,
            handle_pose: pose(&self.handle),
            tcp_pose: pose(&self.tcp),
            drawer_opening_m: self.drawer_opening_m,
            gripper_opening_m: self.gripper_opening_m,
            object_count: self.objects.len() as u32,
            attached_object: self.attached.map_or(shm_types::NO_OBJECT, |a| a as u32),
            ..Default::default()
        };
        for (slot, o) in wt.object_pose.iter_mut().zip(&self.objects) {
            *slot = pose(o);
        }
        (js, wt)
    }
}

fn to_pose(a: &DAffine3) -> Pose {
    let (_, r, t) = a.to_scale_rotation_translation();
    Pose::from_parts(t.as_vec3(), r.as_quat().normalize())
}

fn from_pose(p: &Pose) -> DAffine3 {
    DAffine3::from_rotation_translation(p.rotation.as_dquat(), p.translation.as_dvec3())
}

/// The kitchen world.
pub struct World {
    pw: PhysicsWorld,
    scene: KitchenConfig,
    panda: Panda,
    base: DAffine3,
    q: [f64; 9],
    q_target: [f64; 9],
    q_velocity: [f64; 9],
    /// Joints when the current command came, and steps taken since: the joint velocity is
    /// the mean over the command period, up to `VELOCITY_WINDOW_STEPS` (within a period the
    /// arm may reach the command in the first physics step and rest in the next, so a
    /// per-step velocity flickers to 0), and over the last step after that.
    q_at_command: [f64; 9],
    steps_since_command: u32,
    links: Vec<Option<RigidBodyHandle>>,
    objects: Vec<RigidBodyHandle>,
    drawer: RigidBodyHandle,
    /// The URDF's joint velocity limits, wire order.
    velocity_limits: [f64; 9],
    /// How far each finger opens (the URDF's upper limit), m.
    finger_max_m: f64,
    held: Option<Held>,
    /// The drawer is being pushed by the hand (kinematic until the push ends).
    pushing: bool,
    dt: f64,
    steps: u64,
}

/// Collision group of the robot's links: they do not touch each other or the pedestal.
const ROBOT: Group = Group::GROUP_1;
const STATIC: Group = Group::GROUP_2;
const MOVABLE: Group = Group::GROUP_3;
const DRAWER: Group = Group::GROUP_4;
/// Longest command period the joint velocity is averaged over, physics steps.
const VELOCITY_WINDOW_STEPS: u32 = 4;
/// The shut fingers push the drawer's front when they reach it: they reach this far from
/// the TCP towards the drawer (+x, the rail's shutting direction), m.
const FINGER_REACH_M: f64 = 0.01;
/// Fingers count as shut for pushing below this gap, m.
const PUSH_MAX_GAP_M: f64 = 0.01;
/// Gap between the shut drawer and the counter's cavity, m.
const DRAWER_CLEARANCE_M: f64 = 0.004;
/// How far past a held thing the fingers must be asked to open to let go of it, m.
const RELEASE_MARGIN_M: f64 = 0.003;

impl World {
    /// Builds the world for `state` (from [`KitchenConfig::sample`]), stepped at `rate_hz`.
    pub fn new(
        scene: &KitchenConfig,
        state: &SceneState,
        rate_hz: f64,
    ) -> Result<Self, WorldError> {
        let panda = Panda::load(scene.urdf_path())?;
        let mut pw = PhysicsWorld::new();
        pw.gravity = Vector::new(0.0, 0.0, -9.81);
        pw.integration_parameters.dt = (1.0 / rate_hz) as f32;
        let groups = |member: Group, filter: Group| {
            InteractionGroups::new(member, filter, InteractionTestMode::And)
        };
        let static_groups = groups(STATIC, MOVABLE);
        let movable_groups = groups(MOVABLE, Group::ALL);
        let robot_groups = groups(ROBOT, MOVABLE);
        let drawer_groups = groups(DRAWER, MOVABLE);
        // The fingers touch nothing: their URDF boxes reach inwards past the pads, and
        // contacts while closing would twist what is between them before the grasp test
        // (which is geometric: `between_fingers`) closes on it.
        let finger_groups = groups(ROBOT, Group::NONE);

        // Fixed furniture: the pedestal and the counter around the drawer's cavity.
        let pedestal = (
            DVec3::from_array(scene.pedestal.center_m),
            DVec3::from_array(scene.pedestal.size_m),
        );
        for (center, size) in
            std::iter::once(pedestal).chain(scene.counter_boxes(DRAWER_CLEARANCE_M))
        {
            let h = size / 2.0;
            pw.insert(
                RigidBodyBuilder::fixed().translation(center.as_vec3()),
                ColliderBuilder::cuboid(h.x as f32, h.y as f32, h.z as f32)
                    .collision_groups(static_groups),
            );
        }
        // The floor.
        pw.insert(
            RigidBodyBuilder::fixed().translation(Vec3::new(0.0, 0.0, -0.05)),
            ColliderBuilder::cuboid(5.0, 5.0, 0.05).collision_groups(static_groups),
        );
        // The drawer: floor, four walls, handle bar, on a rail along -x.
        let d = &scene.drawer;
        let (sx, sy, sz, w) = (
            d.size_m[0] as f32,
            d.size_m[1] as f32,
            d.size_m[2] as f32,
            d.wall_m as f32,
        );
        let part = |c: Vec3, h: Vec3| {
            (
                Pose::from_translation(c),
                SharedShape::cuboid(h.x, h.y, h.z),
            )
        };
        let mut parts = vec![
            part(
                Vec3::new(0.0, 0.0, -sz / 2.0 + w / 2.0),
                Vec3::new(sx / 2.0, sy / 2.0, w / 2.0),
            ),
            part(
                Vec3::new(-sx / 2.0 + w / 2.0, 0.0, 0.0),
                Vec3::new(w / 2.0, sy / 2.0, sz / 2.0),
            ),
            part(
                Vec3::new(sx / 2.0 - w / 2.0, 0.0, 0.0),
                Vec3::new(w / 2.0, sy / 2.0, sz / 2.0),
            ),
            part(
                Vec3::new(0.0, -sy / 2.0 + w / 2.0, 0.0),
                Vec3::new(sx / 2.0, w / 2.0, sz / 2.0),
            ),
            part(
                Vec3::new(0.0, sy / 2.0 - w / 2.0, 0.0),
                Vec3::new(sx / 2.0, w / 2.0, sz / 2.0),
            ),
        ];
        let handle_local = Vec3::new(-(sx / 2.0 + d.handle_standoff_m as f32), 0.0, 0.0);
        parts.push((
            Pose::from_parts(
                handle_local,
                Quat::from_rotation_x(std::f32::consts::FRAC_PI_2),
            ),
            SharedShape::cylinder(
                d.handle_length_m as f32 / 2.0,
                d.handle_diameter_m as f32 / 2.0,
            ),
        ));
        let closed = DVec3::from_array(d.closed_center_m);
        let drawer = pw.insert_body(
            RigidBodyBuilder::dynamic()
                .translation((closed - DVec3::X * state.drawer_opening_m).as_vec3())
                .enabled_rotations(false, false, false),
        );
        pw.insert_collider(
            ColliderBuilder::compound(parts)
                .density(300.0)
                .collision_groups(drawer_groups),
            Some(drawer),
        );
        let cabinet = pw.insert_body(RigidBodyBuilder::fixed().translation(closed.as_vec3()));
        let rail = PrismaticJointBuilder::new(Vector::NEG_X)
            .limits([0.0, d.travel_m as f32])
            // Rail friction: let go of, or knocked by an object, it stays where it is.
            .motor_velocity(0.0, 100.0)
            .contacts_enabled(false);
        pw.insert_impulse_joint(cabinet, drawer, rail);

        // Objects.
        let mut objects = Vec::new();
        for (o, pose) in scene.objects.iter().zip(&state.objects) {
            let h = DVec3::from_array(o.size_m).as_vec3() / 2.0;
            let collider = match o.shape {
                ObjectShape::Box => ColliderBuilder::cuboid(h.x, h.y, h.z),
                ObjectShape::Cylinder => ColliderBuilder::cylinder(h.z, h.x),
            };
            let (body, _) = pw.insert(
                RigidBodyBuilder::dynamic()
                    .pose(to_pose(pose))
                    .ccd_enabled(true),
                collider
                    .mass(o.mass_kg as f32)
                    .friction(0.8)
                    .collision_groups(movable_groups),
            );
            objects.push(body);
        }

        // The robot's links, kinematic, with convex hulls of the collision meshes.
        let link_poses = panda.link_poses(state.base, &state.joints);
        let mut links = Vec::new();
        for (l, pose) in panda.links.iter().zip(&link_poses) {
            if l.shapes.is_empty() {
                links.push(None);
                continue;
            }
            let body =
                pw.insert_body(RigidBodyBuilder::kinematic_position_based().pose(to_pose(pose)));
            let link_groups = if l.name.contains("finger") {
                finger_groups
            } else {
                robot_groups
            };
            for (local, shape) in &l.shapes {
                let builder = match shape {
                    LinkShape::Mesh { path, scale } => {
                        let file = path.display().to_string();
                        let mut f = std::fs::File::open(path).map_err(|e| WorldError::Mesh {
                            file: file.clone(),
                            message: e.to_string(),
                        })?;
                        let mesh = stl_io::read_stl(&mut f).map_err(|e| WorldError::Mesh {
                            file: file.clone(),
                            message: e.to_string(),
                        })?;
                        let s = scale.as_vec3();
                        let points: Vec<Vec3> = mesh
                            .vertices
                            .iter()
                            .map(|v| Vec3::new(v[0], v[1], v[2]) * s)
                            .collect();
                        ColliderBuilder::convex_hull(&points).ok_or(WorldError::Mesh {
                            file,
                            message: "no convex hull".into(),
                        })?
                    }
                    LinkShape::Box(size) => ColliderBuilder::cuboid(
                        size.x as f32 / 2.0,
                        size.y as f32 / 2.0,
                        size.z as f32 / 2.0,
                    ),
                    LinkShape::Cylinder(r, len) => {
                        ColliderBuilder::cylinder(*len as f32 / 2.0, *r as f32)
                    }
                    LinkShape::Sphere(r) => ColliderBuilder::ball(*r as f32),
                    LinkShape::Capsule(r, len) => {
                        ColliderBuilder::capsule_z(*len as f32 / 2.0, *r as f32)
                    }
                };
                pw.insert_collider(
                    builder
                        .position(to_pose(local))
                        .collision_groups(link_groups),
                    Some(body),
                );
            }
            links.push(Some(body));
        }
        let velocity_limits = panda.velocity_limits();
        let finger_max_m = panda.position_limits().1[7];
        Ok(Self {
            pw,
            scene: scene.clone(),
            panda,
            base: state.base,
            q: state.joints,
            q_target: state.joints,
            q_velocity: [0.0; 9],
            q_at_command: state.joints,
            steps_since_command: 0,
            links,
            objects,
            drawer,
            velocity_limits,
            finger_max_m,
            held: None,
            pushing: false,
            dt: 1.0 / rate_hz,
            steps: 0,
        })
    }

    /// The robot model.
    pub fn panda(&self) -> &Panda {
        &self.panda
    }

    /// Sets the joint target of a command from outside (the `robot/joint_command` wire),
    /// or refuses it and keeps the previous target: a NaN or infinite entry, one outside
    /// the joint limits, or a target further from the previous one than the velocity
    /// limits cover in [`MAX_COMMAND_JUMP_S`] (as Franka's controller refuses a
    /// discontinuous command). A command that cannot be followed is never half-taken.
    pub fn accept_command(&mut self, target: &[f64; 9]) -> Result<(), CommandRefusal> {
        let (lo, hi) = self.panda.position_limits();
        let vmax = self.velocity_limits;
        for i in 0..9 {
            let (value, from) = (target[i], self.q_target[i]);
            if !value.is_finite() {
                return Err(CommandRefusal::NotFinite { index: i, value });
            }
            if value < lo[i] - LIMIT_TOLERANCE || value > hi[i] + LIMIT_TOLERANCE {
                return Err(CommandRefusal::OutOfLimits {
                    index: i,
                    value,
                    lower: lo[i],
                    upper: hi[i],
                });
            }
            let max = vmax[i] * MAX_COMMAND_JUMP_S;
            if (value - from).abs() > max {
                return Err(CommandRefusal::Jump {
                    index: i,
                    from,
                    to: value,
                    max,
                });
            }
        }
        self.command(target);
        Ok(())
    }

    /// Sets the joint target (7 arm rad, 2 fingers m); values are clamped to the limits.
    /// NaN entries keep the previous target. The world's own input (tests, resets); a
    /// command from the wire goes through [`World::accept_command`].
    pub fn command(&mut self, target: &[f64; 9]) {
        let (lo, hi) = self.panda.position_limits();
        for i in 0..9 {
            if target[i].is_finite() {
                self.q_target[i] = target[i].clamp(lo[i], hi[i]);
            }
        }
        self.q_at_command = self.q;
        self.steps_since_command = 0;
    }

    /// Turns gravity on or off (tests).
    pub fn set_gravity(&mut self, on: bool) {
        self.pw.gravity = if on {
            Vector::new(0.0, 0.0, -9.81)
        } else {
            Vector::ZERO
        };
    }

    fn tcp(&self) -> DAffine3 {
        self.panda.tcp_pose(self.base, &self.q)
    }

    fn drawer_opening(&self) -> f64 {
        self.scene.drawer.closed_center_m[0] - self.pw.bodies[self.drawer].translation().x as f64
    }

    /// Half-width (along the fingers' closing axis) of the thing between the fingers, if any.
    fn between_fingers(&self, tcp: &DAffine3) -> Option<(Held, f64)> {
        let close_axis = tcp.matrix3 * DVec3::Y;
        let inside = |center: DVec3, depth_ok: f64| {
            let local = tcp.inverse().transform_point3(center);
            local.x.abs() < 0.03 && local.y.abs() < 0.04 && local.z.abs() < depth_ok
        };
        for (i, (o, &h)) in self.scene.objects.iter().zip(&self.objects).enumerate() {
            let p = from_pose(self.pw.bodies[h].position());
            let (_, r, c) = p.to_scale_rotation_translation();
            let half = half_extent_along(DVec3::from_array(o.size_m) / 2.0, r, close_axis);
            if inside(c, o.size_m[2] / 2.0 + 0.01) && half < 0.04 {
                return Some((Held::Object(i, tcp.inverse() * p), half));
            }
        }
        let handle = self.scene.handle_center(self.drawer_opening());
        let along_bar = close_axis.dot(DVec3::Y).abs();
        if inside(handle, 0.02) && along_bar < 0.3 {
            let held = Held::Handle {
                opening_m: self.drawer_opening(),
                tcp_x_m: tcp.translation.x,
            };
            return Some((held, self.scene.drawer.handle_diameter_m / 2.0));
        }
        None
    }

    /// Advances the world by one step.
    pub fn step(&mut self) {
        let vmax = self.velocity_limits;
        let q_before = self.q;
        // Fingers stop at what they hold (or at what is between them while closing).
        let tcp_now = self.tcp();
        let mut finger_min = 0.0f64;
        let closing = self.q_target[7] < self.q[7] - 1e-6;
        match self.held {
            Some(Held::Object(i, _)) => finger_min = self.half_width_of_object(i, &tcp_now),
            Some(Held::Handle { .. }) => finger_min = self.scene.drawer.handle_diameter_m / 2.0,
            None => {
                if closing && let Some((_, half)) = self.between_fingers(&tcp_now) {
                    finger_min = half;
                }
            }
        }
        for (i, v) in vmax.iter().enumerate() {
            let step = v * self.dt;
            let target = if i >= 7 {
                self.q_target[i].max(finger_min)
            } else {
                self.q_target[i]
            };
            self.q[i] += (target - self.q[i]).clamp(-step, step);
        }
        self.steps_since_command += 1;
        let (from, steps) = if self.steps_since_command <= VELOCITY_WINDOW_STEPS {
            (self.q_at_command, self.steps_since_command)
        } else {
            (q_before, 1)
        };
        let period_s = steps as f64 * self.dt;
        self.q_velocity = std::array::from_fn(|i| (self.q[i] - from[i]) / period_s);
        // One forward kinematics for the rest of the step: the grasp test, the links, the
        // held thing.
        let poses = self.panda.link_poses(self.base, &self.q);
        let tcp = poses[self.panda.tcp_link()];
        // Grasp when the fingers reached the thing between them; release when opened past it.
        match self.held {
            None => {
                if closing
                    && let Some((held, half)) = self.between_fingers(&tcp)
                    && self.q[7] <= half + 1e-4
                {
                    self.attach(held);
                }
            }
            Some(_) => {
                // Asked to open past what they hold, or as wide as they go: an object nearly
                // as wide as the open fingers (a can lying across them) must come free too.
                let past = (finger_min + RELEASE_MARGIN_M).min(self.finger_max_m - 1e-6);
                if self.q_target[7] > past {
                    self.release();
                }
            }
        }
        // Place the robot's links, then what it holds.
        for (h, p) in self.links.iter().zip(&poses) {
            if let Some(h) = h {
                self.pw.bodies[*h].set_next_kinematic_position(to_pose(p));
            }
        }
        match self.held {
            Some(Held::Object(i, rel)) => {
                let h = self.objects[i];
                self.pw.bodies[h].set_next_kinematic_position(to_pose(&(tcp * rel)));
            }
            Some(Held::Handle { opening_m, tcp_x_m }) => {
                let opening = (opening_m + (tcp_x_m - tcp.translation.x))
                    .clamp(0.0, self.scene.drawer.travel_m);
                let c = self.scene.drawer_center(opening);
                self.pw.bodies[self.drawer]
                    .set_next_kinematic_position(Pose::from_translation(c.as_vec3()));
            }
            None => self.push_drawer(&tcp),
        }
        self.pw.step();
        self.steps += 1;
    }

    /// The free hand's shut fingertips push the drawer's front (the bar's face towards the
    /// robot) in along the rail when they reach it within the drawer's width and height.
    fn push_drawer(&mut self, tcp: &DAffine3) {
        let d = &self.scene.drawer;
        let opening = self.drawer_opening();
        let tip = tcp.translation + DVec3::X * FINGER_REACH_M;
        let c = self.scene.drawer_center(opening);
        let within =
            (tip.y - c.y).abs() <= d.size_m[1] / 2.0 && (tip.z - c.z).abs() <= d.size_m[2] / 2.0;
        let shut_face_x = self.scene.handle_center(0.0).x - d.handle_diameter_m / 2.0;
        // The opening at which the front is where the tips are.
        let pushed_to = (shut_face_x - tip.x).clamp(0.0, d.travel_m);
        let shut_fingers = self.q[7] + self.q[8] < PUSH_MAX_GAP_M;
        let face_x = shut_face_x - opening;
        if shut_fingers && within && tip.x > face_x && tip.x < face_x + 0.05 && pushed_to < opening
        {
            if !self.pushing {
                self.pw.bodies[self.drawer]
                    .set_body_type(RigidBodyType::KinematicPositionBased, true);
                self.pushing = true;
            }
            let to = self.scene.drawer_center(pushed_to);
            self.pw.bodies[self.drawer]
                .set_next_kinematic_position(Pose::from_translation(to.as_vec3()));
        } else if self.pushing {
            let b = &mut self.pw.bodies[self.drawer];
            b.set_body_type(RigidBodyType::Dynamic, true);
            b.set_linvel(Vector::ZERO, true);
            self.pushing = false;
        }
    }

    fn half_width_of_object(&self, i: usize, tcp: &DAffine3) -> f64 {
        let p = from_pose(self.pw.bodies[self.objects[i]].position());
        let (_, r, _) = p.to_scale_rotation_translation();
        half_extent_along(
            DVec3::from_array(self.scene.objects[i].size_m) / 2.0,
            r,
            tcp.matrix3 * DVec3::Y,
        )
    }

    fn attach(&mut self, held: Held) {
        let body = match held {
            Held::Object(i, _) => self.objects[i],
            Held::Handle { .. } => self.drawer,
        };
        self.pw.bodies[body].set_body_type(RigidBodyType::KinematicPositionBased, true);
        self.held = Some(held);
    }

    /// Lets go of whatever the gripper holds (it becomes dynamic again).
    pub fn release(&mut self) {
        let body = match self.held.take() {
            Some(Held::Object(i, _)) => self.objects[i],
            Some(Held::Handle { .. }) => self.drawer,
            None => return,
        };
        let b = &mut self.pw.bodies[body];
        b.set_body_type(RigidBodyType::Dynamic, true);
        b.set_linvel(Vector::ZERO, true);
        b.set_angvel(Vector::ZERO, true);
    }

    /// Moves object `i` to `pose` at once, at rest (released first if held).
    pub fn teleport(&mut self, i: usize, pose: &DAffine3) -> Result<(), WorldError> {
        let h = *self.objects.get(i).ok_or(WorldError::NoObject(i))?;
        if matches!(self.held, Some(Held::Object(j, _)) if j == i) {
            self.release();
        }
        let b = &mut self.pw.bodies[h];
        b.set_position(to_pose(pose), true);
        b.set_linvel(Vector::ZERO, true);
        b.set_angvel(Vector::ZERO, true);
        b.reset_forces(true);
        b.reset_torques(true);
        b.wake_up(true);
        Ok(())
    }

    /// Sets the drawer opening at once (clamped to its travel), at rest; lets go of the
    /// handle if it was held.
    pub fn set_drawer(&mut self, opening_m: f64) {
        if matches!(self.held, Some(Held::Handle { .. })) {
            self.release();
        }
        let c = self
            .scene
            .drawer_center(opening_m.clamp(0.0, self.scene.drawer.travel_m));
        let b = &mut self.pw.bodies[self.drawer];
        b.set_position(Pose::from_translation(c.as_vec3()), true);
        b.set_linvel(Vector::ZERO, true);
    }

    /// Pushes the drawer with a velocity along its rail (+ opens), for tests of the limits.
    pub fn kick_drawer(&mut self, opening_velocity_m_s: f64) {
        self.pw.bodies[self.drawer]
            .set_linvel(Vec3::new(-(opening_velocity_m_s as f32), 0.0, 0.0), true);
    }

    /// Linear and angular speed of object `i`, m/s and rad/s.
    pub fn object_speed(&self, i: usize) -> (f64, f64) {
        let b = &self.pw.bodies[self.objects[i]];
        (b.linvel().length() as f64, b.angvel().length() as f64)
    }

    /// Steps taken since the world was built.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The step length, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// World poses of the robot's links (for rendering), in [`Panda::links`] order.
    pub fn link_poses(&self) -> Vec<DAffine3> {
        self.panda.link_poses(self.base, &self.q)
    }

    /// Privileged state now.
    pub fn truth(&self) -> Truth {
        let opening = self.drawer_opening();
        Truth {
            objects: self
                .objects
                .iter()
                .map(|h| from_pose(self.pw.bodies[*h].position()))
                .collect(),
            handle: DAffine3::from_translation(self.scene.handle_center(opening)),
            tcp: self.tcp(),
            drawer_opening_m: opening,
            gripper_opening_m: self.q[7] + self.q[8],
            attached: self.held.map(|h| match h {
                Held::Object(i, _) => i,
                Held::Handle { .. } => self.objects.len(),
            }),
            joints: self.q,
            joint_velocities: self.q_velocity,
        }
    }
}
