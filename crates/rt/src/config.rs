//! `config/pipeline.toml`: the pipeline's prefix, mode, rates and image size.
//!
//! Unknown keys are errors (a typo must not silently fall back to a default), and every
//! error names the file, the line and column, the key, and what was expected.

use serde::Deserialize;
use std::path::{Path, PathBuf};

/// How time advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Every loop keeps its rate against CLOCK_MONOTONIC (latency benchmarks run here).
    Realtime,
    /// The sim owns time and advances when the pipeline has answered (deterministic).
    Lockstep,
}

impl Mode {
    /// The name in the file and on command lines.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Realtime => "realtime",
            Mode::Lockstep => "lockstep",
        }
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "realtime" => Ok(Mode::Realtime),
            "lockstep" => Ok(Mode::Lockstep),
            other => Err(format!("expected realtime or lockstep, got {other:?}")),
        }
    }
}

/// How perception, the arbiter and motion wait for their input in realtime mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaitStrategy {
    /// Block on the input's iceoryx2 event until it comes (least CPU).
    Blocking,
    /// Sleep until shortly before the next input is due (the camera's rate and the last
    /// arrival say when), then poll ([`crate::Anticipator`]): one scheduler wake-up less
    /// per process on the reaction path, for some CPU spent polling.
    RateAware,
}

/// `[realtime]`: how perception, the arbiter and motion are scheduled and wait for their
/// input in realtime mode (lockstep ignores it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority (1-99) for the three, so that a message wakes its reader ahead
    /// of every normally scheduled thread; 0 leaves them to the normal scheduler.
    pub fifo_priority: u8,
    /// blocking or rate-aware.
    pub wait: WaitStrategy,
    /// rate-aware: start polling at least this long before an input is due, us.
    pub lead_us: u64,
    /// rate-aware: poll until this long after it was due, then block, us.
    pub poll_us: u64,
}

impl RealtimeConfig {
    /// The schedule for a stream at `rate_hz` when waits are rate-aware in realtime mode.
    pub fn anticipator(
        &self,
        mode: Mode,
        rate_hz: f64,
    ) -> Result<Option<crate::Anticipator>, crate::RtError> {
        if mode != Mode::Realtime || self.wait != WaitStrategy::RateAware {
            return Ok(None);
        }
        crate::Anticipator::new(rate_hz, self.lead_us * 1_000, self.poll_us * 1_000).map(Some)
    }

    /// In realtime mode, moves this process to SCHED_FIFO at the configured priority.
    /// Returns a warning to print when that is configured but not permitted here (the
    /// process then runs on the normal scheduler); `dpdl-run --check` reports it too.
    pub fn apply(&self, mode: Mode) -> Option<String> {
        if mode != Mode::Realtime || self.fifo_priority == 0 {
            return None;
        }
        crate::sched::set_fifo_priority(self.fifo_priority)
            .err()
            .map(|e| format!("{e}; running on the normal scheduler (realtime.fifo_priority = 0 silences this)"))
    }
}

/// Loop rates, Hz. Physics must be a multiple of control, control of camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rates {
    /// Physics steps per second.
    pub physics_hz: u32,
    /// Motion's joint command rate.
    pub control_hz: u32,
    /// The sim's joint state publish rate.
    pub joint_state_hz: u32,
    /// Camera frames per second.
    pub camera_hz: u32,
}

/// Camera image size on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageSize {
    /// Pixels a row.
    pub width: u32,
    /// Rows.
    pub height: u32,
}

pub use crate::graph::{RoleSpec, RolesConfig};

/// The whole of `config/pipeline.toml`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineConfig {
    /// Service name prefix: pipelines with different prefixes do not see each other.
    pub prefix: String,
    /// realtime or lockstep.
    pub mode: Mode,
    /// Loop rates.
    pub rates: Rates,
    /// Camera image size.
    pub camera: ImageSize,
    /// The kitchen scene every role shares (robot, furniture, objects, camera), relative
    /// to the configuration file's directory.
    pub scene: PathBuf,
    /// `[arbiter]`, carried as it is: `dpdl_symbolic::ArbiterSettings` owns its schema
    /// (read it with [`PipelineConfig::section`]).
    pub arbiter: toml::Table,
    /// `[motion]`, carried as it is: `dpdl_motion::MotionSettings` owns its schema.
    pub motion: toml::Table,
    /// Scheduling and waiting of the reaction path in realtime mode.
    pub realtime: RealtimeConfig,
    /// The graph: each role's command and the services it reads and writes.
    pub roles: RolesConfig,
    /// Directory of the file this was loaded from (relative paths are resolved against it).
    #[serde(skip)]
    pub dir: PathBuf,
    /// The file's name and text, for the sections' errors.
    #[serde(skip)]
    source: (PathBuf, String),
}

/// A configuration file that could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Read {
        /// The file.
        file: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not valid TOML or does not match the schema.
    #[error("{file}:{line}:{column}: key `{key}`: {message}")]
    Invalid {
        /// The file.
        file: PathBuf,
        /// 1-based line of the offending text (0 if unknown).
        line: usize,
        /// 1-based column (0 if unknown).
        column: usize,
        /// Dotted path of the key (`rates.camera_hz`); `.` for the top level.
        key: String,
        /// What was wrong and what was expected.
        message: String,
    },
}

impl PipelineConfig {
    /// A path from the configuration, resolved against the configuration file's directory.
    pub fn resolve(&self, path: &Path) -> PathBuf {
        if path.is_absolute() {
            path.to_path_buf()
        } else {
            self.dir.join(path)
        }
    }

    /// The kitchen scene's file (`scene`, resolved).
    pub fn scene_file(&self) -> PathBuf {
        self.resolve(&self.scene)
    }

    /// Applies a process's `--scene` flag, where given (a path relative to the working
    /// directory, not to the file), so that [`Self::scene_file`] names it from then on.
    pub fn apply_scene_flag(&mut self, scene: Option<&Path>) -> Result<(), String> {
        if let Some(p) = scene {
            self.scene =
                std::path::absolute(p).map_err(|e| format!("--scene {}: {e}", p.display()))?;
        }
        Ok(())
    }

    /// A table that a library owns (`[arbiter]`: `dpdl_symbolic::ArbiterSettings`,
    /// `[motion]`: `dpdl_motion::MotionSettings`), read and checked with errors that name
    /// this file, the line, the column and the key.
    pub fn section<T: dpdl_toml::Section>(&self) -> Result<T, ConfigError> {
        let (file, text) = &self.source;
        dpdl_toml::section(text, &file.display().to_string()).map_err(|e| ConfigError::Invalid {
            file: file.clone(),
            line: e.line,
            column: e.column,
            key: e.key,
            message: e.message,
        })
    }

    /// Reads and checks a configuration file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            file: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and checks configuration text; `file` is named in errors.
    pub fn parse(text: &str, file: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let mut config: PipelineConfig = parse_toml(text, file.as_ref())?;
        config.validate(text, file.as_ref())?;
        config.dir = file
            .as_ref()
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default();
        config.source = (file.as_ref().to_path_buf(), text.to_string());
        Ok(config)
    }

    fn validate(&self, text: &str, file: &Path) -> Result<(), ConfigError> {
        let fail = |key: &str, message: String| {
            let (line, column) = dpdl_toml::find_key(text, key);
            Err(ConfigError::Invalid {
                file: file.to_path_buf(),
                line,
                column,
                key: key.to_string(),
                message,
            })
        };
        let r = &self.rates;
        for (key, hz) in [
            ("rates.physics_hz", r.physics_hz),
            ("rates.control_hz", r.control_hz),
            ("rates.joint_state_hz", r.joint_state_hz),
            ("rates.camera_hz", r.camera_hz),
        ] {
            if hz == 0 {
                return fail(key, "expected a rate above 0 Hz".into());
            }
        }
        // (rate, the rate it must divide), each named as in the file.
        for ((key, hz), (of_key, of_hz)) in [
            (
                ("rates.control_hz", r.control_hz),
                ("rates.physics_hz", r.physics_hz),
            ),
            (
                ("rates.joint_state_hz", r.joint_state_hz),
                ("rates.physics_hz", r.physics_hz),
            ),
            (
                ("rates.camera_hz", r.camera_hz),
                ("rates.control_hz", r.control_hz),
            ),
        ] {
            if !of_hz.is_multiple_of(hz) {
                return fail(
                    key,
                    format!("expected a divisor of {of_key} ({of_hz}), got {hz}"),
                );
            }
        }
        for (key, px) in [
            ("camera.width", self.camera.width),
            ("camera.height", self.camera.height),
        ] {
            if !(8..=4096).contains(&px) {
                return fail(key, format!("expected 8..=4096 pixels, got {px}"));
            }
        }
        let rt = &self.realtime;
        if rt.fifo_priority > 99 {
            return fail(
                "realtime.fifo_priority",
                format!(
                    "expected 0 (off) or a SCHED_FIFO priority 1-99, got {}",
                    rt.fifo_priority
                ),
            );
        }
        if rt.poll_us == 0 || rt.poll_us > 1_000_000 / u64::from(r.camera_hz) {
            return fail(
                "realtime.poll_us",
                format!(
                    "expected 1 us up to one camera period ({} us), got {}",
                    1_000_000 / u64::from(r.camera_hz),
                    rt.poll_us
                ),
            );
        }
        if rt.lead_us > 2_000 {
            return fail(
                "realtime.lead_us",
                format!("expected at most 2000 us, got {}", rt.lead_us),
            );
        }
        if let Err(e) = self.roles.check() {
            return fail(&e.key, e.message);
        }
        if let Err(message) = check_prefix(&self.prefix) {
            return fail("prefix", message);
        }
        Ok(())
    }

    /// Replaces the configured prefix (a `--prefix` flag), checked like the file's.
    pub fn set_prefix(&mut self, prefix: &str) -> Result<(), String> {
        check_prefix(prefix).map_err(|m| format!("--prefix: {m}"))?;
        self.prefix = prefix.to_string();
        Ok(())
    }
}

fn check_prefix(prefix: &str) -> Result<(), String> {
    if prefix.is_empty()
        || !prefix
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-/".contains(c))
    {
        return Err(format!(
            "expected a non-empty name of letters, digits, '_', '-' or '/', got {prefix:?}"
        ));
    }
    Ok(())
}

/// Deserializes TOML into `T`, reporting the key path and position of any error.
pub fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    file: &Path,
) -> Result<T, ConfigError> {
    dpdl_toml::from_str(text, &file.display().to_string()).map_err(|e| ConfigError::Invalid {
        file: file.to_path_buf(),
        line: e.line,
        column: e.column,
        key: e.key,
        message: e.message,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
prefix = "dpdl"
mode = "realtime"
scene = "kitchen.toml"

[rates]
physics_hz = 240
control_hz = 120
joint_state_hz = 120
camera_hz = 30

[camera]
width = 256
height = 256

# Carried, not read here (crates/symbolic and crates/motion own them).
[arbiter]
heartbeat_hz = 10.0

[motion]

[realtime]
fifo_priority = 10
wait = "blocking"
lead_us = 300
poll_us = 1500

[roles.sim]
command = "dpdl-sim"
reads = ["robot/joint_command"]
writes = ["camera/rgb", "robot/joint_state", "world/truth"]
clock = true

[roles.perception]
command = "dpdl-perception"
reads = ["camera/rgb", "robot/joint_state"]
writes = ["perception/predicates"]
restart = true

[roles.arbiter]
command = "dpdl-arbiter"
reads = ["perception/predicates"]
writes = ["arbiter/operator"]

[roles.motion]
command = "dpdl-motion"
reads = ["arbiter/operator", "robot/joint_state"]
writes = ["robot/joint_command"]

[roles.disturb]
command = "dpdl-disturb"
reads = ["world/truth"]
writes = ["sim/disturbance"]

[roles.record]
command = "dpdl-record"
reads = ["camera/rgb", "world/truth"]
writes = []

[roles.view]
command = "dpdl-view"
reads = ["camera/rgb", "robot/joint_state"]
writes = []
"#;

    fn err(text: &str) -> String {
        PipelineConfig::parse(text, "cfg/p.toml")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn the_shipped_config_loads() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/pipeline.toml");
        let c = PipelineConfig::load(path).unwrap();
        assert_eq!(c.rates.physics_hz % c.rates.control_hz, 0);
        assert!(c.scene_file().exists(), "{:?}", c.scene_file());
        assert_eq!(PipelineConfig::parse(GOOD, "x").unwrap().camera.width, 256);
    }

    #[derive(Debug, serde::Deserialize)]
    #[allow(dead_code)]
    struct Heartbeat {
        heartbeat_hz: f64,
    }

    impl dpdl_toml::Section for Heartbeat {
        const NAME: &'static str = "arbiter";
    }

    #[test]
    fn a_section_is_read_by_its_owner_with_this_files_positions() {
        // rt does not know `[arbiter]`'s schema: a wrong type there loads, and the owner's
        // reading names the place.
        let c = PipelineConfig::parse(
            &GOOD.replace("heartbeat_hz = 10.0", "heartbeat_hz = \"x\""),
            "cfg/p.toml",
        )
        .unwrap();
        let e = c.section::<Heartbeat>().unwrap_err().to_string();
        assert!(
            e.starts_with("cfg/p.toml:18:") && e.contains("key `arbiter.heartbeat_hz`"),
            "{e}"
        );
        let c = PipelineConfig::parse(GOOD, "cfg/p.toml").unwrap();
        assert_eq!(c.section::<Heartbeat>().unwrap().heartbeat_hz, 10.0);
        assert_eq!(c.scene_file(), Path::new("cfg/kitchen.toml"));
        let mut c = c;
        c.apply_scene_flag(Some(Path::new("other/scene.toml")))
            .unwrap();
        assert_eq!(
            c.scene_file(),
            std::env::current_dir().unwrap().join("other/scene.toml"),
            "a flag is relative to the working directory"
        );
    }

    #[test]
    fn realtime_scheduling_is_checked() {
        let e = err(&GOOD.replace("fifo_priority = 10", "fifo_priority = 120"));
        assert!(e.contains("key `realtime.fifo_priority`"), "{e}");
        assert!(e.contains("1-99"), "{e}");
        let e = err(&GOOD.replace("wait = \"blocking\"", "wait = \"spin\""));
        assert!(e.contains("realtime.wait"), "{e}");
        let e = err(&GOOD.replace("poll_us = 1500", "poll_us = 0"));
        assert!(e.contains("key `realtime.poll_us`"), "{e}");
        // Lockstep never waits rate-aware.
        let c = PipelineConfig::parse(
            &GOOD.replace("wait = \"blocking\"", "wait = \"rate-aware\""),
            "x",
        )
        .unwrap();
        assert!(
            c.realtime
                .anticipator(Mode::Realtime, 30.0)
                .unwrap()
                .is_some()
        );
        assert!(
            c.realtime
                .anticipator(Mode::Lockstep, 30.0)
                .unwrap()
                .is_none()
        );
        assert_eq!(c.realtime.apply(Mode::Lockstep), None);
    }

    #[test]
    fn an_unknown_key_is_named_with_file_and_position() {
        let e = err(&GOOD.replace("camera_hz = 30", "camera_hz = 30\ncamera_fps = 30"));
        assert!(e.starts_with("cfg/p.toml:11:"), "{e}");
        assert!(e.contains("key `rates.camera_fps`"), "{e}");
        assert!(e.contains("unknown field"), "{e}");
    }

    #[test]
    fn a_wrong_type_names_the_key_and_what_was_expected() {
        let e = err(&GOOD.replace("camera_hz = 30", "camera_hz = \"fast\""));
        assert!(e.starts_with("cfg/p.toml:10:"), "{e}");
        assert!(e.contains("key `rates.camera_hz`"), "{e}");
        assert!(e.contains("u32") || e.contains("integer"), "{e}");
    }

    #[test]
    fn the_readmes_graph_is_the_shipped_one() {
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
        let c = PipelineConfig::load(format!("{root}/config/pipeline.toml")).unwrap();
        let readme = std::fs::read_to_string(format!("{root}/README.md")).unwrap();
        let start = "<!-- graph: generated by `dpdl-run --check` from config/pipeline.toml -->\n";
        let shown = readme
            .split_once(start)
            .and_then(|(_, rest)| rest.split_once("<!-- /graph -->"))
            .map(|(table, _)| table)
            .expect("README.md has the graph's markers");
        assert_eq!(
            shown,
            c.roles.table(),
            "README.md's graph differs from config/pipeline.toml's: paste `dpdl-run --check`'s table"
        );
    }

    #[test]
    fn a_bad_graph_is_named_with_the_role_and_its_position() {
        let e = err(&GOOD.replace(
            "writes = [\"arbiter/operator\"]",
            "writes = [\"arbiter/operatr\"]",
        ));
        assert!(e.starts_with("cfg/p.toml:"), "{e}");
        assert!(
            e.contains("key `roles.arbiter.writes`")
                && e.contains("no service \"arbiter/operatr\""),
            "{e}"
        );
        // A line and column, not 0:0: the key is found in the text.
        assert!(!e.starts_with("cfg/p.toml:0:"), "{e}");
        let e = err(&GOOD.replace("clock = true\n", "clock = true\nrestart = true\n"));
        assert!(e.contains("key `roles.sim.restart`"), "{e}");
        let e = err(&GOOD.replace("[roles.record]\n", "[roles.record]\nrestrat = true\n"));
        assert!(
            e.contains("roles.record.restrat") && e.contains("unknown field"),
            "{e}"
        );
    }

    #[test]
    fn a_missing_key_and_a_bad_mode_are_named() {
        let e = err(&GOOD.replace("joint_state_hz = 120\n", ""));
        assert!(e.contains("key `rates.joint_state_hz`"), "{e}");
        assert!(e.contains("missing field"), "{e}");
        let e = err(&GOOD.replace("\"realtime\"", "\"fast\""));
        assert!(e.contains("key `mode`") && e.contains("realtime"), "{e}");
    }

    #[test]
    fn rates_must_be_integer_multiples() {
        let e = err(&GOOD.replace("camera_hz = 30", "camera_hz = 50"));
        assert!(e.starts_with("cfg/p.toml:10:"), "{e}");
        assert!(
            e.contains("key `rates.camera_hz`") && e.contains("divisor"),
            "{e}"
        );
        let e = err(&GOOD.replace("width = 256", "width = 0"));
        assert!(e.contains("key `camera.width`"), "{e}");
        let e = err(&GOOD.replace("\"dpdl\"", "\"a b\""));
        assert!(e.contains("key `prefix`"), "{e}");
    }

    #[test]
    fn broken_toml_names_the_position() {
        let e = err("prefix = \n");
        assert!(e.starts_with("cfg/p.toml:1:"), "{e}");
    }
}
