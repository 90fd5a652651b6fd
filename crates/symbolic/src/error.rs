//! Errors of the symbolic layer.

use std::fmt;

/// A position in a source file, 1-based.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Pos {
    /// Line, from 1.
    pub line: usize,
    /// Column (characters), from 1.
    pub col: usize,
}

impl fmt::Display for Pos {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.line, self.col)
    }
}

/// A domain, problem or task file that could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}:{pos}: {message}")]
pub struct ParseError {
    /// The file (as given).
    pub file: String,
    /// Where.
    pub pos: Pos,
    /// What was found and what was expected.
    pub message: String,
}

impl ParseError {
    pub(crate) fn new(file: &str, pos: Pos, message: impl Into<String>) -> Self {
        Self {
            file: file.to_string(),
            pos,
            message: message.into(),
        }
    }
}

/// Anything the symbolic layer can fail at.
#[derive(Debug, thiserror::Error)]
pub enum SymbolicError {
    /// A file could not be read from disk.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// The file.
        file: String,
        /// Why.
        source: std::io::Error,
    },
    /// A file's contents are wrong.
    #[error(transparent)]
    Parse(#[from] ParseError),
    /// No plan reaches the goal.
    #[error("no plan: {0}")]
    NoPlan(String),
    /// The search stopped at its node or time limit.
    #[error("search limit reached after {expanded} expanded states ({limit})")]
    Limit {
        /// States expanded.
        expanded: usize,
        /// Which limit.
        limit: String,
    },
    /// A plan whose regression fails.
    #[error("invalid plan: {0}")]
    InvalidPlan(String),
    /// A task name with no task file.
    #[error("unknown task `{name}`: no {file} (known: {})", known.join(", "))]
    UnknownTask {
        /// The name asked for.
        name: String,
        /// The file it would be.
        file: String,
        /// The tasks there are.
        known: Vec<String>,
    },
}
