//! Grounding: a domain and its objects become numbered facts and operators over bitsets.
//!
//! Fact order is the order of `PredicateState` bits on the wire: predicates in declaration
//! order, and for each, every type-correct argument tuple with objects in declaration order
//! (domain constants first, then the problem's objects; the first argument varies slowest).
//! Operators are numbered the same way. Operators whose precondition needs a static fact
//! (one no action adds or deletes) that the start state contradicts are dropped.

use crate::bitset::BitSet;
use crate::error::SymbolicError;
use crate::pddl::{Atom, Domain, Literal, Problem, Typed};
use std::collections::HashMap;
use std::fmt;

/// A conjunction of fact literals: `pos` must hold, `neg` must not.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Default)]
pub struct Cond {
    /// Facts that must be true.
    pub pos: BitSet,
    /// Facts that must be false.
    pub neg: BitSet,
}

impl Cond {
    /// An empty (always true) condition for `facts` facts.
    pub fn empty(facts: usize) -> Self {
        Self {
            pos: BitSet::new(facts),
            neg: BitSet::new(facts),
        }
    }

    /// Whether it holds in the state `s`.
    pub fn holds(&self, s: &BitSet) -> bool {
        self.pos.is_subset(s) && !self.neg.intersects(s)
    }

    /// `self ∧= other`.
    pub fn and_with(&mut self, other: &Cond) {
        self.pos.union_with(&other.pos);
        self.neg.union_with(&other.neg);
    }

    /// Literals: `(fact, positive)`, positives first.
    pub fn literals(&self) -> impl Iterator<Item = (usize, bool)> + '_ {
        self.pos
            .iter()
            .map(|f| (f, true))
            .chain(self.neg.iter().map(|f| (f, false)))
    }
}

/// One ground operator.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GroundOp {
    /// Action name.
    pub name: String,
    /// Object arguments.
    pub args: Vec<String>,
    /// Precondition.
    pub pre: Cond,
    /// Run condition (the precondition if the action has none).
    pub run: Cond,
    /// Add effects.
    pub add: BitSet,
    /// Delete effects (applied before adds: `(s \ del) ∪ add`).
    pub del: BitSet,
}

impl GroundOp {
    /// Whether it can be applied in `s`.
    pub fn applicable(&self, s: &BitSet) -> bool {
        self.pre.holds(s)
    }

    /// The successor state `(s \ del) ∪ add`.
    pub fn apply(&self, s: &BitSet) -> BitSet {
        let mut n = s.clone();
        n.difference_with(&self.del);
        n.union_with(&self.add);
        n
    }
}

impl fmt::Display for GroundOp {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "({}", self.name)?;
        for a in &self.args {
            write!(f, " {a}")?;
        }
        write!(f, ")")
    }
}

/// A grounded planning task.
#[derive(Debug, Clone)]
pub struct GroundTask {
    /// Ground facts, as `(predicate arg...)` atoms, in wire order.
    pub facts: Vec<Atom>,
    /// Ground operators, in index order.
    pub ops: Vec<GroundOp>,
    /// The start state.
    pub init: BitSet,
    /// The goal.
    pub goal: Cond,
    /// Objects (constants first), in grounding order.
    pub objects: Vec<Typed>,
    index: HashMap<(String, Vec<String>), usize>,
}

impl GroundTask {
    /// The goal as one bit per fact (wire order): set for each fact the goal needs true
    /// (the single V-TCN's goal input; its negative literals, none in the kitchen's
    /// tasks, are not in it).
    pub fn goal_bits(&self) -> Vec<bool> {
        (0..self.facts.len())
            .map(|f| self.goal.pos.contains(f))
            .collect()
    }

    /// Grounds `problem` in `domain`.
    pub fn new(domain: &Domain, problem: &Problem) -> Result<Self, SymbolicError> {
        let objects: Vec<Typed> = domain
            .constants
            .iter()
            .chain(&problem.objects)
            .cloned()
            .collect();
        let of_type = |ty: &str| -> Vec<&str> {
            objects
                .iter()
                .filter(|o| domain.is_subtype(&o.ty, ty))
                .map(|o| o.name.as_str())
                .collect()
        };
        let mut facts = Vec::new();
        let mut index = HashMap::new();
        for p in &domain.predicates {
            let domains: Vec<Vec<&str>> = p.params.iter().map(|t| of_type(&t.ty)).collect();
            for args in cartesian(&domains) {
                index.insert((p.name.clone(), args.clone()), facts.len());
                facts.push(Atom {
                    predicate: p.name.clone(),
                    args,
                    pos: Default::default(),
                });
            }
        }
        let n = facts.len();
        let fact = |a: &Atom, bind: &HashMap<&str, &str>| -> Option<usize> {
            let args: Vec<String> = a
                .args
                .iter()
                .map(|x| bind.get(x.as_str()).map_or(x.clone(), |v| v.to_string()))
                .collect();
            index.get(&(a.predicate.clone(), args)).copied()
        };
        let mut init = BitSet::new(n);
        for a in &problem.init {
            init.insert(fact(a, &HashMap::new()).ok_or_else(|| unknown(a, &problem.file))?);
        }
        let mut goal = Cond::empty(n);
        for l in &problem.goal {
            let f =
                fact(&l.atom, &HashMap::new()).ok_or_else(|| unknown(&l.atom, &problem.file))?;
            if l.positive {
                goal.pos.insert(f)
            } else {
                goal.neg.insert(f)
            }
        }
        // A predicate is static if no action changes it.
        let changed: Vec<&str> = domain
            .actions
            .iter()
            .flat_map(|a| a.add.iter().chain(&a.delete).map(|x| x.predicate.as_str()))
            .collect();
        let is_static = |pred: &str| !changed.contains(&pred);

        let mut ops = Vec::new();
        for a in &domain.actions {
            let domains: Vec<Vec<&str>> = a.params.iter().map(|t| of_type(&t.ty)).collect();
            'tuples: for args in cartesian(&domains) {
                let bind: HashMap<&str, &str> = a
                    .params
                    .iter()
                    .map(|p| p.name.as_str())
                    .zip(args.iter().map(|s| s.as_str()))
                    .collect();
                let cond = |lits: &[Literal]| -> Option<Cond> {
                    let mut c = Cond::empty(n);
                    for l in lits {
                        let f = fact(&l.atom, &bind)?;
                        if l.positive {
                            c.pos.insert(f)
                        } else {
                            c.neg.insert(f)
                        }
                    }
                    Some(c)
                };
                // Type-correct bindings always name facts; None would be a grounding bug.
                let Some(pre) = cond(&a.precondition) else {
                    continue;
                };
                for l in &a.precondition {
                    if is_static(&l.atom.predicate)
                        && let Some(f) = fact(&l.atom, &bind)
                        && init.contains(f) != l.positive
                    {
                        continue 'tuples;
                    }
                }
                let run = match &a.run_condition {
                    Some(r) => match cond(r) {
                        Some(c) => c,
                        None => continue,
                    },
                    None => pre.clone(),
                };
                let mut add = BitSet::new(n);
                let mut del = BitSet::new(n);
                for x in &a.add {
                    if let Some(f) = fact(x, &bind) {
                        add.insert(f);
                    }
                }
                for x in &a.delete {
                    if let Some(f) = fact(x, &bind) {
                        del.insert(f);
                    }
                }
                ops.push(GroundOp {
                    name: a.name.clone(),
                    args,
                    pre,
                    run,
                    add,
                    del,
                });
            }
        }
        Ok(Self {
            facts,
            ops,
            init,
            goal,
            objects,
            index,
        })
    }

    /// Index of a ground fact, e.g. `fact("obj-in-drawer", &["sugar_box"])`.
    pub fn fact(&self, predicate: &str, args: &[&str]) -> Option<usize> {
        self.index
            .get(&(
                predicate.to_string(),
                args.iter().map(|s| s.to_string()).collect(),
            ))
            .copied()
    }

    /// Index of a ground operator by name and arguments.
    pub fn op(&self, name: &str, args: &[&str]) -> Option<usize> {
        self.ops.iter().position(|o| {
            o.name == name && o.args.iter().map(|s| s.as_str()).eq(args.iter().copied())
        })
    }

    /// Number of facts.
    pub fn num_facts(&self) -> usize {
        self.facts.len()
    }

    /// An empty state of this task's width.
    pub fn empty_state(&self) -> BitSet {
        BitSet::new(self.facts.len())
    }

    /// A literal in readable form: `(drawer-open)` or `(not (drawer-open))`.
    pub fn literal_name(&self, fact: usize, positive: bool) -> String {
        if positive {
            self.facts[fact].to_string()
        } else {
            format!("(not {})", self.facts[fact])
        }
    }

    /// A condition in readable form.
    pub fn cond_names(&self, c: &Cond) -> Vec<String> {
        c.literals().map(|(f, p)| self.literal_name(f, p)).collect()
    }

    /// A stable hash of the fact and operator tables (FNV-1a): two processes agree on the
    /// meaning of fact and operator indices iff their hashes agree.
    pub fn table_hash(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |s: &str| {
            for b in s.bytes().chain(std::iter::once(0)) {
                h ^= b as u64;
                h = h.wrapping_mul(0x0100_0000_01b3);
            }
        };
        for f in &self.facts {
            eat(&f.to_string());
        }
        eat("--");
        for o in &self.ops {
            eat(&o.to_string());
        }
        h
    }

    /// The fact table as text, one `index  (fact)` a line: the wire order of predicates.
    pub fn fact_table(&self) -> String {
        self.facts
            .iter()
            .enumerate()
            .map(|(i, f)| format!("{i:>4}  {f}\n"))
            .collect()
    }
}

fn unknown(a: &Atom, file: &str) -> SymbolicError {
    SymbolicError::Parse(crate::error::ParseError::new(
        file,
        a.pos,
        format!("`{a}` is not a ground fact of this task"),
    ))
}

/// Every tuple of the cartesian product, first position slowest.
fn cartesian(domains: &[Vec<&str>]) -> Vec<Vec<String>> {
    let mut out: Vec<Vec<String>> = vec![Vec::new()];
    for d in domains {
        out = out
            .into_iter()
            .flat_map(|prefix| {
                d.iter().map(move |v| {
                    let mut t = prefix.clone();
                    t.push(v.to_string());
                    t
                })
            })
            .collect();
    }
    out
}
