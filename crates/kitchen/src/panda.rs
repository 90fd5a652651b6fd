//! Franka Panda kinematics, read from its URDF (never hand-coded): the joint tree, limits,
//! and forward kinematics of every link.
//!
//! Joint vector convention (as on the wire): 7 arm joints in rad, then the two finger
//! joints in m (each 0..0.04).

use crate::KitchenError;
use glam::{DAffine3, DQuat, DVec3, EulerRot};
use std::path::{Path, PathBuf};

/// Arm joint names, in wire order.
pub const ARM_JOINTS: [&str; 7] = [
    "panda_joint1",
    "panda_joint2",
    "panda_joint3",
    "panda_joint4",
    "panda_joint5",
    "panda_joint6",
    "panda_joint7",
];
/// Finger joint names, in wire order.
pub const FINGER_JOINTS: [&str; 2] = ["panda_finger_joint1", "panda_finger_joint2"];
/// The tool centre point link (between the finger pads).
pub const TCP_LINK: &str = "panda_hand_tcp";
/// The hand link (the fingers' parent).
pub const HAND_LINK: &str = "panda_hand";

/// Joint motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis, rad.
    Revolute,
    /// Translation along the axis, m.
    Prismatic,
    /// No motion.
    Fixed,
}

/// A joint of the tree.
#[derive(Debug, Clone)]
pub struct JointInfo {
    /// URDF name.
    pub name: String,
    /// Motion type.
    pub kind: JointKind,
    /// Parent link index.
    pub parent: usize,
    /// Child link index.
    pub child: usize,
    /// Child frame in the parent frame at q = 0.
    pub origin: DAffine3,
    /// Unit axis in the joint frame.
    pub axis: DVec3,
    /// Lower position limit (rad or m).
    pub lower: f64,
    /// Upper position limit (rad or m).
    pub upper: f64,
    /// Velocity limit (rad/s or m/s).
    pub velocity: f64,
    /// Index into the wire joint vector, for moving joints.
    pub wire_index: Option<usize>,
}

/// A shape attached to a link (collision geometry, drawn by the renderer too).
#[derive(Debug, Clone)]
pub enum LinkShape {
    /// A triangle mesh file (STL), with its scale.
    Mesh {
        /// Absolute path.
        path: PathBuf,
        /// Scale per axis.
        scale: DVec3,
    },
    /// A box of full side lengths, m.
    Box(DVec3),
    /// A cylinder along z: radius and length, m.
    Cylinder(f64, f64),
    /// A sphere of this radius, m.
    Sphere(f64),
    /// A capsule along z: radius and length of the straight part, m.
    Capsule(f64, f64),
}

/// A link and its collision shapes.
#[derive(Debug, Clone)]
pub struct LinkInfo {
    /// URDF name.
    pub name: String,
    /// Shapes with their poses in the link frame.
    pub shapes: Vec<(DAffine3, LinkShape)>,
}

/// The Panda's kinematic tree.
#[derive(Debug, Clone)]
pub struct Panda {
    /// Links; index 0 is the root (`panda_link0`).
    pub links: Vec<LinkInfo>,
    /// Joints in topological order (a parent's joint before its children's).
    pub joints: Vec<JointInfo>,
    tcp: usize,
    hand: usize,
}

fn pose(p: &urdf_rs::Pose) -> DAffine3 {
    let [r, pi, y] = p.rpy.0;
    DAffine3::from_rotation_translation(
        DQuat::from_euler(EulerRot::ZYX, y, pi, r),
        DVec3::from_array(p.xyz.0),
    )
}

impl Panda {
    /// Reads the URDF; mesh paths are resolved against its directory.
    pub fn load(urdf: impl AsRef<Path>) -> Result<Self, KitchenError> {
        let urdf = urdf.as_ref();
        let file = urdf.display().to_string();
        let robot = urdf_rs::read_file(urdf).map_err(|e| KitchenError::Urdf {
            file: file.clone(),
            message: e.to_string(),
        })?;
        let dir = urdf.parent().unwrap_or(Path::new("."));
        let bad = |message: String| KitchenError::Urdf {
            file: file.clone(),
            message,
        };
        let link_index = |name: &str| robot.links.iter().position(|l| l.name == name);
        // The root is the link that is no joint's child.
        let root = robot
            .links
            .iter()
            .position(|l| !robot.joints.iter().any(|j| j.child.link == l.name))
            .ok_or_else(|| bad("no root link".into()))?;
        // Breadth-first from the root, so parents come before children.
        let mut order = vec![root];
        let mut joints_bfs = Vec::new();
        let mut k = 0;
        while k < order.len() {
            let parent_name = &robot.links[order[k]].name;
            for j in robot
                .joints
                .iter()
                .filter(|j| &j.parent.link == parent_name)
            {
                let c = link_index(&j.child.link).ok_or_else(|| {
                    bad(format!(
                        "joint {} names a missing link {}",
                        j.name, j.child.link
                    ))
                })?;
                order.push(c);
                joints_bfs.push(j);
            }
            k += 1;
        }
        let new_index = |urdf_index: usize| order.iter().position(|&o| o == urdf_index);
        let mut links = Vec::new();
        for &li in &order {
            let l = &robot.links[li];
            let mut shapes = Vec::new();
            for c in &l.collision {
                let shape = match &c.geometry {
                    urdf_rs::Geometry::Mesh { filename, scale } => LinkShape::Mesh {
                        path: dir.join(filename),
                        scale: scale
                            .as_ref()
                            .map_or(DVec3::ONE, |s| DVec3::from_array(s.0)),
                    },
                    urdf_rs::Geometry::Box { size } => LinkShape::Box(DVec3::from_array(size.0)),
                    urdf_rs::Geometry::Cylinder { radius, length } => {
                        LinkShape::Cylinder(*radius, *length)
                    }
                    urdf_rs::Geometry::Sphere { radius } => LinkShape::Sphere(*radius),
                    urdf_rs::Geometry::Capsule { radius, length } => {
                        LinkShape::Capsule(*radius, *length)
                    }
                };
                shapes.push((pose(&c.origin), shape));
            }
            links.push(LinkInfo {
                name: l.name.clone(),
                shapes,
            });
        }
        let wire = |name: &str| {
            ARM_JOINTS
                .iter()
                .chain(FINGER_JOINTS.iter())
                .position(|n| *n == name)
        };
        let mut joints = Vec::new();
        for j in joints_bfs {
            let kind = match j.joint_type {
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                    JointKind::Revolute
                }
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                urdf_rs::JointType::Fixed => JointKind::Fixed,
                ref other => {
                    return Err(bad(format!(
                        "joint {} has unsupported type {other:?}",
                        j.name
                    )));
                }
            };
            let parent = link_index(&j.parent.link)
                .and_then(new_index)
                .ok_or_else(|| bad(format!("joint {}: missing parent", j.name)))?;
            let child = link_index(&j.child.link)
                .and_then(new_index)
                .ok_or_else(|| bad(format!("joint {}: missing child", j.name)))?;
            let axis = DVec3::from_array(j.axis.xyz.0);
            joints.push(JointInfo {
                name: j.name.clone(),
                kind,
                parent,
                child,
                origin: pose(&j.origin),
                axis: if axis.length() > 0.0 {
                    axis.normalize()
                } else {
                    DVec3::X
                },
                lower: j.limit.lower,
                upper: j.limit.upper,
                velocity: j.limit.velocity,
                wire_index: if kind == JointKind::Fixed {
                    None
                } else {
                    wire(&j.name)
                },
            });
        }
        for name in ARM_JOINTS.iter().chain(FINGER_JOINTS.iter()) {
            if !joints
                .iter()
                .any(|j| j.name == *name && j.wire_index.is_some())
            {
                return Err(bad(format!("moving joint {name} is missing")));
            }
        }
        let find = |n: &str| {
            links
                .iter()
                .position(|l| l.name == n)
                .ok_or_else(|| bad(format!("link {n} is missing")))
        };
        let tcp = find(TCP_LINK)?;
        let hand = find(HAND_LINK)?;
        Ok(Self {
            links,
            joints,
            tcp,
            hand,
        })
    }

    /// Position limits in wire order: `(lower, upper)`.
    pub fn position_limits(&self) -> ([f64; 9], [f64; 9]) {
        let (mut lo, mut hi) = ([0.0; 9], [0.0; 9]);
        for j in &self.joints {
            if let Some(i) = j.wire_index {
                lo[i] = j.lower;
                hi[i] = j.upper;
            }
        }
        (lo, hi)
    }

    /// Velocity limits in wire order.
    pub fn velocity_limits(&self) -> [f64; 9] {
        let mut v = [0.0; 9];
        for j in &self.joints {
            if let Some(i) = j.wire_index {
                v[i] = j.velocity;
            }
        }
        v
    }

    /// Refuses a joint vector with a NaN or infinite value or one outside the limits.
    pub fn check(&self, q: &[f64; 9]) -> Result<(), KitchenError> {
        let (lo, hi) = self.position_limits();
        for (i, &v) in q.iter().enumerate() {
            if !v.is_finite() || v < lo[i] || v > hi[i] {
                return Err(KitchenError::JointLimit {
                    index: i,
                    value: v,
                    lower: lo[i],
                    upper: hi[i],
                });
            }
        }
        Ok(())
    }

    /// World pose of every link for joint vector `q`, with the robot's base at `base`.
    pub fn link_poses(&self, base: DAffine3, q: &[f64; 9]) -> Vec<DAffine3> {
        let mut out = vec![DAffine3::IDENTITY; self.links.len()];
        out[0] = base;
        for j in &self.joints {
            let v = j.wire_index.map_or(0.0, |i| q[i]);
            let motion = match j.kind {
                JointKind::Revolute => DAffine3::from_quat(DQuat::from_axis_angle(j.axis, v)),
                JointKind::Prismatic => DAffine3::from_translation(j.axis * v),
                JointKind::Fixed => DAffine3::IDENTITY,
            };
            out[j.child] = out[j.parent] * j.origin * motion;
        }
        out
    }

    /// World pose of the tool centre point.
    pub fn tcp_pose(&self, base: DAffine3, q: &[f64; 9]) -> DAffine3 {
        self.link_poses(base, q)[self.tcp]
    }

    /// The joints from the base to the tool centre point, base first: composing each's
    /// `origin` then its motion gives [`Panda::tcp_pose`] (a learned policy's hand loss
    /// puts the same chain into tensors).
    pub fn path_to_tcp(&self) -> Vec<&JointInfo> {
        let mut path = Vec::new();
        let mut link = self.tcp;
        while let Some(j) = self.joints.iter().find(|j| j.child == link) {
            path.push(j);
            link = j.parent;
        }
        path.reverse();
        path
    }

    /// The tool centre point's position in the robot's base frame, m.
    pub fn tcp_position_in_base(&self, q: &[f64; 9]) -> [f64; 3] {
        self.tcp_pose(DAffine3::IDENTITY, q).translation.to_array()
    }

    /// The base's world pose, recovered from the TCP's world pose at joints `q` (the world
    /// truth carries the TCP, not the base, which the scene randomizes): tcp = base *
    /// tcp_in_base, so base = tcp * tcp_in_base^-1.
    pub fn base_from_tcp(&self, tcp: &DAffine3, q: &[f64; 9]) -> DAffine3 {
        *tcp * self.tcp_pose(DAffine3::IDENTITY, q).inverse()
    }

    /// Index of the TCP link in [`Panda::links`].
    pub fn tcp_link(&self) -> usize {
        self.tcp
    }

    /// Index of the hand link in [`Panda::links`].
    pub fn hand_link(&self) -> usize {
        self.hand
    }
}

/// Settings of [`Panda::inverse_kinematics`].
#[derive(Debug, Clone, Copy)]
pub struct IkOptions {
    /// Iterations at most.
    pub max_iterations: usize,
    /// Position tolerance, m.
    pub position_tolerance_m: f64,
    /// Orientation tolerance, rad.
    pub orientation_tolerance_rad: f64,
    /// Damping of the least-squares step (larger: slower but steadier near singularities).
    pub damping: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            position_tolerance_m: 1e-4,
            orientation_tolerance_rad: 1e-3,
            damping: 0.05,
        }
    }
}

/// Twist `(position, rotation-vector)` from `from` to `to`, world frame.
fn pose_error(from: &DAffine3, to: &DAffine3) -> (DVec3, DVec3) {
    let dp = to.translation - from.translation;
    let r_from = DQuat::from_mat3(&from.matrix3);
    let r_to = DQuat::from_mat3(&to.matrix3);
    let mut dq = r_to * r_from.inverse();
    if dq.w < 0.0 {
        dq = -dq;
    }
    let (axis, angle) = dq.to_axis_angle();
    (dp, axis * angle)
}

impl Panda {
    /// Arm joints (the first 7 entries of `seed`; the fingers are kept) that put the TCP at
    /// `target`, by damped least squares on the geometric Jacobian, within the joint
    /// limits. Starts from `seed`. `None` if it did not converge (unreachable or stuck).
    pub fn inverse_kinematics(
        &self,
        base: DAffine3,
        target: &DAffine3,
        seed: &[f64; 9],
        opts: IkOptions,
    ) -> Option<[f64; 9]> {
        let (lo, hi) = self.position_limits();
        let mut q = *seed;
        for (i, v) in q.iter_mut().enumerate() {
            *v = v.clamp(lo[i], hi[i]);
        }
        for _ in 0..opts.max_iterations {
            let poses = self.link_poses(base, &q);
            let tcp = poses[self.tcp];
            let (dp, dr) = pose_error(&tcp, target);
            if dp.length() < opts.position_tolerance_m
                && dr.length() < opts.orientation_tolerance_rad
            {
                return Some(q);
            }
            // Geometric Jacobian columns of the 7 arm joints: (axis x (p_tcp - p_joint), axis).
            let mut jac = [[0.0f64; 7]; 6];
            for j in &self.joints {
                let Some(i) = j.wire_index.filter(|i| *i < 7) else {
                    continue;
                };
                let frame = poses[j.parent] * j.origin;
                let axis = frame.matrix3 * j.axis;
                let lin = axis.cross(tcp.translation - frame.translation);
                for r in 0..3 {
                    jac[r][i] = lin[r];
                    jac[r + 3][i] = axis[r];
                }
            }
            // dq = J^T (J J^T + λ² I)^-1 e, with the 6x6 system solved by Gaussian elimination.
            let e = [dp.x, dp.y, dp.z, dr.x, dr.y, dr.z];
            let mut a = [[0.0f64; 7]; 6];
            for r in 0..6 {
                for c in 0..6 {
                    a[r][c] = (0..7).map(|k| jac[r][k] * jac[c][k]).sum::<f64>()
                        + if r == c {
                            opts.damping * opts.damping
                        } else {
                            0.0
                        };
                }
                a[r][6] = e[r];
            }
            let y = solve6(a)?;
            for i in 0..7 {
                let step: f64 = (0..6).map(|r| jac[r][i] * y[r]).sum();
                q[i] = (q[i] + step.clamp(-0.3, 0.3)).clamp(lo[i], hi[i]);
            }
        }
        None
    }
}

/// Solves a 6x6 linear system given as an augmented matrix (partial pivoting).
fn solve6(mut a: [[f64; 7]; 6]) -> Option<[f64; 6]> {
    for col in 0..6 {
        let pivot = (col..6).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, pivot);
        let pivot_row = a[col];
        for (row, r) in a.iter_mut().enumerate() {
            if row != col {
                let f = r[col] / pivot_row[col];
                for (x, p) in r.iter_mut().zip(&pivot_row).skip(col) {
                    *x -= f * p;
                }
            }
        }
    }
    Some(std::array::from_fn(|i| a[i][6] / a[i][i]))
}
