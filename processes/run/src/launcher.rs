//! Starting, readying, restarting, swapping and stopping the roles of a run, as the
//! pipeline's graph (`[roles.*]` of the configuration, `dpdl_rt::graph`) declares them:
//! roles start in its groups, each group once the one before it is ready, and a role is
//! ready once its process (or a child of it: a wrapper script) has opened the ports the
//! graph declares for it.

use crate::episode::{Progress, Spec};
use anyhow::{Context, Result, bail};
use dpdl_rt::{Pipeline, PipelineConfig, shutdown};
use dpdl_symbolic::ArbiterSettings;
use shm_types::service;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

/// How long a role may take to open the ports that make it ready, s.
pub const STARTUP_TIMEOUT_S: f64 = 30.0;

/// A started role.
pub(crate) struct Running {
    pub(crate) role: &'static str,
    pub(crate) child: Child,
    pub(crate) log: PathBuf,
}

impl Running {
    pub(crate) fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The exit status, once it has exited.
    pub(crate) fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }
}

/// The roles a run of `spec` plays: the four of every run (sim and motion alone when the
/// motion policy takes no operators: no arbiter, no perception), the disturbance tool when
/// it has a scenario, the recorder when it records, the live view when it is asked for.
pub fn roles_of(spec: &Spec) -> Vec<&'static str> {
    let mut roles = match spec.runs_arbiter() {
        true => vec!["sim", "perception", "arbiter", "motion"],
        false => vec!["sim", "motion"],
    };
    if spec.scenario.is_some() {
        roles.push("disturb");
    }
    if spec.record.is_some() {
        roles.push("record");
    }
    if spec.view.is_some() {
        roles.push("view");
    }
    roles
}

/// One word of a role's command with the run's placeholders filled in.
pub fn fill(w: &str, spec: &Spec) -> String {
    let path = |p: Option<&PathBuf>| p.map(|p| p.display().to_string()).unwrap_or_default();
    w.replace("{config}", &spec.config_path.display().to_string())
        .replace("{prefix}", &spec.prefix)
        .replace("{mode}", spec.mode.name())
        .replace("{seed}", &spec.seed.to_string())
        .replace("{task}", &spec.task)
        .replace("{perception}", spec.perception.name())
        .replace("{motion}", spec.motion.name())
        .replace(
            "{operator_source}",
            if spec.runs_arbiter() {
                "arbiter"
            } else {
                "truth"
            },
        )
        .replace("{scenario}", &path(spec.scenario.as_ref()))
        .replace("{record}", &path(spec.record.as_ref().map(|r| &r.0)))
        .replace(
            "{view_bind}",
            &spec.view.map(|a| a.to_string()).unwrap_or_default(),
        )
        .replace(
            "{record_rate}",
            &spec.record.as_ref().map(|r| r.1).unwrap_or(0.0).to_string(),
        )
}

/// The command line of `role`, placeholders filled in.
pub fn command_line(config: &PipelineConfig, role: &str, spec: &Spec) -> Result<Vec<String>> {
    let Some(template) = config.roles.get(role).map(|r| &r.command) else {
        bail!("no role {role}");
    };
    let words = shell_words::split(template).with_context(|| {
        format!(
            "roles.{role}.command in {}: {template:?}",
            spec.config_path.display()
        )
    })?;
    let mut out: Vec<String> = words.iter().map(|w| fill(w, spec)).collect();
    if out.is_empty() {
        bail!(
            "roles.{role}.command in {} is empty",
            spec.config_path.display()
        );
    }
    if role == "arbiter" {
        out.extend(arbiter_flags(config, spec)?);
    }
    Ok(out)
}

/// What a run adds to the arbiter's command: a learned perception's predicates flicker,
/// so its arbiter debounces its decisions; demonstrations are paced.
fn arbiter_flags(config: &PipelineConfig, spec: &Spec) -> Result<Vec<String>> {
    let mut out = Vec::new();
    if spec.perception.is_learned() {
        let a = config.section::<ArbiterSettings>()?;
        if a.learned_confirm_s > 0.0 {
            out.extend(["--confirm-s".into(), a.learned_confirm_s.to_string()]);
        }
        if a.learned_enter() != a.enter_threshold {
            out.extend(["--enter-threshold".into(), a.learned_enter().to_string()]);
        }
    }
    if let Some(max_s) = spec.dwell_max_s {
        out.extend([
            "--dwell-max-s".into(),
            max_s.to_string(),
            "--dwell-seed".into(),
            spec.seed.to_string(),
        ]);
    }
    Ok(out)
}

/// Whether `program` (a role's first word) can be started: a path to a file, or a name
/// found on `PATH`.
pub fn which(program: &str) -> bool {
    let p = Path::new(program);
    if p.components().count() > 1 {
        return p.is_file();
    }
    std::env::var_os("PATH")
        .is_some_and(|paths| std::env::split_paths(&paths).any(|d| d.join(program).is_file()))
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
    let mut command = std::process::Command::new(&argv[0]);
    command
        .args(&argv[1..])
        .stdin(Stdio::null())
        .stdout(file.try_clone()?)
        .stderr(file);
    let supervisor = std::process::id() as libc::pid_t;
    // A role outlives a supervisor that dies without stopping it (SIGKILL, a panic on a
    // closed stdout): the kernel sends it SIGTERM then, and it shuts down as on a clean
    // stop. The signal follows the spawning thread, and every role is stopped before the
    // thread that ran its episode ends.
    // SAFETY: between fork and exec only async-signal-safe calls (prctl, getppid, raise).
    unsafe {
        use std::os::unix::process::CommandExt;
        command.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The supervisor died before the call above: act on it now.
            if libc::getppid() != supervisor {
                libc::raise(libc::SIGTERM);
            }
            Ok(())
        });
    }
    let child = command
        .spawn()
        .with_context(|| format!("starting the {role} role: {}", argv.join(" ")))?;
    Ok(Running {
        role,
        child,
        log: log.to_path_buf(),
    })
}

/// The last `lines` lines of a role's log.
pub(crate) fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// Whether process `pid` is `root` or a descendant of it (a role started by a wrapper
/// script opens its ports from a child process).
fn in_tree(pid: i32, root: u32) -> bool {
    let mut pid = pid;
    for _ in 0..16 {
        if pid == root as i32 {
            return true;
        }
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            return false;
        };
        // "pid (comm) state ppid ...": comm may hold spaces and parentheses.
        let Some(ppid) = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1))
            .and_then(|p| p.parse::<i32>().ok())
        else {
            return false;
        };
        if ppid <= 1 {
            return false;
        }
        pid = ppid;
    }
    false
}

/// The ports the graph declares for `r` that its process has not opened yet
/// (`"no publisher on P/perception/predicates"`); empty once it is ready.
fn missing_ports(config: &PipelineConfig, pipeline: &Pipeline, r: &Running) -> Result<Vec<String>> {
    let Some(spec) = config.roles.get(r.role) else {
        bail!("no role {} in the graph", r.role);
    };
    let mut missing = Vec::new();
    for s in spec.readiness_services() {
        let pids = pipeline.port_pids(s)?;
        let (ports, kind) = if spec.writes(s) {
            (&pids.publishers, "publisher")
        } else {
            (&pids.subscribers, "subscriber")
        };
        if !ports.iter().any(|&p| in_tree(p, r.pid())) {
            missing.push(format!(
                "no {kind} on {}",
                service::name(pipeline.prefix(), s)
            ));
        }
    }
    Ok(missing)
}

/// Waits until every role of `running` named in `group` is ready, or fails naming the
/// role that exited (with the end of its log) or the ports still missing.
fn wait_ready(
    config: &PipelineConfig,
    pipeline: &Pipeline,
    running: &mut [Running],
    group: &[&str],
    progress: &dyn Progress,
) -> Result<()> {
    let t0 = Instant::now();
    let mut said = false;
    loop {
        let mut missing = Vec::new();
        for r in running.iter_mut().filter(|r| group.contains(&r.role)) {
            if let Some(status) = r.exited() {
                bail!(
                    "the {} role exited ({status}) before it was ready; the end of {}:\n{}",
                    r.role,
                    r.log.display(),
                    tail(&r.log, 8)
                );
            }
            let ports = missing_ports(config, pipeline, r)?;
            if !ports.is_empty() {
                missing.push((r.role, ports));
            }
        }
        if missing.is_empty() {
            return Ok(());
        }
        let waited = t0.elapsed().as_secs_f64();
        if waited > STARTUP_TIMEOUT_S {
            let what: Vec<String> = missing
                .iter()
                .map(|(role, ports)| format!("{role} ({})", ports.join(", ")))
                .collect();
            bail!(
                "not ready after {STARTUP_TIMEOUT_S} s: {} (the graph in the configuration declares these ports for it)",
                what.join("; ")
            );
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

/// Starts the roles of `spec` in the graph's order: each group together once the groups
/// before it are ready, the clock role (the sim) last, so that in lockstep nothing its
/// first tick feeds is lost. On an error stops what started.
pub(crate) fn start_roles(
    config: &PipelineConfig,
    spec: &Spec,
    pipeline: &Pipeline,
    progress: &dyn Progress,
) -> Result<Vec<Running>> {
    let mut running = Vec::new();
    let clock = config.roles.clock();
    for group in config.roles.start_order(&roles_of(spec)) {
        let started = (|| {
            for &role in &group {
                let argv = command_line(config, role, spec)?;
                let log = spec.log_dir.join(format!("{role}.log"));
                running.push(start(role, &argv, &log, false)?);
            }
            // The clock's readiness is its first tick, which the supervisor follows.
            if group != [clock] {
                wait_ready(config, pipeline, &mut running, &group, progress)?;
            }
            Ok::<(), anyhow::Error>(())
        })();
        if let Err(e) = started {
            stop_all(&mut running, &spec.prefix, Duration::from_secs(3));
            return Err(e);
        }
    }
    Ok(running)
}

/// Asks `r` to stop (SIGTERM), unless it has exited already.
fn terminate(r: &mut Running) {
    if r.exited().is_none() {
        // SAFETY: kill(2) on our own child's pid; no memory is involved.
        unsafe { libc::kill(r.child.id() as i32, libc::SIGTERM) };
    }
}

/// Waits for `r` to exit until `deadline`, then kills it. Whether it had to be killed.
fn reap(r: &mut Running, deadline: Instant) -> bool {
    while r.exited().is_none() {
        if Instant::now() >= deadline {
            let _ = r.child.kill();
            let _ = r.child.wait();
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    false
}

/// Stops every role (all asked at once, the last started, the clock, first; SIGKILL for
/// any still running after `grace`), then removes what killed ones left in shared memory.
pub(crate) fn stop_all(running: &mut [Running], prefix: &str, grace: Duration) -> Vec<String> {
    let mut notes = Vec::new();
    running.iter_mut().rev().for_each(terminate);
    let deadline = Instant::now() + grace;
    for r in running.iter_mut().rev() {
        if reap(r, deadline) {
            notes.push(format!("{} did not stop within {grace:?}: killed", r.role));
        }
    }
    match Pipeline::remove_dead_nodes(prefix) {
        Ok(0) => {}
        Ok(n) => notes.push(format!("removed the shared memory of {n} dead node(s)")),
        Err(e) => notes.push(format!("cleaning up dead nodes: {e}")),
    }
    notes
}

/// Starts a crashed role again with its configured command (after its dead node's shared
/// memory is removed); its log goes on.
pub(crate) fn restart(config: &PipelineConfig, spec: &Spec, r: &mut Running) -> Result<usize> {
    let cleaned = Pipeline::remove_dead_nodes(&spec.prefix).unwrap_or(0);
    let argv = command_line(config, r.role, spec)?;
    let log = r.log.clone();
    *r = start(r.role, &argv, &log, true)?;
    Ok(cleaned)
}

/// A live swap: checks that the new command can start at all before the running role is
/// stopped (a refused swap loses nothing), then stops it, starts the new command in its
/// place and waits until it is ready by the graph. `Ok(Err(why))`: refused, the old role
/// runs on; `Err`: the new role did not become ready (the episode cannot go on).
pub(crate) fn swap(
    config: &PipelineConfig,
    spec: &Spec,
    pipeline: &Pipeline,
    r: &mut Running,
    argv: &[String],
    progress: &dyn Progress,
) -> Result<std::result::Result<(), String>> {
    let Some(program) = argv.first() else {
        return Ok(Err("the new command is empty".into()));
    };
    if !which(program) {
        return Ok(Err(format!("{program} not found")));
    }
    terminate(r);
    reap(r, Instant::now() + Duration::from_secs(3));
    let cleaned = Pipeline::remove_dead_nodes(&spec.prefix).unwrap_or(0);
    let log = r.log.clone();
    *r = start(r.role, argv, &log, true)?;
    let role = r.role;
    wait_ready(config, pipeline, std::slice::from_mut(r), &[role], progress)?;
    progress.note(format!(
        "swapped the {role} role for: {} (ready; removed {cleaned} dead node(s))",
        argv.join(" ")
    ));
    Ok(Ok(()))
}
