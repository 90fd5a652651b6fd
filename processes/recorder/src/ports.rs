//! The services the recorder and the live view read: exactly those the graph lists for
//! their role (`[roles.record] reads`, `[roles.view] reads`), each drained into records as
//! it comes.

use anyhow::Result;
use dpdl_dataset::{ImageKind, topics};
use dpdl_rt::{ImageReader, Pipeline, Reader, Refusals, StreamKind};
use iceoryx2::prelude::*;
use shm_types::{ImageHeader, JointState, OperatorCommand, PredicateState, WorldTruth, topic};

/// One message copied out of shared memory.
pub enum Record {
    Joint(JointState),
    Truth(WorldTruth),
    Predicates(PredicateState),
    Operator(OperatorCommand),
    /// A camera image: its header and its pixels (`header.payload_len()` bytes).
    Image(ImageKind, ImageHeader, Vec<u8>),
}

impl Record {
    /// The viewer topic it goes to.
    pub fn topic(&self) -> &'static str {
        match self {
            Record::Joint(_) => topics::JOINT_STATES,
            Record::Truth(_) => topics::TF,
            Record::Predicates(_) => topics::PREDICATES,
            Record::Operator(_) => topics::OPERATOR,
            Record::Image(k, ..) => k.topic(),
        }
    }
}

/// The services read (`None`: not in the graph's list).
pub struct Streams {
    joints: Option<Reader<JointState>>,
    truths: Option<Reader<WorldTruth>>,
    predicates: Option<Reader<PredicateState>>,
    operators: Option<Reader<OperatorCommand>>,
    pub images: Vec<(ImageKind, ImageReader)>,
}

impl Streams {
    /// Opens a reader for each service in `reads`.
    pub fn open(pipeline: &Pipeline, reads: &[String]) -> Result<Self> {
        let records = |t: &str| reads.iter().any(|s| s == t);
        fn queue<T: shm_types::Message>(
            pipeline: &Pipeline,
            records: bool,
            t: shm_types::Topic<T>,
        ) -> Result<Option<Reader<T>>> {
            Ok((records)
                .then(|| pipeline.reader(t, StreamKind::Queue(16)))
                .transpose()?)
        }
        let images = [
            (ImageKind::Seg, topic::CAMERA_SEG),
            (ImageKind::Depth, topic::CAMERA_DEPTH),
            (ImageKind::Rgb, topic::CAMERA_RGB),
        ];
        Ok(Self {
            joints: queue(
                pipeline,
                records(topic::JOINT_STATE.name()),
                topic::JOINT_STATE,
            )?,
            truths: queue(
                pipeline,
                records(topic::WORLD_TRUTH.name()),
                topic::WORLD_TRUTH,
            )?,
            predicates: queue(
                pipeline,
                records(topic::PREDICATES.name()),
                topic::PREDICATES,
            )?,
            operators: queue(pipeline, records(topic::OPERATOR.name()), topic::OPERATOR)?,
            images: (images.into_iter())
                .filter(|(_, t)| records(t.name()))
                .map(|(kind, t)| Ok((kind, pipeline.image_reader(t, 8)?)))
                .collect::<Result<_>>()?,
        })
    }

    /// Attaches every reader to `waitset`, so that the loop wakes when anything arrives;
    /// the guards keep them attached.
    pub fn attach<'w>(
        &'w self,
        waitset: &'w WaitSet<ipc::Service>,
    ) -> Result<Vec<iceoryx2::waitset::WaitSetGuard<'w, 'w, ipc::Service>>> {
        (self.listeners().into_iter())
            .map(|l| Ok(waitset.attach_notification(l)?))
            .collect()
    }

    /// Every reader's listener, to wake the loop on.
    fn listeners(&self) -> Vec<&iceoryx2::port::listener::Listener<ipc::Service>> {
        [
            self.joints.as_ref().map(|r| r.listener()),
            self.truths.as_ref().map(|r| r.listener()),
            self.predicates.as_ref().map(|r| r.listener()),
            self.operators.as_ref().map(|r| r.listener()),
        ]
        .into_iter()
        .flatten()
        .chain(self.images.iter().map(|(_, r)| r.listener()))
        .collect()
    }

    /// Everything that arrived, handed to `each`; an image is copied out only when `keep`
    /// wants it. Any process may publish images, so one that does not match its own header
    /// is refused and counted.
    pub fn drain(
        &self,
        mut keep: impl FnMut(ImageKind, &ImageHeader) -> bool,
        refused: &mut Refusals,
        mut each: impl FnMut(Record) -> Result<()>,
    ) -> Result<()> {
        let mut batch = Vec::new();
        if let Some(r) = &self.joints {
            r.drain(|m| batch.push(Record::Joint(*m)))?;
        }
        if let Some(r) = &self.truths {
            r.drain(|m| batch.push(Record::Truth(*m)))?;
        }
        if let Some(r) = &self.predicates {
            r.drain(|m| batch.push(Record::Predicates(*m)))?;
        }
        if let Some(r) = &self.operators {
            r.drain(|m| batch.push(Record::Operator(*m)))?;
        }
        for r in batch {
            each(r)?;
        }
        for (kind, reader) in &self.images {
            reader.clear_events()?;
            loop {
                let f = match reader.receive() {
                    Ok(Some(f)) => f,
                    Ok(None) => break,
                    Err(e @ dpdl_rt::RtError::BadImage { .. }) => {
                        refused.log(e);
                        continue;
                    }
                    Err(e) => return Err(e.into()),
                };
                let h = *f.header();
                if keep(*kind, &h) {
                    each(Record::Image(*kind, h, f.pixels().to_vec()))?;
                }
            }
        }
        Ok(())
    }

    /// Lost before they were read: each topic's sequence gaps.
    pub fn gaps(&self) -> Vec<(&'static str, u64)> {
        let mut gaps = vec![
            (
                topics::JOINT_STATES,
                self.joints.as_ref().map_or(0, |r| r.seq_gaps()),
            ),
            (topics::TF, self.truths.as_ref().map_or(0, |r| r.seq_gaps())),
            (
                topics::PREDICATES,
                self.predicates.as_ref().map_or(0, |r| r.seq_gaps()),
            ),
            (
                topics::OPERATOR,
                self.operators.as_ref().map_or(0, |r| r.seq_gaps()),
            ),
        ];
        gaps.extend(self.images.iter().map(|(k, r)| (k.topic(), r.seq_gaps())));
        gaps
    }
}
