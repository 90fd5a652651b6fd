//! The perception backends the shipped processes offer, as the supervisor's flags, the
//! roles' `{perception}` placeholder and the JSON outcomes name them (motion policies are
//! `dpdl_motion::PolicyKind`).

use dpdl_motion::PolicyKind;
use serde::Serialize;

/// A perception backend (`dpdl-perception --backend`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Perception {
    /// The paper's Oracle: predicates from the sim's privileged truth.
    Oracle,
    /// The high-level V-TCN: predicates from pixels and joints (`models/vtcn-perception`).
    Vtcn,
    /// The Pose estimation baseline: a network's poses through the ground-truth predicate
    /// code (`models/pose`).
    Pose,
    /// No perception (and no arbiter): the single V-TCN's runs (`--motion single`).
    None,
}

impl Perception {
    /// The name on the command line and in the roles' commands.
    pub fn name(self) -> &'static str {
        match self {
            Perception::Oracle => "oracle",
            Perception::Vtcn => "vtcn",
            Perception::Pose => "pose",
            Perception::None => "none",
        }
    }

    /// Whether it is learned (its predicates flicker: the arbiter debounces them).
    pub fn is_learned(self) -> bool {
        matches!(self, Perception::Vtcn | Perception::Pose)
    }
}

/// Refuses a perception backend and a motion policy that cannot run together: a policy
/// that follows the arbiter's operators needs a perception for the arbiter to plan on,
/// and one that takes none (the single V-TCN) runs with neither.
pub fn check_system(perception: Perception, motion: PolicyKind) -> Result<(), String> {
    match (perception == Perception::None, motion.takes_operators()) {
        (true, true) => Err(format!(
            "--perception none: motion policy {motion} follows the arbiter, which plans on perception's predicates"
        )),
        (false, false) => Err(format!(
            "motion policy {motion} takes no operator, so no arbiter or perception runs with it: use --perception none"
        )),
        _ => Ok(()),
    }
}

impl std::fmt::Display for Perception {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
