//! The services the recorder reads: exactly those the graph lists (`[roles.record]
//! reads`), each drained into records as it comes.

use crate::writer::{Record, offer};
use anyhow::Result;
use dpdl_dataset::{FrameDecimator, ImageKind, topics};
use dpdl_rt::{ImageReader, Pipeline, Reader, Refusals, StreamKind};
use iceoryx2::prelude::*;
use shm_types::{JointState, OperatorCommand, PredicateState, WorldTruth, topic};
use std::collections::BTreeMap;
use std::sync::mpsc::SyncSender;

/// The recorded services (`None`: not in the graph's list).
pub struct Recorded {
    joints: Option<Reader<JointState>>,
    truths: Option<Reader<WorldTruth>>,
    predicates: Option<Reader<PredicateState>>,
    operators: Option<Reader<OperatorCommand>>,
    pub images: Vec<(ImageKind, ImageReader)>,
}

impl Recorded {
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

    /// Every reader's listener, to wake the loop on.
    pub fn listeners(&self) -> Vec<&iceoryx2::port::listener::Listener<ipc::Service>> {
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

    /// Everything that arrived, offered to the writer (images of the frames `frames`
    /// keeps); any process may publish images, so one that does not match its own header
    /// is refused and counted.
    pub fn drain(
        &self,
        tx: &SyncSender<Record>,
        drops: &mut BTreeMap<String, u64>,
        frames: &mut FrameDecimator,
        refused: &mut Refusals,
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
            offer(tx, drops, r)?;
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
                if frames.keep(h.header.seq, h.header.sim_time_ns) {
                    offer(tx, drops, Record::Image(*kind, h, f.pixels().to_vec()))?;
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
