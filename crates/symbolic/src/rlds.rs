//! The RLDS chain: the plan's operators with entry and run conditions obtained by
//! regressing the goal back through the plan (Kase et al., Section III-B).
//!
//! With `C[N+1] = goal`, for i = N..1:
//! - the plan is invalid if `o_i` destroys a literal of `C[i+1]` that it does not also
//!   achieve (deletes a needed fact, or adds a fact that must stay false);
//! - `rest = C[i+1]` minus what `o_i` achieves (its adds as positive literals, its
//!   deletes as negative ones);
//! - `Enter[i] = pre(o_i) ∪ rest`, `Run[i] = run(o_i) ∪ rest`, and `C[i] = Enter[i]`.

use crate::error::SymbolicError;
use crate::ground::{Cond, GroundTask};

/// One operator of the chain. Higher index = higher priority (closer to the goal).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChainStep {
    /// Ground operator index.
    pub op: usize,
    /// What must hold to start it.
    pub enter: Cond,
    /// What must hold to keep running it.
    pub run: Cond,
}

/// A plan regressed into entry and run conditions.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RldsChain {
    /// Steps in plan order: `steps[0]` runs first and has the lowest priority.
    pub steps: Vec<ChainStep>,
    /// The goal.
    pub goal: Cond,
}

impl RldsChain {
    /// Regresses `goal` through `plan` (operator indices in execution order).
    pub fn regress(task: &GroundTask, plan: &[usize], goal: &Cond) -> Result<Self, SymbolicError> {
        let mut c = goal.clone();
        let mut steps = Vec::with_capacity(plan.len());
        for (i, &oi) in plan.iter().enumerate().rev() {
            let op = &task.ops[oi];
            let mut rest = c.clone();
            rest.pos.difference_with(&op.add);
            rest.neg.difference_with(&op.del);
            let clobbered_pos = rest.pos.intersection(&op.del);
            let clobbered_neg = rest.neg.intersection(&op.add);
            if let Some(f) = clobbered_pos.iter().next() {
                return Err(SymbolicError::InvalidPlan(format!(
                    "step {} {op} deletes {}, which a later step or the goal still needs",
                    i + 1,
                    task.facts[f]
                )));
            }
            if let Some(f) = clobbered_neg.iter().next() {
                return Err(SymbolicError::InvalidPlan(format!(
                    "step {} {op} adds {}, which a later step or the goal needs false",
                    i + 1,
                    task.facts[f]
                )));
            }
            let mut enter = op.pre.clone();
            enter.and_with(&rest);
            let mut run = op.run.clone();
            run.and_with(&rest);
            c = enter.clone();
            steps.push(ChainStep { op: oi, enter, run });
        }
        steps.reverse();
        Ok(Self {
            steps,
            goal: goal.clone(),
        })
    }

    /// The chain in readable form: one operator a block, highest priority last.
    pub fn describe(&self, task: &GroundTask) -> String {
        let mut out = String::new();
        for (i, s) in self.steps.iter().enumerate() {
            out.push_str(&format!("{:>3}. {}\n", i + 1, task.ops[s.op]));
            out.push_str(&format!(
                "     enter: {}\n",
                task.cond_names(&s.enter).join(" ")
            ));
            out.push_str(&format!(
                "     run:   {}\n",
                task.cond_names(&s.run).join(" ")
            ));
        }
        out.push_str(&format!(
            "goal: {}\n",
            task.cond_names(&self.goal).join(" ")
        ));
        out
    }
}
