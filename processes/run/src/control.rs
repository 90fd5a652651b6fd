//! Live swaps over iceoryx2: `dpdl-run swap` sends a [`SwapRequest`] on the run's
//! request-response service `<prefix>/run/swap` and waits for the [`SwapAnswer`]; the
//! running supervisor serves it between its wake-ups. The service lives in the run's
//! owner-only shared memory, so only its own user can ask (docs/security.md).

use crate::launcher;
use anyhow::{Context, Result, anyhow, bail};
use dpdl_rt::{Pipeline, Refused};
use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use shm_types::{SwapAnswer, SwapRequest, service};
use std::path::PathBuf;
use std::time::{Duration, Instant};

type Ipc = ipc::Service;

/// The supervisor's end of the swap service.
pub struct SwapServer {
    server: Server<Ipc, SwapRequest, (), SwapAnswer, ()>,
}

/// A swap asked for and not answered yet.
pub struct PendingSwap {
    request: ActiveRequest<Ipc, SwapRequest, (), SwapAnswer, ()>,
}

impl PendingSwap {
    /// What was asked.
    pub fn request(&self) -> &SwapRequest {
        self.request.payload()
    }

    /// Answers it; an asker that went away meanwhile is not an error.
    pub fn answer(self, accepted: bool, message: &str) {
        let _ = self.request.send_copy(SwapAnswer::new(accepted, message));
    }
}

type SwapService = iceoryx2::service::port_factory::request_response::PortFactory<
    Ipc,
    SwapRequest,
    (),
    SwapAnswer,
    (),
>;

/// The swap service of `pipeline`'s prefix: created by the supervisor (`create`), only
/// opened by an asker, so that asking a prefix with no run fails instead of waiting.
fn swap_service(pipeline: &Pipeline, create: bool) -> Result<SwapService> {
    let full = pipeline.service_name(service::SWAP);
    let name = ServiceName::new(&full).map_err(|e| anyhow!("{full}: not a service name: {e:?}"))?;
    let builder = pipeline
        .node()
        .service_builder(&name)
        .request_response::<SwapRequest, SwapAnswer>();
    if create {
        builder
            .open_or_create()
            .map_err(|e| anyhow!("{full}: cannot open the swap service: {e:?}"))
    } else {
        builder.open().map_err(|e| {
            anyhow!(
                "no run with prefix {:?} serves swaps ({full}: {e:?})",
                pipeline.prefix()
            )
        })
    }
}

impl SwapServer {
    /// Serves the swap service of `pipeline`'s prefix.
    pub fn open(pipeline: &Pipeline) -> Result<Self> {
        let server = swap_service(pipeline, true)?
            .server_builder()
            .create()
            .map_err(|e| anyhow!("cannot serve swaps: {e:?}"))?;
        Ok(Self { server })
    }

    /// The next swap asked for, if one is waiting.
    pub fn next(&self) -> Result<Option<PendingSwap>> {
        Ok(self
            .server
            .receive()
            .map_err(|e| anyhow!("receiving a swap request: {e:?}"))?
            .map(|request| PendingSwap { request }))
    }
}

/// Asks the run with `prefix` to swap `role` for `words` and waits up to `wait` for its
/// answer: `Ok((accepted, message))`.
pub fn ask(prefix: &str, role: &str, words: &[String], wait: Duration) -> Result<(bool, String)> {
    let request = SwapRequest::new(role, words).with_context(|| {
        format!(
            "the role name or the command is too long for a swap request (at most {} and {} bytes)",
            shm_types::ROLE_NAME_LEN,
            shm_types::SWAP_COMMAND_LEN
        )
    })?;
    let pipeline = Pipeline::new(prefix, &format!("swap-{}", std::process::id()))?;
    let name = pipeline.service_name(service::SWAP);
    let client = swap_service(&pipeline, false)?
        .client_builder()
        .create()
        .map_err(|e| anyhow!("{name}: cannot ask for swaps: {e:?}"))?;
    let pending = client
        .send_copy(request)
        .map_err(|e| anyhow!("{name}: cannot send the swap request: {e:?}"))?;
    if pending.number_of_server_connections() == 0 {
        bail!("no run with prefix {prefix:?} is serving swaps now");
    }
    let end = Instant::now() + wait;
    loop {
        if let Some(r) = pending
            .receive()
            .map_err(|e| anyhow!("{name}: receiving the answer: {e:?}"))?
        {
            let a = r.payload();
            return Ok((a.accepted == 1, a.message()));
        }
        if !pending.is_connected() {
            bail!("the run with prefix {prefix:?} went away before it answered");
        }
        if Instant::now() > end {
            bail!(
                "the run with prefix {prefix:?} did not answer within {} s",
                wait.as_secs()
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The roles a live swap may replace: those every run plays.
const SWAPPABLE: [&str; 4] = ["sim", "perception", "arbiter", "motion"];

/// Asks the run with `prefix` (default: the one going on) to swap `role` for `command`,
/// over its swap service, and waits for its answer: the new command is ready (exit 0), or
/// the swap was refused and the old process goes on (exit 2, the reason on stderr).
pub fn swap(role: &str, prefix: Option<String>, command: Vec<String>) -> Result<bool> {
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
    let (accepted, message) = ask(&prefix, role, &command, wait)?;
    if !accepted {
        return Err(Refused::new(message).into());
    }
    println!("{message}");
    Ok(true)
}
