//! How much of an object's heading its drawn pixels carry at a given resolution: the
//! question behind the object points at the input's resolution (README, "Object points at
//! the input's resolution").
//!
//! Renders seeded scenes of the training range (the camera's 256 px, arm at its start
//! pose), takes each object on the counter's segmentation mask sampled down to a side of
//! 24, 48, 96 or 256 px (the whole image or the crop of `--crop` in the README), and
//! its mask's centre and direction pair `((σxx - σyy), 2 σxy) / (σxx + σyy)` as the
//! object points compute them. From those four numbers alone, fitted on 80 % of the
//! objects and measured on the rest, it estimates the object's heading (cos 2 yaw, sin 2
//! yaw: a box is the same turned by half a turn) two ways: the 7 nearest neighbours of the
//! same object, and least squares on a quadratic of the features.
//!
//! `cargo run --release -p dpdl-sim --example heading_from_masks -- [SCENES]` (default
//! 1,000; about 4 s on llvmpipe).

use anyhow::{Context, Result};
use dpdl_kitchen::KitchenConfig;
use dpdl_render::{Renderer, SceneView};
use dpdl_world::World;
use std::f64::consts::TAU;

const FIRST_SEED: u64 = 1_000_000;
const CAMERA_PX: usize = 256;
const SIDES: [usize; 4] = [24, 48, 96, 256];
/// The crop the README's "A closer look" trained with: left, top, right, bottom.
const CROP: [f64; 4] = [0.18, 0.24, 0.86, 0.92];

/// One object in one scene: which object, its mask's features, its heading's pair.
struct Seen {
    object: usize,
    /// x, y in [0, 1) of the view, then the direction pair.
    features: [f64; 4],
    cos_sin_2yaw: [f64; 2],
}

fn main() -> Result<()> {
    let scenes: u64 = match std::env::args().nth(1) {
        Some(a) => a
            .parse()
            .with_context(|| format!("SCENES: {a:?} is not a count"))?,
        None => 1000,
    };
    let scene = KitchenConfig::load("config/kitchen.toml")?;
    let mut renderer = Renderer::new(&scene, CAMERA_PX as u32, CAMERA_PX as u32)?;
    // Per (side, view): what was seen.
    let views = [[0.0, 0.0, 1.0, 1.0], CROP];
    let mut seen: Vec<Vec<Seen>> = (0..SIDES.len() * views.len()).map(|_| vec![]).collect();
    for seed in FIRST_SEED..FIRST_SEED + scenes {
        let state = scene.sample(seed);
        let world = World::new(&scene, &state, 1000.0)?;
        let truth = world.truth();
        let frame = renderer.render(&SceneView {
            links: &world.link_poses(),
            objects: &truth.objects,
            drawer_opening_m: truth.drawer_opening_m,
        })?;
        for (k, object) in scene.objects.iter().enumerate() {
            if state.in_drawer[k] {
                continue;
            }
            let x_axis = truth.objects[k].matrix3.x_axis;
            let yaw = x_axis.y.atan2(x_axis.x);
            for (s, &side) in SIDES.iter().enumerate() {
                for (v, view) in views.iter().enumerate() {
                    let mask = |ox: usize, oy: usize| {
                        let at = |i: usize, lo: f64, hi: f64| {
                            let f = lo + (i as f64 + 0.5) * (hi - lo) / side as f64;
                            ((f * CAMERA_PX as f64) as usize).min(CAMERA_PX - 1)
                        };
                        let (x, y) = (at(ox, view[0], view[2]), at(oy, view[1], view[3]));
                        frame.seg[y * CAMERA_PX + x] == object.seg_id
                    };
                    if let Some(features) = moments(side, mask) {
                        seen[s * views.len() + v].push(Seen {
                            object: k,
                            features,
                            cos_sin_2yaw: [(2.0 * yaw).cos(), (2.0 * yaw).sin()],
                        });
                    }
                }
            }
        }
    }
    println!(
        "| side, px | view | objects measured | nearest: cos, sin 2yaw mean abs error | heading p50, p90, deg | within 15 deg | quadratic fit: cos, sin 2yaw |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (s, &side) in SIDES.iter().enumerate() {
        for (v, name) in ["whole", "crop"].iter().enumerate() {
            let all = &seen[s * views.len() + v];
            let (fit, test) = all.split_at(all.len() * 4 / 5);
            let nearest: Vec<[f64; 2]> = test.iter().map(|t| nearest(fit, t)).collect();
            let quadratic = Quadratic::fit(fit);
            let said_q: Vec<[f64; 2]> = test.iter().map(|t| quadratic.of(&t.features)).collect();
            let mut deg: Vec<f64> = (test.iter().zip(&nearest))
                .map(|(t, n)| half_angle_deg(*n, t.cos_sin_2yaw))
                .collect();
            deg.sort_by(f64::total_cmp);
            let (n1, n2) = mean_abs(test, &nearest);
            let (q1, q2) = mean_abs(test, &said_q);
            let within = deg.iter().filter(|&&d| d < 15.0).count() as f64 / deg.len() as f64;
            println!(
                "| {side} | {name} | {} | {n1:.2}, {n2:.2} | {:.0}, {:.0} | {within:.2} | {q1:.2}, {q2:.2} |",
                test.len(),
                deg[deg.len() / 2],
                deg[deg.len() * 9 / 10],
            );
        }
    }
    Ok(())
}

/// The mask's centre (fractions of the view) and direction pair, `None` if it is empty.
fn moments(side: usize, mask: impl Fn(usize, usize) -> bool) -> Option<[f64; 4]> {
    let (mut n, mut sx, mut sy, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for oy in 0..side {
        for ox in 0..side {
            if mask(ox, oy) {
                let (x, y) = (ox as f64 / side as f64, oy as f64 / side as f64);
                n += 1.0;
                (sx, sy) = (sx + x, sy + y);
                (sxx, syy, sxy) = (sxx + x * x, syy + y * y, sxy + x * y);
            }
        }
    }
    if n == 0.0 {
        return None;
    }
    let (x, y) = (sx / n, sy / n);
    let (vxx, vyy, vxy) = (sxx / n - x * x, syy / n - y * y, sxy / n - x * y);
    let spread = (vxx + vyy).max(1e-12);
    Some([x, y, (vxx - vyy) / spread, 2.0 * vxy / spread])
}

/// The mean heading pair of the 7 objects of `fit` (the same object) nearest `t` in
/// position (weighted 5 to 1 against the direction pair, both about unit ranges).
fn nearest(fit: &[Seen], t: &Seen) -> [f64; 2] {
    let f = &t.features;
    let mut d: Vec<(f64, [f64; 2])> = (fit.iter())
        .filter(|s| s.object == t.object)
        .map(|s| {
            let g = &s.features;
            let d = 25.0 * ((f[0] - g[0]).powi(2) + (f[1] - g[1]).powi(2))
                + (f[2] - g[2]).powi(2)
                + (f[3] - g[3]).powi(2);
            (d, s.cos_sin_2yaw)
        })
        .collect();
    d.sort_by(|a, b| a.0.total_cmp(&b.0));
    let k = d.len().clamp(1, 7) as f64;
    let sum = d
        .iter()
        .take(7)
        .fold([0.0; 2], |a, (_, p)| [a[0] + p[0], a[1] + p[1]]);
    [sum[0] / k, sum[1] / k]
}

/// Half the angle between two (cos 2θ, sin 2θ) pairs, degrees: the headings' difference.
fn half_angle_deg(a: [f64; 2], b: [f64; 2]) -> f64 {
    let d = (a[1].atan2(a[0]) - b[1].atan2(b[0])).rem_euclid(TAU);
    d.min(TAU - d).to_degrees() / 2.0
}

fn mean_abs(test: &[Seen], said: &[[f64; 2]]) -> (f64, f64) {
    let n = test.len().max(1) as f64;
    let (a, b) = (test.iter().zip(said)).fold((0.0, 0.0), |(a, b), (t, s)| {
        (
            a + (s[0] - t.cos_sin_2yaw[0]).abs(),
            b + (s[1] - t.cos_sin_2yaw[1]).abs(),
        )
    });
    (a / n, b / n)
}

/// Least squares of each heading entry on a quadratic of the features: 1, the pair, the
/// position, the pair's unit direction and its products with the position, and the
/// direction's double angle.
struct Quadratic {
    weights: [Vec<f64>; 2],
}

impl Quadratic {
    fn terms(f: &[f64; 4]) -> Vec<f64> {
        let e = f[2].hypot(f[3]).max(1e-6);
        let (u, v) = (f[2] / e, f[3] / e);
        vec![
            1.0,
            f[2],
            f[3],
            f[0],
            f[1],
            u,
            v,
            u * f[0],
            u * f[1],
            v * f[0],
            v * f[1],
            u * u - v * v,
            2.0 * u * v,
        ]
    }

    fn fit(fit: &[Seen]) -> Self {
        let weights = [0, 1].map(|out| {
            let d = Self::terms(&[0.0; 4]).len();
            // The normal equations, solved by Gauss-Jordan elimination (a ridge of 1e-6
            // keeps them regular).
            let mut a = vec![vec![0.0; d + 1]; d];
            for s in fit {
                let x = Self::terms(&s.features);
                for i in 0..d {
                    for j in 0..d {
                        a[i][j] += x[i] * x[j];
                    }
                    a[i][d] += x[i] * s.cos_sin_2yaw[out];
                }
            }
            (0..d).for_each(|i| a[i][i] += 1e-6);
            for i in 0..d {
                let p = (i..d)
                    .max_by(|&x, &y| a[x][i].abs().total_cmp(&a[y][i].abs()))
                    .unwrap_or(i);
                a.swap(i, p);
                let pivot = a[i][i];
                a[i].iter_mut().for_each(|x| *x /= pivot);
                let row = a[i].clone();
                for k in (0..d).filter(|&k| k != i) {
                    let m = a[k][i];
                    a[k].iter_mut().zip(&row).for_each(|(x, r)| *x -= m * r);
                }
            }
            (0..d).map(|i| a[i][d]).collect()
        });
        Self { weights }
    }

    fn of(&self, f: &[f64; 4]) -> [f64; 2] {
        let x = Self::terms(f);
        self.weights
            .each_ref()
            .map(|w| x.iter().zip(w).map(|(a, b)| a * b).sum())
    }
}
