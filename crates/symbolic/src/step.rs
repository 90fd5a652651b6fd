//! The arbiter process's step, without any transport: one predicate frame in, the choice
//! to publish (if any) out.
//!
//! [`ArbiterStep::step`] runs [`Arbiter::decide`], passes the choice through the pacers
//! (the run-time debounce [`Confirm`], then the demonstration pacing [`Dwell`]) and says
//! whether the result goes on the wire: when it changed, when every decision is wanted
//! (lockstep answers each frame), when the frame carries a new disturbance (announced at
//! once even if the choice stays), and on the heartbeat.

use crate::{Arbiter, Confirm, Decision, Dwell, Pace};

/// What the arbiter publishes: what it chose, and the plan epoch it chose it in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Choice {
    /// The choice.
    pub kind: ChoiceKind,
    /// Plans made so far (a replan with the same operator is a new choice).
    pub epoch: u64,
}

/// The kinds of choice, as the wire's `OperatorStatus` has them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChoiceKind {
    /// Nothing chosen yet (what demonstration pacing starts from).
    Idle,
    /// Run this ground operator.
    Run(usize),
    /// The goal holds.
    GoalReached,
    /// Nothing may run and no plan was found: hold the arm.
    NoPlan,
}

impl Choice {
    /// The choice a [`Decision`] made in `epoch` stands for.
    pub fn of(decision: Decision, epoch: u64) -> Self {
        let kind = match decision {
            Decision::GoalReached => ChoiceKind::GoalReached,
            Decision::Run { op, .. } => ChoiceKind::Run(op),
            Decision::NoPlan => ChoiceKind::NoPlan,
        };
        Self { kind, epoch }
    }
}

/// One frame of predicates, as the step needs it.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// One probability per ground fact, already checked to lie in [0, 1].
    pub probs: &'a [f32],
    /// The frame's sim time, ns: the pacers' clock.
    pub sim_time_ns: u64,
    /// The newest disturbance the frame has seen (its trace's id).
    pub disturbance_id: u64,
}

/// What a step gives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Step {
    /// The arbiter's own decision on this frame (before pacing).
    pub decision: Decision,
    /// The choice in force after pacing.
    pub choice: Choice,
    /// Whether that differs from the previous frame's.
    pub changed: bool,
    /// Whether to put it on the wire now.
    pub publish: bool,
}

/// The arbiter, its pacers and its publish policy.
pub struct ArbiterStep {
    arbiter: Arbiter,
    pacers: Vec<Box<dyn Pace<Choice, ()> + Send>>,
    publish_every: bool,
    last: Option<(Choice, u64)>,
}

impl ArbiterStep {
    /// A step publishing changes (and every decision with `publish_every`: lockstep, or
    /// a rate-aware reader downstream).
    pub fn new(arbiter: Arbiter, publish_every: bool) -> Self {
        Self {
            arbiter,
            pacers: Vec::new(),
            publish_every,
            last: None,
        }
    }

    /// Adds the run-time debounce: a change of choice passes once it has been made on
    /// every frame for `confirm_s` of sim time. The goal's being reached passes at once:
    /// with the object shut in the drawer a learned perception may read it only now and
    /// then, and its frames would never add up to the debounce (the arm then stays in its
    /// last operator); the supervisor only counts it where the world agrees. Leaving the
    /// goal is confirmed as any change. A `confirm_s` of 0 adds nothing.
    pub fn with_debounce(mut self, confirm_s: f64) -> Self {
        if confirm_s > 0.0 {
            self.pacers
                .push(Box::new(Confirm::new(confirm_s).passing_at_once(
                    |c: &Choice| c.kind == ChoiceKind::GoalReached,
                )));
        }
        self
    }

    /// Adds demonstration pacing (after the debounce): each change held a seeded random
    /// 0..`max_s` of sim time, starting from "nothing chosen", so that the first operator
    /// waits too and recordings show the arm at rest in its start pose.
    pub fn with_pacing(mut self, max_s: f64, seed: u64) -> Self {
        let idle = Choice {
            kind: ChoiceKind::Idle,
            epoch: self.arbiter.epoch(),
        };
        self.pacers
            .push(Box::new(Dwell::starting_with(max_s, seed, idle, ())));
        self
    }

    /// Decides on one frame; `heartbeat`: the publish period has passed.
    pub fn step(&mut self, frame: Frame<'_>, heartbeat: bool) -> Step {
        let decision = self.arbiter.decide(frame.probs);
        let mut choice = Choice::of(decision, self.arbiter.epoch());
        for pacer in &mut self.pacers {
            choice = pacer.pace(choice, (), frame.sim_time_ns).0;
        }
        let changed = self.last.map(|(c, _)| c) != Some(choice);
        let new_disturbance = self.last.is_none_or(|(_, d)| d != frame.disturbance_id);
        self.last = Some((choice, frame.disturbance_id));
        Step {
            decision,
            choice,
            changed,
            publish: changed || self.publish_every || new_disturbance || heartbeat,
        }
    }

    /// The arbiter (its task, epoch, replans, for traces and logs).
    pub fn arbiter(&self) -> &Arbiter {
        &self.arbiter
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Domain, GroundTask, Limits, Problem, SearchKind, Thresholds, plan};

    const MS: u64 = 1_000_000;

    /// A two-step domain: `a` makes `p`, then `b` makes the goal `q`.
    fn arbiter() -> Arbiter {
        let d = Domain::parse(
            "(define (domain t) (:requirements :strips) (:predicates (p) (q))
               (:action a :parameters () :precondition (and) :effect (p))
               (:action b :parameters () :precondition (p) :effect (q)))",
            "t.pddl",
        )
        .unwrap();
        let pr = Problem::parse(
            "(define (problem x) (:domain t) (:init) (:goal (q)))",
            "x.pddl",
            &d,
        )
        .unwrap();
        let task = GroundTask::new(&d, &pr).unwrap();
        let pl = plan(
            &task,
            &task.init,
            &task.goal,
            SearchKind::Astar,
            Limits::default(),
        )
        .unwrap();
        Arbiter::with_plan(
            task,
            &pl.ops,
            Thresholds {
                enter: 0.7,
                stay: 0.5,
            },
            SearchKind::Astar,
            Limits::default(),
        )
        .unwrap()
    }

    fn frame(probs: &[f32], t_ms: u64) -> Frame<'_> {
        Frame {
            probs,
            sim_time_ns: t_ms * MS,
            disturbance_id: 0,
        }
    }

    fn run_op(s: &ArbiterStep, name: &str) -> ChoiceKind {
        let i = s.arbiter().task().ops.iter().position(|o| o.name == name);
        ChoiceKind::Run(i.unwrap())
    }

    #[test]
    fn changes_are_published_and_repeats_only_on_the_heartbeat() {
        let mut s = ArbiterStep::new(arbiter(), false);
        let first = s.step(frame(&[0.0, 0.0], 0), false);
        assert_eq!(first.choice.kind, run_op(&s, "a"));
        assert!(first.changed && first.publish);
        let same = s.step(frame(&[0.0, 0.0], 33), false);
        assert!(!same.changed && !same.publish);
        assert!(s.step(frame(&[0.0, 0.0], 66), true).publish, "heartbeat");
        let next = s.step(frame(&[1.0, 0.0], 100), false);
        assert_eq!(next.choice.kind, run_op(&s, "b"));
        assert!(next.publish);
        let goal = s.step(frame(&[1.0, 1.0], 133), false);
        assert_eq!(goal.choice.kind, ChoiceKind::GoalReached);
    }

    #[test]
    fn every_decision_is_published_in_lockstep_and_a_new_disturbance_at_once() {
        let mut s = ArbiterStep::new(arbiter(), true);
        s.step(frame(&[0.0, 0.0], 0), false);
        assert!(s.step(frame(&[0.0, 0.0], 33), false).publish);
        let mut q = ArbiterStep::new(arbiter(), false);
        q.step(frame(&[0.0, 0.0], 0), false);
        let mut f = frame(&[0.0, 0.0], 33);
        f.disturbance_id = 4;
        let d = q.step(f, false);
        assert!(!d.changed && d.publish);
    }

    #[test]
    fn the_debounce_holds_an_operator_change_but_not_the_goal() {
        let mut s = ArbiterStep::new(arbiter(), false).with_debounce(0.3);
        let a = run_op(&s, "a");
        assert_eq!(s.step(frame(&[0.0, 0.0], 0), false).choice.kind, a);
        // `b` may enter at 100 ms; it passes once chosen for 0.3 s.
        assert_eq!(s.step(frame(&[1.0, 0.0], 100), false).choice.kind, a);
        let held = s.step(frame(&[1.0, 0.0], 399), false);
        assert_eq!(held.choice.kind, a);
        assert!(
            matches!(held.decision, Decision::Run { op, .. } if ChoiceKind::Run(op) == run_op(&s, "b")),
            "the arbiter itself has chosen b: {:?}",
            held.decision
        );
        assert_eq!(
            s.step(frame(&[1.0, 0.0], 400), false).choice.kind,
            run_op(&s, "b")
        );
        // The goal seen on one frame passes at once; leaving it waits.
        let goal = s.step(frame(&[1.0, 1.0], 433), false);
        assert_eq!(goal.choice.kind, ChoiceKind::GoalReached);
        let back = s.step(frame(&[1.0, 0.0], 466), false);
        assert_eq!(back.choice.kind, ChoiceKind::GoalReached);
    }

    #[test]
    fn pacing_starts_from_nothing_chosen() {
        let mut s = ArbiterStep::new(arbiter(), false).with_pacing(1.0, 3);
        let first = s.step(frame(&[0.0, 0.0], 0), false);
        assert_eq!(first.choice.kind, ChoiceKind::Idle);
        assert!(matches!(first.decision, Decision::Run { .. }));
        let mut t = 0;
        while s.step(frame(&[0.0, 0.0], t), false).choice.kind == ChoiceKind::Idle {
            t += 10;
            assert!(t <= 1010, "the dwell is at most 1 s");
        }
    }
}
