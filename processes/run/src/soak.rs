//! `dpdl-run soak` (scripts/soak): one pipeline of long-lived processes runs episodes back
//! to back, each a new random scene (the sim is reset by `EpisodeControl`, nothing is
//! restarted), some with a random teleport of an object, and reports the success rate and
//! what the processes hold at the start and the end: resident memory, open file
//! descriptors, and the entries of /dev/shm.

use crate::cli::Common;
use crate::episode::{GoalCheck, Progress, Spec, Terminal};
use crate::launcher::{self, Running};
use anyhow::{Context, Result, bail};
use dpdl_kitchen::KitchenConfig;
use dpdl_rt::{Mode, Refused};
use dpdl_rt::{Pipeline, PipelineConfig, StreamKind, shutdown};
use glam::{DAffine3, DVec3};
use iceoryx2::prelude::*;
use indicatif::{ProgressBar, ProgressStyle};
use rand::{Rng, SeedableRng};
use serde::Serialize;
use shm_types::{
    Disturbance, EpisodeCommand, EpisodeControl, JointState, OperatorCommand, OperatorStatus,
    WorldTruth, topic,
};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// What a soak runs.
pub struct SoakOptions {
    /// Episodes, back to back.
    pub episodes: usize,
    /// Share of episodes with one random teleport of one object, 0..=1.
    pub disturb_share: f64,
}

/// What one process held.
#[derive(Debug, Clone, Serialize)]
pub struct ProcessUse {
    pub role: String,
    pub pid: u32,
    pub rss_kib_start: u64,
    pub rss_kib_end: u64,
    pub fds_start: u64,
    pub fds_end: u64,
}

/// One episode of the soak.
#[derive(Debug, Clone, Serialize)]
pub struct SoakEpisode {
    pub seed: u64,
    pub success: bool,
    pub reason: String,
    pub sim_time_s: f64,
    pub disturbed: bool,
}

/// The soak's report (`--json`).
#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    pub task: String,
    pub mode: dpdl_rt::Mode,
    pub episodes: usize,
    pub successes: usize,
    pub wall_time_s: f64,
    pub processes: Vec<ProcessUse>,
    /// Entries of /dev/shm before the pipeline started and after it stopped (other
    /// programs' segments count too: compare on an otherwise idle machine).
    pub shm_entries_start: usize,
    pub shm_entries_end: usize,
    /// The sim's own count at its exit: control ticks run, and of those the ones that
    /// overran their period (realtime only); `None` when its log has no final line.
    pub sim_ticks: Option<u64>,
    pub sim_overruns: Option<u64>,
    /// Joint commands the sim refused (not finite, beyond the limits or a jump).
    pub sim_commands_refused: Option<u64>,
    pub runs: Vec<SoakEpisode>,
}

/// What the sim counted, from the last line it writes when it stops: `dpdl-sim: stopped
/// at tick T (F frames, C joint commands, ... refused, ..., O overruns)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct SimCounts {
    ticks: u64,
    commands_refused: u64,
    overruns: u64,
}

fn sim_counts(log: &str) -> Option<SimCounts> {
    let line = log
        .lines()
        .rev()
        .find(|l| l.starts_with("dpdl-sim: stopped at tick"))?;
    let ticks = line.split_whitespace().nth(4)?.parse().ok()?;
    // The number before a label, in the list within the parentheses.
    let count = |label: &str| -> Option<u64> {
        let before = &line[..line.find(label)?];
        before.rsplit([' ', '(']).next()?.parse().ok()
    };
    Some(SimCounts {
        ticks,
        commands_refused: count(" joint commands")?,
        overruns: count(" overruns)")?,
    })
}

/// Resident memory (KiB) and open file descriptors of `pid`.
fn usage(pid: u32) -> (u64, u64) {
    let rss = std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse().ok())
        })
        .unwrap_or(0);
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd"))
        .map(|d| d.count() as u64)
        .unwrap_or(0);
    (rss, fds)
}

fn shm_entries() -> usize {
    std::fs::read_dir("/dev/shm")
        .map(|d| d.count())
        .unwrap_or(0)
}

/// A random teleport of object `i` to a free place on the counter.
fn random_teleport(
    scene: &KitchenConfig,
    truth: &WorldTruth,
    id: u64,
    rng: &mut impl Rng,
) -> Disturbance {
    let n = scene.objects.len();
    let i = rng.random_range(0..n);
    let others: Vec<DVec3> = (0..n)
        .filter(|&k| k != i)
        .map(|k| DVec3::from_array(truth.object_pose[k].position_m))
        .collect();
    let pose: DAffine3 = dpdl_disturb::random_counter_pose(scene, i, &others, rng);
    dpdl_disturb::wire::encode(id, &dpdl_disturb::Resolved::Teleport(i, pose))
}

/// Runs the soak: `spec` is episode 0's (its seed the first scene's).
pub fn soak(
    config: &PipelineConfig,
    spec: &Spec,
    options: &SoakOptions,
    progress: &dyn Progress,
) -> Result<SoakReport> {
    let goal = GoalCheck::load(config, &spec.task)?;
    std::fs::create_dir_all(&spec.log_dir)
        .with_context(|| format!("creating {}", spec.log_dir.display()))?;
    Pipeline::remove_dead_nodes(&spec.prefix)?;
    let (alive, _) = Pipeline::nodes_of(&spec.prefix)?;
    if !alive.is_empty() {
        bail!(
            "another pipeline runs with prefix {:?} (nodes {}); stop it or choose another --prefix",
            spec.prefix,
            alive.join(", ")
        );
    }
    // The scenes: the next seeds whose goal does not already hold.
    let mut seeds = Vec::with_capacity(options.episodes);
    let mut seed = spec.seed;
    while seeds.len() < options.episodes {
        if !goal.holds_at_start(seed) {
            seeds.push(seed);
        }
        seed += 1;
    }
    let shm_entries_start = shm_entries();
    let t0 = Instant::now();
    // Every port of this process is gone when `run` returns: the /dev/shm count after it
    // is what the pipeline left.
    let (runs, processes, failure) = run(config, spec, options, progress, &goal, &seeds)?;
    if let Some(why) = failure {
        bail!("the soak ended early: {why}");
    }
    let sim_log = std::fs::read_to_string(spec.log_dir.join("sim.log")).unwrap_or_default();
    let counts = sim_counts(&sim_log);
    Ok(SoakReport {
        task: spec.task.clone(),
        mode: spec.mode,
        episodes: runs.len(),
        successes: runs.iter().filter(|r| r.success).count(),
        wall_time_s: t0.elapsed().as_secs_f64(),
        processes,
        shm_entries_start,
        shm_entries_end: shm_entries(),
        sim_ticks: counts.map(|c| c.ticks),
        sim_overruns: counts.map(|c| c.overruns),
        sim_commands_refused: counts.map(|c| c.commands_refused),
        runs,
    })
}

/// The soak proper: starts the roles, runs the episodes, stops the roles.
type Ran = (Vec<SoakEpisode>, Vec<ProcessUse>, Option<String>);

fn run(
    config: &PipelineConfig,
    spec: &Spec,
    options: &SoakOptions,
    progress: &dyn Progress,
    goal: &GoalCheck,
    seeds: &[u64],
) -> Result<Ran> {
    let scene = KitchenConfig::load(config.scene_file())?;
    let pipeline = Pipeline::new(&spec.prefix, "run")?;
    let operators = pipeline.reader(topic::OPERATOR, StreamKind::Queue(64))?;
    let truths = pipeline.reader(topic::WORLD_TRUTH, StreamKind::State)?;
    let joints = pipeline.reader(topic::JOINT_STATE, StreamKind::State)?;
    let episodes = pipeline.writer(topic::EPISODE)?;
    let disturbances = pipeline.writer(topic::DISTURBANCE)?;
    let waitset = pipeline.waitset()?;
    let _on_operator = waitset.attach_notification(&operators)?;

    let first = Spec {
        seed: seeds[0],
        ..spec.clone()
    };
    let mut running = launcher::start_roles(config, &first, &pipeline, progress)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(spec.seed ^ 0x50A4);
    let mut runs = Vec::new();
    let mut starts: Vec<(u64, u64)> = Vec::new();
    let mut failure = None;
    for (k, &seed) in seeds.iter().enumerate() {
        if shutdown::requested() {
            break;
        }
        if k > 0 {
            next_episode(&episodes, (&truths, &operators), k as u64, seed, &spec.task)?;
        }
        if k == 1 || (k == 0 && options.episodes == 1) {
            // The processes as they are once the pipeline is up and has run an episode.
            starts = running.iter().map(|r| usage(r.pid())).collect();
        }
        let disturb_at_s =
            (rng.random::<f64>() < options.disturb_share).then(|| rng.random_range(0.5..1.5));
        let (run, ended) = follow_one(
            goal,
            spec,
            seed,
            disturb_at_s,
            &scene,
            (&operators, &truths, &joints, &disturbances),
            &waitset,
            &mut running,
            &mut rng,
            k as u64,
        )?;
        progress.note(format!(
            "episode {k} (seed {seed}{}): {} after {:.1} s of sim time: {}",
            if run.disturbed { ", teleport" } else { "" },
            if run.success { "success" } else { "FAILED" },
            run.sim_time_s,
            run.reason
        ));
        runs.push(run);
        let stop = EpisodeControl::new(EpisodeCommand::Stop, k as u64, seed, &spec.task)
            .context("task name too long for EpisodeControl")?;
        episodes.publish(&stop)?;
        if let Some(why) = ended {
            failure = Some(why);
            break;
        }
    }
    let processes = process_use(&running, &starts);
    for n in launcher::stop_all(&mut running, &spec.prefix, Duration::from_secs(3)) {
        progress.note(n);
    }
    Ok((runs, processes, failure))
}

/// Resets the sim to episode `k` on scene `seed` and starts it, once the new scene's world
/// is out (its sim time back at 0); operator commands of the last episode are dropped.
fn next_episode(
    episodes: &dpdl_rt::Writer<EpisodeControl>,
    (truths, operators): (
        &dpdl_rt::Reader<WorldTruth>,
        &dpdl_rt::Reader<OperatorCommand>,
    ),
    k: u64,
    seed: u64,
    task: &str,
) -> Result<()> {
    let control = |command| {
        EpisodeControl::new(command, k, seed, task).context("task name too long for EpisodeControl")
    };
    episodes.publish(&control(EpisodeCommand::Reset)?)?;
    let deadline = Instant::now() + Duration::from_secs(10);
    while truths.latest()?.is_none_or(|t| t.header.sim_time_ns != 0) {
        if Instant::now() > deadline {
            bail!("the sim did not reset to episode {k} (seed {seed}) within 10 s");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    operators.drain(|_| {})?;
    episodes.publish(&control(EpisodeCommand::Start)?)?;
    Ok(())
}

/// Each role's resident memory and open descriptors, at `starts` and now.
fn process_use(running: &[Running], starts: &[(u64, u64)]) -> Vec<ProcessUse> {
    let ends: Vec<(u64, u64)> = running.iter().map(|r| usage(r.pid())).collect();
    running
        .iter()
        .zip(starts.iter().chain(std::iter::repeat(&(0, 0))))
        .zip(&ends)
        .map(|((r, s), e)| ProcessUse {
            role: r.role.to_string(),
            pid: r.pid(),
            rss_kib_start: s.0,
            rss_kib_end: e.0,
            fds_start: s.1,
            fds_end: e.1,
        })
        .collect()
}

type Ports<'a> = (
    &'a dpdl_rt::Reader<OperatorCommand>,
    &'a dpdl_rt::Reader<WorldTruth>,
    &'a dpdl_rt::Reader<JointState>,
    &'a dpdl_rt::Writer<Disturbance>,
);

/// Follows one episode to its goal (claimed by the arbiter and true in the world) or its
/// sim-time limit. The second value is set when the soak cannot go on (a role exited).
#[allow(clippy::too_many_arguments)]
fn follow_one(
    goal: &GoalCheck,
    spec: &Spec,
    seed: u64,
    disturb_at_s: Option<f64>,
    scene: &KitchenConfig,
    (operators, truths, joints, disturbances): Ports,
    waitset: &WaitSet<ipc::Service>,
    running: &mut [Running],
    rng: &mut impl Rng,
    episode: u64,
) -> Result<(SoakEpisode, Option<String>)> {
    let t0 = Instant::now();
    let mut disturbed = false;
    let mut claimed = false;
    let mut sim_s = 0.0;
    let (mut truth, mut joint): (Option<WorldTruth>, Option<JointState>) = (None, None);
    let outcome = |success: bool, reason: String, sim_s: f64, disturbed: bool| SoakEpisode {
        seed,
        success,
        reason,
        sim_time_s: sim_s,
        disturbed,
    };
    loop {
        if shutdown::requested() {
            return Ok((outcome(false, "interrupted".into(), sim_s, disturbed), None));
        }
        for r in running.iter_mut() {
            if let Ok(Some(status)) = r.child.try_wait() {
                let why = format!("the {} role exited ({status})", r.role);
                return Ok((outcome(false, why.clone(), sim_s, disturbed), Some(why)));
            }
        }
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(20),
            )
            .map_err(|e| anyhow::anyhow!("WaitSet: {e:?}"))?;
        if let Some(t) = truths.latest()? {
            truth = Some(t);
        }
        if let Some(j) = joints.latest()? {
            joint = Some(j);
        }
        let (Some(truth), Some(joint)) = (truth, joint) else {
            continue;
        };
        sim_s = truth.header.sim_time_ns as f64 / 1e9;
        operators.drain(|c| {
            if let Ok(d) = goal.operators().decode(c) {
                claimed = d.status == OperatorStatus::GoalReached;
            }
        })?;
        if claimed && goal.unmet(&truth, &joint).is_empty() {
            return Ok((outcome(true, "goal reached".into(), sim_s, disturbed), None));
        }
        if let Some(at) = disturb_at_s
            && !disturbed
            && sim_s >= at
        {
            let d = random_teleport(scene, &truth, 1_000 * (episode + 1), rng);
            disturbances.publish(&d)?;
            disturbed = true;
        }
        if sim_s > spec.max_sim_s {
            let why = format!("no success within {:.0} s of sim time", spec.max_sim_s);
            return Ok((outcome(false, why, sim_s, disturbed), None));
        }
        if t0.elapsed().as_secs_f64() > spec.timeout_s {
            let why = format!("timed out after {:.0} s of wall time", spec.timeout_s);
            return Ok((outcome(false, why, sim_s, disturbed), None));
        }
    }
}

/// `dpdl-run soak`: checks the request, runs the soak, prints its report.
pub fn command(
    common: &Common,
    (episodes, disturb_share): (usize, f64),
    (task, first_seed, mode): (String, u64, Mode),
    prefix: Option<String>,
    json: Option<PathBuf>,
) -> Result<bool> {
    if episodes == 0 {
        return Err(Refused::new("--episodes must be at least 1").into());
    }
    if !(0.0..=1.0).contains(&disturb_share) {
        return Err(Refused::new("--disturb-share must be within 0..=1").into());
    }
    let config = crate::check(common, std::slice::from_ref(&task))?;
    let prefix = prefix.unwrap_or_else(|| format!("dpdl-soak-{}", std::process::id()));
    config.clone().set_prefix(&prefix).map_err(Refused)?;
    let spec = Spec {
        config_path: common.config.clone(),
        task,
        scenario: None,
        record: None,
        view: common.view,
        seed: first_seed,
        mode,
        perception: common.perception,
        motion: common.motion,
        log_dir: PathBuf::from("target/runs").join(&prefix),
        prefix,
        timeout_s: common.timeout,
        max_sim_s: common.max_sim_s,
        dwell_max_s: None,
    };
    let bar = ProgressBar::new_spinner();
    bar.set_style(ProgressStyle::with_template("{spinner} {msg}").context("progress style")?);
    let progress = Terminal { bar };
    progress.line(format!(
        "DPDL-RT soak: {episodes} episodes of {} in {} mode, perception {}, motion {}, prefix {} (logs in {})",
        spec.task,
        spec.mode,
        spec.perception,
        spec.motion,
        spec.prefix,
        spec.log_dir.display()
    ));
    let options = SoakOptions {
        episodes,
        disturb_share,
    };
    let report = soak(&config, &spec, &options, &progress)?;
    progress.bar.finish_and_clear();
    println!(
        "{} of {} episodes succeeded in {:.1} s of wall time",
        report.successes, report.episodes, report.wall_time_s
    );
    println!("  role        pid  RSS KiB start -> end   fds start -> end");
    for p in &report.processes {
        println!(
            "  {:<10} {:>6}  {:>9} -> {:<9}  {:>4} -> {}",
            p.role, p.pid, p.rss_kib_start, p.rss_kib_end, p.fds_start, p.fds_end
        );
    }
    println!(
        "  /dev/shm entries: {} before, {} after",
        report.shm_entries_start, report.shm_entries_end
    );
    if let (Some(ticks), Some(overruns), Some(refused)) = (
        report.sim_ticks,
        report.sim_overruns,
        report.sim_commands_refused,
    ) {
        println!(
            "  sim: {ticks} control ticks, {overruns} overran their period, {refused} joint commands refused"
        );
    }
    if let Some(path) = json {
        std::fs::write(&path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(report.successes == report.episodes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sims_last_line_gives_its_ticks_refusals_and_overruns() {
        let log = "dpdl-sim: started\n\
            dpdl-sim: stopped at tick 2400 (80 frames, 3 joint commands, 1 disturbances and 0 episode controls refused, 2 stale commands of an earlier episode dropped, 7 overruns)\n";
        let c = sim_counts(log).unwrap();
        assert_eq!((c.ticks, c.commands_refused, c.overruns), (2400, 3, 7));
        assert_eq!(sim_counts("dpdl-sim: started\n"), None);
        assert_eq!(sim_counts("dpdl-sim: stopped at tick x (7 overruns)"), None);
    }
}
