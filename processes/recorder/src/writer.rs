//! The MCAP writer thread: the receiving loop hands it records through a bounded queue
//! (a full queue drops and counts, it never holds the pipeline up), and a write that fails
//! ends the file where it is.

use anyhow::{Context, Result, bail};
use dpdl_dataset::EpisodeWriter;
use dpdl_recorder::ports::Record;
use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;

/// What the writer thread did: wrote everything (the writer, to finish), or stopped at a
/// write error and counted what came after it.
pub enum Written<W> {
    All(W),
    Cut {
        error: anyhow::Error,
        lost: BTreeMap<String, u64>,
    },
}

/// Hands a record to the writer thread, or counts it as dropped when the queue is full.
pub fn offer(tx: &SyncSender<Record>, drops: &mut BTreeMap<String, u64>, r: Record) -> Result<()> {
    let topic = r.topic();
    match tx.try_send(r) {
        Ok(()) => Ok(()),
        Err(TrySendError::Full(_)) => {
            *drops.entry(topic.to_string()).or_default() += 1;
            Ok(())
        }
        Err(TrySendError::Disconnected(_)) => bail!("the writer thread stopped"),
    }
}

/// Starts the thread that writes what `rx` brings into `writer` (the file `path`). A
/// write that fails (the disk is full, the file size limit is reached) ends the file
/// where it is: what was written stays readable up to the cut, and the thread goes on
/// taking records, counting them as lost, so the episode is not held up.
pub fn spawn<W>(
    mut writer: EpisodeWriter<W>,
    rx: Receiver<Record>,
    path: PathBuf,
) -> Result<JoinHandle<Written<EpisodeWriter<W>>>>
where
    W: Write + Seek + Send + 'static,
{
    std::thread::Builder::new()
        .name("mcap-writer".into())
        .spawn(move || {
            let mut failed: Option<(anyhow::Error, BTreeMap<String, u64>)> = None;
            for r in rx {
                if let Some((_, lost)) = failed.as_mut() {
                    *lost.entry(r.topic().to_string()).or_default() += 1;
                    continue;
                }
                let topic = r.topic();
                let written = match r {
                    Record::Joint(m) => writer.joint_state(&m),
                    Record::Truth(m) => writer.world_truth(&m),
                    Record::Predicates(m) => writer.predicates(&m),
                    Record::Operator(m) => writer.operator(&m),
                    Record::Image(kind, h, pixels) => writer.image(kind, &h, &pixels),
                };
                if let Err(e) = written {
                    eprintln!(
                        "dpdl-record: cannot write to {}: {e}; the file ends here, the rest of the episode is counted as lost",
                        path.display()
                    );
                    failed = Some((e.into(), BTreeMap::from([(topic.to_string(), 1)])));
                }
            }
            match failed {
                None => Written::All(writer),
                Some((error, lost)) => Written::Cut { error, lost },
            }
        })
        .context("starting the writer thread")
}
