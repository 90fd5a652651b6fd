//! The disturbance-to-reaction benchmark: with the whole pipeline running in real time on a
//! task, teleport objects at random moments and measure, for each teleport, from the moment
//! the sim applied it (its CLOCK_MONOTONIC stamp in the trace) to
//!
//! - `frame`: the first camera frame that shows it, published (frame wait + render);
//! - `perception`: the predicates from that frame, published;
//! - `arbiter`: the operator choice that follows, published;
//! - `motion`: the first joint command after it, published;
//!
//! and `total` (applied to joint command) and `overhead` (total minus the frame wait, the
//! render and the perception backend's own compute time: what the pipeline adds).
//! Every stamp is a `header.publish_ns` set by the writer (one clock, one machine).

use crate::watch::{Watch, Watched};
use anyhow::{Context, Result, bail};
use clap::Args;
use dpdl_disturb::random_counter_pose;
use dpdl_kitchen::KitchenConfig;
use dpdl_rt::{
    LatencyHistogram, LatencySummary, Pipeline, PipelineConfig, StreamKind, WaitStrategy,
    monotonic_ns,
};
use iceoryx2::prelude::*;
use rand::{Rng, SeedableRng};
use shm_types::{Disturbance, DisturbanceKind, Pose, topic};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(Debug, Args)]
pub struct ReactionArgs {
    /// Pipeline configuration (rates, roles).
    #[arg(long, default_value = "config/pipeline.toml")]
    config: PathBuf,
    /// Teleports to measure.
    #[arg(long, default_value_t = 50)]
    count: usize,
    /// Task the robot works on meanwhile.
    #[arg(long, default_value = "put-away-both")]
    task: String,
    /// Scene and randomness seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Shortest and longest pause between teleports, s.
    #[arg(long, value_delimiter = ',', default_value = "0.4,1.2")]
    gap_s: Vec<f64>,
    /// Variants to measure, one pipeline each, in this order: `normal` (the normal
    /// scheduler, blocking waits), `fifo` (SCHED_FIFO, `realtime.fifo_priority` or 10),
    /// `rate-aware` waits, `view` (the live view runs, with a client reading every
    /// channel), `bridge` (perception in a second prefix, across two Zenoh bridges on
    /// loopback), joined by `+` (`fifo+rate-aware`, `fifo+view`, `fifo+bridge`).
    #[arg(long, value_delimiter = ',', default_value = "normal,fifo")]
    variants: Vec<String>,
    /// Perception backend: `oracle` or `vtcn` (the shipped model, one thread).
    #[arg(long, default_value = "oracle")]
    perception: String,
    /// Write the figures as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write a plot of the per-stage latency distributions (SVG) here.
    #[arg(long)]
    plot: Option<PathBuf>,
}

/// When each stage first carried a disturbance, ns (CLOCK_MONOTONIC).
#[derive(Default, Clone, Copy)]
struct Seen {
    applied: Option<u64>,
    frame: Option<u64>,
    /// Published, and the backend's compute time (us).
    predicates: Option<(u64, u32)>,
    operator: Option<u64>,
    command: Option<u64>,
}

/// The stages, in the order of [`Seen::latencies_ns`] and of every table and JSON.
const STAGES: [&str; 6] = [
    "frame",
    "perception",
    "arbiter",
    "motion",
    "total",
    "overhead",
];

impl Seen {
    /// A teleport followed through every stage: each stage's latency, ns, in [`STAGES`]
    /// order.
    fn latencies_ns(&self) -> Option<[u64; 6]> {
        let (Some(a), Some(f), Some((p, compute_us)), Some(o), Some(c)) = (
            self.applied,
            self.frame,
            self.predicates,
            self.operator,
            self.command,
        ) else {
            return None;
        };
        let d = |x: u64, y: u64| x.saturating_sub(y);
        // Overhead: the total minus the frame stage (the wait for the next frame and the
        // render) and the backend's compute.
        let overhead = d(c, a)
            .saturating_sub(d(f, a))
            .saturating_sub(u64::from(compute_us) * 1000);
        Some([d(f, a), d(p, f), d(o, p), d(c, o), d(c, a), overhead])
    }
}

struct Roles(Vec<Child>);

impl Drop for Roles {
    fn drop(&mut self) {
        for c in self.0.iter_mut().rev() {
            // SAFETY: kill(2) on our own child.
            unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
        }
        for c in &mut self.0 {
            let _ = c.wait();
        }
    }
}

pub fn run(args: &ReactionArgs) -> Result<()> {
    let [gap_min, gap_max] = args.gap_s[..] else {
        bail!("--gap-s: expected MIN,MAX seconds");
    };
    let config = PipelineConfig::load(&args.config)?;
    let variants = args
        .variants
        .iter()
        .map(|v| Variant::parse(v, &config))
        .collect::<Result<Vec<_>>>()?;
    if let Some(v) = variants.iter().find(|v| v.fifo_priority > 0)
        && let Err(e) = dpdl_rt::sched::fifo_permitted(v.fifo_priority)
    {
        bail!("--variants asks for fifo, but {e} (run as root or with CAP_SYS_NICE)");
    }
    // One pipeline per variant, one after the other, same task, seed and teleports.
    let mut results = Vec::new();
    for v in variants {
        let copy = ConfigCopy::with(&args.config, &v)?;
        eprintln!("reaction: variant {}", v.name);
        let m = measure(args, &config, &copy.path, &v, (gap_min, gap_max))?;
        results.push((v, m));
    }
    report(args, &config, &results)
}

/// How the reaction path is scheduled and waits.
#[derive(Debug, Clone, PartialEq)]
struct Variant {
    name: String,
    fifo_priority: u8,
    wait: WaitStrategy,
    /// The live view runs beside the pipeline, watched by one client.
    view: bool,
    /// Perception runs in another prefix, across two bridges.
    bridge: bool,
}

impl Variant {
    fn parse(s: &str, config: &PipelineConfig) -> Result<Self> {
        let mut v = Variant {
            name: s.to_string(),
            fifo_priority: 0,
            wait: WaitStrategy::Blocking,
            view: false,
            bridge: false,
        };
        for word in s.split('+') {
            match word {
                "normal" => {}
                "fifo" => {
                    v.fifo_priority = match config.realtime.fifo_priority {
                        0 => 10,
                        p => p,
                    }
                }
                "rate-aware" => v.wait = WaitStrategy::RateAware,
                "view" => v.view = true,
                "bridge" => v.bridge = true,
                other => bail!(
                    "--variants: unknown {other:?} in {s:?} (normal, fifo, rate-aware, view, bridge, joined by +)"
                ),
            }
        }
        Ok(v)
    }

    /// Whether this is how the configuration itself runs (with no view).
    fn is_configured(&self, config: &PipelineConfig) -> bool {
        !self.view
            && !self.bridge
            && (self.fifo_priority > 0) == (config.realtime.fifo_priority > 0)
            && self.wait == config.realtime.wait
    }
}

/// The configuration with another `[realtime]` scheduling, written beside the original
/// (its relative paths stay valid) and removed when dropped.
struct ConfigCopy {
    path: PathBuf,
}

impl ConfigCopy {
    fn with(original: &Path, v: &Variant) -> Result<Self> {
        let text = std::fs::read_to_string(original)
            .with_context(|| format!("reading {}", original.display()))?;
        let mut table: toml::Table =
            toml::from_str(&text).with_context(|| format!("parsing {}", original.display()))?;
        let rt = table
            .get_mut("realtime")
            .and_then(|w| w.as_table_mut())
            .with_context(|| format!("{}: no [realtime] table", original.display()))?;
        rt.insert(
            "fifo_priority".into(),
            toml::Value::Integer(i64::from(v.fifo_priority)),
        );
        let wait = match v.wait {
            WaitStrategy::Blocking => "blocking",
            WaitStrategy::RateAware => "rate-aware",
        };
        rt.insert("wait".into(), toml::Value::String(wait.into()));
        let name = format!(
            ".reaction-{}-{}.toml",
            std::process::id(),
            v.name.replace('+', "-")
        );
        let path = original.with_file_name(name);
        std::fs::write(&path, toml::to_string(&table)?)
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(Self { path })
    }
}

impl Drop for ConfigCopy {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// One variant's figures.
struct Measured {
    /// In [`STAGES`] order.
    stages: [LatencySummary; 6],
    samples: usize,
    incomplete: usize,
    seen: BTreeMap<u64, Seen>,
    /// The view's cost, in the `view` variants.
    watched: Option<Watched>,
}

fn measure(
    args: &ReactionArgs,
    config: &PipelineConfig,
    config_path: &Path,
    variant: &Variant,
    (gap_min, gap_max): (f64, f64),
) -> Result<Measured> {
    let scene = KitchenConfig::load(config.scene_file())?;
    let prefix = format!("dpdl-bench-reaction-{}", std::process::id());
    let bin = |name: &str| std::env::current_exe().map(|p| p.with_file_name(name));
    let pipeline = Pipeline::new(&prefix, "bench")?;
    let frames = pipeline.image_reader(topic::CAMERA_RGB, 4)?;
    let predicates = pipeline.reader(topic::PREDICATES, StreamKind::Queue(64))?;
    let operators = pipeline.reader(topic::OPERATOR, StreamKind::Queue(64))?;
    let commands = pipeline.reader(topic::JOINT_COMMAND, StreamKind::Queue(64))?;
    let truths = pipeline.reader(topic::WORLD_TRUTH, StreamKind::State)?;
    let out = pipeline.writer(topic::DISTURBANCE)?;
    let waitset = pipeline.waitset()?;
    let _a = waitset.attach_notification(&frames)?;
    let _b = waitset.attach_notification(&predicates)?;
    let _c = waitset.attach_notification(&operators)?;
    let _d = waitset.attach_notification(&commands)?;

    let cfg = config_path.display().to_string();
    let common = ["--config", cfg.as_str(), "--prefix", prefix.as_str()];
    let seed = args.seed.to_string();
    let mut roles = Roles(Vec::new());
    if variant.bridge {
        roles.0.extend(remote_perception(
            &bin("dpdl-bridge")?,
            &bin("dpdl-perception")?,
            &cfg,
            &prefix,
            &args.perception,
        )?);
    }
    for (name, extra) in [
        (
            "dpdl-perception",
            vec!["--mode", "realtime", "--backend", args.perception.as_str()],
        ),
        (
            "dpdl-arbiter",
            vec!["--mode", "realtime", "--task", args.task.as_str()],
        ),
        (
            "dpdl-motion",
            vec!["--mode", "realtime", "--policy", "expert"],
        ),
        (
            "dpdl-sim",
            vec!["--mode", "realtime", "--seed", seed.as_str()],
        ),
    ] {
        if variant.bridge && name == "dpdl-perception" {
            continue;
        }
        let path = bin(name)?;
        roles.0.push(
            Command::new(&path)
                .args(common)
                .args(extra)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .with_context(|| format!("starting {}", path.display()))?,
        );
    }
    let watch = (variant.view)
        .then(|| Watch::start(&bin("dpdl-view")?, &cfg, &prefix, &args.task))
        .transpose()?;
    eprintln!(
        "reaction: pipeline {prefix} running {} (seed {}), camera {} Hz; {} teleports {gap_min}-{gap_max} s apart",
        args.task, args.seed, config.rates.camera_hz, args.count
    );

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
    let mut seen: BTreeMap<u64, Seen> = BTreeMap::new();
    // Stamps each stream's first message carrying each disturbance id (>= it: a later id
    // also shows every earlier one was seen).
    let first = |seen: &mut BTreeMap<u64, Seen>, id: u64, set: &dyn Fn(&mut Seen)| {
        for (_, s) in seen.range_mut(..=id) {
            set(s);
        }
    };
    let start = Instant::now();
    let mut started = false;
    let mut next_at = Instant::now() + Duration::from_secs(3);
    let mut sent = 0usize;
    let deadline =
        Instant::now() + Duration::from_secs_f64(20.0 + args.count as f64 * (gap_max + 2.0));
    while Instant::now() < deadline {
        if dpdl_rt::shutdown::requested() {
            bail!("interrupted");
        }
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(5),
            )
            .map_err(|e| anyhow::anyhow!("WaitSet: {e:?}"))?;
        frames.clear_events()?;
        while let Some(f) = frames.receive()? {
            let h = f.header().header;
            let (id, publ) = (h.trace.disturbance_id, h.publish_ns);
            first(&mut seen, id, &|s| {
                if s.frame.is_none() {
                    s.frame = Some(publ);
                }
            });
        }
        predicates.drain(|p| {
            let (id, t, c) = (
                p.header.trace.disturbance_id,
                p.header.publish_ns,
                p.compute_us,
            );
            first(&mut seen, id, &|s| {
                if s.frame.is_some() && s.predicates.is_none() {
                    s.predicates = Some((t, c));
                }
            });
        })?;
        operators.drain(|o| {
            started = true;
            let (id, t) = (o.header.trace.disturbance_id, o.header.publish_ns);
            first(&mut seen, id, &|s| {
                if s.predicates.is_some() && s.operator.is_none() {
                    s.operator = Some(t);
                }
            });
        })?;
        commands.drain(|c| {
            let (id, t) = (c.header.trace.disturbance_id, c.header.publish_ns);
            first(&mut seen, id, &|s| {
                if s.operator.is_some() && s.command.is_none() {
                    s.command = Some(t);
                }
            });
        })?;
        if let Some(t) = truths.latest()? {
            let (id, at) = (
                t.header.trace.disturbance_id,
                t.header.trace.disturbance_applied_ns,
            );
            if let Some(s) = seen.get_mut(&id) {
                s.applied.get_or_insert(at);
            }
            if started && sent < args.count && Instant::now() >= next_at {
                let objects = dpdl_kitchen::wire::objects(&t);
                let i = rng.random_range(0..objects.len());
                let others: Vec<_> = objects
                    .iter()
                    .enumerate()
                    .filter(|(k, _)| *k != i)
                    .map(|(_, o)| o.translation)
                    .collect();
                let pose = random_counter_pose(&scene, i, &others, &mut rng);
                let (_, q, p) = pose.to_scale_rotation_translation();
                let id = monotonic_ns();
                let d = Disturbance {
                    header: Default::default(),
                    id,
                    kind: DisturbanceKind::Teleport as u32,
                    object: i as u32,
                    pose: Pose {
                        position_m: p.to_array(),
                        orientation_xyzw: q.to_array(),
                    },
                    drawer_opening_m: 0.0,
                };
                out.publish(&d)?;
                seen.insert(id, Seen::default());
                sent += 1;
                next_at =
                    Instant::now() + Duration::from_secs_f64(rng.random_range(gap_min..=gap_max));
            }
        }
        let complete = seen
            .values()
            .filter(|s| s.command.is_some() && s.applied.is_some())
            .count();
        if sent == args.count && complete == args.count {
            break;
        }
        if start.elapsed() > Duration::from_secs(30) && !started {
            bail!("the pipeline never published an operator (is the workspace built?)");
        }
    }
    let watched = watch.map(Watch::finish).transpose()?;
    drop(roles);

    let mut h: [LatencyHistogram; 6] = Default::default();
    let mut missing = 0;
    for s in seen.values() {
        match s.latencies_ns() {
            Some(l) => {
                for (h, ns) in h.iter_mut().zip(l) {
                    h.record_ns(ns);
                }
            }
            None => missing += 1,
        }
    }
    let stages = h.each_ref().map(|h| h.summary());
    Ok(Measured {
        samples: h[4].len() as usize,
        incomplete: missing,
        stages,
        seen,
        watched,
    })
}

/// What perception reads, across the bridge; the predicates come back.
const TO_REMOTE: &str = "camera/rgb,camera/seg,robot/joint_state,world/truth";

/// Perception in prefix `<prefix>-b` and the two bridges between it and `prefix`, on a
/// free loopback port (as `docs/multi-host.md` runs them on two hosts).
fn remote_perception(
    bridge: &Path,
    perception: &Path,
    cfg: &str,
    prefix: &str,
    backend: &str,
) -> Result<Vec<Child>> {
    let remote = format!("{prefix}-b");
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let link = format!("{prefix}-link");
    let quiet = |c: &mut Command| {
        c.stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null());
    };
    let mut p = Command::new(perception);
    p.args([
        "--config",
        cfg,
        "--prefix",
        &remote,
        "--mode",
        "realtime",
        "--backend",
        backend,
    ]);
    quiet(&mut p);
    let mut b = Command::new(bridge);
    b.args(["--config", cfg, "--prefix", &remote, "--mode", "realtime"])
        .args(["--receive", TO_REMOTE, "--send", "perception/predicates"])
        .args(["--listen", &endpoint, "--link", &link]);
    quiet(&mut b);
    let mut a = Command::new(bridge);
    a.args(["--config", cfg, "--prefix", prefix, "--mode", "realtime"])
        .args(["--send", TO_REMOTE, "--receive", "perception/predicates"])
        .args(["--connect", &endpoint, "--link", &link]);
    quiet(&mut a);
    let mut children = Vec::new();
    for mut c in [p, b, a] {
        children.push(
            c.spawn()
                .context("starting the remote perception and its bridges")?,
        );
    }
    Ok(children)
}

fn report(
    args: &ReactionArgs,
    config: &PipelineConfig,
    results: &[(Variant, Measured)],
) -> Result<()> {
    println!(
        "camera {} Hz, task {} seed {}, {} teleports asked for",
        config.rates.camera_hz, args.task, args.seed, args.count
    );
    for (variant, m) in results {
        println!(
            "\n{}: {} teleports measured ({} incomplete)",
            variant.name, m.samples, m.incomplete
        );
        println!(
            "{:<11} {:>10} {:>10} {:>10}",
            "stage", "p50 us", "p99 us", "max us"
        );
        for (name, s) in STAGES.iter().zip(&m.stages) {
            println!(
                "{name:<11} {:>10.1} {:>10.1} {:>10.1}",
                s.p50_us, s.p99_us, s.max_us
            );
        }
        if let Some(w) = &m.watched {
            println!(
                "view: {:.1} % of a core over {:.0} s; its client received {} messages, {:.1} MB/s",
                w.view_cpu_percent,
                w.seconds,
                w.client_messages,
                w.client_bytes as f64 / 1e6 / w.seconds.max(1e-9)
            );
        }
    }
    if let [(a, ma), (b, mb)] = results {
        println!("\np50 ratio {} / {}:", b.name, a.name);
        for ((name, x), y) in STAGES.iter().zip(&ma.stages).zip(&mb.stages) {
            println!("{name:<11} {:>10.2}", y.p50_us / x.p50_us.max(1e-9));
        }
    }
    let stage_json = |stages: &[LatencySummary; 6]| {
        let by_name: serde_json::Map<String, serde_json::Value> = STAGES
            .iter()
            .zip(stages)
            .map(|(name, s)| {
                (
                    name.to_string(),
                    serde_json::json!({"p50_us": s.p50_us, "p99_us": s.p99_us, "max_us": s.max_us}),
                )
            })
            .collect();
        serde_json::Value::Object(by_name)
    };
    // The top level is the configured variant's (or the last one measured).
    let main = results
        .iter()
        .find(|(v, _)| v.is_configured(config))
        .or(results.last())
        .map(|(_, m)| m)
        .context("nothing measured")?;
    if let Some(path) = &args.json {
        let by_variant: serde_json::Map<String, serde_json::Value> = results
            .iter()
            .map(|(v, m)| {
                (
                    v.name.clone(),
                    serde_json::json!({
                        "samples": m.samples,
                        "incomplete": m.incomplete,
                        "stages": stage_json(&m.stages),
                        "view": m.watched.map(|w| serde_json::json!({
                            "cpu_percent_of_a_core": w.view_cpu_percent,
                            "seconds": w.seconds,
                            "client_messages": w.client_messages,
                            "client_bytes": w.client_bytes,
                        })),
                    }),
                )
            })
            .collect();
        let v = serde_json::json!({
            "camera_hz": config.rates.camera_hz,
            "samples": main.samples,
            "incomplete": main.incomplete,
            "task": args.task,
            "seed": args.seed,
            "stages": stage_json(&main.stages),
            "variants": by_variant,
        });
        std::fs::write(path, serde_json::to_string_pretty(&v)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &args.plot {
        let others: Vec<(&str, Vec<f64>)> = results
            .iter()
            .filter(|(_, m)| !std::ptr::eq(m, main))
            .map(|(v, m)| (v.name.as_str(), totals_ms(&m.seen)))
            .collect();
        plot(path, &main.seen, &others)?;
        println!("wrote {}", path.display());
    }
    if results.iter().any(|(_, m)| m.samples == 0) {
        bail!("no teleport was followed through every stage");
    }
    Ok(())
}

/// Each complete teleport's total, ms.
fn totals_ms(seen: &BTreeMap<u64, Seen>) -> Vec<f64> {
    seen.values()
        .filter_map(Seen::latencies_ns)
        .map(|l| l[4] as f64 / 1e6)
        .collect()
}

/// The per-stage latency distributions of `seen` as cumulative curves (SVG, no fonts
/// needed), with the totals of `others` (other variants) in grey.
fn plot(path: &PathBuf, seen: &BTreeMap<u64, Seen>, others: &[(&str, Vec<f64>)]) -> Result<()> {
    use plotters::prelude::*;
    let mut series: Vec<(String, RGBColor, Vec<f64>)> = vec![
        (
            "frame (wait + render)".to_string(),
            RGBColor(31, 119, 180),
            Vec::new(),
        ),
        ("perception".to_string(), RGBColor(255, 127, 14), Vec::new()),
        ("arbiter".to_string(), RGBColor(44, 160, 44), Vec::new()),
        ("motion".to_string(), RGBColor(214, 39, 40), Vec::new()),
        ("total".to_string(), RGBColor(0, 0, 0), Vec::new()),
    ];
    // frame, perception, arbiter, motion, total: the first five stages.
    for l in seen.values().filter_map(Seen::latencies_ns) {
        for (s, ns) in series.iter_mut().zip(l) {
            s.2.push(ns as f64 / 1e6);
        }
    }
    let greys = [RGBColor(150, 150, 150), RGBColor(200, 200, 200)];
    for (i, (name, totals)) in others.iter().enumerate() {
        series.push((
            format!("total, {name}"),
            greys[i % greys.len()],
            totals.clone(),
        ));
    }
    let max_ms = series
        .iter()
        .flat_map(|s| s.2.iter())
        .fold(1.0f64, |m, v| m.max(*v))
        * 1.05;
    let root = SVGBackend::new(path, (900, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "disturbance to reaction: cumulative share of teleports by latency",
            ("sans-serif", 20),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d((0.001f64..max_ms).log_scale(), 0.0f64..1.0)?;
    chart
        .configure_mesh()
        .x_desc("latency, ms (log scale)")
        .y_desc("share of teleports")
        .draw()?;
    for (name, color, mut v) in series {
        v.sort_by(f64::total_cmp);
        let n = v.len().max(1) as f64;
        let points: Vec<(f64, f64)> = v
            .iter()
            .enumerate()
            .map(|(i, x)| (x.max(0.001), (i + 1) as f64 / n))
            .collect();
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerRight)
        .draw()?;
    root.present()?;
    Ok(())
}
