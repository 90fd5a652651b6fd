//! What a recorded episode publishes, in the order the sim published it.

use dpdl_dataset::{Episode, ImageKind};
use shm_types::{ImageEncoding, ImageHeader, JointState, WorldTruth};

/// One thing to publish, in the order the sim published them.
pub enum Event<'a> {
    Joint(&'a JointState),
    Truth(&'a WorldTruth),
    Image(ImageKind, ImageHeader, &'a [u8]),
}

/// Everything to publish as (sim time, order within a tick, event), in the order the sim
/// published it: a tick's joint state and truth first, then its frame's RGB, depth and
/// segmentation. With `frame_latency_ns` each frame's images go out that much later than
/// its tick's state (their headers unchanged), as a live renderer's do.
pub fn schedule(ep: &Episode, frame_latency_ns: u64) -> Vec<(u64, u8, Event<'_>)> {
    // (sim time, order within a tick, event): state first, then the frame's images.
    let mut events: Vec<(u64, u8, Event)> = Vec::new();
    for j in &ep.joint_states {
        events.push((j.header.sim_time_ns, 0, Event::Joint(j)));
    }
    for t in &ep.truths {
        events.push((t.header.sim_time_ns, 1, Event::Truth(t)));
    }
    for f in &ep.frames {
        let t = f.header.header.sim_time_ns + frame_latency_ns;
        events.push((t, 2, Event::Image(ImageKind::Rgb, f.header, &f.rgb)));
        let with = |encoding| {
            let mut h = ImageHeader::packed(f.header.width, f.header.height, encoding);
            h.header = f.header.header;
            h
        };
        if let Some(d) = &f.depth {
            events.push((
                t,
                3,
                Event::Image(ImageKind::Depth, with(ImageEncoding::DepthF32M), d),
            ));
        }
        if let Some(s) = &f.seg {
            events.push((
                t,
                4,
                Event::Image(ImageKind::Seg, with(ImageEncoding::SegU8), s),
            ));
        }
    }
    events.sort_by_key(|(t, order, _)| (*t, *order));
    events
}
