//! What a run checks before it starts anything: the configuration with the command line's
//! role overrides, the tasks it names, and the task of a `--scenario`.

use crate::cli::{Common, TASKS};
use anyhow::Result;
use dpdl_motion::MotionSettings;
use dpdl_rt::{PipelineConfig, Refused};
use dpdl_symbolic::ArbiterSettings;
use std::path::PathBuf;

/// The scenario file `--scenario` names (a file, or a name in config/scenarios), and the
/// task it is meant for.
pub(crate) fn scenario(common: &Common) -> Result<Option<(PathBuf, String)>> {
    let Some(name) = &common.scenario else {
        return Ok(None);
    };
    scenario_named(name).map(Some)
}

/// What a `--scenario` or `--matrix` names: a file, or `<dir>/<name>.toml`.
pub(crate) fn named_file(name: &str, dir: &str) -> PathBuf {
    let direct = PathBuf::from(name);
    if direct.is_file() {
        direct
    } else {
        PathBuf::from(dir).join(format!("{name}.toml"))
    }
}

/// A scenario by name (a file, or a name in config/scenarios): its file and its task.
pub(crate) fn scenario_named(name: &str) -> Result<(PathBuf, String)> {
    let path = named_file(name, "config/scenarios");
    let text = std::fs::read_to_string(&path).map_err(|e| {
        Refused::new(format!(
            "--scenario {name}: cannot read {}: {e}",
            path.display()
        ))
    })?;
    #[derive(serde::Deserialize)]
    struct Head {
        task: String,
    }
    let head: Head =
        toml_task(&text).map_err(|e| Refused::new(format!("{}: {e}", path.display())))?;
    Ok((path, head.task))
}

fn toml_task<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, String> {
    // Only the `task` key matters here; the disturbance tool checks the rest.
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| e.to_string())?;
    let task = table.get("task").cloned().ok_or("no `task` key")?;
    let mut t = toml::Table::new();
    t.insert("task".into(), task);
    t.try_into().map_err(|e: toml::de::Error| e.to_string())
}

/// The pipeline configuration with the command line's `--role` overrides.
pub(crate) fn load_config(common: &Common) -> Result<PipelineConfig> {
    let mut config =
        PipelineConfig::load(&common.config).map_err(|e| Refused::new(e.to_string()))?;
    // The libraries' own tables, checked before any role starts (each role reads its own).
    config
        .section::<ArbiterSettings>()
        .map_err(|e| Refused::new(e.to_string()))?;
    config
        .section::<MotionSettings>()
        .map_err(|e| Refused::new(e.to_string()))?;
    for r in &common.roles {
        let (role, command) = r
            .split_once('=')
            .ok_or_else(|| Refused::new(format!("--role {r:?}: expected ROLE=COMMAND")))?;
        config
            .roles
            .set(role.trim(), command)
            .map_err(|e| Refused::new(format!("--role: {e}")))?;
    }
    Ok(config)
}

/// Loads the configuration and checks the names a run needs, as usage errors.
pub(crate) fn check(common: &Common, tasks: &[String]) -> Result<PipelineConfig> {
    let config = load_config(common)?;
    let dir = config.section::<ArbiterSettings>()?.tasks_dir(&config.dir);
    for t in tasks {
        if !dir.join(format!("{t}.toml")).exists() {
            return Err(Refused::new(format!(
                "--task: no task {t:?} in {} (known: {})",
                dir.display(),
                TASKS.join(", ")
            ))
            .into());
        }
    }
    crate::names::check_system(common.perception, common.motion).map_err(Refused::new)?;
    if !(common.timeout > 0.0 && common.max_sim_s > 0.0) {
        return Err(Refused::new("--timeout and --max-sim-s must be above 0").into());
    }
    Ok(config)
}
