//! The flags every pipeline process shares, one definition for all of them: flatten
//! [`PipelineArgs`] into a binary's clap `Parser` and load its configuration with
//! [`PipelineArgs::load`].

use crate::{Mode, PipelineConfig, Refused};
use anyhow::Context;
use std::path::PathBuf;

/// `--config`, `--prefix`, `--mode`.
#[derive(clap::Args, Debug, Clone)]
pub struct PipelineArgs {
    /// Pipeline configuration.
    #[arg(long, default_value = "config/pipeline.toml", global = true)]
    pub config: PathBuf,
    /// Override the configured service prefix.
    #[arg(long, global = true)]
    pub prefix: Option<String>,
    /// Override the configured mode: realtime or lockstep.
    #[arg(long, global = true)]
    pub mode: Option<Mode>,
}

impl PipelineArgs {
    /// The configuration file with the flags applied; a bad prefix is refused input.
    pub fn load(&self) -> anyhow::Result<PipelineConfig> {
        let mut config = PipelineConfig::load(&self.config)?;
        if let Some(p) = &self.prefix {
            config.set_prefix(p).map_err(Refused::new)?;
        }
        if let Some(m) = self.mode {
            config.mode = m;
        }
        Ok(config)
    }

    /// [`Self::load`], then a process's `--scene` flag (a path relative to the working
    /// directory).
    pub fn load_with_scene(
        &self,
        scene: Option<&std::path::Path>,
    ) -> anyhow::Result<PipelineConfig> {
        let mut config = self.load()?;
        config
            .apply_scene_flag(scene)
            .map_err(Refused::new)
            .context("--scene")?;
        Ok(config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        pipeline: PipelineArgs,
    }

    #[test]
    fn the_mode_is_parsed_by_clap_and_a_wrong_one_is_a_usage_error() {
        let cli = Cli::try_parse_from(["x", "--mode", "lockstep"]).unwrap();
        assert_eq!(cli.pipeline.mode, Some(Mode::Lockstep));
        assert_eq!(cli.pipeline.config, PathBuf::from("config/pipeline.toml"));
        let err = Cli::try_parse_from(["x", "--mode", "fast"]).err().unwrap();
        assert!(
            err.to_string().contains("expected realtime or lockstep"),
            "{err}"
        );
    }

    #[test]
    fn a_bad_prefix_is_refused_input() {
        let root =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/pipeline.toml");
        let cli = Cli::try_parse_from(["x", "--prefix", "a b"]).unwrap();
        let args = PipelineArgs {
            config: root,
            ..cli.pipeline
        };
        let err = args.load().unwrap_err();
        assert_eq!(crate::exit::status_of::<Refused>(&err), 2, "{err:#}");
        assert!(format!("{err:#}").contains("--prefix"), "{err:#}");
    }
}
