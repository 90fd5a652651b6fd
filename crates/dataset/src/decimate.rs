//! Which camera frames a recording keeps: at most `rate_hz` of them per second of sim time,
//! decided once per frame so that its RGB, depth and segmentation are kept or dropped
//! together, in whatever order they arrive.

use std::collections::BTreeMap;

/// Frames remembered for their images still to come (a frame's three images arrive close
/// together).
const REMEMBERED: usize = 64;

/// Keeps frames on a grid of sim time `1 / rate_hz` apart (all of them at rate 0).
#[derive(Debug, Clone)]
pub struct FrameDecimator {
    period_ns: u64,
    next_due_ns: Option<u64>,
    /// Frame seq -> kept or not.
    decided: BTreeMap<u64, bool>,
}

impl FrameDecimator {
    /// Keeps `rate_hz` frames per second of sim time; 0 keeps every frame.
    pub fn new(rate_hz: f64) -> Self {
        Self {
            period_ns: if rate_hz > 0.0 {
                (1e9 / rate_hz) as u64
            } else {
                0
            },
            next_due_ns: None,
            decided: BTreeMap::new(),
        }
    }

    /// Whether the frame `seq` stamped `sim_time_ns` is kept: the first frame at or after
    /// each due time is, and the same answer holds for every image of that frame.
    pub fn keep(&mut self, seq: u64, sim_time_ns: u64) -> bool {
        let (period_ns, next_due_ns) = (self.period_ns, &mut self.next_due_ns);
        let keep = *self.decided.entry(seq).or_insert_with(|| {
            let due = period_ns == 0 || next_due_ns.is_none_or(|d| sim_time_ns >= d);
            if due && period_ns > 0 {
                // The first due time after the stamp on the grid (no loop: a stamp from
                // far in the future costs nothing).
                let d = next_due_ns.unwrap_or(sim_time_ns);
                let steps = (sim_time_ns - d) / period_ns + 1;
                *next_due_ns = Some(d.saturating_add(steps.saturating_mul(period_ns)));
            }
            due
        });
        while self.decided.len() > REMEMBERED {
            self.decided.pop_first();
        }
        keep
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRAME_NS: u64 = 40_000_000; // 25 Hz

    #[test]
    fn at_rate_zero_every_frame_is_kept() {
        let mut d = FrameDecimator::new(0.0);
        assert!((0..10).all(|k| d.keep(k, k * FRAME_NS)));
    }

    #[test]
    fn five_hz_of_a_25_hz_camera_keeps_every_fifth_frame_with_all_its_images() {
        let mut d = FrameDecimator::new(5.0);
        let mut kept = Vec::new();
        for k in 0..30 {
            // RGB, depth and segmentation of frame k: one answer for the three.
            let answers: Vec<bool> = (0..3).map(|_| d.keep(k, k * FRAME_NS)).collect();
            assert!(answers.iter().all(|a| *a == answers[0]), "frame {k}");
            if answers[0] {
                kept.push(k);
            }
        }
        assert_eq!(kept, [0, 5, 10, 15, 20, 25]);
    }

    #[test]
    fn a_stamp_from_far_in_the_future_is_one_step_and_the_grid_goes_on_from_it() {
        let mut d = FrameDecimator::new(5.0);
        assert!(d.keep(0, 0));
        assert!(d.keep(1, u64::MAX / 2));
        assert!(!d.keep(2, u64::MAX / 2 + 1));
    }

    #[test]
    fn late_images_of_a_forgotten_frame_are_decided_again_but_memory_stays_bounded() {
        let mut d = FrameDecimator::new(0.0);
        for k in 0..1000 {
            d.keep(k, k * FRAME_NS);
        }
        assert!(d.decided.len() <= REMEMBERED);
    }
}
