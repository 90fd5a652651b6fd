//! What a recording or a live view says about its run (the names of its facts,
//! operators, objects and joints, the camera, the static frames; a recording's
//! attachments), and `dpdl-record info`: a recording read back and summarized.

use anyhow::{Context, Result};
use dpdl_dataset::{Camera, EpisodeInfo};
use dpdl_kitchen::KitchenConfig;
use dpdl_rt::{PipelineArgs, PipelineConfig};
use dpdl_symbolic::{ArbiterSettings, TaskWorld};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The run a recording or a live view shows (`--scene`, `--task`, `--seed`).
#[derive(Debug, clap::Args)]
pub struct RunNames {
    /// Kitchen scene; default: the configuration's `scene`.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// The run's task (names the ground operators; default: the configuration's).
    #[arg(long)]
    pub task: Option<String>,
    /// The run's scene seed (places the robot base in the static frames).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl RunNames {
    /// The pipeline's configuration (with this scene), the scene, and the run's names
    /// and frames ([`episode_info`]).
    pub fn load(
        &self,
        pipeline: &PipelineArgs,
    ) -> Result<(PipelineConfig, KitchenConfig, EpisodeInfo)> {
        let config = pipeline.load_with_scene(self.scene.as_deref())?;
        let scene = KitchenConfig::load(config.scene_file())?;
        let info = episode_info(&config, &scene, self.task.as_deref(), self.seed)?;
        Ok((config, scene, info))
    }
}

/// The run's names and frames: `task` (default: the configuration's) names the ground
/// operators, `seed` places the robot base. No attachments.
pub fn episode_info(
    config: &PipelineConfig,
    scene: &KitchenConfig,
    task: Option<&str>,
    seed: u64,
) -> Result<EpisodeInfo> {
    let arbiter: ArbiterSettings = config.section()?;
    let task_name = task.map_or_else(|| arbiter.task.clone(), str::to_string);
    let TaskWorld { ground, .. } = arbiter.task_world(&config.dir, &task_name)?;
    let base = scene.sample(seed).base;
    let (_, q, p) = base.to_scale_rotation_translation();
    let c = &scene.camera;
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
            ("seed".to_string(), seed.to_string()),
            (
                "mode".to_string(),
                format!("{:?}", config.mode).to_lowercase(),
            ),
            ("prefix".to_string(), config.prefix.clone()),
            (
                "domain_hash".to_string(),
                format!("{:#018x}", ground.table_hash()),
            ),
        ]),
        attachments: Vec::new(),
    })
}

/// A recording's attachments: the configuration files the run read (`config_path` is the
/// pipeline's), the task's, the domain and the robot's URDF.
pub fn attachments(
    config: &PipelineConfig,
    config_path: &Path,
    scene: &KitchenConfig,
    task: Option<&str>,
) -> Result<Vec<(String, String, Vec<u8>)>> {
    let arbiter: ArbiterSettings = config.section()?;
    let task_name = task.map_or_else(|| arbiter.task.clone(), str::to_string);
    let task_path = arbiter
        .tasks_dir(&config.dir)
        .join(format!("{task_name}.toml"));
    let read = |p: &Path| std::fs::read(p).with_context(|| format!("reading {}", p.display()));
    let file = |name: &str, media_type: &str, path: &Path| -> Result<(String, String, Vec<u8>)> {
        Ok((name.to_string(), media_type.to_string(), read(path)?))
    };
    Ok(vec![
        file("pipeline.toml", "application/toml", config_path)?,
        file("kitchen.toml", "application/toml", &config.scene_file())?,
        file("task.toml", "application/toml", &task_path)?,
        file(
            "domain.pddl",
            "text/plain",
            &arbiter.domain_file(&config.dir),
        )?,
        file("panda.urdf", "application/xml", &scene.urdf_path())?,
    ])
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
