//! Forward state-space search: A* with h_max (optimal plans) and greedy best-first with
//! h_FF (fast plans). Ties are broken deterministically: lower h first, then the order in
//! which states were generated (operators in index order).

use crate::bitset::BitSet;
use crate::error::SymbolicError;
use crate::ground::{Cond, GroundTask};
use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap};
use std::time::{Duration, Instant};

/// Which search to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SearchKind {
    /// A* with the admissible h_max: plans of minimal length.
    Astar,
    /// Greedy best-first with h_FF: fast, not necessarily shortest.
    Gbfs,
}

impl std::str::FromStr for SearchKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "astar" => Ok(SearchKind::Astar),
            "gbfs" => Ok(SearchKind::Gbfs),
            other => Err(format!("unknown search `{other}` (expected astar or gbfs)")),
        }
    }
}

/// When a search gives up.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Most states expanded.
    pub max_expanded: usize,
    /// Longest wall time.
    pub max_time: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_expanded: 1_000_000,
            max_time: Duration::from_secs(30),
        }
    }
}

/// A plan: operator indices in execution order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Plan {
    /// Operators to apply, first to last.
    pub ops: Vec<usize>,
    /// States expanded to find it.
    pub expanded: usize,
}

const INF: u32 = u32::MAX;

/// Relaxed (delete-free, negative conditions ignored) fact costs from `s`: h_max when
/// `additive` is false, h_add when true; with the best supporting operator of each fact.
fn relaxed_costs(task: &GroundTask, s: &BitSet, additive: bool) -> (Vec<u32>, Vec<usize>) {
    let n = task.num_facts();
    let mut cost = vec![INF; n];
    let mut supporter = vec![usize::MAX; n];
    for f in s.iter() {
        cost[f] = 0;
    }
    loop {
        let mut changed = false;
        for (oi, op) in task.ops.iter().enumerate() {
            let mut c: u32 = 0;
            let mut reachable = true;
            for f in op.pre.pos.iter() {
                if cost[f] == INF {
                    reachable = false;
                    break;
                }
                c = if additive {
                    c.saturating_add(cost[f])
                } else {
                    c.max(cost[f])
                };
            }
            if !reachable {
                continue;
            }
            let c = c.saturating_add(1);
            for f in op.add.iter() {
                if c < cost[f] {
                    cost[f] = c;
                    supporter[f] = oi;
                    changed = true;
                }
            }
        }
        if !changed {
            return (cost, supporter);
        }
    }
}

/// h_max of `s` for `goal` (INF if some goal fact is relaxed-unreachable).
pub fn h_max(task: &GroundTask, s: &BitSet, goal: &Cond) -> u32 {
    let (cost, _) = relaxed_costs(task, s, false);
    goal.pos.iter().map(|f| cost[f]).max().unwrap_or(0)
}

/// h_FF of `s`: the size of a relaxed plan extracted from h_add's best supporters.
pub fn h_ff(task: &GroundTask, s: &BitSet, goal: &Cond) -> u32 {
    let (cost, supporter) = relaxed_costs(task, s, true);
    let mut in_plan = vec![false; task.ops.len()];
    let mut todo: Vec<usize> = goal.pos.iter().collect();
    let mut seen = vec![false; task.num_facts()];
    let mut h = 0;
    while let Some(f) = todo.pop() {
        if seen[f] || cost[f] == 0 {
            continue;
        }
        seen[f] = true;
        if cost[f] == INF {
            return INF;
        }
        let op = supporter[f];
        if !in_plan[op] {
            in_plan[op] = true;
            h += 1;
            todo.extend(task.ops[op].pre.pos.iter());
        }
    }
    h
}

/// Goal facts that no sequence of operators can make true from `s` (even ignoring deletes).
pub fn unreachable_goal_facts(task: &GroundTask, s: &BitSet, goal: &Cond) -> Vec<usize> {
    let (cost, _) = relaxed_costs(task, s, false);
    goal.pos.iter().filter(|&f| cost[f] == INF).collect()
}

struct Node {
    state: BitSet,
    parent: usize,
    op: usize,
    g: u32,
}

/// Plans from `init` to `goal`.
pub fn plan(
    task: &GroundTask,
    init: &BitSet,
    goal: &Cond,
    kind: SearchKind,
    limits: Limits,
) -> Result<Plan, SymbolicError> {
    let unreachable = unreachable_goal_facts(task, init, goal);
    if !unreachable.is_empty() {
        let names: Vec<String> = unreachable
            .iter()
            .map(|&f| task.facts[f].to_string())
            .collect();
        return Err(SymbolicError::NoPlan(format!(
            "no operator sequence can make {} true from this state",
            names.join(" ")
        )));
    }
    let start = Instant::now();
    let h = |s: &BitSet| match kind {
        SearchKind::Astar => h_max(task, s, goal),
        SearchKind::Gbfs => h_ff(task, s, goal),
    };
    let key = |g: u32, h: u32| match kind {
        SearchKind::Astar => (g.saturating_add(h), h),
        SearchKind::Gbfs => (h, g),
    };
    let mut nodes = vec![Node {
        state: init.clone(),
        parent: usize::MAX,
        op: usize::MAX,
        g: 0,
    }];
    let mut best_g: HashMap<BitSet, u32> = HashMap::from([(init.clone(), 0)]);
    let mut open = BinaryHeap::new();
    let h0 = h(init);
    open.push(Reverse((key(0, h0), 0usize)));
    let mut expanded = 0;
    while let Some(Reverse((_, id))) = open.pop() {
        let (state, g) = (nodes[id].state.clone(), nodes[id].g);
        if best_g.get(&state).is_some_and(|&b| b < g) {
            continue; // a cheaper path to this state was found after this entry was queued
        }
        if goal.holds(&state) {
            let mut ops = Vec::new();
            let mut at = id;
            while nodes[at].parent != usize::MAX {
                ops.push(nodes[at].op);
                at = nodes[at].parent;
            }
            ops.reverse();
            return Ok(Plan { ops, expanded });
        }
        expanded += 1;
        if expanded > limits.max_expanded {
            return Err(SymbolicError::Limit {
                expanded,
                limit: format!("at most {} states", limits.max_expanded),
            });
        }
        if expanded % 256 == 0 && start.elapsed() > limits.max_time {
            return Err(SymbolicError::Limit {
                expanded,
                limit: format!("at most {:?}", limits.max_time),
            });
        }
        for (oi, op) in task.ops.iter().enumerate() {
            if !op.applicable(&state) {
                continue;
            }
            let next = op.apply(&state);
            let ng = g + 1;
            if best_g.get(&next).is_some_and(|&b| b <= ng) {
                continue;
            }
            let hn = h(&next);
            if hn == INF {
                continue;
            }
            best_g.insert(next.clone(), ng);
            nodes.push(Node {
                state: next,
                parent: id,
                op: oi,
                g: ng,
            });
            open.push(Reverse((key(ng, hn), nodes.len() - 1)));
        }
    }
    Err(SymbolicError::NoPlan(format!(
        "the goal is unreachable from this state ({expanded} states explored; every goal fact is reachable on its own, but not all together)"
    )))
}
