//! What the camera saw of the objects, for the two "observed" object predicates:
//!
//! - `obj-detected ?o`: at least `[predicates] detected_min_fraction` of the frame's pixels
//!   carry `?o`'s segmentation id in the rendered segmentation image. Occlusion counts: an
//!   object behind another, under the hand or inside the shut drawer is not detected,
//!   although its centre may be in the camera's view.
//! - `obj-tracked ?o`: `?o` was detected in a frame at most `[predicates] tracked_hold_s`
//!   of sim time ago (this frame included): a pose estimate from a recent sighting is
//!   still current.
//!
//! [`visible_pixels`] counts the pixels of one frame; a [`Tracker`] turns a sequence of
//! frames into [`Sightings`], which an [`crate::Observation`] carries to the predicates.
//! The tracker remembers the last frame that detected each object, so the window depends
//! on which frames it is shown: the oracle sees every camera frame, a data set's labeller
//! the recorded ones (5 Hz), whose last sighting can be up to one recorded frame older.

use crate::scene::KitchenConfig;

/// A segmentation image: one id per pixel (0 = background), rows `stride` bytes apart.
#[derive(Debug, Clone, Copy)]
pub struct SegImage<'a> {
    /// The ids, rows top to bottom.
    pub ids: &'a [u8],
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Bytes from one row's start to the next (at least `width`).
    pub stride: usize,
}

/// How many pixels of each scene object's id `seg` shows, scene order. Rows the buffer
/// does not hold count as empty.
pub fn visible_pixels(scene: &KitchenConfig, seg: &SegImage) -> Vec<u32> {
    // One pass over the image with a 256-entry table, then one lookup per object.
    let mut per_id = [0u32; 256];
    count_ids(seg, &mut per_id);
    scene
        .objects
        .iter()
        .map(|o| per_id[o.seg_id as usize])
        .collect()
}

/// Adds each pixel's id of `seg` to `per_id`.
fn count_ids(seg: &SegImage, per_id: &mut [u32; 256]) {
    let stride = seg.stride.max(seg.width);
    for row in seg.ids.chunks(stride).take(seg.height) {
        for &id in &row[..seg.width.min(row.len())] {
            per_id[id as usize] += 1;
        }
    }
}

/// What the camera saw of each object at one frame, scene order.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Sightings {
    /// `obj-detected`: enough of the object's pixels are in this frame.
    pub detected: Vec<bool>,
    /// `obj-tracked`: the object was detected within the tracking window.
    pub tracked: Vec<bool>,
}

/// Turns frames' pixel counts into [`Sightings`], remembering when each object was last
/// detected. Sim time going backwards (an episode reset) forgets every sighting.
#[derive(Debug, Clone)]
pub struct Tracker {
    /// Each object's segmentation id, scene order.
    seg_ids: Vec<u8>,
    min_fraction: f64,
    hold_ns: u64,
    last_seen_ns: Vec<Option<u64>>,
    last_frame_ns: Option<u64>,
}

impl Tracker {
    /// A tracker for `scene`'s objects with its `[predicates]` thresholds.
    pub fn new(scene: &KitchenConfig) -> Self {
        let th = &scene.predicates;
        Self {
            seg_ids: scene.objects.iter().map(|o| o.seg_id).collect(),
            min_fraction: th.detected_min_fraction,
            hold_ns: (th.tracked_hold_s * 1e9).round() as u64,
            last_seen_ns: vec![None; scene.objects.len()],
            last_frame_ns: None,
        }
    }

    /// Forgets every sighting (a new episode).
    pub fn reset(&mut self) {
        self.last_seen_ns.iter_mut().for_each(|s| *s = None);
        self.last_frame_ns = None;
    }

    /// The sightings of the segmentation frame `seg` taken at `sim_time_ns` (counts its
    /// pixels, then [`Tracker::see`]).
    pub fn see_image(&mut self, sim_time_ns: u64, seg: &SegImage) -> Sightings {
        let mut per_id = [0u32; 256];
        count_ids(seg, &mut per_id);
        let px: Vec<u32> = self.seg_ids.iter().map(|&id| per_id[id as usize]).collect();
        self.see(sim_time_ns, &px, seg.width * seg.height)
    }

    /// The sightings of a frame taken at `sim_time_ns` whose `width` x `height` pixels
    /// show `visible_px` pixels of each object (scene order, as [`visible_pixels`] counts).
    pub fn see(&mut self, sim_time_ns: u64, visible_px: &[u32], frame_px: usize) -> Sightings {
        let min_px = self.min_fraction * frame_px as f64;
        let detected: Vec<bool> = (0..self.last_seen_ns.len())
            .map(|k| (visible_px.get(k)).is_some_and(|&n| n > 0 && n as f64 >= min_px))
            .collect();
        self.see_detections(sim_time_ns, &detected)
    }

    /// The sightings of a frame taken at `sim_time_ns` in which each object (scene order)
    /// was detected or not by other means (a pose estimator's detections); missing entries
    /// are not detected.
    pub fn see_detections(&mut self, sim_time_ns: u64, detected: &[bool]) -> Sightings {
        if self.last_frame_ns.is_some_and(|t| sim_time_ns < t) {
            self.reset();
        }
        self.last_frame_ns = Some(sim_time_ns);
        let mut s = Sightings::default();
        for (k, last) in self.last_seen_ns.iter_mut().enumerate() {
            let detected = detected.get(k) == Some(&true);
            if detected {
                *last = Some(sim_time_ns);
            }
            s.detected.push(detected);
            s.tracked
                .push(last.is_some_and(|t| sim_time_ns.saturating_sub(t) <= self.hold_ns));
        }
        s
    }
}
