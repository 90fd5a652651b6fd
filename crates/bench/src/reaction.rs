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

use anyhow::{Context, Result, bail};
use clap::Args;
use dpdl_disturb::random_counter_pose;
use dpdl_kitchen::KitchenConfig;
use dpdl_rt::{
    LatencyHistogram, LatencySummary, Pipeline, PipelineConfig, StreamKind, monotonic_ns,
};
use iceoryx2::prelude::*;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use shm_types::{
    Disturbance, DisturbanceKind, JointCommand, OperatorCommand, Pose, PredicateState, WorldTruth,
    service,
};
use std::collections::BTreeMap;
use std::path::PathBuf;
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
    capture: Option<u64>,
    frame: Option<u64>,
    predicates: Option<(u64, u32)>,
    operator: Option<u64>,
    command: Option<u64>,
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

#[derive(Serialize)]
struct Stages {
    frame: LatencySummary,
    perception: LatencySummary,
    arbiter: LatencySummary,
    motion: LatencySummary,
    total: LatencySummary,
    overhead: LatencySummary,
}

pub fn run(args: &ReactionArgs) -> Result<()> {
    let [gap_min, gap_max] = args.gap_s[..] else {
        bail!("--gap-s: expected MIN,MAX seconds");
    };
    let config = PipelineConfig::load(&args.config)?;
    let scene = KitchenConfig::load(config.resolve(&config.motion.scene))?;
    let prefix = format!("dpdl-bench-reaction-{}", std::process::id());
    let bin = |name: &str| std::env::current_exe().map(|p| p.with_file_name(name));
    let pipeline = Pipeline::new(&prefix, "bench")?;
    let frames = pipeline.image_reader(service::CAMERA_RGB, 4)?;
    let predicates =
        pipeline.reader::<PredicateState>(service::PREDICATES, StreamKind::Queue(64))?;
    let operators = pipeline.reader::<OperatorCommand>(service::OPERATOR, StreamKind::Queue(64))?;
    let commands =
        pipeline.reader::<JointCommand>(service::JOINT_COMMAND, StreamKind::Queue(64))?;
    let truths = pipeline.reader::<WorldTruth>(service::WORLD_TRUTH, StreamKind::State)?;
    let out = pipeline.writer::<Disturbance>(service::DISTURBANCE, StreamKind::Queue(16))?;
    let waitset = pipeline.waitset()?;
    let _a = waitset.attach_notification(&frames)?;
    let _b = waitset.attach_notification(&predicates)?;
    let _c = waitset.attach_notification(&operators)?;
    let _d = waitset.attach_notification(&commands)?;

    let cfg = args.config.display().to_string();
    let common = ["--config", cfg.as_str(), "--prefix", prefix.as_str()];
    let seed = args.seed.to_string();
    let mut roles = Roles(Vec::new());
    for (name, extra) in [
        ("dpdl-perception", vec!["--backend", "oracle"]),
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
            let h = *f.header();
            let (id, cap, publ) = (
                h.header.trace.disturbance_id,
                h.header.trace.frame_capture_ns,
                h.header.publish_ns,
            );
            first(&mut seen, id, &|s| {
                if s.frame.is_none() {
                    s.frame = Some(publ);
                    s.capture = Some(cap);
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
    drop(roles);

    let mut h: [LatencyHistogram; 6] = Default::default();
    let mut missing = 0;
    for s in seen.values() {
        let (Some(a), Some(_capture), Some(f), Some((p, compute_us)), Some(o), Some(c)) = (
            s.applied,
            s.capture,
            s.frame,
            s.predicates,
            s.operator,
            s.command,
        ) else {
            missing += 1;
            continue;
        };
        let d = |x: u64, y: u64| x.saturating_sub(y);
        h[0].record_ns(d(f, a));
        h[1].record_ns(d(p, f));
        h[2].record_ns(d(o, p));
        h[3].record_ns(d(c, o));
        h[4].record_ns(d(c, a));
        // Total minus the wait for the next frame (applied -> capture), the render
        // (capture -> frame published) and the backend's compute.
        h[5].record_ns(
            d(c, a)
                .saturating_sub(d(f, a))
                .saturating_sub(compute_us as u64 * 1000),
        );
    }
    let stages = Stages {
        frame: h[0].summary(),
        perception: h[1].summary(),
        arbiter: h[2].summary(),
        motion: h[3].summary(),
        total: h[4].summary(),
        overhead: h[5].summary(),
    };
    println!(
        "{} teleports measured ({missing} incomplete), camera {} Hz, task {} seed {}:",
        h[4].len(),
        config.rates.camera_hz,
        args.task,
        args.seed
    );
    println!(
        "{:<11} {:>10} {:>10} {:>10}",
        "stage", "p50 us", "p99 us", "max us"
    );
    for (name, s) in [
        ("frame", &stages.frame),
        ("perception", &stages.perception),
        ("arbiter", &stages.arbiter),
        ("motion", &stages.motion),
        ("total", &stages.total),
        ("overhead", &stages.overhead),
    ] {
        println!(
            "{name:<11} {:>10.1} {:>10.1} {:>10.1}",
            s.p50_us, s.p99_us, s.max_us
        );
    }
    let stage_json = |s: &LatencySummary| serde_json::json!({"p50_us": s.p50_us, "p99_us": s.p99_us, "max_us": s.max_us});
    if let Some(path) = &args.json {
        let v = serde_json::json!({
            "camera_hz": config.rates.camera_hz,
            "samples": h[4].len(),
            "incomplete": missing,
            "task": args.task,
            "seed": args.seed,
            "stages": {
                "frame": stage_json(&stages.frame),
                "perception": stage_json(&stages.perception),
                "arbiter": stage_json(&stages.arbiter),
                "motion": stage_json(&stages.motion),
                "total": stage_json(&stages.total),
                "overhead": stage_json(&stages.overhead),
            },
        });
        std::fs::write(path, serde_json::to_string_pretty(&v)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &args.plot {
        plot(path, &seen)?;
        println!("wrote {}", path.display());
    }
    if h[4].is_empty() {
        bail!("no teleport was followed through every stage");
    }
    Ok(())
}

/// The per-stage latency distributions as cumulative curves (SVG, no fonts needed).
fn plot(path: &PathBuf, seen: &BTreeMap<u64, Seen>) -> Result<()> {
    use plotters::prelude::*;
    let mut series: Vec<(&str, RGBColor, Vec<f64>)> = vec![
        ("frame (wait + render)", RGBColor(31, 119, 180), Vec::new()),
        ("perception", RGBColor(255, 127, 14), Vec::new()),
        ("arbiter", RGBColor(44, 160, 44), Vec::new()),
        ("motion", RGBColor(214, 39, 40), Vec::new()),
        ("total", RGBColor(0, 0, 0), Vec::new()),
    ];
    for s in seen.values() {
        if let (Some(a), Some(f), Some((p, _)), Some(o), Some(c)) =
            (s.applied, s.frame, s.predicates, s.operator, s.command)
        {
            let ms = |x: u64, y: u64| x.saturating_sub(y) as f64 / 1e6;
            for (k, v) in [ms(f, a), ms(p, f), ms(o, p), ms(c, o), ms(c, a)]
                .into_iter()
                .enumerate()
            {
                series[k].2.push(v);
            }
        }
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
