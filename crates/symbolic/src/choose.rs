//! Operator choice (Kase et al., Algorithm 1), with the current operator as explicit state
//! and hysteresis on predicate probabilities.
//!
//! At every logical state: the goal holds -> done. Otherwise scan the chain from the
//! highest priority down and take the first operator that may run: the current one if its
//! *run* conditions hold, any other if its *entry* conditions hold. Entering asks for
//! `p >= enter` (and `p <= 1 - enter` for a negative literal); staying asks only
//! `p >= stay`, so a flickering predicate does not make the arm switch back and forth.
//! Nothing may run -> replan from the current state (counted) and scan the new chain.

use crate::bitset::BitSet;
use crate::error::SymbolicError;
use crate::ground::{Cond, GroundTask};
use crate::rlds::RldsChain;
use crate::search::{Limits, SearchKind, plan};

/// Probability thresholds of the hysteresis.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Thresholds {
    /// A literal holds for entering an operator (or reaching the goal) at `p >= enter`.
    pub enter: f32,
    /// A literal holds for staying in the current operator at `p >= stay`.
    pub stay: f32,
}

impl Default for Thresholds {
    fn default() -> Self {
        Self {
            enter: 0.7,
            stay: 0.5,
        }
    }
}

/// Whether `c` holds for predicate probabilities `p` at threshold `th`.
pub fn cond_holds(c: &Cond, p: &[f32], th: f32) -> bool {
    c.pos.iter().all(|f| p.get(f).is_some_and(|&v| v >= th))
        && c.neg
            .iter()
            .all(|f| p.get(f).is_some_and(|&v| v <= 1.0 - th))
}

/// The first literal of `c` that does not hold, if any.
pub fn first_unmet(c: &Cond, p: &[f32], th: f32) -> Option<(usize, bool)> {
    c.literals().find(|&(f, pos)| {
        let v = p.get(f).copied().unwrap_or(0.0);
        if pos { v < th } else { v > 1.0 - th }
    })
}

/// What the arbiter decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// The goal holds.
    GoalReached,
    /// Run this ground operator (chain step `step`).
    Run {
        /// Ground operator index.
        op: usize,
        /// Its position in the current chain.
        step: usize,
    },
    /// Nothing may run and replanning found no plan (or predicates are too uncertain to
    /// enter anything); the caller holds the arm.
    NoPlan,
}

/// The arbiter's state: the task, the chain of the current plan, the current operator.
#[derive(Debug, Clone)]
pub struct Arbiter {
    task: GroundTask,
    thresholds: Thresholds,
    search: SearchKind,
    limits: Limits,
    chain: Option<RldsChain>,
    /// Chain step currently running (explicit state: never lost inside the scan).
    current: Option<usize>,
    epoch: u64,
    replans: u64,
    /// State the last replan started from, so an unchanged state is not replanned again.
    last_replan_state: Option<BitSet>,
    last_error: Option<String>,
}

impl Arbiter {
    /// An arbiter for `task` (its goal); it plans on the first state it sees.
    pub fn new(
        task: GroundTask,
        thresholds: Thresholds,
        search: SearchKind,
        limits: Limits,
    ) -> Self {
        Self {
            task,
            thresholds,
            search,
            limits,
            chain: None,
            current: None,
            epoch: 0,
            replans: 0,
            last_replan_state: None,
            last_error: None,
        }
    }

    /// An arbiter that starts from a plan made in advance (e.g. from the task's start).
    pub fn with_plan(
        task: GroundTask,
        plan_ops: &[usize],
        thresholds: Thresholds,
        search: SearchKind,
        limits: Limits,
    ) -> Result<Self, SymbolicError> {
        let chain = RldsChain::regress(&task, plan_ops, &task.goal)?;
        let mut a = Self::new(task, thresholds, search, limits);
        a.chain = Some(chain);
        a.epoch = 1;
        Ok(a)
    }

    /// Decides on predicate probabilities `p` (index = ground fact).
    pub fn decide(&mut self, p: &[f32]) -> Decision {
        let th = self.thresholds;
        if cond_holds(&self.task.goal, p, th.enter) {
            self.current = None;
            return Decision::GoalReached;
        }
        if let Some(d) = self.scan(p) {
            return d;
        }
        // Nothing may run: replan from the state as it looks now (p >= 0.5 is true).
        let mut state = self.task.empty_state();
        for f in 0..self.task.num_facts() {
            if p.get(f).is_some_and(|&v| v >= 0.5) {
                state.insert(f);
            }
        }
        if self.last_replan_state.as_ref() == Some(&state) {
            return Decision::NoPlan;
        }
        self.last_replan_state = Some(state.clone());
        self.replans += 1;
        self.current = None;
        match plan(
            &self.task,
            &state,
            &self.task.goal,
            self.search,
            self.limits,
        )
        .and_then(|pl| RldsChain::regress(&self.task, &pl.ops, &self.task.goal))
        {
            Ok(chain) => {
                self.chain = Some(chain);
                self.epoch += 1;
                self.last_error = None;
                self.scan(p).unwrap_or(Decision::NoPlan)
            }
            Err(e) => {
                self.chain = None;
                self.last_error = Some(e.to_string());
                Decision::NoPlan
            }
        }
    }

    fn scan(&mut self, p: &[f32]) -> Option<Decision> {
        let chain = self.chain.as_ref()?;
        let th = self.thresholds;
        for (i, s) in chain.steps.iter().enumerate().rev() {
            let ok = if self.current == Some(i) {
                cond_holds(&s.run, p, th.stay)
            } else {
                cond_holds(&s.enter, p, th.enter)
            };
            if ok {
                self.current = Some(i);
                return Some(Decision::Run { op: s.op, step: i });
            }
        }
        self.current = None;
        None
    }

    /// For each chain step above `below` (highest first): its operator and the first literal
    /// that kept it from being chosen, as text. For decision traces.
    pub fn unmet_above(&self, below: Option<usize>, p: &[f32]) -> Vec<(String, String)> {
        let Some(chain) = &self.chain else {
            return Vec::new();
        };
        let start = below.map_or(0, |b| b + 1);
        let th = self.thresholds;
        chain.steps[start.min(chain.steps.len())..]
            .iter()
            .enumerate()
            .rev()
            .map(|(k, s)| {
                let i = start + k;
                let (c, t) = if self.current == Some(i) {
                    (&s.run, th.stay)
                } else {
                    (&s.enter, th.enter)
                };
                let why = first_unmet(c, p, t)
                    .map_or("-".to_string(), |(f, pos)| self.task.literal_name(f, pos));
                (self.task.ops[s.op].to_string(), why)
            })
            .collect()
    }

    /// The grounded task.
    pub fn task(&self) -> &GroundTask {
        &self.task
    }

    /// The current chain, if a plan exists.
    pub fn chain(&self) -> Option<&RldsChain> {
        self.chain.as_ref()
    }

    /// Grows by one at every successful (re)plan.
    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// Replans so far.
    pub fn replans(&self) -> u64 {
        self.replans
    }

    /// Why the last replan failed, if it did.
    pub fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }
}

/// Probabilities of a crisp state: 1 for true facts, 0 for false ones.
pub fn crisp(task: &GroundTask, s: &BitSet) -> Vec<f32> {
    (0..task.num_facts())
        .map(|f| if s.contains(f) { 1.0 } else { 0.0 })
        .collect()
}
