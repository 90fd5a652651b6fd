//! Optimal plan lengths against Fast Downward (`astar(lmcut())`), an outside planner used
//! only as a tool, never vendored (GPL). `scripts/crosscheck-planner` installs it in a
//! scratch virtual environment and runs this test; without it the test says it skipped.

use dpdl_test_support::root;
use std::path::{Path, PathBuf};
use std::process::Command;

fn arbiter_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_dpdl-arbiter"))
}

/// `(python, fast-downward.py)` from DPDL_FAST_DOWNWARD, or from the script's venv.
fn fast_downward() -> Option<(PathBuf, PathBuf)> {
    let venv = root().join("target/crosscheck-venv");
    let fd = std::env::var_os("DPDL_FAST_DOWNWARD")
        .map(PathBuf::from)
        .or_else(|| {
            let p = venv
                .join("lib/python3.11/site-packages/up_fast_downward/downward/fast-downward.py");
            p.exists().then_some(p)
        })?;
    Some((venv.join("bin/python"), fd))
}

fn fd_length(python: &Path, fd: &Path, domain: &Path, problem: &Path) -> usize {
    let work = std::env::temp_dir().join(format!("dpdl-fd-{}", std::process::id()));
    std::fs::create_dir_all(&work).unwrap();
    let out = Command::new(python)
        .current_dir(&work)
        .arg(fd)
        .arg(domain)
        .arg(problem)
        .args(["--search", "astar(lmcut())"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .find(|l| l.contains("Plan length:"))
        .unwrap_or_else(|| panic!("Fast Downward found no plan:\n{text}"));
    line.split("Plan length:")
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

fn our_length(domain: &Path, problem: &Path) -> usize {
    let out = Command::new(arbiter_bin())
        .args(["plan", "--search", "astar", "--domain"])
        .arg(domain)
        .arg("--problem")
        .arg(problem)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    text.lines()
        .last()
        .and_then(|l| l.strip_prefix("plan length: "))
        .unwrap()
        .parse()
        .unwrap()
}

#[test]
fn optimal_plan_lengths_match_fast_downward() {
    let Some((python, fd)) = fast_downward() else {
        println!("skipped: Fast Downward is not installed (run scripts/crosscheck-planner)");
        return;
    };
    let mut cases: Vec<(String, PathBuf, PathBuf)> = Vec::new();
    let scratch = std::env::temp_dir().join(format!("dpdl-crosscheck-{}", std::process::id()));
    for task in [
        "open-drawer",
        "pick-spam",
        "pick-sugar",
        "put-away-spam",
        "put-away-sugar",
        "put-away-both",
    ] {
        let dir = scratch.join(task);
        let out = Command::new(arbiter_bin())
            .current_dir(root())
            .args(["export", "--task", task, "--out"])
            .arg(&dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        cases.push((
            task.to_string(),
            dir.join("domain.pddl"),
            dir.join("problem.pddl"),
        ));
    }
    let data = root().join("crates/symbolic/tests/data");
    for (d, p) in [
        ("gripper-domain.pddl", "gripper-p01.pddl"),
        ("blocksworld-domain.pddl", "blocksworld-p04.pddl"),
        ("logistics-domain.pddl", "logistics-p01.pddl"),
    ] {
        cases.push((p.to_string(), data.join(d), data.join(p)));
    }
    for (name, d, p) in &cases {
        let (ours, theirs) = (our_length(d, p), fd_length(&python, &fd, d, p));
        println!("{name:<24} dpdl A* {ours:>3}   Fast Downward astar(lmcut()) {theirs:>3}");
        assert_eq!(ours, theirs, "{name}");
    }
    let _ = std::fs::remove_dir_all(&scratch);
}
