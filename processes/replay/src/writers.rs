//! The replay's ports (the sim's services) and its wait for the readers.

use anyhow::{Context, Result, bail};
use dpdl_dataset::ImageKind;
use dpdl_rt::clock::monotonic_ns;
use dpdl_rt::{Pipeline, shutdown};
use shm_types::{JointState, WorldTruth, service, topic};
use std::time::{Duration, Instant};

use crate::schedule::Event;

/// Waits (at most 30 s) until `n` readers subscribed to the RGB camera, the joint states
/// and the world truth each; `false` when a shutdown was asked for meanwhile.
pub fn wait_for_readers(pipeline: &Pipeline, n: usize) -> Result<bool> {
    let waited = Instant::now();
    let fewest = || -> Result<usize> {
        Ok(pipeline
            .image_subscribers(topic::CAMERA_RGB)?
            .min(pipeline.subscribers(topic::JOINT_STATE)?)
            .min(pipeline.subscribers(topic::WORLD_TRUTH)?))
    };
    while fewest()? < n {
        if shutdown::requested() {
            return Ok(false);
        }
        if waited.elapsed() > Duration::from_secs(30) {
            bail!(
                "fewer than {} readers on {}, {} and {} after 30 s",
                n,
                service::CAMERA_RGB,
                service::JOINT_STATE,
                service::WORLD_TRUTH
            );
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(true)
}

/// What the replay publishes on: the sim's services.
pub struct Writers {
    pub joints: dpdl_rt::Writer<JointState>,
    pub truths: dpdl_rt::Writer<WorldTruth>,
    pub images: [(ImageKind, dpdl_rt::ImageWriter); 3],
}

impl Writers {
    /// The writers, images of `frame_bytes` at most (depth twice that).
    pub fn open(pipeline: &Pipeline, frame_bytes: usize) -> Result<Self> {
        Ok(Self {
            joints: pipeline.writer(topic::JOINT_STATE)?,
            truths: pipeline.writer(topic::WORLD_TRUTH)?,
            images: [
                (
                    ImageKind::Rgb,
                    pipeline.image_writer(topic::CAMERA_RGB, frame_bytes)?,
                ),
                (
                    ImageKind::Depth,
                    pipeline.image_writer(topic::CAMERA_DEPTH, frame_bytes * 2)?,
                ),
                (
                    ImageKind::Seg,
                    pipeline.image_writer(topic::CAMERA_SEG, frame_bytes)?,
                ),
            ],
        })
    }

    /// Publishes one recorded message (`zero_truth`: a truth's header alone); a frame's
    /// capture time is now.
    pub fn publish(&mut self, event: &Event, zero_truth: bool) -> Result<()> {
        match event {
            Event::Joint(j) => {
                self.joints.publish(j)?;
            }
            Event::Truth(w) if zero_truth => {
                self.truths.publish(&WorldTruth {
                    header: w.header,
                    object_count: w.object_count,
                    attached_object: shm_types::NO_OBJECT,
                    ..Default::default()
                })?;
            }
            Event::Truth(w) => {
                self.truths.publish(w)?;
            }
            Event::Image(kind, header, pixels) => {
                let mut h = *header;
                h.header.trace.frame_capture_ns = monotonic_ns();
                let (_, writer) = self
                    .images
                    .iter_mut()
                    .find(|(k, _)| k == kind)
                    .context("every image kind has a writer")?;
                writer.publish_from_slice(&h, pixels)?;
            }
        }
        Ok(())
    }
}
