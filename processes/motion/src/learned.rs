//! The low-level V-TCN as motion's policy (`--policy vtcn`, the paper's π_ll): from the
//! newest camera frames, the joints and the running operator to the joint configuration at
//! the operator's end, which becomes the goal of the executor's limit-respecting
//! trajectory (the paper's GoTo). It never sees the world truth.
//!
//! The single V-TCN (`--policy single`, the paper's baseline) is the same policy with the
//! task's goal in place of the operator: motion then runs without an arbiter and follows
//! one pseudo-operator, the task, for the whole episode.

use anyhow::{Context, Result};
use dpdl_kitchen::{PolicyError, Waypoint};
use dpdl_motion::{JointLimits, OperatorKey, Policy, PolicyInput};
use dpdl_vtcn::model::WRIST;
use dpdl_vtcn::{FrameIn, ModelKind, Predictor};
use std::path::Path;

/// A prediction this close beyond a joint's limit is put on the limit (the network's
/// regression noise around targets that lie on it, e.g. open fingers: measured 2 mm past
/// the open 40 mm); one further out is
/// passed on and the executor refuses it (the arm holds). rad for the arm, m for fingers.
/// The fingers' slack is half their travel: a hand answered past open is the open hand
/// (2026-12-24 a goal 5.6 mm past it, then within a 5 mm slack, was refused at every
/// re-ask and held the arm for 36 s), while an answer of another scale is still refused.
const CLAMP_ARM_RAD: f64 = 0.05;
const CLAMP_FINGER_M: f64 = 0.02;

/// What the network is told beside the frames.
enum Condition {
    /// The low level: the running operator, one of these (the model's input order).
    Operator(Vec<String>),
    /// The single V-TCN: the task's goal, one bit per fact of the model's table.
    Goal(Vec<bool>),
}

/// The policy: a predictor over a shipped joint-predicting model.
pub struct VtcnPolicy {
    predictor: Predictor,
    condition: Condition,
    limits: JointLimits,
    /// Sim time of the frame last asked about, ns; a query every `spacing_ns` of frames.
    last_query_ns: Option<u64>,
    spacing_ns: u64,
    /// Wall time of each query (encoder pass and head), said when the process stops.
    inference: dpdl_rt::LatencyHistogram,
    /// `--query-log`: one JSON line per query.
    log: Option<QueryLog>,
    /// `--temporal-ensemble`: the operator's answers so far, averaged.
    ensemble: Option<Ensemble>,
    /// When to stop asking within an operator's run.
    window: AskWindow,
}

/// Asks the network while the arm has covered at most `max_progress` of the way from where
/// the operator's run started to its newest goal, then keeps that goal. Why: a model
/// trained on the frames early in their run (`dpdl-train --max-progress`) knows only
/// those; later frames show it an arm on its way, and the networks trained on them learned
/// to answer from that instead of from the object (README, "Before the arm moves").
/// 1 asks on every frame (every model before it).
#[derive(Debug, Clone)]
pub struct AskWindow {
    max_progress: f64,
    start: Option<[f64; 9]>,
    goal: Option<[f64; 9]>,
}

impl AskWindow {
    /// Refused unless `max_progress` is in [0, 1].
    pub fn new(max_progress: f64) -> Result<Self> {
        if !(0.0..=1.0).contains(&max_progress) {
            anyhow::bail!("--ask-until-progress {max_progress}: a share in [0, 1]");
        }
        Ok(Self::at(max_progress))
    }

    fn at(max_progress: f64) -> Self {
        Self {
            max_progress,
            start: None,
            goal: None,
        }
    }

    /// A new operator run, the arm at `joints`.
    fn restart(&mut self, joints: &[f64; 9]) {
        self.start = Some(*joints);
        self.goal = None;
    }

    /// Whether the arm at `joints` is still within the window (the arm joints' largest
    /// distance to the goal at least `1 - max_progress` of the start's).
    fn open(&self, joints: &[f64; 9]) -> bool {
        let (Some(start), Some(goal)) = (self.start, self.goal) else {
            return true;
        };
        let far = |q: &[f64; 9]| (0..7).map(|k| (goal[k] - q[k]).abs()).fold(0.0, f64::max);
        self.max_progress >= 1.0 || far(joints) >= (1.0 - self.max_progress) * far(&start)
    }
}

/// Temporal ensembling (Zhao et al. 2023, ACT): the goal is the weighted mean of the
/// running operator's answers so far, the i-th (from the oldest) weighted `exp(-decay i)`,
/// so older answers weigh more and one answer cannot swing the goal. Why: in closed loop
/// the network's answer moves with the arm it sees (0.3 rad on a joint between queries
/// 1.2 s apart while caging the handle, 2026-12-24), and the arm chasing each new answer
/// never settles; the operator's first answers, made before the arm moved, are also the
/// ones the demonstrations taught best.
#[derive(Debug, Clone)]
pub struct Ensemble {
    decay: f64,
    sum: [f64; 9],
    weight: f64,
    answers: u32,
}

impl Ensemble {
    /// `decay` per answer (0: all alike); refused unless finite and non-negative.
    pub fn new(decay: f64) -> Result<Self> {
        if !(decay.is_finite() && decay >= 0.0) {
            anyhow::bail!("--temporal-ensemble {decay}: the decay must be a finite number >= 0");
        }
        Ok(Self {
            decay,
            sum: [0.0; 9],
            weight: 0.0,
            answers: 0,
        })
    }

    /// Forgets the answers (a new operator run).
    pub fn reset(&mut self) {
        self.sum = [0.0; 9];
        self.weight = 0.0;
        self.answers = 0;
    }

    /// Adds `q` and returns the mean so far. A non-finite answer is passed through, not
    /// added (the executor refuses it and the mean stays that of the finite ones).
    pub fn add(&mut self, q: [f64; 9]) -> [f64; 9] {
        if q.iter().any(|x| !x.is_finite()) {
            return q;
        }
        let w = (-self.decay * self.answers as f64).exp();
        for (s, x) in self.sum.iter_mut().zip(q) {
            *s += w * x;
        }
        self.weight += w;
        self.answers += 1;
        self.sum.map(|s| s / self.weight)
    }
}

/// Every query of the network, one JSON line each (`--query-log FILE`): the frame's sim
/// time, the condition (operator or task), the joints it was shown and what it answered,
/// before and after the clamp onto the limits. What a run's policy was asked and said,
/// to set beside the training data or the expert's goals.
pub struct QueryLog {
    out: std::io::LineWriter<std::fs::File>,
}

impl QueryLog {
    pub fn create(path: &Path) -> Result<Self> {
        let file = std::fs::File::create(path)
            .with_context(|| format!("creating the query log {}", path.display()))?;
        Ok(Self {
            out: std::io::LineWriter::new(file),
        })
    }

    fn write(&mut self, query: serde_json::Value) {
        use std::io::Write;
        // A full disk must not stop the arm: the log is for reading afterwards.
        if let Err(e) = writeln!(self.out, "{query}") {
            eprintln!("dpdl-motion: query log: {e}");
        }
    }
}

impl VtcnPolicy {
    /// Loads the low-level model in `dir` and refuses it unless it is one for exactly
    /// the domain's ground operators `operators` (in wire order).
    pub fn open(dir: &Path, operators: &[String], limits: JointLimits) -> Result<Self> {
        let (manifest, predictor) = Self::load(dir, ModelKind::Motion)?;
        manifest.check_operators(operators, dir)?;
        Ok(Self::new(
            predictor,
            Condition::Operator(manifest.operators.clone()),
            &manifest,
            limits,
        ))
    }

    /// Loads the single V-TCN in `dir` for the goal `goal` (one bit per fact of `facts`,
    /// the domain's ground facts in wire order), refusing a model of another fact table.
    pub fn open_single(
        dir: &Path,
        facts: &[String],
        goal: Vec<bool>,
        limits: JointLimits,
    ) -> Result<Self> {
        let (manifest, predictor) = Self::load(dir, ModelKind::Single)?;
        manifest.check_facts(facts, dir)?;
        Ok(Self::new(
            predictor,
            Condition::Goal(goal),
            &manifest,
            limits,
        ))
    }

    fn load(dir: &Path, kind: ModelKind) -> Result<(dpdl_vtcn::Manifest, Predictor)> {
        let device = dpdl_vtcn::device();
        let (manifest, model) = dpdl_vtcn::load_model(dir, &device)
            .with_context(|| format!("loading the {} model {}", kind.name(), dir.display()))?;
        if manifest.architecture.kind != kind {
            anyhow::bail!(
                "{} is a {} model, not a {} one",
                dir.display(),
                manifest.kind,
                kind.name()
            );
        }
        let predictor = Predictor::new(model, device, manifest.frame_spacing_s);
        Ok((manifest, predictor))
    }

    fn new(
        predictor: Predictor,
        condition: Condition,
        manifest: &dpdl_vtcn::Manifest,
        limits: JointLimits,
    ) -> Self {
        let spacing_ns = (manifest.frame_spacing_s * 1e9).round() as u64;
        Self {
            predictor,
            condition,
            limits,
            last_query_ns: None,
            spacing_ns,
            inference: dpdl_rt::LatencyHistogram::new(),
            log: None,
            ensemble: None,
            // A manifest's share outside [0, 1] (never written by dpdl-train): every frame.
            window: AskWindow::new(manifest.trained_max_progress())
                .unwrap_or_else(|_| AskWindow::at(1.0)),
        }
    }

    /// Asks within `window` instead of the model's own (its training's `--max-progress`).
    pub fn with_window(mut self, window: Option<AskWindow>) -> Self {
        if let Some(w) = window {
            self.window = w;
        }
        self
    }

    /// Averages each operator's answers ([`Ensemble`]) if given.
    pub fn with_ensemble(mut self, ensemble: Option<Ensemble>) -> Self {
        self.ensemble = ensemble;
        self
    }

    /// Logs every query into `log`.
    pub fn with_log(mut self, log: Option<QueryLog>) -> Self {
        self.log = log;
        self
    }

    /// `q` onto the joint limits ([`onto_limits`]).
    fn clamped(&self, q: [f64; 9]) -> [f64; 9] {
        onto_limits(q, &self.limits, self.predictor.config().wrist_symmetric)
    }
}

/// `q` with the values just beyond a limit put on it; a wrist answered modulo a half turn
/// (`wrist_symmetric`) beyond its limit turned half a turn back inside, the same grasp.
/// Values further out stay, for the executor to refuse.
fn onto_limits(mut q: [f64; 9], limits: &JointLimits, wrist_symmetric: bool) -> [f64; 9] {
    if wrist_symmetric {
        let (lo, hi) = (limits.lower[WRIST], limits.upper[WRIST]);
        let pi = std::f64::consts::PI;
        if q[WRIST] > hi && q[WRIST] - pi >= lo {
            q[WRIST] -= pi;
        } else if q[WRIST] < lo && q[WRIST] + pi <= hi {
            q[WRIST] += pi;
        }
    }
    for (k, v) in q.iter_mut().enumerate() {
        let slack = if k < 7 { CLAMP_ARM_RAD } else { CLAMP_FINGER_M };
        let (lo, hi) = (limits.lower[k], limits.upper[k]);
        if (lo - slack..lo).contains(v) {
            *v = lo;
        } else if (hi..=hi + slack).contains(v) && *v > hi {
            *v = hi;
        }
    }
    q
}

impl Policy for VtcnPolicy {
    fn name(&self) -> &'static str {
        match self.condition {
            Condition::Operator(_) => "vtcn",
            Condition::Goal(_) => "single",
        }
    }

    fn retries_refused(&self) -> bool {
        true
    }

    /// Plans on the operator's first tick and on each new frame the paper's 5 Hz apart.
    fn plan(
        &mut self,
        op: &OperatorKey,
        started: bool,
        input: &PolicyInput,
    ) -> Result<Option<Vec<Waypoint>>, PolicyError> {
        // Before the camera is looked at, so that a run starting without a frame does
        // not keep the last run's window.
        if started {
            self.window.restart(input.joints);
        }
        let Some(cam) = input.camera else {
            return if started {
                Err(PolicyError::NoCamera)
            } else {
                Ok(None)
            };
        };
        let t = cam.sim_time_ns;
        // A frame older than the last one asked about: a new episode.
        if self.last_query_ns.is_some_and(|last| t < last) {
            self.predictor.reset();
            self.last_query_ns = None;
        }
        let due = self
            .last_query_ns
            .is_none_or(|last| t >= last + self.spacing_ns);
        if !started && (!due || !self.window.open(cam.joints)) {
            return Ok(None);
        }
        let frame = FrameIn {
            rgb: cam.rgb,
            width: cam.width,
            height: cam.height,
            stride: cam.stride,
            joints: cam.joints,
            sim_time_ns: t,
        };
        let t0 = std::time::Instant::now();
        let (q, index) = match &self.condition {
            Condition::Operator(operators) => {
                let name = op.to_string();
                let index = (operators.iter().position(|o| *o == name))
                    .ok_or(PolicyError::UnknownToModel(name))?;
                (self.predictor.predict_target(&frame, index), Some(index))
            }
            Condition::Goal(goal) => (self.predictor.predict_for_goal(&frame, goal), None),
        };
        self.inference.record_ns(t0.elapsed().as_nanos() as u64);
        self.last_query_ns = Some(t);
        let answer = match self.ensemble.as_mut() {
            Some(e) => {
                if started {
                    e.reset();
                }
                e.add(q)
            }
            None => q,
        };
        let goal = self.clamped(answer);
        self.window.goal = Some(goal);
        if let Some(log) = self.log.as_mut() {
            log.write(serde_json::json!({
                "sim_time_ns": t,
                "operator": op.to_string(),
                "operator_index": index,
                "joints": frame.joints,
                "predicted": q,
                "ensembled": self.ensemble.is_some().then_some(answer),
                "goal": goal,
            }));
        }
        Ok(Some(vec![Waypoint {
            joints: goal,
            what: "the learned goal",
        }]))
    }
}

impl Drop for VtcnPolicy {
    fn drop(&mut self) {
        if !self.inference.is_empty() {
            eprintln!(
                "dpdl-motion: learned policy: inference per query {}",
                self.inference.summary()
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> JointLimits {
        JointLimits {
            lower: [-2.9, -1.7, -2.9, -3.0, -2.9, -0.01, -2.9, 0.0, 0.0],
            upper: [2.9, 1.7, 2.9, -0.07, 2.9, 3.7, 2.9, 0.04, 0.04],
            velocity: [1.0; 9],
            acceleration: [1.0; 9],
        }
    }

    #[test]
    fn the_ask_window_closes_once_the_arm_has_covered_its_share_and_reopens_per_run() {
        let mut w = AskWindow::new(0.3).unwrap();
        let at = |x: f64| {
            let mut q = [0.0; 9];
            q[1] = x;
            q
        };
        assert!(w.open(&at(0.0)), "nothing asked yet");
        w.restart(&at(0.0));
        w.goal = Some(at(1.0));
        assert!(w.open(&at(0.2)) && w.open(&at(0.3)));
        assert!(!w.open(&at(0.35)), "past 30 % of the way");
        // A new goal further out: the way is measured to it.
        w.goal = Some(at(2.0));
        assert!(w.open(&at(0.35)));
        w.restart(&at(0.9));
        assert!(w.open(&at(0.95)), "a new run asks again");
        // A run that need not move stays open, and 1 never closes.
        w.goal = Some(at(0.9));
        assert!(w.open(&at(0.9)), "no way to go");
        let mut always = AskWindow::new(1.0).unwrap();
        always.restart(&at(0.0));
        always.goal = Some(at(1.0));
        assert!(always.open(&at(1.0)));
        assert!(AskWindow::new(1.5).is_err() && AskWindow::new(f64::NAN).is_err());
    }

    #[test]
    fn a_symmetric_wrist_beyond_its_limit_turns_half_a_turn_back_inside() {
        let mut q = [0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 3.0, 0.04, 0.04];
        let pi = std::f64::consts::PI;
        assert!((onto_limits(q, &limits(), true)[WRIST] - (3.0 - pi)).abs() < 1e-12);
        q[WRIST] = -3.2;
        assert!((onto_limits(q, &limits(), true)[WRIST] - (-3.2 + pi)).abs() < 1e-12);
        // A plain model's wrist is its answer: put on the limit within the slack, else
        // left for the executor to refuse.
        q[WRIST] = 2.9 + CLAMP_ARM_RAD / 2.0;
        assert_eq!(onto_limits(q, &limits(), false)[WRIST], 2.9);
        q[WRIST] = 3.2;
        assert_eq!(onto_limits(q, &limits(), false)[WRIST], 3.2);
        // Inside, nothing moves; a finger just beyond its limit goes onto it.
        q[WRIST] = 1.0;
        q[7] = 0.0405;
        let out = onto_limits(q, &limits(), true);
        assert_eq!(out[WRIST], 1.0);
        assert_eq!(out[7], 0.04);
    }

    #[test]
    fn a_temporal_ensemble_weighs_older_answers_more_and_forgets_them_at_reset() {
        let mut e = Ensemble::new(0.0).unwrap();
        assert_eq!(e.add([1.0; 9]), [1.0; 9]);
        assert_eq!(e.add([3.0; 9]), [2.0; 9]);
        // A non-finite answer passes through and leaves the mean alone.
        assert!(e.add([f64::NAN; 9])[0].is_nan());
        assert_eq!(e.add([5.0; 9]), [3.0; 9]);
        e.reset();
        assert_eq!(e.add([7.0; 9]), [7.0; 9]);
        // With a decay the second answer weighs exp(-1) of the first.
        let mut e = Ensemble::new(1.0).unwrap();
        e.add([0.0; 9]);
        let w = (-1.0f64).exp();
        assert!((e.add([1.0; 9])[3] - w / (1.0 + w)).abs() < 1e-12);
        assert!(Ensemble::new(-0.1).is_err() && Ensemble::new(f64::NAN).is_err());
    }

    #[test]
    fn a_hand_answered_past_open_or_closed_is_the_open_or_closed_hand_within_half_its_travel() {
        let mut q = [0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 1.0, 0.0456, -0.003];
        let out = onto_limits(q, &limits(), false);
        assert_eq!((out[7], out[8]), (0.04, 0.0));
        // Further out than half the travel: left for the executor to refuse.
        q[7] = 0.065;
        q[8] = -0.025;
        let out = onto_limits(q, &limits(), false);
        assert_eq!((out[7], out[8]), (0.065, -0.025));
    }
}
