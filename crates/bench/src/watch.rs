//! The live view under load, for the reaction benchmark's `view` variants: `dpdl-view` on
//! the pipeline with one client that subscribes to every channel and reads everything as
//! fast as it comes (what the Foxglove app does), and the view process's CPU time over the
//! measurement.

use anyhow::{Context, Result, bail};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::thread::JoinHandle;
use std::time::Instant;
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket, stream::MaybeTlsStream};

/// What the view cost and what its client got.
#[derive(Debug, Clone, Copy, Default)]
pub struct Watched {
    /// The view process's CPU time over the wall time it ran, % of one core.
    pub view_cpu_percent: f64,
    /// Message-data frames and their bytes the client received.
    pub client_messages: u64,
    pub client_bytes: u64,
    /// Wall time, s.
    pub seconds: f64,
}

/// A running view with its client.
pub struct Watch {
    view: Child,
    client: JoinHandle<(u64, u64)>,
    started: Instant,
    cpu_ticks_at_start: u64,
}

/// User plus system CPU time of `pid`, clock ticks (`/proc/PID/stat` fields 14 and 15).
fn cpu_ticks(pid: u32) -> Result<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))?;
    // The command name (field 2) is in parentheses and may hold spaces.
    let after = stat.rsplit_once(')').context("malformed /proc stat")?.1;
    let fields: Vec<&str> = after.split_whitespace().collect();
    let field = |i: usize| -> Result<u64> {
        Ok(fields.get(i).context("short /proc stat")?.parse::<u64>()?)
    };
    // `after` starts at field 3 (state): utime is field 14, stime 15.
    Ok(field(11)? + field(12)?)
}

impl Watch {
    /// Starts `dpdl-view` (beside `bench`'s own binary) on `prefix` on a free port, and
    /// once it serves, the client.
    pub fn start(bin: &Path, config: &str, prefix: &str, task: &str) -> Result<Self> {
        let mut view = Command::new(bin)
            .args(["--config", config, "--prefix", prefix, "--mode", "realtime"])
            .args(["--task", task, "--bind", "127.0.0.1:0"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("starting {}", bin.display()))?;
        let stderr = view.stderr.take().context("the view's stderr")?;
        let mut lines = BufReader::new(stderr).lines();
        let uri = loop {
            let Some(line) = lines.next() else {
                bail!("dpdl-view ended before it served");
            };
            if let Some(rest) = line?.split("on ws://").nth(1) {
                let addr = rest.split_whitespace().next().unwrap_or_default();
                break format!("ws://{addr}");
            }
        };
        // Keep reading its stderr so it never blocks on a full pipe.
        std::thread::spawn(move || lines.for_each(drop));
        let cpu_ticks_at_start = cpu_ticks(view.id())?;
        let client = std::thread::Builder::new()
            .name("view-client".into())
            .spawn(move || read_everything(&uri).unwrap_or_default())?;
        Ok(Self {
            view,
            client,
            started: Instant::now(),
            cpu_ticks_at_start,
        })
    }

    /// Stops the view (its client then sees the connection close) and says what it cost.
    pub fn finish(mut self) -> Result<Watched> {
        let ticks = cpu_ticks(self.view.id())? - self.cpu_ticks_at_start;
        let seconds = self.started.elapsed().as_secs_f64();
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(self.view.id() as i32, libc::SIGTERM) };
        self.view.wait()?;
        let (client_messages, client_bytes) = self
            .client
            .join()
            .map_err(|_| anyhow::anyhow!("the view client panicked"))?;
        // SAFETY: sysconf has no preconditions.
        let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
        Ok(Watched {
            view_cpu_percent: 100.0 * ticks as f64 / hz / seconds.max(1e-9),
            client_messages,
            client_bytes,
            seconds,
        })
    }
}

/// Connects with Foxglove's subprotocol, subscribes to every advertised channel and reads
/// until the connection ends; returns the message-data frames and bytes received.
fn read_everything(uri: &str) -> Result<(u64, u64)> {
    let mut request = uri.into_client_request()?;
    (request.headers_mut()).insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse()?);
    let (mut ws, _) = tungstenite::connect(request)?;
    let (mut messages, mut bytes, mut next_id) = (0u64, 0u64, 0u32);
    loop {
        match ws.read() {
            Ok(Message::Text(text)) => subscribe(&mut ws, &text, &mut next_id)?,
            Ok(Message::Binary(b)) if b.first() == Some(&1) => {
                messages += 1;
                bytes += b.len() as u64;
            }
            Ok(_) => {}
            Err(_) => return Ok((messages, bytes)),
        }
    }
}

/// Subscribes to the channels an `advertise` message announces.
fn subscribe(
    ws: &mut WebSocket<MaybeTlsStream<std::net::TcpStream>>,
    text: &str,
    next_id: &mut u32,
) -> Result<()> {
    let m: serde_json::Value = serde_json::from_str(text)?;
    if m["op"] != "advertise" {
        return Ok(());
    }
    let subscriptions: Vec<serde_json::Value> = (m["channels"].as_array().into_iter().flatten())
        .map(|c| {
            *next_id += 1;
            serde_json::json!({"id": *next_id, "channelId": c["id"]})
        })
        .collect();
    let msg = serde_json::json!({"op": "subscribe", "subscriptions": subscriptions});
    ws.send(Message::text(msg.to_string()))?;
    Ok(())
}
