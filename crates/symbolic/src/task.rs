//! Task files (`config/tasks/*.toml`): a goal, a start state to plan from offline, and one
//! line of description. A task is data: a new goal needs no code.

use crate::error::{ParseError, Pos, SymbolicError};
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
