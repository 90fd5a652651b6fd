//! `dpdl-run`: the supervisor behind `scripts/run-pipeline` and `scripts/eval`.
//!
//! `dpdl-run [--task T --seed N --mode M ...]` runs one episode: it starts the four roles
//! of the graph in the pipeline configuration (`[roles.*]`, in the order it gives: the sim
//! last),
//! shows the operators as the arbiter chooses them with the predicates that changed, and
//! ends on success (the arbiter reports the goal and the world's ground truth agrees), on
//! a failure (a role exits, a timeout) or on Ctrl-C, stopping every role and leaving no
//! shared memory of its prefix behind. Exit status: 0 success, 1 failure, 2 bad arguments.
//!
//! `dpdl-run eval` runs every task over seeded scenes in lockstep, several pipelines at a
//! time with distinct prefixes, and prints the success table.

mod control;
mod episode;
mod launcher;
mod monitor;
mod names;
mod soak;
mod stall;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use dpdl_motion::MotionSettings;
use dpdl_rt::{Mode, PipelineConfig, Refused};
use dpdl_symbolic::ArbiterSettings;
use episode::{Outcome, Progress, Quiet, Spec};
use indicatif::{ProgressBar, ProgressStyle};
use names::{MotionPolicy, Perception};
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

/// The paper's six tasks, in its table's order.
const TASKS: [&str; 6] = [
    "open-drawer",
    "pick-sugar",
    "pick-spam",
    "put-away-sugar",
    "put-away-spam",
    "put-away-both",
];

#[derive(Parser)]
#[command(
    about = "DPDL-RT: run the pipeline on a task, or evaluate it over seeds",
    version
)]
#[command(args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(flatten)]
    run: RunArgs,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Args, Clone)]
struct Common {
    /// Pipeline configuration (roles, rates, prefix).
    #[arg(long, default_value = "config/pipeline.toml")]
    config: PathBuf,
    /// Perception backend.
    #[arg(long, value_enum, default_value_t = Perception::Oracle)]
    perception: Perception,
    /// Motion policy.
    #[arg(long, value_enum, default_value_t = MotionPolicy::Expert)]
    motion: MotionPolicy,
    /// A disturbance scenario: a name in config/scenarios or a file. Its task is the
    /// default task.
    #[arg(long)]
    scenario: Option<String>,
    /// Wall-time limit of one episode, s.
    #[arg(long, default_value_t = 300.0)]
    timeout: f64,
    /// Sim-time limit of one episode, s.
    #[arg(long, default_value_t = 180.0)]
    max_sim_s: f64,
    /// Play a role with this command instead of its `[roles.ROLE] command`: `ROLE=COMMAND` (placeholders
    /// as there), repeatable.
    #[arg(long = "role", value_name = "ROLE=COMMAND")]
    roles: Vec<String>,
}

#[derive(Args, Clone)]
struct RunArgs {
    #[command(flatten)]
    common: Common,
    /// Task (a file in the configured tasks directory, without `.toml`; default: the
    /// scenario's, else put-away-sugar).
    #[arg(long)]
    task: Option<String>,
    /// Scene seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// realtime or lockstep.
    #[arg(long, default_value = "realtime")]
    mode: Mode,
    /// Service prefix (default: `dpdl-run-<pid>`).
    #[arg(long)]
    prefix: Option<String>,
    /// Write the outcome as JSON here.
    #[arg(long)]
    result: Option<PathBuf>,
    /// Record the episode into this MCAP file (the `record` role; opens in Foxglove).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Camera frames recorded per second of sim time (0: every frame).
    #[arg(long, default_value_t = 0.0, requires = "record")]
    record_rate: f64,
    /// Where the roles' logs go (default: target/runs/<prefix>).
    #[arg(long)]
    logs: Option<PathBuf>,
    /// Check this machine instead of running: shared memory, leftovers of dead runs, the
    /// role binaries, the render adapter. Exit 0 when everything is usable.
    #[arg(long)]
    check: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Swap one role of a running pipeline for another command (scripts/swap).
    Swap {
        /// The role: sim, perception, arbiter or motion.
        role: String,
        /// The run's prefix (default: the one run that is going on).
        #[arg(long)]
        prefix: Option<String>,
        /// The new command; placeholders as in the `[roles.*]` commands ({config} {prefix} ...).
        #[arg(last = true, required = true)]
        command: Vec<String>,
    },
    /// One pipeline of long-lived processes runs episodes back to back (scripts/soak):
    /// each a new random scene (the sim is reset by an episode control, no process is
    /// restarted), some with a random teleport; reports the success rate and each
    /// process's resident memory and open file descriptors at the start and the end.
    Soak {
        #[command(flatten)]
        common: Common,
        /// Episodes, back to back.
        #[arg(long, default_value_t = 20)]
        episodes: usize,
        /// Task of every episode.
        #[arg(long, default_value = "put-away-sugar")]
        task: String,
        /// First scene seed (the next ones follow, skipping scenes where the goal holds).
        #[arg(long, default_value_t = 0)]
        first_seed: u64,
        /// realtime or lockstep.
        #[arg(long, default_value = "realtime")]
        mode: Mode,
        /// Share of episodes with a random teleport of one object at 0.5-1.5 s of sim time.
        #[arg(long, default_value_t = 0.5)]
        disturb_share: f64,
        /// Service prefix (default: `dpdl-soak-<pid>`).
        #[arg(long)]
        prefix: Option<String>,
        /// Write the report as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Every task over seeded scenes, in lockstep.
    Eval {
        #[command(flatten)]
        common: Common,
        /// Scenes per task (seeds first-seed .. first-seed + seeds).
        #[arg(long, default_value_t = 20)]
        seeds: u64,
        /// First seed.
        #[arg(long, default_value_t = 0)]
        first_seed: u64,
        /// Tasks, comma-separated (default: the paper's six).
        #[arg(long, value_delimiter = ',')]
        tasks: Vec<String>,
        /// Pipelines run at the same time.
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Write every outcome and the table as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Record expert demonstrations in lockstep over randomized scenes (scripts/collect):
    /// one MCAP per episode and an index.json.
    Collect {
        #[command(flatten)]
        common: Common,
        /// Episodes to record.
        #[arg(long, default_value_t = 20)]
        episodes: usize,
        /// Directory for the episodes and index.json (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Pipelines run at the same time.
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Camera frames recorded per second of sim time (the paper logs at 5 Hz).
        #[arg(long, default_value_t = 5.0)]
        rate: f64,
        /// First seed. Training data comes from seeds >= 1,000,000 (evaluation uses the
        /// seeds below), so the default is the training range's start.
        #[arg(long, default_value_t = TRAINING_FIRST_SEED)]
        first_seed: u64,
        /// Tasks, taken in turn, comma-separated (default: the `--scenario`'s task, else
        /// each object's put-away and pick, and open-drawer: one object handled per episode).
        #[arg(long, value_delimiter = ',')]
        tasks: Vec<String>,
        /// The arbiter holds each change of operator for a random 0..S s of sim time, so
        /// that the demonstrations show the arm at rest at operators' end states (a
        /// perception model never shown a resting arm reads it as moving); 0 turns it off.
        #[arg(long, default_value_t = 1.0, value_name = "S")]
        dwell_max_s: f64,
        /// Let the tasks share scenes (each task takes seeds from the first one on, so one
        /// scene is demonstrated for several tasks). By default every episode gets a scene
        /// of its own: for a given number of episodes, more scenes to learn from.
        #[arg(long)]
        shared_scenes: bool,
    },
}

/// Scene seeds from here on are for training and validation data; evaluation stays below.
const TRAINING_FIRST_SEED: u64 = 1_000_000;
/// Demonstration tasks: never both objects in one task.
const COLLECT_TASKS: [&str; 5] = [
    "put-away-sugar",
    "put-away-spam",
    "open-drawer",
    "pick-sugar",
    "pick-spam",
];

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Command::Swap {
            role,
            prefix,
            command,
        }) => swap(&role, prefix, command),
        Some(Command::Soak {
            common,
            episodes,
            task,
            first_seed,
            mode,
            disturb_share,
            prefix,
            json,
        }) => soak_command(
            &common,
            (episodes, disturb_share),
            (task, first_seed, mode),
            prefix,
            json,
        ),
        Some(Command::Eval {
            common,
            seeds,
            first_seed,
            tasks,
            jobs,
            json,
        }) => eval(&common, seeds, first_seed, tasks, jobs, json),
        Some(Command::Collect {
            common,
            episodes,
            out,
            jobs,
            rate,
            first_seed,
            tasks,
            dwell_max_s,
            shared_scenes,
        }) => collect(
            &common,
            episodes,
            &out,
            jobs,
            (rate, dwell_max_s),
            (first_seed, shared_scenes),
            tasks,
        ),
        None => run_one(&cli.run),
    };
    dpdl_rt::exit::finish("dpdl-run", result)
}

/// The scenario file `--scenario` names (a file, or a name in config/scenarios), and the
/// task it is meant for.
fn scenario(common: &Common) -> Result<Option<(PathBuf, String)>> {
    let Some(name) = &common.scenario else {
        return Ok(None);
    };
    let direct = PathBuf::from(name);
    let path = if direct.is_file() {
        direct
    } else {
        PathBuf::from("config/scenarios").join(format!("{name}.toml"))
    };
    let text = std::fs::read_to_string(&path).map_err(|e| {
        Refused::new(format!(
            "--scenario {name}: cannot read {}: {e}",
            path.display()
        ))
    })?;
    #[derive(serde::Deserialize)]
    struct Head {
        task: String,
    }
    let head: Head =
        toml_task(&text).map_err(|e| Refused::new(format!("{}: {e}", path.display())))?;
    Ok(Some((path, head.task)))
}

fn toml_task<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, String> {
    // Only the `task` key matters here; the disturbance tool checks the rest.
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| e.to_string())?;
    let task = table.get("task").cloned().ok_or("no `task` key")?;
    let mut t = toml::Table::new();
    t.insert("task".into(), task);
    t.try_into().map_err(|e: toml::de::Error| e.to_string())
}

/// The pipeline configuration with the command line's `--role` overrides.
fn load_config(common: &Common) -> Result<PipelineConfig> {
    let mut config =
        PipelineConfig::load(&common.config).map_err(|e| Refused::new(e.to_string()))?;
    // The libraries' own tables, checked before any role starts (each role reads its own).
    config
        .section::<ArbiterSettings>()
        .map_err(|e| Refused::new(e.to_string()))?;
    config
        .section::<MotionSettings>()
        .map_err(|e| Refused::new(e.to_string()))?;
    for r in &common.roles {
        let (role, command) = r
            .split_once('=')
            .ok_or_else(|| Refused::new(format!("--role {r:?}: expected ROLE=COMMAND")))?;
        config
            .roles
            .set(role.trim(), command)
            .map_err(|e| Refused::new(format!("--role: {e}")))?;
    }
    Ok(config)
}

/// Loads the configuration and checks the names a run needs, as usage errors.
fn check(common: &Common, tasks: &[String]) -> Result<PipelineConfig> {
    let config = load_config(common)?;
    let dir = config.section::<ArbiterSettings>()?.tasks_dir(&config.dir);
    for t in tasks {
        if !dir.join(format!("{t}.toml")).exists() {
            return Err(Refused::new(format!(
                "--task: no task {t:?} in {} (known: {})",
                dir.display(),
                TASKS.join(", ")
            ))
            .into());
        }
    }
    if !(common.timeout > 0.0 && common.max_sim_s > 0.0) {
        return Err(Refused::new("--timeout and --max-sim-s must be above 0").into());
    }
    Ok(config)
}

/// Live progress of one episode on the terminal (plain lines when it is not one).
struct Terminal {
    bar: ProgressBar,
}

impl Terminal {
    fn line(&self, line: String) {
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

fn soak_command(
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
    let config = check(common, std::slice::from_ref(&task))?;
    let prefix = prefix.unwrap_or_else(|| format!("dpdl-soak-{}", std::process::id()));
    config.clone().set_prefix(&prefix).map_err(Refused)?;
    let spec = Spec {
        config_path: common.config.clone(),
        task,
        scenario: None,
        record: None,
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
    let options = soak::SoakOptions {
        episodes,
        disturb_share,
    };
    let report = soak::soak(&config, &spec, &options, &progress)?;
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

fn run_one(a: &RunArgs) -> Result<bool> {
    if a.check {
        return preflight(a);
    }
    let scenario = scenario(&a.common)?;
    let task = a
        .task
        .clone()
        .or_else(|| scenario.as_ref().map(|s| s.1.clone()))
        .unwrap_or_else(|| "put-away-sugar".into());
    let config = check(&a.common, std::slice::from_ref(&task))?;
    let prefix = a
        .prefix
        .clone()
        .unwrap_or_else(|| format!("dpdl-run-{}", std::process::id()));
    config.clone().set_prefix(&prefix).map_err(Refused)?;
    let spec = Spec {
        config_path: a.common.config.clone(),
        task,
        scenario: scenario.map(|s| s.0),
        record: a.record.clone().map(|p| (p, a.record_rate)),
        seed: a.seed,
        mode: a.mode,
        perception: a.common.perception,
        motion: a.common.motion,
        log_dir: a
            .logs
            .clone()
            .unwrap_or_else(|| PathBuf::from("target/runs").join(&prefix)),
        prefix,
        timeout_s: a.common.timeout,
        max_sim_s: a.common.max_sim_s,
        dwell_max_s: None,
    };
    let bar = ProgressBar::new_spinner();
    bar.set_style(ProgressStyle::with_template("{spinner} {msg}").context("progress style")?);
    bar.enable_steady_tick(Duration::from_millis(200));
    let progress = Terminal { bar };
    progress.line(format!(
        "DPDL-RT: task {} seed {} in {} mode, perception {}, motion {}, prefix {} (logs in {})",
        spec.task,
        spec.seed,
        spec.mode,
        spec.perception,
        spec.motion,
        spec.prefix,
        spec.log_dir.display()
    ));
    let outcome = episode::run(&config, &spec, &progress)?;
    progress.bar.finish_and_clear();
    println!(
        "{} after {:.2} s of sim time, {:.2} s of wall time ({:.1}x real time), {} operators, {} replans, {} restarts: {}",
        if outcome.success { "SUCCESS" } else { "FAILED" },
        outcome.sim_time_s,
        outcome.wall_time_s,
        outcome.sim_time_s / outcome.wall_time_s.max(1e-9),
        outcome.operators.len(),
        outcome.replans,
        outcome.restarts.len(),
        outcome.reason
    );
    if let Some(path) = &a.result {
        write_json(path, &outcome)?;
    }
    Ok(outcome.success)
}

/// The roles a live swap may replace: those every run plays.
const SWAPPABLE: [&str; 4] = ["sim", "perception", "arbiter", "motion"];

/// Asks the run with `prefix` (default: the one going on) to swap `role` for `command`,
/// over its swap service, and waits for its answer: the new command is ready (exit 0), or
/// the swap was refused and the old process goes on (exit 2, the reason on stderr).
fn swap(role: &str, prefix: Option<String>, command: Vec<String>) -> Result<bool> {
    if !SWAPPABLE.contains(&role) {
        return Err(Refused::new(format!(
            "no role {role:?} to swap (roles: {})",
            SWAPPABLE.join(", ")
        ))
        .into());
    }
    let runs = PathBuf::from("target/runs");
    let prefix = match prefix {
        Some(p) => p,
        None => {
            // The runs going on: a log directory whose prefix has a live `run` node.
            let mut live = Vec::new();
            for e in std::fs::read_dir(&runs).into_iter().flatten().flatten() {
                let name = e.file_name().to_string_lossy().to_string();
                if dpdl_rt::Pipeline::nodes_of(&name)
                    .is_ok_and(|(alive, _)| alive.contains(&format!("{name}/run")))
                {
                    live.push(name);
                }
            }
            match live.as_slice() {
                [one] => one.clone(),
                [] => bail!(
                    "no pipeline run is going on (none under {})",
                    runs.display()
                ),
                many => {
                    return Err(Refused::new(format!(
                        "several runs are going on ({}): pass --prefix",
                        many.join(", ")
                    ))
                    .into());
                }
            }
        }
    };
    // Time for the old process to stop and the new one to become ready by the graph.
    let wait = Duration::from_secs_f64(launcher::STARTUP_TIMEOUT_S + 15.0);
    let (accepted, message) = control::ask(&prefix, role, &command, wait)?;
    if !accepted {
        return Err(Refused::new(message).into());
    }
    println!("{message}");
    Ok(true)
}

/// `--check`: what a run needs from this machine, each item OK or a problem with its fix.
fn preflight(a: &RunArgs) -> Result<bool> {
    let config = load_config(&a.common)?;
    let mut ok = true;
    let mut report = |good: bool, what: String| {
        println!("{} {what}", if good { "ok     " } else { "PROBLEM" });
        ok &= good;
    };
    // Shared memory: iceoryx2 keeps every service's data in /dev/shm.
    let shm = std::path::Path::new("/dev/shm");
    let probe = shm.join(format!("dpdl-check-{}", std::process::id()));
    match std::fs::write(&probe, b"x").and_then(|_| std::fs::remove_file(&probe)) {
        Ok(()) => report(true, "/dev/shm is writable".into()),
        Err(e) => report(
            false,
            format!("/dev/shm is not writable ({e}): iceoryx2 cannot create services"),
        ),
    }
    let frame = (config.camera.width * config.camera.height * 4) as u64;
    // Camera (3 images) with a few samples in flight, plus the small services.
    let need = 3 * frame * 8 + (16 << 20);
    match free_bytes(shm) {
        Some(free) => report(
            free >= need,
            format!(
                "/dev/shm has {} MiB free (a pipeline at {}x{} needs about {} MiB)",
                free >> 20,
                config.camera.width,
                config.camera.height,
                need >> 20
            ),
        ),
        None => report(false, "cannot read the free space of /dev/shm".into()),
    }
    // Leftovers: dead nodes are cleaned by the next run of their prefix, but say so.
    let prefix = a.prefix.clone().unwrap_or_else(|| config.prefix.clone());
    let (alive, dead) = dpdl_rt::Pipeline::nodes_of(&prefix)?;
    report(
        alive.is_empty(),
        if alive.is_empty() {
            format!("no live pipeline uses prefix {prefix:?}")
        } else {
            format!(
                "a live pipeline uses prefix {prefix:?} ({}): stop it or pass another --prefix",
                alive.join(", ")
            )
        },
    );
    if !dead.is_empty() {
        println!(
            "note    {} dead node(s) of prefix {prefix:?} ({}); the next run removes them",
            dead.len(),
            dead.join(", ")
        );
    }
    // The role binaries (the roles' first words).
    let spec = Spec {
        config_path: a.common.config.clone(),
        task: "put-away-sugar".into(),
        seed: 0,
        mode: Mode::Realtime,
        perception: a.common.perception,
        motion: a.common.motion,
        prefix: prefix.clone(),
        timeout_s: 1.0,
        max_sim_s: 1.0,
        log_dir: PathBuf::new(),
        scenario: None,
        record: None,
        dwell_max_s: None,
    };
    for role in launcher::roles_of(&spec) {
        let argv = launcher::command_line(&config, role, &spec)?;
        let exists = launcher::which(&argv[0]);
        report(
            exists,
            format!(
                "roles.{role}: {}{}",
                argv[0],
                if exists {
                    ""
                } else {
                    " not found (scripts/run-pipeline builds it)"
                }
            ),
        );
    }
    // Real-time scheduling of the reaction path, as configured.
    let prio = config.realtime.fifo_priority;
    if prio == 0 {
        report(
            true,
            "realtime.fifo_priority = 0: the normal scheduler".into(),
        );
    } else {
        match dpdl_rt::sched::fifo_permitted(prio) {
            Ok(()) => report(
                true,
                format!("SCHED_FIFO priority {prio} permitted for perception, arbiter, motion"),
            ),
            Err(e) => report(
                false,
                format!(
                    "realtime.fifo_priority = {prio}: {e}; run as root, grant CAP_SYS_NICE or an rtprio limit, or set it to 0"
                ),
            ),
        }
    }
    // The camera's adapter, from the sim itself.
    let sim = launcher::command_line(&config, "sim", &spec)?;
    match std::process::Command::new(&sim[0]).arg("adapter").output() {
        Ok(out) if out.status.success() => {
            let name = String::from_utf8_lossy(&out.stdout).trim().to_string();
            let software =
                name.contains("llvmpipe") || name.contains("lavapipe") || name.contains("Cpu");
            report(
                true,
                format!(
                    "render adapter: {name}{}",
                    if software {
                        " (software rendering: no GPU found; fine for 256x256 at 30 Hz)"
                    } else {
                        ""
                    }
                ),
            );
        }
        Ok(out) => report(
            false,
            format!(
                "no render adapter: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ),
        ),
        Err(e) => report(false, format!("cannot run {} adapter: {e}", sim[0])),
    }
    // The graph the supervisor derives start order, readiness and restarts from.
    println!(
        "the graph ({}, [roles.*]):\n{}",
        a.common.config.display(),
        config.roles.table()
    );
    println!(
        "{}",
        if ok {
            "ready"
        } else {
            "NOT READY: fix the problems above"
        }
    );
    Ok(ok)
}

fn free_bytes(path: &std::path::Path) -> Option<u64> {
    let c = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()).ok()?;
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: statvfs(3) with a valid C string and a zeroed struct it fills in.
    (unsafe { libc::statvfs(c.as_ptr(), &mut s) } == 0)
        .then(|| s.f_bavail as u64 * s.f_frsize as u64)
}

fn write_json(path: &PathBuf, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The spec of a pooled lockstep episode (`kind`: eval, collect): its own prefix per job
/// and its logs under `target/runs/<kind>-<pid>/<task>-<seed>`; no scenario, no recording.
fn pool_spec(common: &Common, kind: &str, job: usize, task: &str, seed: u64) -> Spec {
    let pid = std::process::id();
    Spec {
        config_path: common.config.clone(),
        task: task.to_string(),
        scenario: None,
        record: None,
        seed,
        mode: Mode::Lockstep,
        perception: common.perception,
        motion: common.motion,
        log_dir: PathBuf::from("target/runs")
            .join(format!("{kind}-{pid}"))
            .join(format!("{task}-{seed}")),
        prefix: format!("dpdl-{kind}-{pid}-{job}"),
        timeout_s: common.timeout,
        max_sim_s: common.max_sim_s,
        dwell_max_s: None,
    }
}

/// Runs the lockstep episodes `work` (task, seed), `jobs` at a time, each with the spec
/// `spec(job, task, seed)`, under a progress bar; returns the outcomes (in completion
/// order) and the episodes that could not be run at all.
fn run_pool(
    config: &PipelineConfig,
    work: &[(String, u64)],
    jobs: usize,
    spec: impl Fn(usize, &str, u64) -> Spec + Sync,
) -> Result<(Vec<Outcome>, Vec<String>)> {
    let bar = ProgressBar::new(work.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} episodes, {elapsed} elapsed, ~{eta} left  {msg}",
        )
        .context("progress style")?,
    );
    let bar = &bar;
    let next = AtomicUsize::new(0);
    let outcomes: Mutex<Vec<Outcome>> = Mutex::new(Vec::new());
    let errors: Mutex<Vec<String>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for job in 0..jobs {
            let (next, outcomes, errors, spec) = (&next, &outcomes, &errors, &spec);
            s.spawn(move || {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some((task, seed)) = work.get(i) else {
                        break;
                    };
                    if dpdl_rt::shutdown::requested() {
                        break;
                    }
                    match episode::run(config, &spec(job, task, *seed), &Quiet) {
                        Ok(o) => {
                            if !o.success {
                                bar.println(format!("{task} seed {seed}: FAILED: {}", o.reason));
                            }
                            outcomes.lock().expect("no panics while locked").push(o);
                        }
                        Err(e) => {
                            bar.println(format!("{task} seed {seed}: ERROR: {e:#}"));
                            errors
                                .lock()
                                .expect("no panics while locked")
                                .push(format!("{task} {seed}: {e:#}"));
                        }
                    }
                    bar.inc(1);
                }
            });
        }
    });
    bar.finish_and_clear();
    Ok((
        outcomes.into_inner().expect("threads joined"),
        errors.into_inner().expect("threads joined"),
    ))
}

/// `collect`: demonstrations as MCAP episodes plus an index.
fn collect(
    common: &Common,
    episodes: usize,
    out: &std::path::Path,
    jobs: usize,
    (rate, dwell_max_s): (f64, f64),
    (first_seed, shared_scenes): (u64, bool),
    tasks: Vec<String>,
) -> Result<bool> {
    // As eval: a scenario without --tasks demonstrates the scenario's own task.
    let tasks: Vec<String> = match (scenario(common)?, tasks.is_empty()) {
        (_, false) => tasks,
        (Some((_, t)), true) => vec![t],
        (None, true) => COLLECT_TASKS.iter().map(|s| s.to_string()).collect(),
    };
    let config = check(common, &tasks)?;
    if jobs == 0 || episodes == 0 {
        return Err(Refused::new("--jobs and --episodes must be at least 1").into());
    }
    if !(rate > 0.0 && rate.is_finite()) {
        return Err(Refused::new("--rate must be above 0 (frames per second of sim time)").into());
    }
    if !(dwell_max_s.is_finite() && (0.0..=60.0).contains(&dwell_max_s)) {
        return Err(Refused::new("--dwell-max-s must be within 0..=60 s").into());
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // Tasks in turn, each on the next seed whose scene does not already satisfy its goal:
    // one seed cursor for all tasks (a scene per episode), or one per task (shared scenes).
    let goals: Vec<episode::GoalCheck> = tasks
        .iter()
        .map(|t| episode::GoalCheck::load(&config, t))
        .collect::<Result<_>>()?;
    let mut next_seed = vec![first_seed; if shared_scenes { tasks.len() } else { 1 }];
    let mut work: Vec<(String, u64)> = Vec::new();
    for i in 0..episodes {
        let k = i % tasks.len();
        let cursor = &mut next_seed[if shared_scenes { k } else { 0 }];
        while goals[k].holds_at_start(*cursor) {
            *cursor += 1;
        }
        work.push((tasks[k].clone(), *cursor));
        *cursor += 1;
    }
    let file_of = |task: &str, seed: u64| out.join(format!("{task}-seed{seed:04}.mcap"));
    let t0 = std::time::Instant::now();
    let (outcomes, errors) = run_pool(&config, &work, jobs, |job, task, seed| Spec {
        record: Some((file_of(task, seed), rate)),
        dwell_max_s: (dwell_max_s > 0.0).then_some(dwell_max_s),
        ..pool_spec(common, "collect", job, task, seed)
    })?;
    let wall_s = t0.elapsed().as_secs_f64();
    // Read every episode back: the index says what is really in the files.
    let mut index = Vec::new();
    let mut bytes = Vec::new();
    let mut unreadable = Vec::new();
    for (task, seed) in &work {
        let Some(o) = outcomes.iter().find(|o| &o.task == task && o.seed == *seed) else {
            continue;
        };
        let file = file_of(task, *seed);
        let size = std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0);
        match dpdl_dataset::Episode::open(&file) {
            Ok(ep) => {
                bytes.push(size as f64);
                index.push(serde_json::json!({
                    "file": file.file_name().map(|f| f.to_string_lossy().to_string()),
                    "task": task,
                    "seed": seed,
                    "success": o.success,
                    "reason": o.reason,
                    "frames": ep.frames.len(),
                    "samples": ep.samples(3).len(),
                    "operators": o.operators,
                    "sim_time_s": o.sim_time_s,
                    "wall_time_s": o.wall_time_s,
                    "bytes": size,
                    "drops": ep.drops,
                }));
            }
            Err(e) => unreadable.push(format!("{}: {e}", file.display())),
        }
    }
    let ok = index.iter().filter(|e| e["success"] == true).count();
    let sim_s: f64 = outcomes.iter().map(|o| o.sim_time_s).sum();
    let job_wall_s: f64 = outcomes.iter().map(|o| o.wall_time_s).sum();
    let x_realtime = sim_s / job_wall_s.max(1e-9);
    let median_bytes = median(bytes.clone());
    let summary = serde_json::json!({
        "episodes": index,
        // What made the labels: training keeps the failed episodes of a learned
        // perception's runs, and leaves out the oracle's.
        "perception": common.perception,
        "motion": common.motion,
        "rate_hz": rate,
        "dwell_max_s": dwell_max_s,
        "shared_scenes": shared_scenes,
        "tasks": tasks,
        "succeeded": ok,
        "wall_s": wall_s,
        "jobs": jobs,
        "sim_s": sim_s,
        "x_realtime_per_job": x_realtime,
        "median_bytes": median_bytes,
        "errors": errors,
        "unreadable": unreadable,
    });
    write_json(&out.join("index.json"), &summary)?;
    println!(
        "collected {} episodes into {} ({ok} succeeded; failed ones are kept and flagged in index.json)",
        summary["episodes"].as_array().map_or(0, |a| a.len()),
        out.display()
    );
    println!(
        "  {sim_s:.1} s of sim time in {wall_s:.1} s of wall time with {jobs} job(s): {x_realtime:.1}x real time per job"
    );
    println!(
        "  {:.1} MB per episode (median), {:.1} MB in all, images at {rate} Hz",
        median_bytes / 1e6,
        bytes.iter().sum::<f64>() / 1e6
    );
    for e in errors.iter().chain(&unreadable) {
        println!("  error: {e}");
    }
    if dpdl_rt::shutdown::requested() {
        bail!("interrupted after {} episodes", outcomes.len());
    }
    Ok(errors.is_empty() && unreadable.is_empty())
}

fn eval(
    common: &Common,
    seeds: u64,
    first_seed: u64,
    tasks: Vec<String>,
    jobs: usize,
    json: Option<PathBuf>,
) -> Result<bool> {
    let scenario = scenario(common)?;
    let tasks: Vec<String> = match (&scenario, tasks.is_empty()) {
        (_, false) => tasks,
        (Some((_, t)), true) => vec![t.clone()],
        (None, true) => TASKS.iter().map(|s| s.to_string()).collect(),
    };
    let config = check(common, &tasks)?;
    if jobs == 0 || seeds == 0 {
        return Err(Refused::new("--jobs and --seeds must be at least 1").into());
    }
    // The first `seeds` scenes of each task from `first_seed` on whose sampled start is not
    // already at the goal (open-drawer's goal holds in every scene sampled with the drawer
    // open and the arm near its driving posture).
    let mut work: Vec<(String, u64)> = Vec::new();
    let mut skipped: Vec<serde_json::Value> = Vec::new();
    for t in &tasks {
        let goal = episode::GoalCheck::load(&config, t)?;
        let mut seed = first_seed;
        let mut taken = 0;
        while taken < seeds {
            if goal.holds_at_start(seed) {
                skipped.push(serde_json::json!({"task": t, "seed": seed}));
            } else {
                work.push((t.clone(), seed));
                taken += 1;
            }
            seed += 1;
        }
    }
    let (outcomes, errors) = run_pool(&config, &work, jobs, |job, task, seed| Spec {
        scenario: scenario.as_ref().map(|s| s.0.clone()),
        ..pool_spec(common, "eval", job, task, seed)
    })?;
    if dpdl_rt::shutdown::requested() {
        bail!("interrupted after {} episodes", outcomes.len());
    }
    println!(
        "Success over {seeds} seeded scenes per task (lockstep, perception {}, motion {}{}), {} job(s):",
        common.perception,
        common.motion,
        scenario
            .as_ref()
            .map(|s| format!(", scenario {}", s.0.display()))
            .unwrap_or_default(),
        jobs
    );
    if !skipped.is_empty() {
        println!(
            "({} scenes skipped because their goal already held at the start: {})",
            skipped.len(),
            skipped
                .iter()
                .map(|s| format!("{} {}", s["task"].as_str().unwrap_or("?"), s["seed"]))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    println!(
        "{:<16} {:>9} {:>8} {:>12} {:>12} {:>11} {:>12}",
        "task", "success", "rate", "sim s (p50)", "wall s (p50)", "x realtime", "x stepping"
    );
    let mut rows = Vec::new();
    let mut all_ok = errors.is_empty();
    for t in &tasks {
        let of: Vec<&Outcome> = outcomes.iter().filter(|o| &o.task == t).collect();
        let ok = of.iter().filter(|o| o.success).count();
        let sim = median(of.iter().map(|o| o.sim_time_s).collect());
        let wall = median(of.iter().map(|o| o.wall_time_s).collect());
        let speed = median(
            of.iter()
                .map(|o| o.sim_time_s / o.wall_time_s.max(1e-9))
                .collect(),
        );
        // Stepping alone: without the start of the four processes.
        let stepping = median(
            of.iter()
                .map(|o| o.sim_time_s / (o.wall_time_s - o.startup_s).max(1e-9))
                .collect(),
        );
        println!(
            "{t:<16} {:>9} {:>7.0}% {sim:>12.1} {wall:>12.2} {speed:>11.1} {stepping:>12.1}",
            format!("{ok}/{}", of.len()),
            100.0 * ok as f64 / of.len().max(1) as f64
        );
        all_ok &= ok == of.len();
        rows.push(serde_json::json!({
            "task": t, "episodes": of.len(), "successes": ok,
            "sim_time_s_p50": sim, "wall_time_s_p50": wall, "realtime_factor_p50": speed,
            "stepping_realtime_factor_p50": stepping,
        }));
    }
    if let Some(path) = json {
        write_json(
            &path,
            &serde_json::json!({
                "perception": common.perception, "motion": common.motion, "mode": "lockstep",
                "scenario": scenario.as_ref().map(|s| s.0.display().to_string()),
                "seeds": seeds, "first_seed": first_seed, "jobs": jobs,
                "table": rows, "episodes": outcomes, "errors": errors, "skipped_at_goal": skipped,
            }),
        )?;
    }
    Ok(all_ok)
}
