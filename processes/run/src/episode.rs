//! One episode: start the four roles, follow the episode over the wire, stop them all.

use crate::names::{MotionPolicy, Perception};
use anyhow::{Context, Result, bail};
use dpdl_codec::OperatorTable;
use dpdl_kitchen::wire::WireState;
use dpdl_kitchen::{GoalLiterals, KitchenConfig, Observation};
use dpdl_rt::{Mode, Pipeline, PipelineConfig, StreamKind, shutdown};
use dpdl_symbolic::ArbiterSettings;
use iceoryx2::prelude::*;
use serde::Serialize;
use shm_types::{JointState, OperatorStatus, PredicateState, WorldTruth, service, topic};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

/// The roles, in the order they are started (the sim last, so that nothing it publishes
/// in lockstep is missed) and stopped (the sim first).
pub const ROLES: [&str; 4] = ["perception", "arbiter", "motion", "sim"];

/// How long the roles before the sim may take to open their output ports, s.
pub const STARTUP_TIMEOUT_S: f64 = 30.0;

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
    pub motion: MotionPolicy,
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
    /// Demonstration pacing: the arbiter holds each change of choice for a random
    /// 0..this many seconds of sim time (`--dwell-max-s`, seeded by the scene seed).
    pub dwell_max_s: Option<f64>,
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
    pub motion: MotionPolicy,
    /// The arbiter reported the goal and the world's ground truth agrees.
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
    facts: Vec<String>,
    /// The ground operators as the wire numbers them (the arbiter's commands decode here).
    operators: OperatorTable,
    /// The ground table's hash: what the arbiter's and perception's messages must carry.
    hash: u64,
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
        let obs = Observation {
            objects: &s.objects,
            tcp: self.panda.tcp_pose(s.base, &s.joints),
            drawer_opening_m: s.drawer_opening_m,
            gripper_opening_m: s.joints[7] + s.joints[8],
            attached: None,
            joints: s.joints,
            joint_velocities: [0.0; 9],
            sightings: None,
        };
        self.unmet_in(&obs).is_empty()
    }

    fn unmet_in(&self, obs: &Observation) -> Vec<String> {
        self.goal.unmet(obs)
    }

    /// The goal literals that do not hold in the world's truth.
    pub fn unmet(&self, wt: &WorldTruth, js: &JointState) -> Vec<String> {
        self.unmet_in(&WireState::new(js, wt).observation())
    }
}

/// A started role.
pub(crate) struct Running {
    pub(crate) role: &'static str,
    pub(crate) child: Child,
    log: PathBuf,
}

impl Running {
    pub(crate) fn pid(&self) -> u32 {
        self.child.id()
    }
}

/// One word of a role's command with the run's placeholders filled in.
pub fn fill(w: &str, spec: &Spec) -> String {
    let scenario = spec
        .scenario
        .as_ref()
        .map(|p| p.display().to_string())
        .unwrap_or_default();
    w.replace("{config}", &spec.config_path.display().to_string())
        .replace("{prefix}", &spec.prefix)
        .replace("{mode}", spec.mode.name())
        .replace("{seed}", &spec.seed.to_string())
        .replace("{task}", &spec.task)
        .replace("{perception}", spec.perception.name())
        .replace("{motion}", spec.motion.name())
        .replace("{scenario}", &scenario)
        .replace(
            "{record}",
            &spec
                .record
                .as_ref()
                .map(|r| r.0.display().to_string())
                .unwrap_or_default(),
        )
        .replace(
            "{record_rate}",
            &spec.record.as_ref().map(|r| r.1).unwrap_or(0.0).to_string(),
        )
}

/// Where `scripts/swap` leaves a request to swap `role` of the run logging into `log_dir`.
pub fn swap_request_path(log_dir: &Path, role: &str) -> PathBuf {
    log_dir.join(format!("swap-{role}.json"))
}

/// The command line of `role`, placeholders filled in.
pub fn command_line(config: &PipelineConfig, role: &str, spec: &Spec) -> Result<Vec<String>> {
    let r = &config.roles;
    let template = match role {
        "sim" => &r.sim,
        "perception" => &r.perception,
        "arbiter" => &r.arbiter,
        "motion" => &r.motion,
        "disturb" => &r.disturb,
        "record" => &r.record,
        other => bail!("no role {other}"),
    };
    let words = shell_words::split(template).with_context(|| {
        format!(
            "roles.{role} in {}: {template:?}",
            spec.config_path.display()
        )
    })?;
    let mut out: Vec<String> = words.iter().map(|w| fill(w, spec)).collect();
    if out.is_empty() {
        bail!("roles.{role} in {} is empty", spec.config_path.display());
    }
    // A learned perception's predicates flicker: its arbiter debounces its decisions.
    if role == "arbiter" && spec.perception.is_learned() {
        let a = config.section::<ArbiterSettings>()?;
        if a.learned_confirm_s > 0.0 {
            out.extend(["--confirm-s".into(), a.learned_confirm_s.to_string()]);
        }
        if a.learned_enter() != a.enter_threshold {
            out.extend(["--enter-threshold".into(), a.learned_enter().to_string()]);
        }
    }
    if role == "arbiter"
        && let Some(max_s) = spec.dwell_max_s
    {
        out.extend([
            "--dwell-max-s".into(),
            max_s.to_string(),
            "--dwell-seed".into(),
            spec.seed.to_string(),
        ]);
    }
    Ok(out)
}

/// Starts `role` with its output in `log`: a fresh log for a first start, appended to for
/// a restart or a swap.
fn start(role: &'static str, argv: &[String], log: &Path, append: bool) -> Result<Running> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(append)
        .truncate(!append)
        .open(log)
        .with_context(|| format!("opening {}", log.display()))?;
    let child = std::process::Command::new(&argv[0])
        .args(&argv[1..])
        .stdin(Stdio::null())
        .stdout(file.try_clone()?)
        .stderr(file)
        .spawn()
        .with_context(|| format!("starting the {role} role: {}", argv.join(" ")))?;
    Ok(Running {
        role,
        child,
        log: log.to_path_buf(),
    })
}

fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// Stops every role: SIGTERM (the sim first), then SIGKILL for any still running after
/// `grace`, then removes what killed ones left in shared memory.
pub(crate) fn stop_all(running: &mut [Running], prefix: &str, grace: Duration) -> Vec<String> {
    let mut notes = Vec::new();
    for r in running.iter_mut().rev() {
        if r.child.try_wait().ok().flatten().is_none() {
            // SAFETY: kill(2) on our own child's pid; no memory is involved.
            unsafe { libc::kill(r.child.id() as i32, libc::SIGTERM) };
        }
    }
    let deadline = Instant::now() + grace;
    for r in running.iter_mut().rev() {
        loop {
            match r.child.try_wait() {
                Ok(Some(_)) => break,
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(10))
                }
                _ => {
                    notes.push(format!("{} did not stop within {grace:?}: killed", r.role));
                    let _ = r.child.kill();
                    let _ = r.child.wait();
                    break;
                }
            }
        }
    }
    match Pipeline::remove_dead_nodes(prefix) {
        Ok(0) => {}
        Ok(n) => notes.push(format!("removed the shared memory of {n} dead node(s)")),
        Err(e) => notes.push(format!("cleaning up dead nodes: {e}")),
    }
    notes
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

/// Waits until the recorder subscribed to the camera (the last port it opens).
fn wait_for_recorder(pipeline: &Pipeline, running: &mut [Running]) -> Result<()> {
    let t0 = Instant::now();
    while pipeline.image_subscribers(topic::CAMERA_RGB)? == 0 {
        for r in running.iter_mut() {
            if let Ok(Some(status)) = r.child.try_wait() {
                bail!(
                    "the {} role exited ({status}) before it was ready; the end of {}:\n{}",
                    r.role,
                    r.log.display(),
                    tail(&r.log, 8)
                );
            }
        }
        if t0.elapsed().as_secs_f64() > STARTUP_TIMEOUT_S {
            bail!(
                "not ready after {STARTUP_TIMEOUT_S} s: record (no subscriber on {})",
                service::CAMERA_RGB
            );
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(())
}

/// Waits until perception, the arbiter and motion each have a publisher on their output
/// service (they open it after their inputs), or fails naming the role that exited or is
/// still missing.
fn wait_for_outputs(
    pipeline: &Pipeline,
    running: &mut [Running],
    progress: &dyn Progress,
) -> Result<()> {
    let t0 = Instant::now();
    let mut said = false;
    loop {
        let missing: Vec<(&str, &str)> = [
            (
                "perception",
                service::PREDICATES,
                pipeline.publishers(topic::PREDICATES)?,
            ),
            (
                "arbiter",
                service::OPERATOR,
                pipeline.publishers(topic::OPERATOR)?,
            ),
            (
                "motion",
                service::JOINT_COMMAND,
                pipeline.publishers(topic::JOINT_COMMAND)?,
            ),
        ]
        .into_iter()
        .filter(|(_, _, n)| *n == 0)
        .map(|(role, service, _)| (role, service))
        .collect();
        if missing.is_empty() {
            return Ok(());
        }
        for r in running.iter_mut() {
            if let Ok(Some(status)) = r.child.try_wait() {
                bail!(
                    "the {} role exited ({status}) before it was ready; the end of {}:\n{}",
                    r.role,
                    r.log.display(),
                    tail(&r.log, 8)
                );
            }
        }
        let waited = t0.elapsed().as_secs_f64();
        if waited > STARTUP_TIMEOUT_S {
            let what: Vec<String> = missing
                .iter()
                .map(|(role, service)| format!("{role} (no publisher on {service})"))
                .collect();
            bail!("not ready after {STARTUP_TIMEOUT_S} s: {}", what.join(", "));
        }
        if waited > 2.0 && !said {
            said = true;
            let roles: Vec<&str> = missing.iter().map(|m| m.0).collect();
            progress.note(format!("waiting for {} to start", roles.join(", ")));
        }
        if shutdown::requested() {
            bail!("interrupted while the roles started");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Starts the roles of `spec` in their order (the recorder first and listening, the sim
/// last once every other role has its output port); on an error stops what started.
pub(crate) fn start_roles(
    config: &PipelineConfig,
    spec: &Spec,
    pipeline: &Pipeline,
    progress: &dyn Progress,
) -> Result<Vec<Running>> {
    let mut running = Vec::new();
    // The disturbance tool, when there is a scenario, starts before the sim (it waits for
    // the sim's first world truth) and may end before the episode does.
    // The recorder, when there is one, starts first and must be listening before the rest
    // (in lockstep nothing is published twice).
    let roles: Vec<&'static str> = spec
        .record
        .iter()
        .map(|_| "record")
        .chain(ROLES.iter().flat_map(|r| match (*r, &spec.scenario) {
            ("sim", Some(_)) => vec!["disturb", "sim"],
            (r, _) => vec![r],
        }))
        .collect();
    for role in roles {
        if role == "sim" {
            // Everything the sim's first tick feeds must be listening and answering by
            // then: in lockstep a frame nobody has subscribed to yet is lost for good, and
            // a role written in a slower-starting language needs longer than ours.
            if let Err(e) = wait_for_outputs(pipeline, &mut running, progress) {
                stop_all(&mut running, &spec.prefix, Duration::from_secs(3));
                return Err(e);
            }
        }
        let argv = command_line(config, role, spec)?;
        match start(
            role,
            &argv,
            &spec.log_dir.join(format!("{role}.log")),
            false,
        ) {
            Ok(r) => running.push(r),
            Err(e) => {
                stop_all(&mut running, &spec.prefix, Duration::from_secs(3));
                return Err(e);
            }
        }
        if role == "record"
            && let Err(e) = wait_for_recorder(pipeline, &mut running)
        {
            stop_all(&mut running, &spec.prefix, Duration::from_secs(3));
            return Err(e);
        }
    }

    Ok(running)
}

/// Starts the roles, follows the episode to its end and stops them.
fn follow(
    config: &PipelineConfig,
    spec: &Spec,
    progress: &dyn Progress,
    goal: &GoalCheck,
) -> Result<Outcome> {
    let pipeline = Pipeline::new(&spec.prefix, "run")?;
    let operators = pipeline.reader(topic::OPERATOR, StreamKind::Queue(64))?;
    let truths = pipeline.reader(topic::WORLD_TRUTH, StreamKind::State)?;
    let joints = pipeline.reader(topic::JOINT_STATE, StreamKind::State)?;
    let predicates = pipeline.reader(topic::PREDICATES, StreamKind::State)?;
    let waitset = pipeline.waitset()?;
    let _on_operator = waitset.attach_notification(&operators)?;

    let t0 = Instant::now();
    let mut running = start_roles(config, spec, &pipeline, progress)?;

    let mut outcome = Outcome {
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
    };
    let mut last: Option<(u32, u32)> = None;
    let mut epoch: Option<u64> = None;
    let mut operators_refused = dpdl_rt::Refusals::new("dpdl-run", "an operator command");
    let mut predicates_refused = dpdl_rt::Refusals::new("dpdl-run", "a predicate state");
    let mut truth: Option<WorldTruth> = None;
    let mut joint: Option<JointState> = None;
    let mut bits: Option<PredicateState> = None;
    let mut bits_at_decision: Option<PredicateState> = None;
    let mut said_disagree = false;
    let mut goal_claimed = false;
    let mut claimed_at_s = 0.0;
    let mut stall = crate::stall::Stall::default();
    let reason = loop {
        if shutdown::requested() {
            break "interrupted".to_string();
        }
        // A live swap (`scripts/swap ROLE -- COMMAND...`): stop the role, start the new
        // command in its place; everything else keeps running.
        for r in running.iter_mut() {
            let request = swap_request_path(&spec.log_dir, r.role);
            let Ok(text) = std::fs::read_to_string(&request) else {
                continue;
            };
            let _ = std::fs::remove_file(&request);
            let words: Vec<String> = match serde_json::from_str::<Vec<String>>(&text) {
                Ok(w) if !w.is_empty() => w,
                _ => {
                    progress.note(format!(
                        "ignoring a malformed swap request for {}: {text:?}",
                        r.role
                    ));
                    continue;
                }
            };
            let argv: Vec<String> = words.iter().map(|w| fill(w, spec)).collect();
            // SAFETY: kill(2) on our own child.
            unsafe { libc::kill(r.child.id() as i32, libc::SIGTERM) };
            let end = Instant::now() + Duration::from_secs(3);
            while r.child.try_wait().ok().flatten().is_none() && Instant::now() < end {
                std::thread::sleep(Duration::from_millis(10));
            }
            if r.child.try_wait().ok().flatten().is_none() {
                let _ = r.child.kill();
                let _ = r.child.wait();
            }
            let cleaned = Pipeline::remove_dead_nodes(&spec.prefix).unwrap_or(0);
            let log = r.log.clone();
            *r = start(r.role, &argv, &log, true)?;
            outcome
                .swaps
                .push(format!("{}: {}", r.role, argv.join(" ")));
            progress.note(format!(
                "swapped the {} role for: {} (removed {cleaned} dead node(s))",
                r.role,
                argv.join(" ")
            ));
        }
        // A role that exited: the finished scenario is fine, a crashed role named in
        // `roles.restart` is started again (after its dead node's shared memory is
        // removed), anything else ends the episode.
        let mut ended = None;
        for r in running.iter_mut() {
            let Ok(Some(status)) = r.child.try_wait() else {
                continue;
            };
            let role = r.role;
            if role == "disturb" && status.success() {
                continue;
            }
            let restarts = outcome
                .restarts
                .iter()
                .filter(|r| r.as_str() == role)
                .count();
            if config.roles.restart.iter().any(|r| r == role) && restarts < MAX_RESTARTS {
                let cleaned = Pipeline::remove_dead_nodes(&spec.prefix).unwrap_or(0);
                progress.note(format!(
                    "the {role} role exited ({status}); restarting it ({} of {MAX_RESTARTS}; removed {cleaned} dead node(s))",
                    restarts + 1
                ));
                let log = r.log.clone();
                let argv = command_line(config, role, spec)?;
                *r = start(role, &argv, &log, true)?;
                outcome.restarts.push(role.to_string());
                continue;
            }
            ended = Some(format!(
                "the {role} role exited ({status}); the end of {}:\n{}",
                r.log.display(),
                tail(&r.log, 8)
            ));
            break;
        }
        if let Some(r) = ended {
            break r;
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
        if let Some(t) = truths.latest()? {
            if truth.is_none() {
                outcome.startup_s = t0.elapsed().as_secs_f64();
            }
            truth = Some(t);
        }
        if let Some(j) = joints.latest()? {
            joint = Some(j);
        }
        // What the supervisor reports comes from the wire too: it takes only messages of
        // the task's own table (a stray writer's garbage is refused and counted).
        if let Some(p) = predicates.latest()? {
            match p.checked(goal.hash, goal.facts.len()) {
                Ok(_) => bits = Some(p),
                Err(why) => {
                    if let Some(line) = predicates_refused.refuse(why) {
                        progress.note(line);
                    }
                }
            }
        }
        let sim_s = truth.map_or(0.0, |t| t.header.sim_time_ns as f64 / 1e9);
        outcome.sim_time_s = sim_s;
        if sim_s > spec.max_sim_s {
            break format!("no success within {:.0} s of sim time", spec.max_sim_s);
        }
        let mut cmds = Vec::new();
        operators.drain(|c| cmds.push(*c))?;
        for c in cmds {
            let decoded = match goal.operators.decode(&c) {
                Ok(d) => d,
                Err(why) => {
                    if let Some(line) = operators_refused.refuse(why) {
                        progress.note(line);
                    }
                    continue;
                }
            };
            if let Some(e) = epoch
                && c.plan_epoch > e
            {
                outcome.replans += c.plan_epoch - e;
            }
            epoch = Some(c.plan_epoch.max(epoch.unwrap_or(0)));
            let key = (c.status, c.operator_index);
            if last == Some(key) {
                continue;
            }
            last = Some(key);
            let status = decoded.status;
            let what = match (status, decoded.op) {
                (OperatorStatus::Running, Some(op)) => op.to_string(),
                (OperatorStatus::Running, None) => "running nothing".into(),
                (OperatorStatus::GoalReached, _) => "goal reached".into(),
                (OperatorStatus::NoPlan, _) => "no plan".into(),
                (OperatorStatus::Idle, _) => "idle".into(),
            };
            goal_claimed = status == OperatorStatus::GoalReached;
            if goal_claimed {
                claimed_at_s = c.header.sim_time_ns as f64 / 1e9;
            }
            if status == OperatorStatus::Running {
                outcome.operators.push(what.clone());
                stall.chosen(&what, c.header.sim_time_ns as f64 / 1e9);
            }
            let changed = changes(&goal.facts, bits_at_decision.as_ref(), bits.as_ref());
            bits_at_decision = bits;
            progress.decision(c.header.sim_time_ns as f64 / 1e9, &what, &changed);
        }
        if !goal_claimed && let Some(why) = stall.check(sim_s) {
            break why;
        }
        if goal_claimed && let (Some(t), Some(j)) = (&truth, &joint) {
            let unmet = goal.unmet(t, j);
            if unmet.is_empty() {
                outcome.success = true;
                outcome.sim_time_s = if said_disagree {
                    t.header.sim_time_ns as f64 / 1e9
                } else {
                    claimed_at_s
                };
                break "goal reached".into();
            }
            if !said_disagree {
                progress.note(format!(
                    "the arbiter reports the goal, but the world's truth disagrees: {}",
                    unmet.join(", ")
                ));
                said_disagree = true;
            }
        }
        progress.status(format!(
            "sim {sim_s:6.2} s  wall {elapsed:5.1} s  {}",
            outcome.operators.last().map_or("starting", |s| s.as_str())
        ));
    };
    outcome.wall_time_s = t0.elapsed().as_secs_f64();
    outcome.reason = reason;
    for n in stop_all(&mut running, &spec.prefix, Duration::from_secs(3)) {
        progress.note(n);
    }
    Ok(outcome)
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
