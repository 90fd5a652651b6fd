//! `dpdl-run --check`: what a pipeline needs of this machine, checked before anything
//! starts (shared memory, a free prefix, the role binaries, real-time scheduling, a render
//! adapter), and the graph it would run.

use crate::cli::RunArgs;
use crate::episode::Spec;
use crate::{launcher, load_config};
use anyhow::Result;
use dpdl_rt::{Mode, PipelineConfig};
use std::path::{Path, PathBuf};

/// Prints each check as it is made and whether all were good.
struct Report {
    ok: bool,
}

impl Report {
    fn line(&mut self, good: bool, what: String) {
        println!("{} {what}", if good { "ok     " } else { "PROBLEM" });
        self.ok &= good;
    }
}

/// Runs every check; `Ok(true)` when the machine is ready.
pub fn preflight(a: &RunArgs) -> Result<bool> {
    let config = load_config(&a.common)?;
    let mut report = Report { ok: true };
    shared_memory(&mut report, &config);
    let prefix = a.prefix.clone().unwrap_or_else(|| config.prefix.clone());
    prefix_free(&mut report, &prefix)?;
    // The roles as a run of the configured perception and motion would start them.
    let spec = Spec {
        config_path: a.common.config.clone(),
        task: "put-away-sugar".into(),
        seed: 0,
        mode: Mode::Realtime,
        perception: a.common.perception,
        motion: a.common.motion,
        prefix,
        timeout_s: 1.0,
        max_sim_s: 1.0,
        log_dir: PathBuf::new(),
        scenario: None,
        record: None,
        view: a.common.view,
        dwell_max_s: None,
    };
    for role in launcher::roles_of(&spec) {
        let argv = launcher::command_line(&config, role, &spec)?;
        let exists = launcher::which(&argv[0]);
        let missing = " not found (scripts/run-pipeline builds it)";
        let says = if exists { "" } else { missing };
        report.line(exists, format!("roles.{role}: {}{says}", argv[0]));
    }
    fifo(&mut report, &config);
    adapter(
        &mut report,
        &launcher::command_line(&config, "sim", &spec)?[0],
    );
    // The graph the supervisor derives start order, readiness and restarts from.
    println!(
        "the graph ({}, [roles.*]):\n{}",
        a.common.config.display(),
        config.roles.table()
    );
    let ready = if report.ok {
        "ready"
    } else {
        "NOT READY: fix the problems above"
    };
    println!("{ready}");
    Ok(report.ok)
}

/// iceoryx2 keeps every service's data in /dev/shm: writable, with room for the camera.
fn shared_memory(report: &mut Report, config: &PipelineConfig) {
    let shm = Path::new("/dev/shm");
    let probe = shm.join(format!("dpdl-check-{}", std::process::id()));
    match std::fs::write(&probe, b"x").and_then(|_| std::fs::remove_file(&probe)) {
        Ok(()) => report.line(true, "/dev/shm is writable".into()),
        Err(e) => report.line(
            false,
            format!("/dev/shm is not writable ({e}): iceoryx2 cannot create services"),
        ),
    }
    let (w, h) = (config.camera.width, config.camera.height);
    // Camera (3 images) with a few samples in flight, plus the small services.
    let need = 3 * (w * h * 4) as u64 * 8 + (16 << 20);
    match free_bytes(shm) {
        Some(free) => report.line(
            free >= need,
            format!(
                "/dev/shm has {} MiB free (a pipeline at {w}x{h} needs about {} MiB)",
                free >> 20,
                need >> 20
            ),
        ),
        None => report.line(false, "cannot read the free space of /dev/shm".into()),
    }
}

/// No live pipeline on the prefix; dead nodes are cleaned by its next run, but say so.
fn prefix_free(report: &mut Report, prefix: &str) -> Result<()> {
    let (alive, dead) = dpdl_rt::Pipeline::nodes_of(prefix)?;
    report.line(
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
    Ok(())
}

/// Real-time scheduling of the reaction path, as configured.
fn fifo(report: &mut Report, config: &PipelineConfig) {
    let prio = config.realtime.fifo_priority;
    if prio == 0 {
        return report.line(
            true,
            "realtime.fifo_priority = 0: the normal scheduler".into(),
        );
    }
    match dpdl_rt::sched::fifo_permitted(prio) {
        Ok(()) => report.line(
            true,
            format!("SCHED_FIFO priority {prio} permitted for perception, arbiter, motion"),
        ),
        Err(e) => report.line(
            false,
            format!(
                "realtime.fifo_priority = {prio}: {e}; run as root, grant CAP_SYS_NICE or an rtprio limit, or set it to 0"
            ),
        ),
    }
}

/// The camera's render adapter, as the sim itself (`sim adapter`) finds it.
fn adapter(report: &mut Report, sim: &str) {
    match std::process::Command::new(sim).arg("adapter").output() {
        Ok(out) if out.status.success() => {
            let name = String::from_utf8_lossy(&out.stdout).trim().to_string();
            let software =
                name.contains("llvmpipe") || name.contains("lavapipe") || name.contains("Cpu");
            let note = " (software rendering: no GPU found; fine for 256x256 at 30 Hz)";
            let note = if software { note } else { "" };
            report.line(true, format!("render adapter: {name}{note}"));
        }
        Ok(out) => report.line(
            false,
            format!(
                "no render adapter: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ),
        ),
        Err(e) => report.line(false, format!("cannot run {sim} adapter: {e}")),
    }
}

fn free_bytes(path: &Path) -> Option<u64> {
    let c = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()).ok()?;
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: statvfs(3) with a valid C string and a zeroed struct it fills in.
    (unsafe { libc::statvfs(c.as_ptr(), &mut s) } == 0)
        .then(|| s.f_bavail as u64 * s.f_frsize as u64)
}
