//! The running process: its ports, and the loop's two steps (take what arrived, answer
//! the frames whose tick is complete).

use crate::backend::{FrameInput, Perceiver};
use crate::pairing::Pairing;
use anyhow::Result;
use dpdl_kitchen::{KitchenConfig, SegImage, visible_pixels};
use dpdl_rt::ExpectedImage;
use dpdl_rt::{
    Anticipator, ImageReader, ImageSample, Pipeline, Reader, Refusals, StreamKind, Writer,
};
use shm_types::{ImageEncoding, JointState, PredicateState, WorldTruth, topic};

/// The services perception uses, as the graph declares them (`[roles.perception]`): the
/// truth's and the segmentation's only for the oracle.
pub struct Ports {
    pub segs: Option<ImageReader>,
    pub frames: ImageReader,
    pub joints: Reader<JointState>,
    pub truths: Option<Reader<WorldTruth>>,
    pub predicates: Writer<PredicateState>,
}

impl Ports {
    pub fn open(pipeline: &Pipeline, needs_truth: bool) -> Result<Self> {
        Ok(Self {
            segs: (needs_truth)
                .then(|| pipeline.image_reader(topic::CAMERA_SEG, 4))
                .transpose()?,
            frames: pipeline.image_reader(topic::CAMERA_RGB, 4)?,
            joints: pipeline.reader(topic::JOINT_STATE, StreamKind::Queue(16))?,
            truths: (needs_truth)
                .then(|| pipeline.reader(topic::WORLD_TRUTH, StreamKind::Queue(16)))
                .transpose()?,
            predicates: pipeline.writer(topic::PREDICATES)?,
        })
    }
}

/// The running process: frames and their ticks' state in, one predicate state a frame out.
pub struct Perception<'a> {
    pub ports: &'a Ports,
    pub scene: &'a KitchenConfig,
    pub camera: ExpectedImage,
    pub pairing: Pairing<ImageSample>,
    pub perceiver: Perceiver,
    pub anticipate: Option<Anticipator>,
    pub refused: Refusals,
    pub published: u64,
}

impl Perception<'_> {
    /// Everything that arrived goes into the pairing.
    pub fn take_inputs(&mut self) -> Result<()> {
        let (ports, pairing) = (self.ports, &mut self.pairing);
        ports.joints.drain(|j| pairing.joints(*j))?;
        if let Some(truths) = &ports.truths {
            truths.drain(|t| pairing.truth(*t))?;
        }
        if let Some(segs) = &ports.segs {
            segs.clear_events()?;
            // Each segmentation frame is reduced to its objects' pixel counts on arrival.
            while let Some(s) = (self.camera).next(segs, ImageEncoding::SegU8, &mut self.refused)? {
                let h = *s.header();
                let seg = SegImage {
                    ids: s.pixels(),
                    width: h.width as usize,
                    height: h.height as usize,
                    stride: h.row_stride_bytes as usize,
                };
                let px = visible_pixels(self.scene, &seg);
                pairing.visible_px(h.header.trace.sim_tick, px);
            }
        }
        ports.frames.clear_events()?;
        while let Some(f) =
            (self.camera).next(&ports.frames, ImageEncoding::Rgb8, &mut self.refused)?
        {
            if let Some(a) = self.anticipate.as_mut() {
                a.arrived(f.header().header.publish_ns);
            }
            pairing.frame(f);
        }
        Ok(())
    }

    /// Answers, oldest first, every frame whose tick's state is in.
    pub fn answer_frames(&mut self) {
        let (predicates, perceiver) = (&self.ports.predicates, &mut self.perceiver);
        let published = &mut self.published;
        self.pairing.answer(
            |f| f.header().header.trace.sim_tick,
            |f, joints, truth| {
                let frame = FrameInput {
                    header: f.header(),
                    rgb: f.pixels(),
                    joints,
                };
                if let Err(e) = predicates.publish(&perceiver.answer(&frame, truth.as_ref())) {
                    eprintln!("dpdl-perception: {e}");
                }
                *published += 1;
            },
        );
    }
}
