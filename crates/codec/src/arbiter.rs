//! The arbiter on the wire: a [`PredicateState`] in, the [`OperatorCommand`] that answers
//! it out, and the last command again as the heartbeat. No transport: the arbiter process
//! feeds it what its port received and publishes what it says.

use crate::OperatorTable;
use dpdl_symbolic::{Arbiter, ArbiterStep, Decision, Frame};
use shm_types::{Header, OperatorCommand, PredicateRefusal, PredicateState};

/// [`ArbiterStep`] between the predicate and operator services.
pub struct WireArbiter {
    step: ArbiterStep,
    table: OperatorTable,
    facts: usize,
    last: Option<OperatorCommand>,
}

/// The answer to one predicate state.
#[derive(Debug, Clone, Copy)]
pub struct Answer {
    /// The command in force after this frame, answering it (its trace and sim time).
    pub command: OperatorCommand,
    /// Whether to put it on the wire now.
    pub publish: bool,
    /// The arbiter's own decision on the frame (before pacing), for traces.
    pub decision: Decision,
    /// Whether the choice in force changed with this frame.
    pub changed: bool,
}

impl WireArbiter {
    /// The step over its arbiter's ground task (whose table numbers the wire's facts and
    /// operators).
    pub fn new(step: ArbiterStep) -> Self {
        let task = step.arbiter().task();
        Self {
            table: OperatorTable::new(task),
            facts: task.num_facts(),
            step,
            last: None,
        }
    }

    /// The answer to `p`, or why `p` is refused whole: another table's, or a probability
    /// that is no probability (a learned backend's NaN). Any process may publish
    /// predicates. `beat`: the heartbeat is due.
    pub fn answer(&mut self, p: &PredicateState, beat: bool) -> Result<Answer, PredicateRefusal> {
        let probs = p.checked(self.table.hash(), self.facts)?;
        let out = self.step.step(
            Frame {
                probs,
                sim_time_ns: p.header.sim_time_ns,
                disturbance_id: p.header.trace.disturbance_id,
            },
            beat,
        );
        // The command answers this frame (lockstep matches ticks), held choice or not.
        let header = Header {
            trace: p.header.trace,
            sim_time_ns: p.header.sim_time_ns,
            ..Default::default()
        };
        let command = self.table.encode(out.choice, header);
        self.last = Some(command);
        Ok(Answer {
            command,
            publish: out.publish,
            decision: out.decision,
            changed: out.changed,
        })
    }

    /// The last command, repeated when no predicates came for a heartbeat period.
    pub fn last(&self) -> Option<&OperatorCommand> {
        self.last.as_ref()
    }

    /// The arbiter behind the step (plan, epoch, replans).
    pub fn arbiter(&self) -> &Arbiter {
        self.step.arbiter()
    }

    /// The wire's table: its hash and operators.
    pub fn table(&self) -> &OperatorTable {
        &self.table
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::task;
    use dpdl_symbolic::{Limits, SearchKind, Thresholds};
    use shm_types::OperatorStatus;

    fn arbiter(publish_every: bool) -> WireArbiter {
        let t = task();
        let plan = dpdl_symbolic::plan(&t, &t.init, &t.goal, SearchKind::Astar, Limits::default())
            .unwrap();
        let a = Arbiter::with_plan(
            t,
            &plan.ops,
            Thresholds::default(),
            SearchKind::Astar,
            Limits::default(),
        )
        .unwrap();
        WireArbiter::new(ArbiterStep::new(a, publish_every))
    }

    /// A predicate state of `w`'s table with the facts named true.
    fn frame(w: &WireArbiter, tick: u64, held: &[&str]) -> PredicateState {
        let t = w.arbiter().task();
        let probs: Vec<f32> = (t.facts.iter())
            .map(|f| f32::from(held.contains(&f.to_string().as_str())))
            .collect();
        let mut image = shm_types::ImageHeader::default();
        image.header.trace.sim_tick = tick;
        image.header.sim_time_ns = tick * 1_000_000;
        crate::predicate_state(w.table().hash(), &probs, 0, &image)
    }

    #[test]
    fn each_frame_is_answered_with_its_tick_and_a_change_is_published() {
        let mut w = arbiter(false);
        let a = w.answer(&frame(&w, 10, &["(free)"]), false).unwrap();
        assert!(a.publish && a.changed, "the first choice goes out");
        assert_eq!(a.command.header.trace.sim_tick, 10);
        let d = w.table().decode(&a.command).unwrap();
        assert_eq!(d.op.map(|o| o.to_string()), Some("(grasp can)".into()));
        // The same choice again: not published, unless the heartbeat is due.
        let again = w.answer(&frame(&w, 20, &["(free)"]), false).unwrap();
        assert!(!again.publish && !again.changed);
        assert_eq!(again.command.header.trace.sim_tick, 20);
        assert!(w.answer(&frame(&w, 30, &["(free)"]), true).unwrap().publish);
        let done = w.answer(&frame(&w, 40, &["(held can)"]), false).unwrap();
        assert!(done.publish && done.changed);
        assert_eq!(done.command.status, OperatorStatus::GoalReached as u32);
        assert_eq!(w.last().map(|c| c.header.trace.sim_tick), Some(40));
    }

    #[test]
    fn another_tables_frame_or_a_nan_is_refused_and_changes_nothing() {
        let mut w = arbiter(true);
        let mut other = frame(&w, 1, &["(free)"]);
        other.domain_hash ^= 1;
        assert!(w.answer(&other, false).is_err());
        let mut nan = frame(&w, 2, &["(free)"]);
        nan.probability[0] = f32::NAN;
        assert!(w.answer(&nan, false).is_err());
        assert!(w.last().is_none(), "nothing was answered");
        assert!(w.answer(&frame(&w, 3, &["(free)"]), false).unwrap().publish);
    }
}
