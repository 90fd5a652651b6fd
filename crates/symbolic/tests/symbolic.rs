//! The symbolic layer against the kitchen domain, its tasks and classic STRIPS domains.

use dpdl_symbolic::{
    Arbiter, BitSet, Decision, Domain, GroundTask, Limits, Problem, RldsChain, SearchKind, Task,
    Thresholds, crisp, plan,
};
use dpdl_test_support::root;
use proptest::prelude::*;
use std::collections::{HashSet, VecDeque};
use std::path::PathBuf;

fn kitchen() -> Domain {
    Domain::load(root().join("config/domain/kitchen.pddl")).unwrap()
}

const TASKS: [&str; 6] = [
    "open-drawer",
    "pick-spam",
    "pick-sugar",
    "put-away-spam",
    "put-away-sugar",
    "put-away-both",
];

fn task(name: &str) -> GroundTask {
    let d = kitchen();
    let t = Task::load(root().join(format!("config/tasks/{name}.toml")), &d).unwrap();
    GroundTask::new(&d, &t.problem).unwrap()
}

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

fn classic(domain: &str, problem: &str) -> GroundTask {
    let d = Domain::load(data(domain)).unwrap();
    let p = Problem::load(data(problem), &d).unwrap();
    GroundTask::new(&d, &p).unwrap()
}

/// Shortest plan length by breadth-first search (the reference for optimality).
fn bfs_len(t: &GroundTask) -> usize {
    let mut seen = HashSet::from([t.init.clone()]);
    let mut q = VecDeque::from([(t.init.clone(), 0)]);
    while let Some((s, d)) = q.pop_front() {
        if t.goal.holds(&s) {
            return d;
        }
        for op in &t.ops {
            if op.applicable(&s) {
                let n = op.apply(&s);
                if seen.insert(n.clone()) {
                    q.push_back((n, d + 1));
                }
            }
        }
    }
    panic!("unsolvable");
}

/// Applies a plan in the symbolic simulator; returns whether it reaches the goal.
fn valid(t: &GroundTask, ops: &[usize]) -> bool {
    let mut s = t.init.clone();
    for &o in ops {
        if !t.ops[o].applicable(&s) {
            return false;
        }
        s = t.ops[o].apply(&s);
    }
    t.goal.holds(&s)
}

#[test]
fn the_kitchen_domain_grounds_to_the_papers_vocabulary() {
    let t = task("put-away-both");
    assert_eq!(t.num_facts(), 37, "{}", t.fact_table());
    assert!(t.num_facts() <= shm_max_predicates());
    // The papers 21, plus picking from the drawer and setting an object back down, so that
    // every state the operators can reach keeps a way to every goal (see the proptest).
    assert_eq!(t.ops.len(), 26);
    let names: HashSet<&str> = t.ops.iter().map(|o| o.name.as_str()).collect();
    for n in [
        "open-gripper",
        "approach-drawer",
        "cage-handle",
        "grasp-handle",
        "pull-drawer",
        "release-handle",
        "back-off",
        "approach-obj",
        "cage-obj",
        "grasp-obj",
        "lift-obj",
        "move-obj-over-drawer",
        "lower-obj-into-drawer",
        "release-obj",
        "push-drawer",
        "approach-obj-in-drawer",
        "place-obj-on-counter",
    ] {
        assert!(names.contains(n), "operator family {n}");
    }
    // The wire order starts with the first declared predicates.
    assert_eq!(t.facts[0].to_string(), "(gripper-open)");
    assert_eq!(t.fact("arm-around", &["drawer_handle"]), Some(12));
    // The table hash is stable for a given domain and changes with the tables.
    assert_eq!(t.table_hash(), task("open-drawer").table_hash());
}

fn shm_max_predicates() -> usize {
    128
}

#[test]
fn every_task_plans_and_a_star_is_optimal() {
    for name in TASKS {
        let t = task(name);
        let a = plan(&t, &t.init, &t.goal, SearchKind::Astar, Limits::default()).unwrap();
        let g = plan(&t, &t.init, &t.goal, SearchKind::Gbfs, Limits::default()).unwrap();
        assert!(valid(&t, &a.ops), "{name}: A* plan is valid");
        assert!(valid(&t, &g.ops), "{name}: GBFS plan is valid");
        assert_eq!(a.ops.len(), bfs_len(&t), "{name}: A* is optimal");
        assert!(g.ops.len() >= a.ops.len());
        RldsChain::regress(&t, &a.ops, &t.goal).unwrap();
    }
    let t = task("put-away-sugar");
    let a = plan(&t, &t.init, &t.goal, SearchKind::Astar, Limits::default()).unwrap();
    let names: Vec<String> = a.ops.iter().map(|&o| t.ops[o].to_string()).collect();
    assert_eq!(
        names,
        [
            "(approach-drawer)",
            "(cage-handle)",
            "(grasp-handle)",
            "(pull-drawer)",
            "(release-handle)",
            "(approach-obj sugar_box)",
            "(cage-obj sugar_box)",
            "(grasp-obj sugar_box)",
            "(lift-obj sugar_box)",
            "(move-obj-over-drawer sugar_box)",
            "(lower-obj-into-drawer sugar_box)",
            "(release-obj sugar_box)",
            "(approach-drawer)",
            "(push-drawer)",
        ]
    );
}

#[test]
fn plans_are_deterministic() {
    let t = task("put-away-both");
    let a = plan(&t, &t.init, &t.goal, SearchKind::Astar, Limits::default()).unwrap();
    for _ in 0..3 {
        assert_eq!(
            plan(&t, &t.init, &t.goal, SearchKind::Astar, Limits::default()).unwrap(),
            a
        );
    }
}

#[test]
fn classic_domains_parse_and_plan_optimally() {
    for (d, p, optimal) in [
        ("gripper-domain.pddl", "gripper-p01.pddl", Some(11)),
        ("blocksworld-domain.pddl", "blocksworld-p04.pddl", Some(6)),
        ("logistics-domain.pddl", "logistics-p01.pddl", None),
    ] {
        let t = classic(d, p);
        let a = plan(&t, &t.init, &t.goal, SearchKind::Astar, Limits::default()).unwrap();
        let g = plan(&t, &t.init, &t.goal, SearchKind::Gbfs, Limits::default()).unwrap();
        assert!(valid(&t, &a.ops) && valid(&t, &g.ops), "{p}");
        assert!(g.ops.len() >= a.ops.len(), "{p}");
        if let Some(n) = optimal {
            assert_eq!(a.ops.len(), n, "{p}");
            assert_eq!(bfs_len(&t), n, "{p}");
        }
    }
}

#[test]
fn an_unreachable_goal_names_the_facts() {
    let d = kitchen();
    // Nothing can put an object in the drawer when it starts neither on the counter nor held.
    let p = Problem::from_parts(
        &d,
        "x",
        "(arm-free) (drawer-closed)",
        "(obj-in-drawer sugar_box)",
        "inline",
    )
    .unwrap();
    let t = GroundTask::new(&d, &p).unwrap();
    let e = plan(&t, &t.init, &t.goal, SearchKind::Astar, Limits::default()).unwrap_err();
    assert!(e.to_string().contains("(obj-in-drawer sugar_box)"), "{e}");
    // Limits are honoured.
    let t = task("put-away-both");
    let e = plan(
        &t,
        &t.init,
        &t.goal,
        SearchKind::Astar,
        Limits {
            max_expanded: 3,
            ..Limits::default()
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("limit"), "{e}");
}

#[test]
fn parser_errors_name_file_line_column_and_expectation() {
    let cases: [(&str, &str, &str); 8] = [
        (
            "(define (domain d) (:predicates (p)) (:action a :parameters () :precondition (q) :effect (p)))",
            "1:78",
            "unknown predicate `q`",
        ),
        (
            "(define (domain d)\n  (:requirements :strips :conditional-effects))",
            "2:26",
            "unsupported requirement `:conditional-effects`",
        ),
        (
            "(define (domain d) (:predicates (p ?x)) (:action a :parameters (?y) :precondition (p ?z) :effect (p ?y)))",
            "1:83",
            "unknown variable `?z`",
        ),
        (
            "(define (domain d) (:predicates (p ?x))\n (:action a :parameters (?x) :precondition (p) :effect (p ?x)))",
            "2:44",
            "takes 1 argument(s), found 0",
        ),
        (
            "(define (domain d) (:predicates (p)) (:action a :parameters () :precondition (or (p) (p)) :effect (p)))",
            "1:79",
            "`or` is not STRIPS",
        ),
        (
            "(define (domain d) (:predicates (p))",
            "1:1",
            "never closed",
        ),
        (
            "(define (problem d) (:predicates (p)))",
            "1:9",
            "expected `(domain NAME)`",
        ),
        (
            "(define (domain d) (:predicates (p)) (:action a :parameters () :precondition (not (p)) :effect (p)))",
            "1:83",
            ":negative-preconditions",
        ),
    ];
    for (text, pos, expected) in cases {
        let e = Domain::parse(text, "x.pddl").unwrap_err();
        let s = e.to_string();
        assert!(
            s.starts_with(&format!("x.pddl:{pos}:")),
            "{s} (expected at {pos})"
        );
        assert!(s.contains(expected), "{s} (expected {expected})");
    }
    let d = kitchen();
    let e = Problem::parse(
        "(define (problem p) (:domain kitchen) (:init (drawer-open banana)) (:goal (drawer-open)))",
        "p.pddl",
        &d,
    )
    .unwrap_err();
    assert!(e.to_string().starts_with("p.pddl:1:46:"), "{e}");
    assert!(e.to_string().contains("takes 0 argument(s)"), "{e}");
    let e = Problem::parse("(define (problem p) (:domain kitchen) (:init (obj-in-drawer handle7)) (:goal (drawer-open)))", "p.pddl", &d).unwrap_err();
    assert!(e.to_string().contains("unknown object `handle7`"), "{e}");
    let e = Problem::parse("(define (problem p) (:domain kitchen) (:init (arm-around sugar_box)) (:goal (obj-in-drawer drawer_handle)))", "p.pddl", &d).unwrap_err();
    assert!(e.to_string().contains("of type `handle`"), "{e}");
    let e = Task::parse(
        "description = \"x\"\ngoal = \"(and (drawer-open)\"\nstart = \"\"\n",
        "t.toml",
        "t",
        &d,
    )
    .unwrap_err();
    assert!(e.to_string().starts_with("t.toml (goal):1:1:"), "{e}");
    let e = Task::parse(
        "description = \"x\"\ngoal = \"(drawer-open)\"\nstart = \"\"\nextra = 1\n",
        "t.toml",
        "t",
        &d,
    )
    .unwrap_err();
    assert!(
        e.to_string().starts_with("t.toml:4:1:") && e.to_string().contains("extra"),
        "{e}"
    );
}

#[test]
fn the_chain_regresses_the_goal_through_the_plan() {
    let t = task("put-away-sugar");
    let a = plan(&t, &t.init, &t.goal, SearchKind::Astar, Limits::default()).unwrap();
    let c = RldsChain::regress(&t, &a.ops, &t.goal).unwrap();
    let f = |p: &str, a: &[&str]| t.fact(p, a).unwrap();
    let last = c.steps.last().unwrap();
    assert_eq!(t.ops[last.op].to_string(), "(push-drawer)");
    // push-drawer's entry = its precondition plus the goal fact it does not achieve.
    assert!(last.enter.pos.contains(f("obj-in-drawer", &["sugar_box"])));
    assert!(last.enter.pos.contains(f("arm-in-front-of-drawer", &[])));
    assert!(
        !last.enter.pos.contains(f("drawer-closed", &[])),
        "achieved by push-drawer itself"
    );
    // The drawer must stay open from pulling until the push: every step in between needs it.
    for s in &c.steps[4..13] {
        assert!(
            s.enter.pos.contains(f("drawer-open", &[])),
            "{}",
            t.ops[s.op]
        );
    }
    // Run conditions are weaker than entry conditions where the domain says so.
    let lift = &c.steps[8];
    assert_eq!(t.ops[lift.op].name, "lift-obj");
    assert!(
        lift.enter
            .neg
            .contains(f("obj-clear-above-counter", &["sugar_box"]))
    );
    assert!(
        !lift
            .run
            .neg
            .contains(f("obj-clear-above-counter", &["sugar_box"]))
    );
    // A plan that deletes what the goal still needs is refused, naming step and fact.
    let o = task("open-drawer");
    let mut ops = plan(&o, &o.init, &o.goal, SearchKind::Astar, Limits::default())
        .unwrap()
        .ops;
    ops.push(o.op("approach-drawer", &[]).unwrap());
    let e = RldsChain::regress(&o, &ops, &o.goal)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("(approach-drawer) deletes (arm-in-driving-posture)"),
        "{e}"
    );
}

/// Runs the arbiter in the symbolic simulator from `s` until the goal, executing each
/// chosen operator's effects; returns (steps, replans). Checks that every choice may run.
fn run_to_goal(
    t: &GroundTask,
    arb: &mut Arbiter,
    mut s: BitSet,
    max_steps: usize,
) -> Result<(usize, u64), String> {
    for k in 0..max_steps {
        match arb.decide(&crisp(t, &s)) {
            Decision::GoalReached => return Ok((k, arb.replans())),
            Decision::Run { op, step } => {
                let chain = arb.chain().ok_or("a choice without a chain")?;
                let st = &chain.steps[step];
                if !(st.enter.holds(&s) || st.run.holds(&s)) {
                    return Err(format!("chose {} whose conditions do not hold", t.ops[op]));
                }
                if !t.ops[op].applicable(&s) {
                    return Err(format!("chose {} which is not applicable", t.ops[op]));
                }
                s = t.ops[op].apply(&s);
            }
            Decision::NoPlan => {
                return Err(format!(
                    "no plan from {:?}: {:?}",
                    t.cond_names(&dpdl_symbolic::Cond {
                        pos: s.clone(),
                        neg: t.empty_state()
                    }),
                    arb.last_error()
                ));
            }
        }
    }
    Err(format!("no goal after {max_steps} steps (livelock?)"))
}

fn arbiter_for(t: &GroundTask) -> Arbiter {
    let a = plan(t, &t.init, &t.goal, SearchKind::Astar, Limits::default()).unwrap();
    Arbiter::with_plan(
        t.clone(),
        &a.ops,
        Thresholds::default(),
        SearchKind::Astar,
        Limits::default(),
    )
    .unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// From any state reachable from a task's start, the chosen operators may run and
    /// executing them reaches the goal without a livelock.
    #[test]
    fn choices_reach_the_goal_from_reachable_states(task_i in 0usize..6, walk in proptest::collection::vec(0usize..64, 0..16)) {
        let t = task(TASKS[task_i]);
        let mut s = t.init.clone();
        for w in walk {
            let applicable: Vec<usize> = (0..t.ops.len()).filter(|&o| t.ops[o].applicable(&s)).collect();
            if applicable.is_empty() { break; }
            s = t.ops[applicable[w % applicable.len()]].apply(&s);
        }
        let mut arb = arbiter_for(&t);
        let r = run_to_goal(&t, &mut arb, s, 80);
        prop_assert!(r.is_ok(), "{}: {:?}", TASKS[task_i], r);
    }
}

#[test]
fn running_the_plan_needs_no_replan() {
    for name in TASKS {
        let t = task(name);
        let mut arb = arbiter_for(&t);
        let (steps, replans) = run_to_goal(&t, &mut arb, t.init.clone(), 60).unwrap();
        assert_eq!(replans, 0, "{name}");
        assert_eq!(steps, arb.chain().unwrap().steps.len(), "{name}");
    }
}

/// Executes the chosen operators until `until` is chosen; returns the state then.
fn run_until(t: &GroundTask, arb: &mut Arbiter, mut s: BitSet, until: &str) -> BitSet {
    for _ in 0..40 {
        match arb.decide(&crisp(t, &s)) {
            Decision::Run { op, .. } if t.ops[op].to_string() == until => return s,
            Decision::Run { op, .. } => s = t.ops[op].apply(&s),
            d => panic!("unexpected {d:?}"),
        }
    }
    panic!("{until} never chosen");
}

#[test]
fn shutting_the_drawer_falls_back_to_the_drawer_operators_without_replanning() {
    let t = task("put-away-sugar");
    let mut arb = arbiter_for(&t);
    let mut s = run_until(&t, &mut arb, t.init.clone(), "(cage-obj sugar_box)");
    // Disturbance: the drawer is shut behind the robot.
    s.remove(t.fact("drawer-open", &[]).unwrap());
    s.remove(t.fact("drawer-open-and-detached", &[]).unwrap());
    s.insert(t.fact("drawer-closed", &[]).unwrap());
    match arb.decide(&crisp(&t, &s)) {
        Decision::Run { op, .. } => assert_eq!(t.ops[op].to_string(), "(approach-drawer)"),
        d => panic!("{d:?}"),
    }
    assert_eq!(arb.replans(), 0);
    let (_, replans) = run_to_goal(&t, &mut arb, s, 40).unwrap();
    assert_eq!(replans, 0);
}

#[test]
fn taking_the_held_object_away_falls_back_to_approach_cage_grasp() {
    let t = task("put-away-sugar");
    let mut arb = arbiter_for(&t);
    let mut s = run_until(
        &t,
        &mut arb,
        t.init.clone(),
        "(move-obj-over-drawer sugar_box)",
    );
    // Disturbance: the lifted sugar box is teleported back onto the counter.
    for (p, a) in [
        ("attached", "sugar_box"),
        ("obj-clear-above-counter", "sugar_box"),
        ("arm-around", "sugar_box"),
    ] {
        s.remove(t.fact(p, &[a]).unwrap());
    }
    s.insert(t.fact("obj-on-counter", &["sugar_box"]).unwrap());
    s.insert(t.fact("arm-free", &[]).unwrap());
    let mut chosen = Vec::new();
    for _ in 0..3 {
        match arb.decide(&crisp(&t, &s)) {
            Decision::Run { op, .. } => {
                chosen.push(t.ops[op].to_string());
                s = t.ops[op].apply(&s);
            }
            d => panic!("{d:?}"),
        }
    }
    assert_eq!(
        chosen,
        [
            "(approach-obj sugar_box)",
            "(cage-obj sugar_box)",
            "(grasp-obj sugar_box)"
        ]
    );
    assert_eq!(arb.replans(), 0);
}

#[test]
fn hysteresis_keeps_the_current_operator_on_a_flickering_predicate() {
    let t = task("pick-sugar");
    let mut arb = arbiter_for(&t);
    let s = run_until(&t, &mut arb, t.init.clone(), "(cage-obj sugar_box)");
    let mut p = crisp(&t, &s);
    // While caging, "the arm is free" drops to 0.6: enough to stay, not to enter.
    p[t.fact("arm-free", &[]).unwrap()] = 0.6;
    match arb.decide(&p) {
        Decision::Run { op, .. } => assert_eq!(t.ops[op].to_string(), "(cage-obj sugar_box)"),
        d => panic!("{d:?}"),
    }
    // A fresh arbiter (nothing running) would not enter cage-obj at 0.6.
    let mut fresh = arbiter_for(&t);
    match fresh.decide(&p) {
        Decision::Run { op, .. } => assert_ne!(t.ops[op].to_string(), "(cage-obj sugar_box)"),
        Decision::NoPlan | Decision::GoalReached => {}
    }
}

#[test]
fn an_unexpected_state_is_replanned_once_and_counted() {
    let t = task("put-away-sugar");
    let mut arb = arbiter_for(&t);
    // Start with a closed gripper holding nothing, in front of the drawer: the plan's first
    // step (approach-drawer) can still be entered, so nothing is replanned ...
    let mut s = t.init.clone();
    s.remove(t.fact("gripper-open", &[]).unwrap());
    assert!(matches!(arb.decide(&crisp(&t, &s)), Decision::Run { .. }));
    assert_eq!(arb.replans(), 0);
    // ... but with the sugar in the closed drawer and the goal "in drawer and closed" only
    // missing nothing, the goal holds.
    let mut g = t.init.clone();
    g.remove(t.fact("obj-on-counter", &["sugar_box"]).unwrap());
    g.insert(t.fact("obj-in-drawer", &["sugar_box"]).unwrap());
    assert_eq!(arb.decide(&crisp(&t, &g)), Decision::GoalReached);
    // The spam in hand over the counter with a shut drawer: no step is enterable: replan.
    let t2 = task("put-away-spam");
    let mut arb2 = arbiter_for(&t2);
    let mut h = t2.init.clone();
    for (p, a) in [
        ("arm-free", None),
        ("gripper-open", None),
        ("arm-in-driving-posture", None),
        ("obj-on-counter", Some("potted_meat_can")),
    ] {
        h.remove(t2.fact(p, &a.into_iter().collect::<Vec<_>>()).unwrap());
    }
    for (p, a) in [
        ("attached", "potted_meat_can"),
        ("arm-around", "potted_meat_can"),
        ("obj-over-drawer", "potted_meat_can"),
    ] {
        h.insert(t2.fact(p, &[a]).unwrap());
    }
    h.insert(t2.fact("arm-over-drawer", &[]).unwrap());
    let d = arb2.decide(&crisp(&t2, &h));
    assert_eq!(arb2.replans(), 1);
    // Holding the can over a shut drawer there is no way on (no operator puts it down):
    // the arbiter says so instead of looping, and does not replan the same state again.
    assert_eq!(d, Decision::NoPlan);
    assert!(
        arb2.last_error().unwrap().contains("no plan"),
        "{:?}",
        arb2.last_error()
    );
    assert_eq!(arb2.decide(&crisp(&t2, &h)), Decision::NoPlan);
    assert_eq!(arb2.replans(), 1);
}

#[test]
fn exported_pddl_parses_back_to_the_same_task() {
    let d = kitchen();
    let t = Task::load(root().join("config/tasks/put-away-both.toml"), &d).unwrap();
    for run_conditions in [true, false] {
        let text = d.to_pddl(run_conditions);
        assert_eq!(text.contains(":run-condition"), run_conditions);
        let d2 = Domain::parse(&text, "exported.pddl").unwrap();
        let p2 = Problem::parse(&t.problem.to_pddl(&d2), "exported-problem.pddl", &d2).unwrap();
        let (a, b) = (
            GroundTask::new(&d, &t.problem).unwrap(),
            GroundTask::new(&d2, &p2).unwrap(),
        );
        assert_eq!(
            a.facts.iter().map(|f| f.to_string()).collect::<Vec<_>>(),
            b.facts.iter().map(|f| f.to_string()).collect::<Vec<_>>()
        );
        assert_eq!(a.init, b.init);
        assert_eq!(a.goal, b.goal);
        for (x, y) in a.ops.iter().zip(&b.ops) {
            assert_eq!(
                (x.to_string(), &x.pre, &x.add, &x.del),
                (y.to_string(), &y.pre, &y.add, &y.del)
            );
            if run_conditions {
                assert_eq!(x.run, y.run);
            }
        }
    }
}

#[test]
fn a_task_world_loads_domain_task_and_grounding_and_names_unknown_tasks() {
    let domain = root().join("config/domain/kitchen.pddl");
    let tasks = root().join("config/tasks");
    let w = dpdl_symbolic::TaskWorld::load(&domain, &tasks, "pick-spam").unwrap();
    assert_eq!(w.task.name, "pick-spam");
    let direct = GroundTask::new(&kitchen(), &w.task.problem).unwrap();
    assert_eq!(w.ground.table_hash(), direct.table_hash());
    let e = dpdl_symbolic::TaskWorld::load(&domain, &tasks, "make-coffee")
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown task `make-coffee`"), "{e}");
    assert!(e.contains("make-coffee.toml"), "names the file: {e}");
    assert!(
        e.contains("open-drawer, pick-spam"),
        "lists the known ones: {e}"
    );
}
