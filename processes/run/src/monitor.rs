//! The episode monitor: what the supervisor concludes from the messages it reads (the
//! world's truth, joint states, predicates, the arbiter's decisions), with no process and
//! no port in it. Messages go in; decisions to report, notes and, once, the end of the
//! episode with its reason come out.

use crate::episode::GoalCheck;
use crate::stall::{NO_PLAN, Stall};
use dpdl_rt::Refusals;
use shm_types::{JointState, OperatorCommand, OperatorStatus, PredicateState, WorldTruth};

/// Something for the supervisor to report.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A new operator (or goal, no plan) was chosen at `sim_s`; `changed` lists the
    /// predicates whose truth changed since the previous choice (`+fact`, `-fact`).
    Decision {
        /// Sim time of the decision, s.
        sim_s: f64,
        /// The operator, or "goal reached", "no plan", "idle".
        what: String,
        /// `+fact` / `-fact`.
        changed: Vec<String>,
    },
    /// Something to say once.
    Note(String),
}

/// How the episode ended, as far as the messages tell.
#[derive(Debug, Clone, PartialEq)]
pub struct End {
    /// The arbiter reported the goal and the world's truth agrees.
    pub success: bool,
    /// Why it ended.
    pub reason: String,
    /// Sim time of the end, s (for a success: see `Outcome::sim_time_s`).
    pub sim_time_s: f64,
}

/// With no arbiter, the goal must hold in the world truth for this long (sim time, s) to
/// count: an object lifted past the counter's clearance in passing, a drawer swinging
/// shut on its way, is not a success.
pub const TRUTH_HOLD_S: f64 = 1.0;

/// Follows one episode's messages.
pub struct Monitor<'g> {
    goal: &'g GoalCheck,
    max_sim_s: f64,
    truth: Option<WorldTruth>,
    joint: Option<JointState>,
    bits: Option<PredicateState>,
    bits_at_decision: Option<PredicateState>,
    /// The last decision reported: (status, operator index).
    last: Option<(u32, u32)>,
    epoch: Option<u64>,
    goal_claimed: bool,
    claimed_at_s: f64,
    said_disagree: bool,
    stall: Stall,
    operators_refused: Refusals,
    predicates_refused: Refusals,
    /// Operators in the order they were chosen.
    pub operators: Vec<String>,
    /// Times the arbiter re-planned.
    pub replans: u64,
    /// No arbiter runs: success is the goal holding in the truth for [`TRUTH_HOLD_S`]...
    judged_by_truth: bool,
    /// ...since this sim time, s (`None`: it does not hold now).
    holding_since_s: Option<f64>,
}

impl<'g> Monitor<'g> {
    /// A monitor of an episode of `goal`'s task that may last `max_sim_s` of sim time.
    pub fn new(goal: &'g GoalCheck, max_sim_s: f64) -> Self {
        Self {
            goal,
            max_sim_s,
            truth: None,
            joint: None,
            bits: None,
            bits_at_decision: None,
            last: None,
            epoch: None,
            goal_claimed: false,
            claimed_at_s: 0.0,
            said_disagree: false,
            stall: Stall::default(),
            operators_refused: Refusals::new("dpdl-run", "an operator command"),
            predicates_refused: Refusals::new("dpdl-run", "a predicate state"),
            operators: Vec::new(),
            replans: 0,
            judged_by_truth: false,
            holding_since_s: None,
        }
    }

    /// With no arbiter: success is judged from the world truth alone, the goal holding
    /// and still holding [`TRUTH_HOLD_S`] later (no report to wait for, no stall).
    pub fn judged_by_truth(mut self) -> Self {
        self.judged_by_truth = true;
        self
    }

    /// The sim's latest world truth.
    pub fn truth(&mut self, t: WorldTruth) {
        self.truth = Some(t);
    }

    /// Whether a world truth has come yet (the sim's first tick).
    pub fn has_truth(&self) -> bool {
        self.truth.is_some()
    }

    /// The latest joint state.
    pub fn joints(&mut self, j: JointState) {
        self.joint = Some(j);
    }

    /// The latest predicates: kept when they follow the task's own table; refused and
    /// counted otherwise (a stray writer's garbage), with a note now and then.
    pub fn predicates(&mut self, p: PredicateState) -> Option<Event> {
        match p.checked(self.goal.hash, self.goal.facts.len()) {
            Ok(_) => {
                self.bits = Some(p);
                None
            }
            Err(why) => self.predicates_refused.refuse(why).map(Event::Note),
        }
    }

    /// Sim time of the latest truth, s.
    pub fn sim_s(&self) -> f64 {
        self.truth
            .map_or(0.0, |t| t.header.sim_time_ns as f64 / 1e9)
    }

    /// The operator chosen last.
    pub fn last_operator(&self) -> Option<&str> {
        self.operators.last().map(String::as_str)
    }

    /// The end, when the sim time is past the limit.
    pub fn out_of_time(&self) -> Option<End> {
        let sim_s = self.sim_s();
        (sim_s > self.max_sim_s).then(|| End {
            success: false,
            reason: format!("no success within {:.0} s of sim time", self.max_sim_s),
            sim_time_s: sim_s,
        })
    }

    /// One of the arbiter's decisions: a decision to report when it changed, a note when
    /// it was refused (another table's operator, garbage).
    pub fn operator(&mut self, c: &OperatorCommand) -> Option<Event> {
        let decoded = match self.goal.operators().decode(c) {
            Ok(d) => d,
            Err(why) => return self.operators_refused.refuse(why).map(Event::Note),
        };
        if let Some(e) = self.epoch
            && c.plan_epoch > e
        {
            self.replans += c.plan_epoch - e;
        }
        self.epoch = Some(c.plan_epoch.max(self.epoch.unwrap_or(0)));
        let key = (c.status, c.operator_index);
        if self.last == Some(key) {
            return None;
        }
        self.last = Some(key);
        let sim_s = c.header.sim_time_ns as f64 / 1e9;
        let what = match (decoded.status, decoded.op) {
            (OperatorStatus::Running, Some(op)) => op.to_string(),
            (OperatorStatus::Running, None) => "running nothing".into(),
            (OperatorStatus::GoalReached, _) => "goal reached".into(),
            (OperatorStatus::NoPlan, _) => NO_PLAN.into(),
            (OperatorStatus::Idle, _) => "idle".into(),
        };
        self.goal_claimed = decoded.status == OperatorStatus::GoalReached;
        if self.goal_claimed {
            self.claimed_at_s = sim_s;
        }
        match decoded.status {
            OperatorStatus::Running => {
                self.operators.push(what.clone());
                self.stall.chosen(&what, sim_s);
            }
            // So that an episode left with no plan ends saying so, not naming the
            // operator before it.
            OperatorStatus::NoPlan => self.stall.chosen(NO_PLAN, sim_s),
            _ => {}
        }
        let changed = changes(
            &self.goal.facts,
            self.bits_at_decision.as_ref(),
            self.bits.as_ref(),
        );
        self.bits_at_decision = self.bits;
        Some(Event::Decision {
            sim_s,
            what,
            changed,
        })
    }

    /// After the messages of one wake-up: the end, when the episode makes no progress or
    /// the goal the arbiter reported holds in the world's truth; a note, once, when the
    /// truth disagrees with the report.
    pub fn end(&mut self) -> (Option<End>, Option<Event>) {
        let sim_s = self.sim_s();
        if self.judged_by_truth {
            return (self.held_in_truth(sim_s), None);
        }
        if !self.goal_claimed {
            let stalled = self.stall.check(sim_s).map(|reason| End {
                success: false,
                reason,
                sim_time_s: sim_s,
            });
            return (stalled, None);
        }
        let (Some(t), Some(j)) = (&self.truth, &self.joint) else {
            return (None, None);
        };
        let unmet = self.goal.unmet(t, j);
        if unmet.is_empty() {
            // The time of the report, unless the truth disagreed at first (motion still
            // finishing a push): then the first time it agreed.
            let at = if self.said_disagree {
                sim_s
            } else {
                self.claimed_at_s
            };
            let end = End {
                success: true,
                reason: "goal reached".into(),
                sim_time_s: at,
            };
            return (Some(end), None);
        }
        if self.said_disagree {
            return (None, None);
        }
        self.said_disagree = true;
        let note = format!(
            "the arbiter reports the goal, but the world's truth disagrees: {}",
            unmet.join(", ")
        );
        (None, Some(Event::Note(note)))
    }
}

impl Monitor<'_> {
    /// No arbiter: the end once the goal has held in the truth for [`TRUTH_HOLD_S`],
    /// timed when it began to hold.
    fn held_in_truth(&mut self, sim_s: f64) -> Option<End> {
        let (t, j) = (self.truth.as_ref()?, self.joint.as_ref()?);
        if !self.goal.unmet(t, j).is_empty() {
            self.holding_since_s = None;
            return None;
        }
        let since = *self.holding_since_s.get_or_insert(sim_s);
        (sim_s - since >= TRUTH_HOLD_S).then(|| End {
            success: true,
            reason: format!("goal held in the world truth for {TRUTH_HOLD_S} s (no arbiter)"),
            sim_time_s: since,
        })
    }
}

/// `+fact` / `-fact` for each fact whose truth bit differs between `before` and `now`.
fn changes(
    facts: &[String],
    before: Option<&PredicateState>,
    now: Option<&PredicateState>,
) -> Vec<String> {
    let Some(now) = now else { return Vec::new() };
    (0..facts.len().min(now.count as usize))
        .filter_map(|i| {
            let was = before.is_some_and(|b| b.get(i));
            let is = now.get(i);
            (was != is).then(|| format!("{}{}", if is { "+" } else { "-" }, facts[i]))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use dpdl_symbolic::{Choice, ChoiceKind};
    use shm_types::Header;

    fn goal(task: &str) -> GoalCheck {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/pipeline.toml");
        let config = dpdl_rt::PipelineConfig::load(path).unwrap();
        GoalCheck::load(&config, task).unwrap()
    }

    fn cmd(g: &GoalCheck, kind: ChoiceKind, epoch: u64, sim_s: f64) -> OperatorCommand {
        let header = Header {
            sim_time_ns: (sim_s * 1e9) as u64,
            ..Default::default()
        };
        g.operators().encode(Choice { kind, epoch }, header)
    }

    /// The sampled scene of `seed` at `sim_s`, as the sim's truth and joints.
    fn feed(m: &mut Monitor, g: &GoalCheck, seed: u64, sim_s: f64) {
        let (wt, js) = g.start_state(seed, sim_s);
        m.truth(wt);
        m.joints(js);
    }

    /// A scene of open-drawer whose goal holds as sampled (drawer open, arm away), and
    /// one whose goal does not.
    fn scenes(g: &GoalCheck) -> (u64, u64) {
        let holds = (0..500).find(|&s| g.holds_at_start(s)).unwrap();
        let fails = (0..500).find(|&s| !g.holds_at_start(s)).unwrap();
        (holds, fails)
    }

    #[test]
    fn a_decision_is_reported_once_and_replans_are_counted() {
        let g = goal("open-drawer");
        let mut m = Monitor::new(&g, 180.0);
        let Some(Event::Decision { what, sim_s, .. }) =
            m.operator(&cmd(&g, ChoiceKind::Run(0), 1, 0.5))
        else {
            panic!("a first decision is reported")
        };
        assert_eq!(sim_s, 0.5);
        assert_eq!(
            what,
            g.operators()
                .decode(&cmd(&g, ChoiceKind::Run(0), 1, 0.5))
                .unwrap()
                .op
                .unwrap()
                .to_string()
        );
        // The heartbeat repeats it: nothing new to report.
        assert_eq!(m.operator(&cmd(&g, ChoiceKind::Run(0), 1, 0.6)), None);
        // A replan that keeps the operator counts, but is not a new decision.
        assert_eq!(m.operator(&cmd(&g, ChoiceKind::Run(0), 3, 0.7)), None);
        assert_eq!(m.replans, 2);
        assert!(matches!(
            m.operator(&cmd(&g, ChoiceKind::NoPlan, 3, 0.8)),
            Some(Event::Decision { what, .. }) if what == "no plan"
        ));
        assert_eq!(m.operators, vec![what]);
    }

    #[test]
    fn another_tables_operator_is_refused_with_a_note() {
        let g = goal("open-drawer");
        let mut m = Monitor::new(&g, 180.0);
        let mut c = cmd(&g, ChoiceKind::Run(0), 1, 0.5);
        c.domain_hash ^= 1;
        assert!(matches!(
            m.operator(&c),
            Some(Event::Note(n)) if n.contains("refusing an operator command")
        ));
        // Garbage: an operator index past the table.
        let mut c = cmd(&g, ChoiceKind::Run(0), 1, 0.5);
        c.operator_index = u32::MAX - 1;
        assert!(
            matches!(m.operator(&c), Some(Event::Note(_))),
            "the 2nd refusal is said too"
        );
        assert!(m.operators.is_empty());
        assert_eq!(m.replans, 0);
    }

    #[test]
    fn the_goal_ends_the_episode_only_when_the_truth_agrees() {
        let g = goal("open-drawer");
        let (holds, fails) = scenes(&g);
        let mut m = Monitor::new(&g, 180.0);
        feed(&mut m, &g, fails, 9.0);
        m.operator(&cmd(&g, ChoiceKind::GoalReached, 1, 8.5));
        let (end, note) = m.end();
        assert_eq!(end, None, "the truth disagrees");
        assert!(matches!(note, Some(Event::Note(n)) if n.contains("truth disagrees")));
        assert_eq!(m.end(), (None, None), "said once");
        // The world comes round (motion finishing a push): a success, timed by the truth.
        feed(&mut m, &g, holds, 9.5);
        let (end, _) = m.end();
        assert_eq!(
            end,
            Some(End {
                success: true,
                reason: "goal reached".into(),
                sim_time_s: 9.5
            })
        );

        // Agreeing at once: timed by the arbiter's report.
        let mut m = Monitor::new(&g, 180.0);
        feed(&mut m, &g, holds, 9.0);
        m.operator(&cmd(&g, ChoiceKind::GoalReached, 1, 8.5));
        assert_eq!(m.end().0.map(|e| e.sim_time_s), Some(8.5));
    }

    #[test]
    fn with_no_arbiter_the_goal_must_hold_in_the_truth_for_a_second() {
        let g = goal("open-drawer");
        let (holds, fails) = scenes(&g);
        let mut m = Monitor::new(&g, 180.0).judged_by_truth();
        feed(&mut m, &g, fails, 2.0);
        assert_eq!(m.end(), (None, None));
        feed(&mut m, &g, holds, 3.0);
        assert_eq!(m.end(), (None, None), "holds, but not for long yet");
        feed(&mut m, &g, holds, 3.9);
        assert_eq!(m.end(), (None, None));
        // It stops holding before the second is up: the clock starts again.
        feed(&mut m, &g, fails, 3.95);
        assert_eq!(m.end(), (None, None));
        feed(&mut m, &g, holds, 4.5);
        assert_eq!(m.end(), (None, None));
        feed(&mut m, &g, holds, 5.5);
        let (end, note) = m.end();
        assert_eq!(note, None);
        let end = end.expect("held from 4.5 s to 5.5 s");
        assert!(end.success, "{end:?}");
        assert_eq!(end.sim_time_s, 4.5);
        // No report of the arbiter's is needed, and none would count without the truth.
        let mut m = Monitor::new(&g, 180.0).judged_by_truth();
        m.operator(&cmd(&g, ChoiceKind::GoalReached, 1, 1.0));
        feed(&mut m, &g, fails, 9.0);
        assert_eq!(m.end(), (None, None));
    }

    #[test]
    fn the_sim_time_limit_and_a_stall_end_the_episode() {
        let g = goal("open-drawer");
        let (_, fails) = scenes(&g);
        let mut m = Monitor::new(&g, 10.0);
        let (wt, js) = g.start_state(fails, 10.5);
        assert_eq!(m.out_of_time(), None, "no truth yet");
        m.truth(wt);
        m.joints(js);
        let end = m.out_of_time().unwrap();
        assert!(!end.success && end.reason.contains("no success within 10 s"));

        // Two operators in turn, over and over: no progress.
        let mut m = Monitor::new(&g, 180.0);
        for k in 0..crate::stall::CYCLE_REPEATS * 2 + 2 {
            let t = k as f64 * 2.0;
            m.operator(&cmd(&g, ChoiceKind::Run(k % 2), 1, t));
            feed(&mut m, &g, fails, t);
        }
        let (end, _) = m.end();
        let end = end.expect("a cycle ends the episode");
        assert!(!end.success, "{end:?}");
    }
}
