//! Live swaps over iceoryx2: `dpdl-run swap` sends a [`SwapRequest`] on the run's
//! request-response service `<prefix>/run/swap` and waits for the [`SwapAnswer`]; the
//! running supervisor serves it between its wake-ups. The service lives in the run's
//! owner-only shared memory, so only its own user can ask (docs/security.md).

use anyhow::{Context, Result, anyhow, bail};
use dpdl_rt::Pipeline;
use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use shm_types::{SwapAnswer, SwapRequest, service};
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
