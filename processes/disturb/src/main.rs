//! `dpdl-disturb`: the disturbance injection tool.
//!
//! One-shot disturbances (`teleport`, `close-drawer`, `open-drawer`, `drop`) and scripted
//! scenarios (`scenario FILE`). Every request is checked against the scene before anything
//! is sent (an unknown object, a pose off the counter, a malformed scenario: a clear error
//! and exit 2, nothing sent), and is sent only to a sim that is running (it must have
//! published its world truth); the tool then waits until the sim says it applied it (the
//! disturbance id in the trace of its world truth).

use anyhow::{Context, Result};
use clap::Parser;
use dpdl_codec::OperatorTable;
use dpdl_disturb::{Action, Runner, Scenario, Target, check_teleport, object_index, resolve};
use dpdl_kitchen::KitchenConfig;
use dpdl_rt::{Pipeline, PipelineConfig, Refused, StreamKind, monotonic_ns, shutdown};
use dpdl_symbolic::ArbiterSettings;
use glam::DVec3;
use iceoryx2::prelude::*;
use rand::SeedableRng;
use shm_types::topic;
use std::time::Duration;

mod cli;
mod ports;

use cli::{Cli, Command, OperatorSource};
use ports::{Ports, describe, send, truth};

fn main() -> std::process::ExitCode {
    // A request the checks refuse (dpdl_disturb's errors) is refused input: nothing was sent.
    let result = run(&Cli::parse()).map(|()| true);
    dpdl_rt::exit::finish_refusing::<dpdl_disturb::DisturbError>("dpdl-disturb", result)
}

fn run(cli: &Cli) -> Result<()> {
    let mut config = PipelineConfig::load(&cli.config)?;
    if let Some(p) = &cli.prefix {
        config.set_prefix(p).map_err(Refused::new)?;
    }
    let scene = KitchenConfig::load(config.scene_file())?;
    let wait = Duration::from_secs_f64(cli.wait_s);
    // Everything is checked before a port is opened.
    let one_shot = match &cli.command {
        Command::Teleport { object, to, random } => {
            let i = object_index(&scene, object, "--object")?;
            let target = match (to, random) {
                (Some(v), false) => {
                    if !(3..=4).contains(&v.len()) {
                        return Err(Refused::new(format!(
                            "--to: expected X,Y,Z[,YAW], got {} numbers",
                            v.len()
                        ))
                        .into());
                    }
                    let xyz = DVec3::new(v[0], v[1], v[2]);
                    check_teleport(&scene, i, xyz, "--to")?;
                    Target::Pose(xyz, v.get(3).copied().unwrap_or(0.0))
                }
                (None, true) => Target::Random,
                _ => {
                    return Err(Refused::new("teleport needs --to X,Y,Z[,YAW] or --random").into());
                }
            };
            Some(Action::Teleport {
                object: i,
                to: target,
            })
        }
        Command::CloseDrawer => Some(Action::SetDrawer(0.0)),
        Command::OpenDrawer { opening } => {
            let o = opening.unwrap_or(scene.drawer.travel_m);
            if !(o.is_finite() && (0.0..=scene.drawer.travel_m).contains(&o)) {
                return Err(Refused::new(format!(
                    "--opening {o}: expected 0..={} m",
                    scene.drawer.travel_m
                ))
                .into());
            }
            Some(Action::SetDrawer(o))
        }
        Command::Drop => Some(Action::Drop),
        Command::Scenario { .. } => None,
    };
    let (scenario, source) = match &cli.command {
        Command::Scenario { file, operators } => (Some(Scenario::load(file, &scene)?), *operators),
        _ => (None, OperatorSource::Arbiter),
    };

    let pipeline = Pipeline::from_config(&config, &format!("disturb-{}", std::process::id()))?;
    let ports = Ports {
        truths: pipeline.reader(topic::WORLD_TRUTH, StreamKind::State)?,
        operators: pipeline.reader(topic::OPERATOR, StreamKind::Queue(64))?,
        joints: pipeline.reader(topic::JOINT_STATE, StreamKind::State)?,
        out: pipeline.writer(topic::DISTURBANCE)?,
        waitset: pipeline.waitset()?,
    };
    let _on_truth = ports.waitset.attach_notification(&ports.truths)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cli.seed);
    let t = truth(&ports, wait, pipeline.prefix())?;
    if let Some(action) = one_shot {
        let r = resolve(&scene, &action, &dpdl_kitchen::wire::objects(&t), &mut rng);
        let at = send(
            &ports,
            &dpdl_disturb::wire::encode(monotonic_ns(), &r),
            wait,
        )?;
        println!("{} (applied at sim time {at:.3} s)", describe(&scene, &r));
        return Ok(());
    }
    let Some(scenario) = scenario else {
        return Ok(());
    };
    run_scenario(&config, &scene, (scenario, source), cli.seed, &ports, wait)
}

fn run_scenario(
    config: &PipelineConfig,
    scene: &KitchenConfig,
    (scenario, source): (Scenario, OperatorSource),
    seed: u64,
    p: &Ports,
    wait: Duration,
) -> Result<()> {
    // Operator indices to names: the domain's ground operators (task-independent).
    let ground = config
        .section::<ArbiterSettings>()?
        .task_world(&config.dir, &scenario.task)
        .context("the scenario's task")?
        .ground;
    let table = OperatorTable::new(&ground);
    let by_truth = match source {
        OperatorSource::Arbiter => None,
        OperatorSource::Truth => Some(TruthOperators::new(scene, &ground, &scenario)?),
    };
    eprintln!(
        "dpdl-disturb: scenario {} ({} events): {}",
        scenario.file.display(),
        scenario.events.len(),
        scenario.description
    );
    let _on_operator = p.waitset.attach_notification(&p.operators)?;
    let mut runner = Runner::new(scenario, seed);
    let mut active: Option<(String, Vec<String>)> = None;
    while !runner.done() && !shutdown::requested() {
        p.waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(50),
            )
            .map_err(|e| anyhow::anyhow!("WaitSet: {e:?}"))?;
        p.operators.drain(|c| {
            // A command of another table or beyond it (any process may write them) names
            // no operator: no scenario event fires on it.
            active = match table.decode(c) {
                Ok(d) => d.op.map(|o| (o.name.clone(), o.args.clone())),
                Err(_) => None,
            };
        })?;
        let Some(t) = p.truths.latest()? else {
            continue;
        };
        if let Some(by_truth) = &by_truth
            && let Some(js) = p.joints.latest()?
        {
            active = by_truth.active(&js, &t);
        }
        let sim_s = t.header.sim_time_ns as f64 / 1e9;
        let due = runner.poll(
            scene,
            sim_s,
            active.as_ref().map(|(n, a)| (n.as_str(), a.as_slice())),
            &dpdl_kitchen::wire::objects(&t),
        );
        for (k, r) in due {
            let at = send(p, &dpdl_disturb::wire::encode(monotonic_ns(), &r), wait)?;
            eprintln!(
                "dpdl-disturb: event {}: {} (applied at sim time {at:.3} s)",
                k + 1,
                describe(scene, &r)
            );
        }
    }
    eprintln!("dpdl-disturb: scenario done");
    Ok(())
}

/// With no arbiter: the scenario's trigger operators, each active while its precondition
/// holds on the ground-truth predicates of the world truth (what the Oracle perception
/// would report, and when its arbiter could enter the operator).
struct TruthOperators {
    facts: dpdl_kitchen::FactTable,
    /// The triggers' ground operators: name, arguments, precondition.
    operators: Vec<(String, Vec<String>, dpdl_symbolic::Cond)>,
}

impl TruthOperators {
    fn new(
        scene: &KitchenConfig,
        ground: &dpdl_symbolic::GroundTask,
        scenario: &Scenario,
    ) -> Result<Self> {
        let names: Vec<String> = ground.facts.iter().map(|f| f.to_string()).collect();
        let facts = dpdl_kitchen::FactTable::from_names(scene.clone(), &names)?;
        let mut operators = Vec::new();
        for e in &scenario.events {
            if let dpdl_disturb::Trigger::Operator { name, args, .. } = &e.trigger {
                let op = (ground.ops.iter())
                    .find(|o| &o.name == name && &o.args == args)
                    .with_context(|| {
                        format!(
                            "the scenario's trigger ({name} {}) is no ground operator of its task",
                            args.join(" ")
                        )
                    })?;
                operators.push((name.clone(), args.clone(), op.pre.clone()));
            }
        }
        Ok(Self { facts, operators })
    }

    /// The first trigger operator whose precondition holds now.
    fn active(
        &self,
        js: &shm_types::JointState,
        wt: &shm_types::WorldTruth,
    ) -> Option<(String, Vec<String>)> {
        let state = dpdl_kitchen::wire::WireState::new(js, wt);
        let truth = self.facts.eval(&state.observation());
        let mut bits = dpdl_symbolic::BitSet::new(truth.len());
        for (i, _) in truth.iter().enumerate().filter(|(_, b)| **b) {
            bits.insert(i);
        }
        (self.operators.iter())
            .find(|(_, _, pre)| pre.holds(&bits))
            .map(|(n, a, _)| (n.clone(), a.clone()))
    }
}
