//! Task files (`config/tasks/*.toml`): a goal, a start state to plan from offline, and one
//! line of description. A task is data: a new goal needs no code.

use crate::error::{ParseError, Pos, SymbolicError};
use crate::ground::GroundTask;
use crate::pddl::{Domain, Problem};
use serde::Deserialize;
use std::path::Path;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TaskFile {
    description: String,
    goal: String,
    start: String,
}

/// A loaded task.
#[derive(Debug, Clone)]
pub struct Task {
    /// File stem, e.g. `put-away-sugar`.
    pub name: String,
    /// One line for people.
    pub description: String,
    /// Start state and goal as a problem of the domain.
    pub problem: Problem,
}

impl Task {
    /// Reads a task file for `domain`.
    pub fn load(path: impl AsRef<Path>, domain: &Domain) -> Result<Self, SymbolicError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| SymbolicError::Io {
            file: file.clone(),
            source,
        })?;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default();
        Self::parse(&text, &file, &name, domain)
    }

    /// Parses task text; `file` is named in errors.
    pub fn parse(
        text: &str,
        file: &str,
        name: &str,
        domain: &Domain,
    ) -> Result<Self, SymbolicError> {
        let tf: TaskFile = dpdl_toml::from_str(text, file).map_err(|e| {
            let pos = Pos {
                line: e.line,
                col: e.column,
            };
            ParseError::new(file, pos, e.what())
        })?;
        let problem = Problem::from_parts(domain, name, &tf.start, &tf.goal, file)?;
        Ok(Self {
            name: name.to_string(),
            description: tf.description,
            problem,
        })
    }
}

/// The configured domain with one of its tasks, grounded: what every process that speaks
/// the wire's fact or operator tables loads at start. (The kitchen's things are domain
/// constants, so every task of the domain grounds the same fact and operator tables.)
#[derive(Debug, Clone)]
pub struct TaskWorld {
    /// The domain.
    pub domain: Domain,
    /// The task.
    pub task: Task,
    /// Its grounding: the wire's fact and operator order.
    pub ground: GroundTask,
}

impl TaskWorld {
    /// Loads `domain`, the task `<tasks_dir>/<name>.toml` and grounds it. A name with no
    /// file is [`SymbolicError::UnknownTask`], listing the tasks there are.
    pub fn load(domain: &Path, tasks_dir: &Path, name: &str) -> Result<Self, SymbolicError> {
        let domain = Domain::load(domain)?;
        let path = tasks_dir.join(format!("{name}.toml"));
        if !path.exists() {
            let mut known: Vec<String> = std::fs::read_dir(tasks_dir)
                .map(|rd| {
                    rd.filter_map(|e| {
                        let p = e.ok()?.path();
                        if p.extension()? != "toml" {
                            return None;
                        }
                        Some(p.file_stem()?.to_string_lossy().into_owned())
                    })
                    .collect()
                })
                .unwrap_or_default();
            known.sort();
            return Err(SymbolicError::UnknownTask {
                name: name.to_string(),
                file: path.display().to_string(),
                known,
            });
        }
        let task = Task::load(&path, &domain)?;
        let ground = GroundTask::new(&domain, &task.problem)?;
        Ok(Self {
            domain,
            task,
            ground,
        })
    }
}
