//! The perception backends the shipped processes offer, as the supervisor's flags, the
//! roles' `{perception}` placeholder and the JSON outcomes name them (motion policies are
//! `dpdl_motion::PolicyKind`).

use serde::Serialize;

/// A perception backend (`dpdl-perception --backend`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Perception {
    /// The paper's Oracle: predicates from the sim's privileged truth.
    Oracle,
    /// The high-level V-TCN: predicates from pixels and joints (`models/vtcn-perception`).
    Vtcn,
}

impl Perception {
    /// The name on the command line and in the roles' commands.
    pub fn name(self) -> &'static str {
        match self {
            Perception::Oracle => "oracle",
            Perception::Vtcn => "vtcn",
        }
    }

    /// Whether it is learned (its predicates flicker: the arbiter debounces them).
    pub fn is_learned(self) -> bool {
        self != Perception::Oracle
    }
}

impl std::fmt::Display for Perception {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
