//! Frames paired with the state of their control tick, without any transport.
//!
//! A camera frame names its tick (`trace.sim_tick`); the joint state of that tick (and
//! for the oracle its world truth and the segmentation's pixel counts) arrive on other
//! services, in any order. Frames wait here, still in shared memory, until their tick's
//! state is in; then they are answered oldest first.

use crate::backend::Privileged;
use shm_types::{JointState, WorldTruth};
use std::collections::{BTreeMap, VecDeque};

/// Ticks of each stream kept for frames still to come.
const KEEP_TICKS: usize = 64;

/// Frames `F` waiting for their tick's state.
pub struct Pairing<F> {
    /// Whether a frame needs its tick's truth and pixel counts too (the oracle).
    needs_truth: bool,
    /// Frames held at most (a reader may borrow only a few samples at once).
    max_held: usize,
    joints: BTreeMap<u64, JointState>,
    truths: BTreeMap<u64, WorldTruth>,
    visible_px: BTreeMap<u64, Vec<u32>>,
    pending: VecDeque<F>,
}

impl<F> Pairing<F> {
    /// Pairing for a backend that needs the truth or not, holding at most `max_held`
    /// frames (the oldest goes first).
    pub fn new(needs_truth: bool, max_held: usize) -> Self {
        Self {
            needs_truth,
            max_held: max_held.max(1),
            joints: BTreeMap::new(),
            truths: BTreeMap::new(),
            visible_px: BTreeMap::new(),
            pending: VecDeque::new(),
        }
    }

    /// A joint state arrived.
    pub fn joints(&mut self, j: JointState) {
        Self::keep(&mut self.joints, j.header.trace.sim_tick, j);
    }

    /// A world truth arrived (kept only when the backend needs it).
    pub fn truth(&mut self, t: WorldTruth) {
        if self.needs_truth {
            Self::keep(&mut self.truths, t.header.trace.sim_tick, t);
        }
    }

    /// A segmentation frame of `tick` arrived, reduced to each object's pixel count.
    pub fn visible_px(&mut self, tick: u64, px: Vec<u32>) {
        if self.needs_truth {
            Self::keep(&mut self.visible_px, tick, px);
        }
    }

    /// A frame arrived.
    pub fn frame(&mut self, f: F) {
        if self.pending.len() >= self.max_held {
            self.pending.pop_front();
        }
        self.pending.push_back(f);
    }

    /// Frames waiting.
    #[cfg(test)]
    pub fn waiting(&self) -> usize {
        self.pending.len()
    }

    /// Calls `answer` for every frame whose tick's state has arrived, oldest first, and
    /// lets it go; the others wait. `tick` says a frame's tick.
    pub fn answer(
        &mut self,
        tick: impl Fn(&F) -> u64,
        mut answer: impl FnMut(&F, &JointState, Option<Privileged<'_>>),
    ) {
        let (joints, truths, visible) = (&self.joints, &self.truths, &self.visible_px);
        let needs_truth = self.needs_truth;
        self.pending.retain(|f| {
            let t = tick(f);
            let Some(j) = joints.get(&t) else {
                return true;
            };
            let privileged = match (truths.get(&t), visible.get(&t)) {
                (Some(truth), Some(visible_px)) => Some(Privileged { truth, visible_px }),
                _ if needs_truth => return true,
                _ => None,
            };
            answer(f, j, privileged);
            false
        });
    }

    fn keep<T>(map: &mut BTreeMap<u64, T>, tick: u64, value: T) {
        map.insert(tick, value);
        while map.len() > KEEP_TICKS {
            map.pop_first();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn joints(tick: u64) -> JointState {
        let mut j = JointState::default();
        j.header.trace.sim_tick = tick;
        j.position[0] = tick as f64;
        j
    }

    fn truth(tick: u64) -> WorldTruth {
        let mut t = WorldTruth::default();
        t.header.trace.sim_tick = tick;
        t
    }

    fn answered(p: &mut Pairing<u64>) -> Vec<(u64, f64, bool)> {
        let mut out = Vec::new();
        p.answer(
            |f| *f,
            |f, j, pr| out.push((*f, j.position[0], pr.is_some())),
        );
        out
    }

    #[test]
    fn a_frame_waits_for_its_ticks_joints_and_frames_go_oldest_first() {
        let mut p = Pairing::new(false, 8);
        p.frame(3);
        p.frame(5);
        assert!(answered(&mut p).is_empty());
        p.joints(joints(5));
        assert_eq!(answered(&mut p), vec![(5, 5.0, false)]);
        p.joints(joints(3));
        p.truth(truth(3));
        assert_eq!(answered(&mut p), vec![(3, 3.0, false)], "no truth kept");
        assert_eq!(p.waiting(), 0);
    }

    #[test]
    fn the_oracle_waits_for_the_truth_and_the_pixel_counts_too() {
        let mut p = Pairing::new(true, 8);
        p.frame(7);
        p.joints(joints(7));
        p.truth(truth(7));
        assert!(answered(&mut p).is_empty(), "no segmentation yet");
        p.visible_px(7, vec![10, 0]);
        assert_eq!(answered(&mut p), vec![(7, 7.0, true)]);
    }

    #[test]
    fn the_oldest_frame_goes_when_too_many_wait_and_old_ticks_are_forgotten() {
        let mut p = Pairing::new(false, 2);
        for f in [1, 2, 3] {
            p.frame(f);
        }
        assert_eq!(p.waiting(), 2);
        for t in 0..200 {
            p.joints(joints(t));
        }
        // Tick 1 is long forgotten (only the newest 64 are kept): frame 2 and 3 too.
        assert!(answered(&mut p).is_empty());
        p.frame(199);
        assert_eq!(answered(&mut p), vec![(199, 199.0, false)]);
    }
}
