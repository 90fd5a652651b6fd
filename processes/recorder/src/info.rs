//! What a recording says about its run (the episode's metadata and attachments), and
//! `dpdl-record info`: a recording read back and summarized.

use crate::Cli;
use anyhow::{Context, Result};
use dpdl_dataset::{Camera, EpisodeInfo};
use dpdl_kitchen::KitchenConfig;
use dpdl_rt::PipelineConfig;
use dpdl_symbolic::{ArbiterSettings, TaskWorld};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// What the file says about the run: tables, names, camera, static frames, attachments.
pub fn episode_info(
    cli: &Cli,
    config: &PipelineConfig,
    scene: &KitchenConfig,
) -> Result<EpisodeInfo> {
    let arbiter: ArbiterSettings = config.section()?;
    let domain_path = arbiter.domain_file(&config.dir);
    let task_name = cli.task.clone().unwrap_or_else(|| arbiter.task.clone());
    let TaskWorld { ground, .. } = arbiter.task_world(&config.dir, &task_name)?;
    let task_path = arbiter
        .tasks_dir(&config.dir)
        .join(format!("{task_name}.toml"));
    let base = scene.sample(cli.seed).base;
    let (_, q, p) = base.to_scale_rotation_translation();
    let c = &scene.camera;
    let read = |p: &PathBuf| std::fs::read(p).with_context(|| format!("reading {}", p.display()));
    let mut attachments = vec![
        (
            "pipeline.toml".to_string(),
            "application/toml".to_string(),
            read(&cli.pipeline.config)?,
        ),
        (
            "kitchen.toml".to_string(),
            "application/toml".to_string(),
            read(&config.scene_file())?,
        ),
        (
            "task.toml".to_string(),
            "application/toml".to_string(),
            read(&task_path)?,
        ),
        (
            "domain.pddl".to_string(),
            "text/plain".to_string(),
            read(&domain_path)?,
        ),
    ];
    attachments.push((
        "panda.urdf".to_string(),
        "application/xml".to_string(),
        read(&scene.urdf_path())?,
    ));
    Ok(EpisodeInfo {
        facts: ground.facts.iter().map(|f| f.to_string()).collect(),
        operators: ground.ops.iter().map(|o| o.to_string()).collect(),
        objects: ground.objects.iter().map(|o| o.name.clone()).collect(),
        joint_names: dpdl_kitchen::panda::ARM_JOINTS
            .iter()
            .chain(&dpdl_kitchen::panda::FINGER_JOINTS)
            .map(|s| s.to_string())
            .collect(),
        scene_objects: scene.objects.iter().map(|o| o.name.clone()).collect(),
        camera: Camera {
            width: config.camera.width,
            height: config.camera.height,
            fov_y_rad: c.fov_y_rad,
            eye_m: c.eye_m,
            target_m: c.target_m,
        },
        robot_base: (p.to_array(), q.to_array()),
        run: BTreeMap::from([
            ("task".to_string(), task_name),
            ("seed".to_string(), cli.seed.to_string()),
            (
                "mode".to_string(),
                format!("{:?}", config.mode).to_lowercase(),
            ),
            ("prefix".to_string(), config.prefix.clone()),
            ("image_rate_hz".to_string(), cli.rate.to_string()),
            (
                "domain_hash".to_string(),
                format!("{:#018x}", ground.table_hash()),
            ),
        ]),
        attachments,
    })
}

/// `dpdl-record info FILE`.
pub fn print(file: &std::path::Path) -> Result<()> {
    let ep = dpdl_dataset::Episode::open(file)?;
    let bytes = std::fs::metadata(file).map(|m| m.len()).unwrap_or(0);
    println!("{}: {:.1} MB", file.display(), bytes as f64 / 1e6);
    for key in ["task", "seed", "mode", "image_rate_hz", "prefix"] {
        if let Some(v) = ep.info.get(key) {
            println!("  {key}: {v}");
        }
    }
    println!("  messages per topic:");
    for (topic, n) in &ep.counts {
        let dropped = ep.drops.get(topic).copied().unwrap_or(0);
        println!("    {topic:<34} {n:>6}  dropped {dropped}");
    }
    let span_s = match (ep.frames.first(), ep.frames.last()) {
        (Some(a), Some(b)) => {
            b.header
                .header
                .sim_time_ns
                .saturating_sub(a.header.header.sim_time_ns) as f64
                * 1e-9
        }
        _ => 0.0,
    };
    println!(
        "  frames: {} over {span_s:.2} s of sim time",
        ep.frames.len()
    );
    println!("  operators: {}", ep.operator_sequence().join(" "));
    println!(
        "  training samples (3 frames each): {}",
        ep.samples(3).len()
    );
    Ok(())
}
