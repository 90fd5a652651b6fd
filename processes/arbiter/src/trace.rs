//! `dpdl-arbiter --trace FILE`: one JSON line per decision, for diagnosing an episode.

use anyhow::Result;
use dpdl_codec::Answer;
use dpdl_rt::monotonic_ns;
use dpdl_symbolic::{Arbiter, Decision};
use shm_types::PredicateState;
use std::io::Write;

/// Writes the answer to `p` (a predicate state the arbiter accepted).
pub fn write(w: &mut impl Write, arbiter: &Arbiter, p: &PredicateState, a: Answer) -> Result<()> {
    let probs = &p.probability[..p.count as usize];
    let (d, changed) = (a.decision, a.changed);
    let t = arbiter.task();
    let (chosen, step) = match d {
        Decision::Run { op, step } => {
            (serde_json::Value::String(t.ops[op].to_string()), Some(step))
        }
        Decision::GoalReached => (serde_json::Value::String("goal-reached".into()), None),
        Decision::NoPlan => (serde_json::Value::String("no-plan".into()), None),
    };
    let below = match d {
        Decision::Run { step, .. } => Some(step),
        _ => None,
    };
    let line = serde_json::json!({
        "t_ns": monotonic_ns(),
        "frame_seq": p.header.trace.frame_seq,
        "predicates_seq": p.header.seq,
        "true": probs.iter().enumerate().filter(|(_, v)| **v >= 0.5).map(|(f, _)| t.facts[f].to_string()).collect::<Vec<_>>(),
        "uncertain": probs.iter().enumerate().filter(|(_, v)| **v > 0.0 && **v < 1.0).map(|(f, v)| (t.facts[f].to_string(), *v)).collect::<Vec<_>>(),
        "chosen": chosen,
        "step": step,
        "changed": changed,
        "epoch": arbiter.epoch(),
        "replans": arbiter.replans(),
        "unmet_above": arbiter.unmet_above(below, probs),
        "replan_error": arbiter.last_error(),
    });
    writeln!(w, "{line}")?;
    Ok(())
}
