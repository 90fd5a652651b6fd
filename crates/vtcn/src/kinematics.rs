//! Where a joint answer puts the hand, as tensor operations: the low level's hand loss
//! ([`crate::train::TrainOptions::hand_loss`]) needs the gradient of the hand's position
//! with respect to the joints. The chain itself comes from the robot's URDF
//! (dpdl-kitchen's `Panda::path_to_tcp`); this crate has no robot model of its own.

use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// One link of a serial chain: the child frame in the parent's at zero, then (if any) the
/// revolute joint that turns it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChainStep {
    /// Rotation of the fixed offset, row-major.
    pub rotation: [[f64; 3]; 3],
    pub translation_m: [f64; 3],
    /// The revolute joint after the offset: its index in the joint vector and its unit
    /// axis in the child frame.
    pub revolute: Option<(usize, [f64; 3])>,
}

/// A serial chain from the robot's base to its tool centre point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmChain {
    pub steps: Vec<ChainStep>,
}

/// `[row][col]` of the rotation by `angle_rad` about the unit `axis` (Rodrigues).
fn rotation(axis: [f64; 3], angle_rad: f64) -> [[f64; 3]; 3] {
    let k = skew(axis);
    let k2 = mul(&k, &k);
    let (s, c) = angle_rad.sin_cos();
    std::array::from_fn(|r| {
        std::array::from_fn(|col| (r == col) as u8 as f64 + s * k[r][col] + (1.0 - c) * k2[r][col])
    })
}

fn skew([x, y, z]: [f64; 3]) -> [[f64; 3]; 3] {
    [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]
}

fn mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    std::array::from_fn(|r| std::array::from_fn(|c| (0..3).map(|k| a[r][k] * b[k][c]).sum()))
}

impl ArmChain {
    /// The largest joint index the chain reads, plus one (0 for a chain of no joint).
    pub fn joints_read(&self) -> usize {
        self.steps
            .iter()
            .filter_map(|s| s.revolute.map(|(i, _)| i + 1))
            .max()
            .unwrap_or(0)
    }

    /// The tool centre point's position in the base frame, m, for joints `q` (rad).
    pub fn position(&self, q: &[f64; 9]) -> [f64; 3] {
        self.pose(q).0
    }

    /// The tool centre point's position (m) and rotation (row-major; its columns the
    /// tool's axes) in the base frame, for joints `q` (rad).
    pub fn pose(&self, q: &[f64; 9]) -> ([f64; 3], [[f64; 3]; 3]) {
        let mut r = IDENTITY;
        let mut t = [0.0; 3];
        for s in &self.steps {
            let offset: [f64; 3] =
                std::array::from_fn(|i| (0..3).map(|k| r[i][k] * s.translation_m[k]).sum());
            t = std::array::from_fn(|i| t[i] + offset[i]);
            r = mul(&r, &s.rotation);
            if let Some((joint, axis)) = s.revolute {
                r = mul(&r, &rotation(axis, q.get(joint).copied().unwrap_or(0.0)));
            }
        }
        (t, r)
    }

    /// [`ArmChain::position`] of a batch: joints `[B, J]` (rad, `J` at least
    /// [`ArmChain::joints_read`]) -> positions `[B, 3]`, m, differentiable in the joints.
    pub fn positions(&self, q: Tensor<2>) -> Tensor<2> {
        self.poses(q).0
    }

    /// [`ArmChain::pose`] of a batch: joints `[B, J]` -> positions `[B, 3]` (m) and
    /// rotations `[B, 3, 3]`, differentiable in the joints.
    pub fn poses(&self, q: Tensor<2>) -> (Tensor<2>, Tensor<3>) {
        let [b, _] = q.dims();
        let device = q.device();
        let constant = |m: &[[f64; 3]; 3], device: &Device| {
            let data: Vec<f32> = m.iter().flatten().map(|&v| v as f32).collect();
            Tensor::<3>::from_data(TensorData::new(data, [1, 3, 3]), device).expand([b, 3, 3])
        };
        let mut r = constant(&IDENTITY, &device);
        let mut t = Tensor::<3>::zeros([b, 3, 1], &device);
        for s in &self.steps {
            let offset: Vec<f32> = s.translation_m.iter().map(|&v| v as f32).collect();
            let offset = Tensor::<3>::from_data(TensorData::new(offset, [1, 3, 1]), &device)
                .expand([b, 3, 1]);
            t = t + r.clone().matmul(offset);
            r = r.matmul(constant(&s.rotation, &device));
            if let Some((joint, axis)) = s.revolute {
                let k = skew(axis);
                let angle = q.clone().slice([0..b, joint..joint + 1]).reshape([b, 1, 1]);
                let turn = constant(&IDENTITY, &device)
                    + constant(&k, &device) * angle.clone().sin()
                    + constant(&mul(&k, &k), &device) * (angle.cos().neg() + 1.0);
                r = r.matmul(turn);
            }
        }
        (t.reshape([b, 3]), r)
    }
}

/// The angle between two tool rotations (row-major), degrees, the second also taken
/// turned half a turn about the tool's z (the fingers are symmetric: the same grasp).
pub fn grasp_angle_deg(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> f64 {
    // trace(aᵀ b) is the sum of the dot products of the same columns.
    let dot = |c: usize| (0..3).map(|r| a[r][c] * b[r][c]).sum::<f64>();
    let (x, y, z) = (dot(0), dot(1), dot(2));
    let angle = |trace: f64| ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
    angle(x + y + z).min(angle(z - x - y))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A planar two-link arm: 1 m then 0.5 m, both joints about z.
    fn planar() -> ArmChain {
        let z = [0.0, 0.0, 1.0];
        ArmChain {
            steps: vec![
                ChainStep {
                    rotation: IDENTITY,
                    translation_m: [0.0; 3],
                    revolute: Some((0, z)),
                },
                ChainStep {
                    rotation: IDENTITY,
                    translation_m: [1.0, 0.0, 0.0],
                    revolute: Some((1, z)),
                },
                ChainStep {
                    rotation: IDENTITY,
                    translation_m: [0.5, 0.0, 0.0],
                    revolute: None,
                },
            ],
        }
    }

    #[test]
    fn a_planar_arm_puts_its_hand_where_trigonometry_says() {
        let arm = planar();
        assert_eq!(arm.joints_read(), 2);
        let (a, b) = (0.4_f64, -1.1_f64);
        let mut q = [0.0; 9];
        q[0] = a;
        q[1] = b;
        let p = arm.position(&q);
        let want = [
            a.cos() + 0.5 * (a + b).cos(),
            a.sin() + 0.5 * (a + b).sin(),
            0.0,
        ];
        for k in 0..3 {
            assert!((p[k] - want[k]).abs() < 1e-12, "{p:?} {want:?}");
        }
    }

    #[test]
    fn the_grasp_angle_is_the_rotation_between_modulo_a_half_turn_about_z() {
        let a = rotation([0.0, 0.6, 0.8], 0.7);
        let turned = |axis, angle| mul(&a, &rotation(axis, angle));
        let pi = std::f64::consts::PI;
        let near = |got: f64, want_rad: f64| (got - want_rad.to_degrees()).abs() < 1e-6;
        assert!(near(grasp_angle_deg(&a, &a), 0.0));
        assert!(near(
            grasp_angle_deg(&a, &turned([1.0, 0.0, 0.0], 0.3)),
            0.3
        ));
        // Half a turn about the tool's z is the same grasp; about x it is not.
        assert!(near(grasp_angle_deg(&a, &turned([0.0, 0.0, 1.0], pi)), 0.0));
        assert!(near(
            grasp_angle_deg(&a, &turned([0.0, 0.0, 1.0], 2.8)),
            pi - 2.8
        ));
        assert!(near(
            grasp_angle_deg(&a, &turned([1.0, 0.0, 0.0], 3.0)),
            3.0
        ));
    }

    #[test]
    fn the_batched_positions_are_the_plain_ones() {
        // A chain with tilted offsets and axes, so that every entry of the rotations counts.
        let tilt = rotation([0.0, 0.6, 0.8], 0.7);
        let arm = ArmChain {
            steps: vec![
                ChainStep {
                    rotation: tilt,
                    translation_m: [0.1, 0.2, 0.3],
                    revolute: Some((0, [0.0, 0.0, 1.0])),
                },
                ChainStep {
                    rotation: tilt,
                    translation_m: [0.0, -0.3, 0.2],
                    revolute: Some((2, [0.6, 0.0, 0.8])),
                },
                ChainStep {
                    rotation: tilt,
                    translation_m: [0.05, 0.0, 0.1],
                    revolute: None,
                },
            ],
        };
        let qs = [[0.3, 9.0, -1.2], [-2.0, 0.0, 0.5]];
        let data: Vec<f32> = qs.iter().flatten().map(|&v| v as f32).collect();
        let q = Tensor::<2>::from_data(TensorData::new(data, [2, 3]), &crate::device());
        let (p, r) = arm.poses(q);
        let got = p.into_data().try_to_vec::<f32>().expect("f32");
        let got_r = r.into_data().try_to_vec::<f32>().expect("f32");
        for (n, row) in qs.iter().enumerate() {
            let mut q9 = [0.0; 9];
            q9[..3].copy_from_slice(row);
            let (want, want_r) = arm.pose(&q9);
            for k in 0..3 {
                assert!(
                    (got[3 * n + k] as f64 - want[k]).abs() < 1e-5,
                    "{got:?} {want:?}"
                );
            }
            for (k, w) in want_r.iter().flatten().enumerate() {
                assert!(
                    (got_r[9 * n + k] as f64 - w).abs() < 1e-5,
                    "{got_r:?} {want_r:?}"
                );
            }
        }
    }
}
