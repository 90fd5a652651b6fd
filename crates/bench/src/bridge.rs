//! What a Zenoh bridge adds to an image's trip: one prefix ("host A") publishes camera
//! images, a reader there takes the iceoryx2 hop, and two `dpdl-bridge` processes carry
//! them over loopback TCP into a second prefix ("host B"), where another reader takes
//! them. The bridge keeps each image's header, so both readers measure from the same
//! publish stamp; per size, side by side in one run.

use anyhow::{Context, Result, ensure};
use clap::Args;
use dpdl_rt::{LatencyHistogram, LatencySummary, Pipeline, monotonic_ns, shutdown};
use iceoryx2::prelude::*;
use shm_types::{ImageEncoding, ImageHeader, topic};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(Debug, Args)]
pub struct BridgeArgs {
    /// Image sizes, RGB8 (`WIDTHxHEIGHT`).
    #[arg(long, value_delimiter = ',', default_value = "64x64,256x256,640x480")]
    sizes: Vec<String>,
    /// Images measured per size.
    #[arg(long, default_value_t = 300)]
    count: u64,
    /// Images per second.
    #[arg(long, default_value_t = 30.0)]
    rate_hz: f64,
    /// Also measure each size with the link's lossless compression on.
    #[arg(long)]
    compress: bool,
    /// Write the figures as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

struct Bridges(Vec<Child>);

impl Drop for Bridges {
    fn drop(&mut self) {
        for c in &mut self.0 {
            // SAFETY: kill(2) on our own child.
            unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
            let _ = c.wait();
        }
    }
}

/// One size's figures: the direct hop, the bridged trip, and what was lost on the way.
struct Measured {
    size: String,
    compressed: bool,
    direct: LatencySummary,
    bridged: LatencySummary,
    sent: u64,
    bridged_received: u64,
}

fn parse(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s.split_once('x').context("a size is WIDTHxHEIGHT")?;
    Ok((w.trim().parse()?, h.trim().parse()?))
}

/// The two bridges between prefixes `a` and `b` on a free loopback port.
fn bridges(a: &str, b: &str, compress: bool) -> Result<Bridges> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let exe = std::env::current_exe()?.with_file_name("dpdl-bridge");
    let link = format!("{a}-link");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let side = |prefix: &str, dir: &str, ep: &str| {
        let mut c = Command::new(&exe);
        c.args([
            "--prefix",
            prefix,
            dir,
            topic::CAMERA_RGB.name(),
            "--link",
            &link,
        ]);
        c.args([
            if dir == "--send" {
                "--listen"
            } else {
                "--connect"
            },
            ep,
        ]);
        if compress {
            c.arg("--compress");
        }
        c.stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        c.spawn()
            .with_context(|| format!("starting {}", exe.display()))
    };
    Ok(Bridges(vec![
        side(a, "--send", &endpoint)?,
        side(b, "--receive", &endpoint)?,
    ]))
}

fn measure(size: &str, args: &BridgeArgs, compressed: bool) -> Result<Measured> {
    let (w, h) = parse(size)?;
    let id = format!(
        "dpdl-bench-bridge-{}-{size}-{compressed}",
        std::process::id()
    );
    let (a, b) = (format!("{id}-a"), format!("{id}-b"));
    let host_a = Pipeline::new(&a, "bench")?;
    let host_b = Pipeline::new(&b, "bench")?;
    let meta = ImageHeader::packed(w, h, ImageEncoding::Rgb8);
    let writer = host_a.image_writer(topic::CAMERA_RGB, meta.payload_len())?;
    let direct = host_a.image_reader(topic::CAMERA_RGB, 4)?;
    let far = host_b.image_reader(topic::CAMERA_RGB, 4)?;
    let _bridges = bridges(&a, &b, compressed)?;
    let waitset = host_a.waitset()?;
    let _d = waitset.attach_notification(direct.listener())?;
    let _f = waitset.attach_notification(far.listener())?;
    // Wait for the far side: images until one arrives.
    let t0 = Instant::now();
    let pixels: Vec<u8> = (0..meta.payload_len()).map(|i| (i % 251) as u8).collect();
    loop {
        ensure!(
            t0.elapsed() < Duration::from_secs(30),
            "the bridge never carried an image"
        );
        writer.publish_from_slice(&meta, &pixels)?;
        std::thread::sleep(Duration::from_millis(50));
        while direct.receive()?.is_some() {}
        if far.receive()?.is_some() {
            while far.receive()?.is_some() {}
            break;
        }
    }
    let (mut hd, mut hb) = (LatencyHistogram::default(), LatencyHistogram::default());
    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let mut next = Instant::now();
    let (mut sent, mut received) = (0u64, 0u64);
    let end_by = Instant::now() + period * (args.count as u32) + Duration::from_secs(3);
    while Instant::now() < end_by && !shutdown::requested() {
        if sent < args.count && Instant::now() >= next {
            writer.publish_from_slice(&meta, &pixels)?;
            sent += 1;
            next += period;
        }
        // Both readers block until an image lands or the next one is due.
        let due = next
            .saturating_duration_since(Instant::now())
            .max(Duration::from_micros(100));
        waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, due)
            .map_err(|e| anyhow::anyhow!("WaitSet: {e:?}"))?;
        direct.clear_events()?;
        far.clear_events()?;
        while let Some(f) = direct.receive()? {
            hd.record_ns(monotonic_ns().saturating_sub(f.header().header.publish_ns));
        }
        while let Some(f) = far.receive()? {
            hb.record_ns(monotonic_ns().saturating_sub(f.header().header.publish_ns));
            received += 1;
        }
        if sent == args.count && received >= args.count {
            break;
        }
    }
    Ok(Measured {
        size: size.to_string(),
        compressed,
        direct: hd.summary(),
        bridged: hb.summary(),
        sent,
        bridged_received: received,
    })
}

pub fn run(args: &BridgeArgs) -> Result<()> {
    ensure!(
        args.count > 0 && args.rate_hz > 0.0,
        "--count and --rate-hz must be positive"
    );
    shutdown::install()?;
    let mut results = Vec::new();
    for size in &args.sizes {
        for compressed in [false, true] {
            if compressed && !args.compress {
                continue;
            }
            eprintln!(
                "bridge: {size}{}",
                if compressed { ", compressed" } else { "" }
            );
            results.push(measure(size, args, compressed)?);
        }
    }
    println!(
        "{:<10} {:>5} {:>12} {:>12} {:>12} {:>12} {:>12} {:>9}",
        "size",
        "lz4",
        "iox2 p50 us",
        "iox2 p99 us",
        "bridge p50",
        "bridge p99",
        "added p50",
        "received"
    );
    for m in &results {
        println!(
            "{:<10} {:>5} {:>12.1} {:>12.1} {:>12.1} {:>12.1} {:>12.1} {:>5}/{:<4}",
            m.size,
            if m.compressed { "on" } else { "off" },
            m.direct.p50_us,
            m.direct.p99_us,
            m.bridged.p50_us,
            m.bridged.p99_us,
            m.bridged.p50_us - m.direct.p50_us,
            m.bridged_received,
            m.sent
        );
    }
    if let Some(path) = &args.json {
        let rows: Vec<serde_json::Value> = results
            .iter()
            .map(|m| {
                let s = |x: &LatencySummary| serde_json::json!({"p50_us": x.p50_us, "p99_us": x.p99_us, "max_us": x.max_us});
                serde_json::json!({
                    "size": m.size, "compressed": m.compressed, "sent": m.sent,
                    "received_bridged": m.bridged_received,
                    "iceoryx2": s(&m.direct), "bridged": s(&m.bridged),
                })
            })
            .collect();
        let v = serde_json::json!({"rate_hz": args.rate_hz, "count": args.count, "results": rows});
        std::fs::write(path, serde_json::to_string_pretty(&v)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
