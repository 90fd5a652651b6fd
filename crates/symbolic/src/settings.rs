//! The arbiter's settings: the `[arbiter]` table of the pipeline configuration, owned here
//! (the runtime kit only carries the table; `dpdl_rt::PipelineConfig::section` reads it).

use crate::choose::Thresholds;
use crate::error::SymbolicError;
use crate::search::SearchKind;
use crate::task::TaskWorld;
use std::path::{Path, PathBuf};

/// `[arbiter]`: the domain every role shares, the task run by default, and how the arbiter
/// chooses and publishes.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArbiterSettings {
    /// Planning domain, relative to the configuration file's directory.
    pub domain: PathBuf,
    /// Directory of task files (`<task>.toml`), relative to the configuration file's directory.
    pub tasks_dir: PathBuf,
    /// Task run when none is named on the command line.
    pub task: String,
    /// `astar` (optimal plans) or `gbfs` (fast plans).
    pub search: SearchKind,
    /// A predicate holds for entering an operator at probability >= this.
    pub enter_threshold: f32,
    /// A predicate holds for staying in the running operator at probability >= this.
    pub stay_threshold: f32,
    /// The operator is republished at this rate when it does not change, Hz.
    pub heartbeat_hz: f64,
    /// Decision debounce: a change of operator is published once the same new choice has
    /// been made for this long, s of sim time (0: at once).
    #[serde(default)]
    pub confirm_s: f64,
    /// The debounce when the perception is a learned one (the supervisor passes it as
    /// `--confirm-s`), s of sim time: its predicates flicker, the oracle's do not.
    #[serde(default)]
    pub learned_confirm_s: f64,
    /// The entry threshold when the perception is a learned one (the supervisor passes it
    /// as `--enter-threshold`); absent: `enter_threshold`.
    #[serde(default)]
    pub learned_enter_threshold: Option<f32>,
}

impl dpdl_toml::Section for ArbiterSettings {
    const NAME: &'static str = "arbiter";

    fn check(&self) -> Result<(), (&'static str, String)> {
        if !(0.5..=1.0).contains(&self.enter_threshold) {
            return Err((
                "enter_threshold",
                format!("expected 0.5..=1.0, got {}", self.enter_threshold),
            ));
        }
        if let Some(p) = self.learned_enter_threshold
            && !(self.stay_threshold..=1.0).contains(&p)
        {
            return Err((
                "learned_enter_threshold",
                format!(
                    "expected stay_threshold ({})..=1.0, got {p}",
                    self.stay_threshold
                ),
            ));
        }
        if !(0.5..=self.enter_threshold).contains(&self.stay_threshold) {
            return Err((
                "stay_threshold",
                format!(
                    "expected 0.5..=enter_threshold ({}), got {}",
                    self.enter_threshold, self.stay_threshold
                ),
            ));
        }
        if !(self.heartbeat_hz.is_finite() && self.heartbeat_hz > 0.0) {
            return Err((
                "heartbeat_hz",
                format!("expected a rate above 0 Hz, got {}", self.heartbeat_hz),
            ));
        }
        for (key, v) in [
            ("confirm_s", self.confirm_s),
            ("learned_confirm_s", self.learned_confirm_s),
        ] {
            if !(v.is_finite() && (0.0..=60.0).contains(&v)) {
                return Err((key, format!("expected 0..=60 s, got {v}")));
            }
        }
        Ok(())
    }
}

impl ArbiterSettings {
    /// The entry threshold for a learned perception.
    pub fn learned_enter(&self) -> f32 {
        self.learned_enter_threshold.unwrap_or(self.enter_threshold)
    }

    /// The hysteresis thresholds.
    pub fn thresholds(&self) -> Thresholds {
        Thresholds {
            enter: self.enter_threshold,
            stay: self.stay_threshold,
        }
    }

    /// The domain's file, for a configuration in directory `dir`.
    pub fn domain_file(&self, dir: &Path) -> PathBuf {
        dir.join(&self.domain)
    }

    /// The task files' directory, for a configuration in directory `dir`.
    pub fn tasks_dir(&self, dir: &Path) -> PathBuf {
        dir.join(&self.tasks_dir)
    }

    /// The domain, the task `name` and its grounding, for a configuration in `dir`.
    pub fn task_world(&self, dir: &Path, name: &str) -> Result<TaskWorld, SymbolicError> {
        TaskWorld::load(&self.domain_file(dir), &self.tasks_dir(dir), name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ARBITER: &str = r#"
prefix = "not read here"

[arbiter]
domain = "domain/kitchen.pddl"
tasks_dir = "tasks"
task = "put-away-sugar"
search = "astar"
enter_threshold = 0.7
stay_threshold = 0.5
heartbeat_hz = 10.0
"#;

    fn err(text: &str) -> String {
        dpdl_toml::section::<ArbiterSettings>(text, "cfg/p.toml")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn the_shipped_table_reads_and_finds_the_shipped_task() {
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config");
        let text = std::fs::read_to_string(format!("{root}/pipeline.toml")).unwrap();
        let a = dpdl_toml::section::<ArbiterSettings>(&text, "pipeline.toml").unwrap();
        let world = a.task_world(Path::new(root), &a.task).unwrap();
        assert_eq!(world.task.name, a.task);
        let a = dpdl_toml::section::<ArbiterSettings>(ARBITER, "x").unwrap();
        assert_eq!((a.search, a.confirm_s), (SearchKind::Astar, 0.0));
        assert_eq!(a.thresholds(), Thresholds::default());
    }

    #[test]
    fn bad_values_are_named_with_their_place() {
        let e = err(&ARBITER.replace("\"astar\"", "\"dijkstra\""));
        assert!(
            e.starts_with("cfg/p.toml:8:") && e.contains("key `arbiter.search`"),
            "{e}"
        );
        assert!(e.contains("astar") && e.contains("gbfs"), "{e}");
        let e = err(&ARBITER.replace("stay_threshold = 0.5", "stay_threshold = 0.9"));
        assert!(
            e.starts_with("cfg/p.toml:10:") && e.contains("arbiter.stay_threshold"),
            "{e}"
        );
        let e = err(&ARBITER.replace(
            "heartbeat_hz = 10.0",
            "heartbeat_hz = 10.0\nconfirm_s = -0.2",
        ));
        assert!(e.contains("key `arbiter.confirm_s`"), "{e}");
        let e = err(&ARBITER.replace(
            "heartbeat_hz = 10.0",
            "heartbeat_hz = 10.0\nlearned_enter_threshold = 0.4",
        ));
        assert!(e.contains("key `arbiter.learned_enter_threshold`"), "{e}");
        let e = err(&ARBITER.replace("heartbeat_hz = 10.0", "heartbeat_hz = 10.0\nconfirm = 1"));
        assert!(
            e.contains("key `arbiter.confirm`") && e.contains("unknown field"),
            "{e}"
        );
    }
}
