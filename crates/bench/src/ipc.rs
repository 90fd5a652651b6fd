//! The IPC latency benchmark.
//!
//! This process is the subscriber; for every (transport, image size) it starts a publisher
//! as a second OS process (`dpdl-bench ipc-publisher`). The publisher sends `warmup + count`
//! RGB8 frames at a fixed rate, filling each frame first and taking its CLOCK_MONOTONIC
//! timestamp just before the send; the subscriber takes its own timestamp as soon as the
//! frame is available to it, so latency = receive - send on one clock. Frames carry a
//! pattern that depends on their sequence number, and the subscriber spot-checks it, so a
//! transport cannot "win" by delivering stale bytes.
//!
//! Transports:
//! - `iox2-waitset`: iceoryx2 zero-copy, the subscriber blocked on a WaitSet;
//! - `iox2-poll`: iceoryx2 zero-copy, the subscriber spinning on `receive()`;
//! - `iox2-rate-aware`: iceoryx2 zero-copy; the subscriber sleeps until shortly before the
//!   next frame is due (the stream's rate is known), polls briefly, and blocks on the
//!   WaitSet if the frame is late;
//! - `uds-copy`: the frame copied through a Unix stream socket (no shared memory).

use anyhow::{Context, Result, bail, ensure};
use clap::{Args, ValueEnum};
use dpdl_rt::{
    Clock, LatencyHistogram, MonotonicClock, Pipeline, RateLoop, monotonic_ns, shutdown,
};
use iceoryx2::prelude::*;
use serde::Serialize;
use shm_types::{ImageEncoding, ImageHeader};
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The benchmark's own image topic (under a per-run prefix).
const FRAMES: shm_types::Topic<shm_types::Image> = shm_types::Topic::stream("bench/frames");
/// Frames sent before measuring (connection set-up, page faults, caches).
const WARMUP: u64 = 20;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Transport {
    #[value(name = "iox2-waitset")]
    #[serde(rename = "iox2-waitset")]
    Iox2Waitset,
    #[value(name = "iox2-poll")]
    #[serde(rename = "iox2-poll")]
    Iox2Poll,
    #[value(name = "iox2-rate-aware")]
    #[serde(rename = "iox2-rate-aware")]
    Iox2RateAware,
    #[value(name = "uds-copy")]
    #[serde(rename = "uds-copy")]
    UdsCopy,
}

impl Transport {
    fn name(self) -> &'static str {
        match self {
            Transport::Iox2Waitset => "iox2-waitset",
            Transport::Iox2Poll => "iox2-poll",
            Transport::Iox2RateAware => "iox2-rate-aware",
            Transport::UdsCopy => "uds-copy",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Size {
    width: u32,
    height: u32,
}

fn parse_size(s: &str) -> Result<Size, String> {
    let (w, h) = s
        .split_once('x')
        .ok_or_else(|| format!("expected WIDTHxHEIGHT, got {s:?}"))?;
    let px = |v: &str| {
        v.trim()
            .parse::<u32>()
            .ok()
            .filter(|p| (1..=8192).contains(p))
            .ok_or_else(|| format!("expected a pixel count 1..=8192 in {s:?}"))
    };
    Ok(Size {
        width: px(w)?,
        height: px(h)?,
    })
}

#[derive(Debug, Args)]
pub struct IpcArgs {
    /// Image sizes, RGB8.
    #[arg(long, value_delimiter = ',', value_parser = parse_size,
          default_value = "64x64,256x256,640x480,1280x720")]
    sizes: Vec<Size>,
    /// Transports to measure.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "iox2-waitset,iox2-poll,iox2-rate-aware,uds-copy"
    )]
    transports: Vec<Transport>,
    /// Frames measured per (transport, size).
    #[arg(long, default_value_t = 2000)]
    count: u64,
    /// Frames per second.
    #[arg(long, default_value_t = 100.0)]
    rate_hz: f64,
    /// A smoke run: 300 frames per (transport, size) at 200 Hz.
    #[arg(long)]
    quick: bool,
    /// iox2-rate-aware: start polling at least this long before the next frame is due, us
    /// (more when this machine's timed wake-ups are later than that).
    #[arg(long, default_value_t = 150)]
    rate_aware_lead_us: u64,
    /// iox2-rate-aware: poll until this long after the frame was due, then block, us.
    #[arg(long, default_value_t = 600)]
    rate_aware_poll_us: u64,
    /// Keep the subscriber and the publisher on different CPUs (the subscriber on the last,
    /// the publisher on the first). Unpinned, the scheduler may wake both on one CPU and a
    /// polling subscriber then waits for a context switch; pinned, a blocked subscriber
    /// pays for waking an idle CPU instead. README has both measured.
    #[arg(long)]
    pin: bool,
    /// Also write the results as a JSON array to this file.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct PublisherArgs {
    #[arg(long)]
    transport: Transport,
    #[arg(long)]
    width: u32,
    #[arg(long)]
    height: u32,
    /// Frames to send, warm-up included.
    #[arg(long)]
    frames: u64,
    #[arg(long)]
    rate_hz: f64,
    /// iceoryx2 prefix or Unix socket path.
    #[arg(long)]
    endpoint: String,
    /// CPU to run on.
    #[arg(long)]
    cpu: Option<usize>,
}

/// Restricts the calling process to one CPU.
fn pin_to_cpu(cpu: usize) -> Result<()> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes within it.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    ensure!(
        rc == 0,
        "cannot pin to CPU {cpu}: {}",
        std::io::Error::last_os_error()
    );
    Ok(())
}

/// One row of the results.
#[derive(Debug, Serialize)]
struct Row {
    transport: Transport,
    width: u32,
    height: u32,
    samples: u64,
    p50_us: f64,
    p99_us: f64,
    p999_us: f64,
    max_us: f64,
    lost: u64,
    /// CPU time of the subscriber process over wall time, percent of one core.
    sub_cpu_pct: f64,
}

/// Byte `i` of frame `seq`.
fn pattern(seq: u64, i: usize) -> u8 {
    ((i as u64 + seq) % 251) as u8
}

/// Frame contents for every seq, without a per-byte loop on the send path: frame `seq` is
/// `bytes[seq % 251..][..len]`, copied at memcpy speed.
struct Patterns {
    bytes: Vec<u8>,
    len: usize,
}

impl Patterns {
    fn new(len: usize) -> Self {
        Self {
            bytes: (0..len + 251).map(|i| pattern(0, i)).collect(),
            len,
        }
    }

    fn frame(&self, seq: u64) -> &[u8] {
        let start = (seq % 251) as usize;
        &self.bytes[start..start + self.len]
    }
}

/// Spot-checks a received frame's content against its sequence number.
fn check_frame(seq: u64, pixels: &[u8]) -> Result<()> {
    let n = pixels.len();
    for i in [0, n / 3, n / 2, n.saturating_sub(1)] {
        if n > 0 && pixels[i] != pattern(seq, i) {
            bail!(
                "frame {seq}: byte {i} is {} instead of {}",
                pixels[i],
                pattern(seq, i)
            );
        }
    }
    Ok(())
}

fn cpu_time_ns() -> u64 {
    let mut ru: libc::rusage = unsafe { core::mem::zeroed() };
    // SAFETY: valid out-pointer.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as u64 * 1_000_000_000 + t.tv_usec as u64 * 1_000;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

/// What a subscriber collected.
struct Collected {
    /// The publisher's period, ns.
    period_ns: u64,
    latency: LatencyHistogram,
    measured: u64,
    /// Sequence number of the newest frame.
    last_seq: u64,
    /// Earliest phase seen of the publisher's send schedule: min over frames of
    /// `sent_ns - seq * period`, so one late frame does not shift the expected schedule.
    phase_ns: Option<u64>,
}

impl Collected {
    fn new(period_ns: u64) -> Self {
        Self {
            period_ns,
            latency: LatencyHistogram::new(),
            measured: 0,
            last_seq: 0,
            phase_ns: None,
        }
    }

    fn frame(&mut self, seq: u64, sent_ns: u64, received_ns: u64, pixels: &[u8]) -> Result<()> {
        check_frame(seq, pixels)?;
        self.last_seq = seq;
        // The schedule's phase, for the rate-aware subscriber (the period is known).
        let phase = sent_ns.saturating_sub(seq * self.period_ns);
        self.phase_ns = Some(self.phase_ns.map_or(phase, |p| p.min(phase)));
        if seq >= WARMUP {
            self.latency.record_ns(received_ns.saturating_sub(sent_ns));
            self.measured += 1;
        }
        Ok(())
    }
}

pub fn run(args: &IpcArgs) -> Result<()> {
    let (count, rate_hz) = if args.quick {
        (300, 200.0)
    } else {
        (args.count, args.rate_hz)
    };
    ensure!(count > 0, "--count must be positive");
    ensure!(
        rate_hz > 0.0 && rate_hz.is_finite(),
        "--rate-hz must be positive"
    );
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let pinned = args.pin && cpus >= 2;
    if pinned {
        pin_to_cpu(cpus - 1)?;
    }
    let plan = Plan {
        publisher_cpu: pinned.then_some(0),
        count,
        rate_hz,
        rate_aware: RateAware {
            period_ns: (1e9 / rate_hz) as u64,
            lead_ns: args.rate_aware_lead_us * 1_000,
            poll_ns: args.rate_aware_poll_us * 1_000,
        },
    };
    shutdown::install()?;
    dpdl_rt::clock::minimize_timer_slack();
    let exe = std::env::current_exe().context("locating dpdl-bench")?;
    println!(
        "one-way latency, {count} frames at {rate_hz} Hz per row (+{WARMUP} warm-up), {cpus} cores, {}",
        if pinned {
            format!("subscriber on CPU {}, publisher on CPU 0", cpus - 1)
        } else {
            "not pinned".to_string()
        }
    );
    println!(
        "{:<16} {:>9} {:>7} {:>9} {:>9} {:>9} {:>9} {:>5} {:>8}",
        "transport",
        "size",
        "samples",
        "p50_us",
        "p99_us",
        "p99.9_us",
        "max_us",
        "lost",
        "sub_cpu%"
    );
    let mut rows = Vec::new();
    for (i, size) in args.sizes.iter().enumerate() {
        for (j, &transport) in args.transports.iter().enumerate() {
            if shutdown::requested() {
                bail!("interrupted");
            }
            let endpoint = match transport {
                Transport::UdsCopy => std::env::temp_dir()
                    .join(format!("dpdl-bench-{}-{i}-{j}.sock", std::process::id()))
                    .display()
                    .to_string(),
                _ => format!("dpdl-bench-{}-{i}-{j}", std::process::id()),
            };
            let row = measure(&exe, transport, *size, &plan, &endpoint).with_context(|| {
                format!("{} at {}x{}", transport.name(), size.width, size.height)
            })?;
            println!(
                "{:<16} {:>9} {:>7} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>5} {:>8.1}",
                transport.name(),
                format!("{}x{}", row.width, row.height),
                row.samples,
                row.p50_us,
                row.p99_us,
                row.p999_us,
                row.max_us,
                row.lost,
                row.sub_cpu_pct
            );
            rows.push(row);
        }
    }
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&rows)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn spawn_publisher(
    exe: &std::path::Path,
    transport: Transport,
    size: Size,
    plan: &Plan,
    endpoint: &str,
) -> Result<Child> {
    let mut cmd = Command::new(exe);
    cmd.arg("ipc-publisher")
        .args(["--transport", transport.name()])
        .args(["--width", &size.width.to_string()])
        .args(["--height", &size.height.to_string()])
        .args(["--frames", &(WARMUP + plan.count).to_string()])
        .args(["--rate-hz", &plan.rate_hz.to_string()])
        .args(["--endpoint", endpoint])
        .stdin(Stdio::null());
    if let Some(cpu) = plan.publisher_cpu {
        cmd.args(["--cpu", &cpu.to_string()]);
    }
    cmd.spawn().context("starting the publisher process")
}

/// What every row of a run shares.
struct Plan {
    /// CPU for the publisher process, if pinned.
    publisher_cpu: Option<usize>,
    count: u64,
    rate_hz: f64,
    rate_aware: RateAware,
}

/// The iox2-rate-aware subscriber's schedule.
#[derive(Clone, Copy)]
struct RateAware {
    period_ns: u64,
    /// Start polling at least this long before a frame is due.
    lead_ns: u64,
    /// Give up polling this long after it was due, and block.
    poll_ns: u64,
}

fn measure(
    exe: &std::path::Path,
    transport: Transport,
    size: Size,
    plan: &Plan,
    endpoint: &str,
) -> Result<Row> {
    let count = plan.count;
    let wall0 = monotonic_ns();
    let cpu0 = cpu_time_ns();
    let collected = match transport {
        Transport::UdsCopy => {
            let _ = std::fs::remove_file(endpoint);
            let listener =
                UnixListener::bind(endpoint).with_context(|| format!("binding {endpoint}"))?;
            let mut child = spawn_publisher(exe, transport, size, plan, endpoint)?;
            let result = receive_uds(&listener, size, plan.rate_aware.period_ns);
            let _ = std::fs::remove_file(endpoint);
            finish_child(&mut child)?;
            result?
        }
        _ => {
            let pipeline = Pipeline::new(endpoint, "bench-subscriber")?;
            let reader = pipeline.image_reader(FRAMES, dpdl_rt::ports::MAX_QUEUE)?;
            let mut child = spawn_publisher(exe, transport, size, plan, endpoint)?;
            let result = receive_iox(&pipeline, &reader, transport, &mut child, plan.rate_aware);
            finish_child(&mut child)?;
            result?
        }
    };
    let wall = monotonic_ns() - wall0;
    let cpu = cpu_time_ns() - cpu0;
    let s = collected.latency.summary();
    Ok(Row {
        transport,
        width: size.width,
        height: size.height,
        samples: s.samples,
        p50_us: s.p50_us,
        p99_us: s.p99_us,
        p999_us: s.p999_us,
        max_us: s.max_us,
        lost: count.saturating_sub(collected.measured),
        sub_cpu_pct: 100.0 * cpu as f64 / wall.max(1) as f64,
    })
}

fn finish_child(child: &mut Child) -> Result<()> {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if let Some(status) = child.try_wait()? {
            ensure!(status.success(), "the publisher process failed: {status}");
            return Ok(());
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            bail!("the publisher process did not finish");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn receive_iox(
    pipeline: &Pipeline,
    reader: &dpdl_rt::ImageReader,
    transport: Transport,
    child: &mut Child,
    rate_aware: RateAware,
) -> Result<Collected> {
    let mut got = Collected::new(rate_aware.period_ns);
    let waitset = pipeline.waitset()?;
    let _guard = waitset.attach_notification(reader)?;
    // Drains everything queued; returns whether anything came.
    let drain = |got: &mut Collected| -> Result<bool> {
        let mut any = false;
        while let Some(sample) = reader.receive()? {
            let now = monotonic_ns();
            let h = sample.header().header;
            got.frame(h.seq, h.publish_ns, now, sample.pixels())?;
            any = true;
        }
        Ok(any)
    };
    let block = |timeout: Duration| -> Result<()> {
        waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
            .map_err(|e| anyhow::anyhow!("WaitSet: {e:?}"))?;
        reader.clear_events()?;
        Ok(())
    };
    let mut polls = 0u64;
    let mut wake = dpdl_rt::WakeLateness::new();
    loop {
        if shutdown::requested() {
            bail!("interrupted");
        }
        match transport {
            Transport::Iox2Waitset => {
                block(Duration::from_millis(100))?;
                drain(&mut got)?;
            }
            Transport::Iox2Poll => {
                if !drain(&mut got)? {
                    core::hint::spin_loop();
                }
            }
            Transport::Iox2RateAware => {
                // Sleep until shortly before the next frame is due, then poll briefly.
                let mut polled_one = false;
                if let Some(phase) = got.phase_ns {
                    let due = phase + (got.last_seq + 1) * rate_aware.period_ns;
                    let wake_at = due.saturating_sub(wake.lead_ns(rate_aware.lead_ns));
                    if MonotonicClock.sleep_until(wake_at) == dpdl_rt::Wake::Reached {
                        wake.record(monotonic_ns().saturating_sub(wake_at));
                    }
                    let give_up = due + rate_aware.poll_ns;
                    while monotonic_ns() < give_up {
                        if drain(&mut got)? {
                            polled_one = true;
                            reader.clear_events()?;
                            break;
                        }
                        core::hint::spin_loop();
                    }
                }
                if !polled_one {
                    // Late (or first) frame: block for it instead of burning the core.
                    block(Duration::from_millis(100))?;
                    drain(&mut got)?;
                }
            }
            Transport::UdsCopy => unreachable!("not an iceoryx2 transport"),
        }
        polls += 1;
        // Checking the child costs a syscall: do it rarely while polling.
        if (transport != Transport::Iox2Poll || polls.is_multiple_of(4096))
            && child.try_wait()?.is_some()
        {
            drain(&mut got)?;
            return Ok(got);
        }
    }
}

fn receive_uds(listener: &UnixListener, size: Size, period_ns: u64) -> Result<Collected> {
    let (mut stream, _) = listener.accept().context("accepting the publisher")?;
    let mut got = Collected::new(period_ns);
    let mut head = [0u8; 16];
    let mut pixels = vec![0u8; size.width as usize * size.height as usize * 3];
    loop {
        match stream.read_exact(&mut head) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(got),
            Err(e) => return Err(e).context("reading a frame header"),
        }
        stream.read_exact(&mut pixels).context("reading a frame")?;
        let now = monotonic_ns();
        let seq = u64::from_le_bytes(head[..8].try_into()?);
        let sent = u64::from_le_bytes(head[8..].try_into()?);
        got.frame(seq, sent, now, &pixels)?;
    }
}

/// The publisher process.
pub fn publish(args: &PublisherArgs) -> Result<()> {
    if let Some(cpu) = args.cpu {
        pin_to_cpu(cpu)?;
    }
    shutdown::install()?;
    dpdl_rt::clock::minimize_timer_slack();
    let meta = ImageHeader::packed(args.width, args.height, ImageEncoding::Rgb8);
    let len = meta.payload_len();
    let patterns = Patterns::new(len);
    let mut rate = RateLoop::new(MonotonicClock, args.rate_hz)?;
    match args.transport {
        Transport::UdsCopy => {
            let mut stream = UnixStream::connect(&args.endpoint)
                .with_context(|| format!("connecting to {}", args.endpoint))?;
            let mut seq = 0;
            while seq < args.frames && !shutdown::requested() {
                if rate.wait().is_none() {
                    continue;
                }
                let mut head = [0u8; 16];
                head[..8].copy_from_slice(&seq.to_le_bytes());
                head[8..].copy_from_slice(&monotonic_ns().to_le_bytes());
                stream.write_all(&head).context("sending a frame header")?;
                stream
                    .write_all(patterns.frame(seq))
                    .context("sending a frame")?;
                seq += 1;
            }
        }
        _ => {
            let pipeline = Pipeline::new(&args.endpoint, "bench-publisher")?;
            let writer = pipeline.image_writer(FRAMES, len)?;
            while writer.next_seq() < args.frames && !shutdown::requested() {
                if rate.wait().is_none() {
                    continue;
                }
                let seq = writer.next_seq();
                writer.publish_from_slice(&meta, patterns.frame(seq))?;
            }
        }
    }
    Ok(())
}
