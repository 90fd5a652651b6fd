//! The configuration and the task an arbiter runs (or plans, or exports, offline).

use crate::Cli;
use anyhow::Result;
use dpdl_rt::PipelineConfig;
use dpdl_symbolic::{ArbiterSettings, Domain, GroundTask, SearchKind, Task, TaskWorld};

/// Loads the configuration and the task named on the command line (or configured).
pub(crate) fn load(cli: &Cli) -> Result<Loaded> {
    let config = cli.pipeline.load()?;
    let settings: ArbiterSettings = config.section()?;
    let name = cli.task.clone().unwrap_or_else(|| settings.task.clone());
    let TaskWorld {
        domain,
        task,
        ground,
    } = settings.task_world(&config.dir, &name)?;
    let search = cli.search.unwrap_or(settings.search);
    Ok(Loaded {
        config,
        settings,
        domain,
        task,
        ground,
        search,
    })
}

/// The configuration, the arbiter's settings and the task to run.
pub(crate) struct Loaded {
    pub(crate) config: PipelineConfig,
    pub(crate) settings: ArbiterSettings,
    pub(crate) domain: Domain,
    pub(crate) task: Task,
    pub(crate) ground: GroundTask,
    pub(crate) search: SearchKind,
}
