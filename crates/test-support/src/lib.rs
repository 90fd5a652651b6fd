//! What the tests of every crate share: the repository root, and pipeline configurations
//! made from the shipped `config/pipeline.toml` by setting typed values (not by replacing
//! its text, which silently stops testing anything once the text changes).
//!
//! ```no_run
//! let cfg = dpdl_test_support::TestConfig::shipped()
//!     .set("camera.width", 64)
//!     .set("camera.height", 64)
//!     .write("dpdl-test-1234");
//! ```

use std::path::{Path, PathBuf};

/// The repository's root directory.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A release binary of the workspace (`target/release/NAME`), which the process tests
/// start; missing means the tests were not run as `cargo test --workspace --release`.
pub fn release_bin(name: &str) -> PathBuf {
    let path = root().join("target/release").join(name);
    assert!(
        path.exists(),
        "{} is missing: run the tests with `cargo test --workspace --release`",
        path.display()
    );
    path
}

/// The interpreter for the Python example nodes and test clients: `DPDL_PYTHON` if set
/// (then it must have the packages of `examples/python/requirements.txt`: CI sets it, and
/// a test that needs it must run), else `python3` when it has them; `None` means the
/// caller skips, saying so.
pub fn python() -> Option<String> {
    let (python, required) = match std::env::var("DPDL_PYTHON") {
        Ok(p) => (p, true),
        Err(_) => ("python3".to_string(), false),
    };
    let usable = std::process::Command::new(&python)
        .args(["-c", "import iceoryx2, numpy, websockets"])
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        usable || !required,
        "DPDL_PYTHON={python} cannot import iceoryx2, numpy and websockets (pip install -r examples/python/requirements.txt)"
    );
    usable.then_some(python)
}

/// A finished process's stdout followed by its stderr, printed (the test harness shows it
/// when the test fails) and returned for the assertions' messages.
pub fn printed(out: &std::process::Output) -> String {
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{text}");
    text
}

/// Runs the release binary `name` from the repository root to its end; its output is
/// printed ([`printed`]), its exit code returned.
pub fn run_release(name: &str, args: &[&str]) -> Option<i32> {
    let out = std::process::Command::new(release_bin(name))
        .current_dir(root())
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("starting {name}: {e}"));
    printed(&out);
    out.status.code()
}

/// Records `episodes` expert demonstrations of `task` into `out` with `dpdl-run collect`
/// (no dwell, from the training range's first seed), and asserts that it succeeded.
pub fn collect_demonstrations(out: &Path, episodes: usize, task: &str) {
    let out = out.to_str().expect("a UTF-8 path");
    let episodes = episodes.to_string();
    let collect = [
        "collect",
        "--episodes",
        &episodes,
        "--tasks",
        task,
        "--dwell-max-s",
        "0",
        "--first-seed",
        "1000000",
        "--timeout",
        "120",
        "--out",
        out,
    ];
    assert_eq!(
        run_release("dpdl-run", &collect),
        Some(0),
        "collecting into {out}"
    );
}

/// The keys of `config/pipeline.toml` that hold paths relative to its directory: made
/// absolute, so that a copy written elsewhere still finds the domain, tasks and scene.
const PATH_KEYS: [&str; 3] = ["arbiter.domain", "arbiter.tasks_dir", "scene"];

/// A pipeline configuration: the shipped one with some values changed.
#[derive(Debug, Clone)]
pub struct TestConfig {
    table: toml::Table,
}

impl TestConfig {
    /// `config/pipeline.toml` as shipped, its relative paths made absolute.
    pub fn shipped() -> Self {
        let path = root().join("config/pipeline.toml");
        let text = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
        let table: toml::Table = text
            .parse()
            .unwrap_or_else(|e| panic!("parsing {}: {e}", path.display()));
        let mut config = Self { table };
        let dir = root().join("config");
        for key in PATH_KEYS {
            let relative = match config.get(key) {
                toml::Value::String(s) => s.clone(),
                other => panic!("config/pipeline.toml: {key} is {other}, not a path"),
            };
            let absolute = dir.join(relative).display().to_string();
            config = config.set(key, absolute);
        }
        config
    }

    /// Sets the dotted `key` (`"camera.width"`) to `value`. The key must be in the shipped
    /// file and keep its type: a test that set a key the configuration no longer has, or
    /// an integer where a float is read, would test something else than it says.
    pub fn set(mut self, key: &str, value: impl Into<toml::Value>) -> Self {
        let value = value.into();
        let slot = self.slot(key);
        assert!(
            slot.same_type(&value),
            "config/pipeline.toml: {key} is {slot}, a test may not set it to {value}"
        );
        *slot = value;
        self
    }

    /// The value of the dotted `key`.
    pub fn get(&self, key: &str) -> &toml::Value {
        let mut table = &self.table;
        let mut parts = key.split('.').peekable();
        while let Some(part) = parts.next() {
            let value = table
                .get(part)
                .unwrap_or_else(|| panic!("config/pipeline.toml has no {key}"));
            if parts.peek().is_none() {
                return value;
            }
            table = value
                .as_table()
                .unwrap_or_else(|| panic!("config/pipeline.toml: {part} in {key} is no table"));
        }
        panic!("an empty key")
    }

    fn slot(&mut self, key: &str) -> &mut toml::Value {
        let (tables, last) = match key.rsplit_once('.') {
            Some((tables, last)) => (Some(tables), last),
            None => (None, key),
        };
        let mut table = &mut self.table;
        for part in tables.into_iter().flat_map(|t| t.split('.')) {
            table = table
                .get_mut(part)
                .and_then(toml::Value::as_table_mut)
                .unwrap_or_else(|| panic!("config/pipeline.toml has no table {part} of {key}"));
        }
        table
            .get_mut(last)
            .unwrap_or_else(|| panic!("config/pipeline.toml has no {key}"))
    }

    /// Writes the configuration, with `prefix` as its prefix, to the temporary directory
    /// as `<prefix>.toml`; the file is removed when the returned guard is dropped.
    pub fn write(self, prefix: &str) -> ConfigFile {
        let this = self.set("prefix", prefix);
        let path = std::env::temp_dir().join(format!("{prefix}.toml"));
        std::fs::write(
            &path,
            toml::to_string(&this.table).expect("a TOML table serializes"),
        )
        .unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
        ConfigFile(path)
    }
}

/// A configuration file a test wrote, removed when dropped (a failing assertion too leaves
/// none behind). Keep it alive as long as a process started on it may still read it: a
/// temporary dropped at the end of the statement that spawns the process removes the file
/// before the process has opened it.
#[must_use = "the file is removed when the guard is dropped"]
#[derive(Debug)]
pub struct ConfigFile(PathBuf);

impl ConfigFile {
    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl std::ops::Deref for ConfigFile {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for ConfigFile {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for ConfigFile {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

impl Drop for ConfigFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// A started child process that gets SIGTERM and is reaped when dropped, so that a failing
/// assertion leaves no process running and none of its shared memory behind (the
/// project's processes remove their iceoryx2 services on SIGTERM; a killed one leaves
/// them stale). It derefs to the [`std::process::Child`] for its id, pipes and `try_wait`.
pub struct Running(Option<std::process::Child>);

impl Running {
    /// Starts `command`; panics (the test fails) when it cannot be started.
    pub fn spawn(command: &mut std::process::Command) -> Self {
        let child = command
            .spawn()
            .unwrap_or_else(|e| panic!("starting {:?}: {e}", command.get_program()));
        Self(Some(child))
    }

    /// Sends SIGTERM (unless it has ended by itself) and waits for the process to end: how
    /// it ended. Dropping it afterwards does nothing.
    pub fn terminate(&mut self) -> std::process::ExitStatus {
        let child = self.0.as_mut().expect("a running child");
        sigterm(child);
        child.wait().expect("waiting for a child")
    }

    /// Sends SIGTERM (unless it has ended by itself) and collects the rest of its piped
    /// output and how it ended.
    pub fn terminate_with_output(mut self) -> std::process::Output {
        let mut child = self.0.take().expect("a running child");
        sigterm(&mut child);
        child.wait_with_output().expect("waiting for a child")
    }
}

/// SIGTERM to `child` unless it has already ended (and been reaped: its pid may be
/// another process's by now).
fn sigterm(child: &mut std::process::Child) {
    if child.try_wait().ok().flatten().is_none() {
        // SAFETY: kill(2) on our own child, not yet reaped, so its pid is still ours.
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    }
}

impl std::ops::Deref for Running {
    type Target = std::process::Child;
    fn deref(&self) -> &Self::Target {
        self.0.as_ref().expect("a running child")
    }
}

impl std::ops::DerefMut for Running {
    fn deref_mut(&mut self) -> &mut Self::Target {
        self.0.as_mut().expect("a running child")
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        if let Some(child) = &mut self.0 {
            sigterm(child);
            let _ = child.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_config_has_the_values_set_and_absolute_paths() {
        let path = TestConfig::shipped()
            .set("camera.width", 64)
            .set("arbiter.heartbeat_hz", 50.0)
            .write(&format!("dpdl-support-{}", std::process::id()));
        let text = std::fs::read_to_string(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        let table: toml::Table = text.parse().unwrap();
        let config = TestConfig { table };
        assert_eq!(config.get("camera.width").as_integer(), Some(64));
        assert_eq!(config.get("camera.height").as_integer(), Some(256));
        assert_eq!(config.get("arbiter.heartbeat_hz").as_float(), Some(50.0));
        let domain = PathBuf::from(config.get("arbiter.domain").as_str().unwrap());
        assert!(
            domain.is_absolute() && domain.exists(),
            "{}",
            domain.display()
        );
    }

    #[test]
    #[should_panic(expected = "has no camera.widht")]
    fn a_key_the_shipped_config_lacks_is_refused() {
        let _ = TestConfig::shipped().set("camera.widht", 64);
    }

    #[test]
    #[should_panic(expected = "may not set it")]
    fn a_value_of_another_type_is_refused() {
        let _ = TestConfig::shipped().set("arbiter.heartbeat_hz", 50);
    }
}
