//! One episode: start the four roles, follow the episode over the wire, stop them all.

use crate::control::SwapServer;
use crate::launcher;
use crate::monitor::{Event, Monitor};
use crate::names::Perception;
use anyhow::{Context, Result, bail};
use dpdl_codec::OperatorTable;
use dpdl_kitchen::wire::WireState;
use dpdl_kitchen::{GoalLiterals, KitchenConfig, Observation};
use dpdl_motion::PolicyKind;
use dpdl_rt::{Mode, Pipeline, PipelineConfig, StreamKind, shutdown};
use dpdl_symbolic::ArbiterSettings;
use iceoryx2::prelude::*;
use serde::Serialize;
use shm_types::{JointState, WorldTruth, topic};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// A crashed role is restarted at most this many times in one episode.
pub const MAX_RESTARTS: usize = 3;

/// What to run.
#[derive(Debug, Clone)]
pub struct Spec {
    /// The pipeline configuration file.
    pub config_path: PathBuf,
    /// Task name (a file in the tasks directory).
    pub task: String,
    /// Scene seed.
    pub seed: u64,
    /// Realtime or lockstep.
    pub mode: Mode,
    /// Perception backend.
    pub perception: Perception,
    /// Motion policy.
    pub motion: PolicyKind,
    /// Service prefix of this run.
    pub prefix: String,
    /// Give up after this much wall time, s.
    pub timeout_s: f64,
    /// Give up after this much sim time, s.
    pub max_sim_s: f64,
    /// Where each role's output goes (`<role>.log`).
    pub log_dir: PathBuf,
    /// A disturbance scenario to run alongside (the `disturb` role).
    pub scenario: Option<PathBuf>,
    /// Record the episode (the `record` role): the MCAP file and the image rate, Hz of
    /// sim time (0: every frame).
    pub record: Option<(PathBuf, f64)>,
    /// Serve the live view (the `view` role) on this address.
    pub view: Option<std::net::SocketAddr>,
    /// Demonstration pacing: the arbiter holds each change of choice for a random
    /// 0..this many seconds of sim time (`--dwell-max-s`, seeded by the scene seed).
    pub dwell_max_s: Option<f64>,
}

impl Spec {
    /// Whether the arbiter (and perception) run: not for a motion policy that takes no
    /// operators (the single V-TCN), whose success is judged from the world truth alone.
    pub fn runs_arbiter(&self) -> bool {
        self.motion.takes_operators()
    }
}

/// How an episode ended.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    /// Task.
    pub task: String,
    /// Scene seed.
    pub seed: u64,
    /// Realtime or lockstep.
    pub mode: Mode,
    /// Perception backend.
    pub perception: Perception,
    /// Motion policy.
    pub motion: PolicyKind,
    /// The arbiter reported the goal and the world's ground truth agrees (with no
    /// arbiter: the goal held in the world truth, and still held 1 s of sim time later).
    pub success: bool,
    /// Why it ended.
    pub reason: String,
    /// Sim time at the end, s: for a success, that of the arbiter's decision reporting the
    /// goal (in lockstep a function of the seed; the supervisor reads the truth a few ticks
    /// later, however busy the machine is), or, where the truth disagreed with that report
    /// at first (motion finishing a push), that of the first truth seen to agree.
    pub sim_time_s: f64,
    /// Wall time from the first process start to the end, s.
    pub wall_time_s: f64,
    /// Wall time from the first process start to the sim's first world truth (starting
    /// the processes), s.
    pub startup_s: f64,
    /// Operators in the order they were chosen.
    pub operators: Vec<String>,
    /// Times the arbiter re-planned.
    pub replans: u64,
    /// Roles restarted after they crashed, in order.
    pub restarts: Vec<String>,
    /// Live swaps, in order (`role: command`).
    pub swaps: Vec<String>,
    /// The service prefix used.
    pub prefix: String,
}

/// What the supervisor reports while an episode runs.
pub trait Progress {
    /// A new operator (or goal, no plan) was chosen at `sim_s`; `changed` lists the
    /// predicates that changed since the previous choice (`+fact`, `-fact`).
    fn decision(&self, sim_s: f64, what: &str, changed: &[String]);
    /// The live status line.
    fn status(&self, line: String);
    /// Something to say once.
    fn note(&self, line: String);
}

/// Reports nothing (evaluations run many episodes at once).
pub struct Quiet;

impl Progress for Quiet {
    fn decision(&self, _: f64, _: &str, _: &[String]) {}
    fn status(&self, _: String) {}
    fn note(&self, _: String) {}
}

/// The task's goal as ground facts, and how to check it against the world's truth.
pub struct GoalCheck {
    scene: KitchenConfig,
    /// For the TCP of a sampled scene (`holds_at_start`).
    panda: dpdl_kitchen::Panda,
    goal: GoalLiterals,
    pub(crate) facts: Vec<String>,
    /// The ground operators as the wire numbers them (the arbiter's commands decode here).
    operators: OperatorTable,
    /// The ground table's hash: what the arbiter's and perception's messages must carry.
    pub(crate) hash: u64,
}

impl GoalCheck {
    /// Loads the domain, the task and the scene named by `config`.
    pub fn load(config: &PipelineConfig, task: &str) -> Result<Self> {
        let g = config
            .section::<ArbiterSettings>()?
            .task_world(&config.dir, task)?
            .ground;
        let scene = KitchenConfig::load(config.scene_file())?;
        let literals: Vec<_> = g
            .goal
            .literals()
            .map(|(f, positive)| {
                (
                    g.facts[f].predicate.clone(),
                    g.facts[f].args.clone(),
                    positive,
                )
            })
            .collect();
        let goal = GoalLiterals::new(scene.clone(), &literals)
            .with_context(|| format!("the goal of task {task}"))?;
        Ok(Self {
            panda: dpdl_kitchen::Panda::load(scene.urdf_path())?,
            scene,
            goal,
            facts: g.facts.iter().map(|f| f.to_string()).collect(),
            operators: OperatorTable::new(&g),
            hash: g.table_hash(),
        })
    }

    /// The ground operators as the wire numbers them.
    pub fn operators(&self) -> &OperatorTable {
        &self.operators
    }

    /// Whether the goal already holds in the scene of `seed` as sampled (before any physics):
    /// such a scene tests nothing, so evaluations skip it.
    pub fn holds_at_start(&self, seed: u64) -> bool {
        let s = self.scene.sample(seed);
        let obs = Observation::at_start(&s, &self.panda);
        self.unmet_in(&obs).is_empty()
    }

    /// The world truth and joint state of the scene of `seed` as sampled, at `sim_s`
    /// (what the sim's first tick would publish, before any physics): the monitor's tests.
    #[cfg(test)]
    pub(crate) fn start_state(&self, seed: u64, sim_s: f64) -> (WorldTruth, JointState) {
        use dpdl_kitchen::wire::pose;
        let s = self.scene.sample(seed);
        let mut js = JointState {
            position: s.joints,
            ..Default::default()
        };
        js.header.sim_time_ns = (sim_s * 1e9) as u64;
        let mut wt = WorldTruth {
            header: js.header,
            tcp_pose: pose(&self.panda.tcp_pose(s.base, &s.joints)),
            drawer_opening_m: s.drawer_opening_m,
            gripper_opening_m: s.joints[7] + s.joints[8],
            object_count: s.objects.len() as u32,
            attached_object: shm_types::NO_OBJECT,
            ..Default::default()
        };
        for (slot, o) in wt.object_pose.iter_mut().zip(&s.objects) {
            *slot = pose(o);
        }
        (wt, js)
    }

    fn unmet_in(&self, obs: &Observation) -> Vec<String> {
        self.goal.unmet(obs)
    }

    /// The goal literals that do not hold in the world's truth.
    pub fn unmet(&self, wt: &WorldTruth, js: &JointState) -> Vec<String> {
        self.unmet_in(&WireState::new(js, wt).observation())
    }
}

/// One live swap asked over the run's swap service: `Ok(Ok("role: command"))` done,
/// `Ok(Err(why))` refused (the running process goes on). An `Err` is a swap that stopped
/// the old process but whose new one did not become ready.
fn swap_one(
    config: &PipelineConfig,
    spec: &Spec,
    pipeline: &Pipeline,
    running: &mut [launcher::Running],
    request: &shm_types::SwapRequest,
    progress: &dyn Progress,
) -> Result<std::result::Result<String, String>> {
    let (Some(role), Some(words)) = (request.role(), request.words()) else {
        return Ok(Err("a malformed swap request".into()));
    };
    let Some(r) = running.iter_mut().find(|r| r.role == role) else {
        let roles: Vec<&str> = running.iter().map(|r| r.role).collect();
        return Ok(Err(format!(
            "no role {role:?} runs in this episode (roles: {})",
            roles.join(", ")
        )));
    };
    let argv: Vec<String> = words.iter().map(|w| launcher::fill(w, spec)).collect();
    Ok(
        match launcher::swap(config, spec, pipeline, r, &argv, progress)? {
            Ok(()) => Ok(format!("{role}: {}", argv.join(" "))),
            Err(why) => Err(format!(
                "refusing to swap the {role} role for {}: {why}; the running one goes on",
                argv.join(" ")
            )),
        },
    )
}

/// Runs one episode. An `Err` is a setup problem (nothing could be started); a task that
/// fails is an `Ok` outcome with `success: false`.
pub fn run(config: &PipelineConfig, spec: &Spec, progress: &dyn Progress) -> Result<Outcome> {
    let goal = GoalCheck::load(config, &spec.task)?;
    std::fs::create_dir_all(&spec.log_dir)
        .with_context(|| format!("creating {}", spec.log_dir.display()))?;
    // Leftovers of a dead earlier run of this prefix go first; a live one is refused.
    let cleaned = Pipeline::remove_dead_nodes(&spec.prefix)?;
    if cleaned > 0 {
        progress.note(format!(
            "removed the leftovers of {cleaned} dead node(s) of prefix {}",
            spec.prefix
        ));
    }
    let (alive, _) = Pipeline::nodes_of(&spec.prefix)?;
    if !alive.is_empty() {
        bail!(
            "another pipeline runs with prefix {:?} (nodes {}); stop it or choose another --prefix",
            spec.prefix,
            alive.join(", ")
        );
    }
    let outcome = follow(config, spec, progress, &goal)?;
    // Every port of this run is gone now; so should be every node of its prefix.
    let (alive, dead) = Pipeline::nodes_of(&spec.prefix)?;
    if !alive.is_empty() || !dead.is_empty() {
        progress.note(format!(
            "nodes of prefix {} still registered after the run: alive {alive:?}, dead {dead:?}",
            spec.prefix
        ));
    }
    Ok(outcome)
}

/// Starts the roles, follows the episode to its end and stops them.
fn follow(
    config: &PipelineConfig,
    spec: &Spec,
    progress: &dyn Progress,
    goal: &GoalCheck,
) -> Result<Outcome> {
    let pipeline = Pipeline::new(&spec.prefix, "run")?;
    let watched = Watched::open(&pipeline)?;
    let waitset = pipeline.waitset()?;
    let _on_operator = waitset.attach_notification(&watched.operators)?;
    let swaps = SwapServer::open(&pipeline)?;

    let t0 = Instant::now();
    let mut running = launcher::start_roles(config, spec, &pipeline, progress)?;

    let mut outcome = Outcome::of(spec);
    let mut monitor = Monitor::new(goal, spec.max_sim_s);
    if !spec.runs_arbiter() {
        monitor = monitor.judged_by_truth();
    }
    let run = Run {
        config,
        spec,
        pipeline: &pipeline,
        progress,
    };
    let reason = loop {
        if shutdown::requested() {
            break "interrupted".to_string();
        }
        if let Some(why) = run.serve_swaps(&swaps, &mut running, &mut outcome)? {
            break why;
        }
        if let Some(why) = run.check_exits(&mut running, &mut outcome)? {
            break why;
        }
        let elapsed = t0.elapsed().as_secs_f64();
        if elapsed > spec.timeout_s {
            break format!("timed out after {:.0} s of wall time", spec.timeout_s);
        }
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(20),
            )
            .map_err(|e| anyhow::anyhow!("WaitSet: {e:?}"))?;
        let started = monitor.has_truth();
        watched.feed_state(&mut monitor, progress)?;
        if !started && monitor.has_truth() {
            outcome.startup_s = t0.elapsed().as_secs_f64();
        }
        outcome.sim_time_s = monitor.sim_s();
        if let Some(end) = monitor.out_of_time() {
            break end.reason;
        }
        watched.feed_operators(&mut monitor, progress)?;
        let (end, note) = monitor.end();
        report(progress, note);
        if let Some(end) = end {
            outcome.success = end.success;
            outcome.sim_time_s = end.sim_time_s;
            break end.reason;
        }
        progress.status(format!(
            "sim {:6.2} s  wall {elapsed:5.1} s  {}",
            monitor.sim_s(),
            monitor.last_operator().unwrap_or("starting")
        ));
    };
    outcome.operators = std::mem::take(&mut monitor.operators);
    outcome.replans = monitor.replans;
    outcome.wall_time_s = t0.elapsed().as_secs_f64();
    outcome.reason = reason;
    for n in launcher::stop_all(&mut running, &spec.prefix, Duration::from_secs(3)) {
        progress.note(n);
    }
    Ok(outcome)
}

impl Outcome {
    /// An episode of `spec` that has not started yet.
    fn of(spec: &Spec) -> Self {
        Outcome {
            task: spec.task.clone(),
            seed: spec.seed,
            mode: spec.mode,
            perception: spec.perception,
            motion: spec.motion,
            success: false,
            reason: String::new(),
            sim_time_s: 0.0,
            wall_time_s: 0.0,
            startup_s: 0.0,
            operators: Vec::new(),
            replans: 0,
            restarts: Vec::new(),
            swaps: Vec::new(),
            prefix: spec.prefix.clone(),
        }
    }
}

/// The services the supervisor watches an episode on.
struct Watched {
    operators: dpdl_rt::Reader<shm_types::OperatorCommand>,
    truths: dpdl_rt::Reader<WorldTruth>,
    joints: dpdl_rt::Reader<JointState>,
    predicates: dpdl_rt::Reader<shm_types::PredicateState>,
}

impl Watched {
    fn open(pipeline: &Pipeline) -> Result<Self> {
        Ok(Self {
            operators: pipeline.reader(topic::OPERATOR, StreamKind::Queue(64))?,
            truths: pipeline.reader(topic::WORLD_TRUTH, StreamKind::State)?,
            joints: pipeline.reader(topic::JOINT_STATE, StreamKind::State)?,
            predicates: pipeline.reader(topic::PREDICATES, StreamKind::State)?,
        })
    }

    /// The newest truth, joints and predicates into the monitor.
    fn feed_state(&self, monitor: &mut Monitor, progress: &dyn Progress) -> Result<()> {
        if let Some(t) = self.truths.latest()? {
            monitor.truth(t);
        }
        if let Some(j) = self.joints.latest()? {
            monitor.joints(j);
        }
        // What the supervisor reports comes from the wire too: it takes only messages of
        // the task's own table (a stray writer's garbage is refused and counted).
        if let Some(p) = self.predicates.latest()? {
            report(progress, monitor.predicates(p));
        }
        Ok(())
    }

    /// Every operator command since the last call into the monitor, in order.
    fn feed_operators(&self, monitor: &mut Monitor, progress: &dyn Progress) -> Result<()> {
        let mut cmds = Vec::new();
        self.operators.drain(|c| cmds.push(*c))?;
        for c in cmds {
            report(progress, monitor.operator(&c));
        }
        Ok(())
    }
}

/// What an episode's supervision needs at hand.
struct Run<'a> {
    config: &'a PipelineConfig,
    spec: &'a Spec,
    pipeline: &'a Pipeline,
    progress: &'a dyn Progress,
}

impl Run<'_> {
    /// Live swaps (`scripts/swap ROLE -- COMMAND...`, over the run's swap service): stop
    /// the role, start the new command in its place; everything else keeps running. Why
    /// the episode ends, when a swap failed half-way.
    fn serve_swaps(
        &self,
        swaps: &SwapServer,
        running: &mut [launcher::Running],
        outcome: &mut Outcome,
    ) -> Result<Option<String>> {
        while let Some(asked) = swaps.next()? {
            let (config, spec, progress) = (self.config, self.spec, self.progress);
            match swap_one(
                config,
                spec,
                self.pipeline,
                running,
                asked.request(),
                progress,
            ) {
                Ok(Ok(done)) => {
                    asked.answer(true, &format!("swapped {done}"));
                    outcome.swaps.push(done);
                }
                Ok(Err(why)) => {
                    progress.note(why.clone());
                    asked.answer(false, &why);
                }
                Err(e) => {
                    // The old process is gone and the new one is not ready: the episode
                    // ends (its roles are stopped by the caller).
                    let why = format!("a live swap failed: {e:#}");
                    asked.answer(false, &why);
                    return Ok(Some(why));
                }
            }
        }
        Ok(None)
    }

    /// Roles that exited: the finished scenario is fine, a crashed role the graph marks
    /// `restart` is started again, anything else ends the episode (why, then).
    fn check_exits(
        &self,
        running: &mut [launcher::Running],
        outcome: &mut Outcome,
    ) -> Result<Option<String>> {
        for r in running.iter_mut() {
            let Some(status) = r.exited() else {
                continue;
            };
            let role = r.role;
            if role == "disturb" && status.success() {
                continue;
            }
            let restarts = outcome.restarts.iter().filter(|r| *r == role).count();
            let restartable = self.config.roles.get(role).is_some_and(|s| s.restart);
            if restartable && restarts < MAX_RESTARTS {
                let cleaned = launcher::restart(self.config, self.spec, r)?;
                self.progress.note(format!(
                    "the {role} role exited ({status}); restarted it ({} of {MAX_RESTARTS}; removed {cleaned} dead node(s))",
                    restarts + 1
                ));
                outcome.restarts.push(role.to_string());
                continue;
            }
            return Ok(Some(format!(
                "the {role} role exited ({status}); the end of {}:\n{}",
                r.log.display(),
                launcher::tail(&r.log, 8)
            )));
        }
        Ok(None)
    }
}

/// Passes a monitor's event on to the progress report.
fn report(progress: &dyn Progress, event: Option<Event>) {
    match event {
        Some(Event::Decision {
            sim_s,
            what,
            changed,
        }) => progress.decision(sim_s, &what, &changed),
        Some(Event::Note(line)) => progress.note(line),
        None => {}
    }
}

/// Live progress of one episode on the terminal (plain lines when it is not one).
pub struct Terminal {
    pub bar: indicatif::ProgressBar,
}

impl Terminal {
    pub fn line(&self, line: String) {
        if self.bar.is_hidden() {
            println!("{line}");
        } else {
            self.bar.println(line);
        }
    }
}

impl Progress for Terminal {
    fn decision(&self, sim_s: f64, what: &str, changed: &[String]) {
        let mut line = format!("[{sim_s:7.2} s] {what}");
        if !changed.is_empty() {
            line.push_str(&format!("   {}", changed.join(" ")));
        }
        self.line(line);
    }

    fn status(&self, line: String) {
        self.bar.set_message(line);
    }

    fn note(&self, line: String) {
        self.line(format!("note: {line}"));
    }
}
