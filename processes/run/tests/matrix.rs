//! The evaluation matrix through `dpdl-run` with real pipelines: a small matrix run whole,
//! then as two shards one after the other and merged, gives the same table.

use dpdl_test_support::release_bin as bin;
use dpdl_test_support::root;
use std::path::{Path, PathBuf};
use std::process::Command;

const MATRIX: &str = "processes/run/tests/fixtures/tiny-matrix.toml";

/// Runs `dpdl-run ARGS` in the repository and returns its stdout (asserting exit 0).
fn dpdl_run(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_dpdl-run"))
        .current_dir(root())
        .args(args)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    println!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(out.status.code(), Some(0), "dpdl-run {args:?} failed");
    text
}

/// The table as printed: from its header line to the notes' end (before `figure: ...`).
fn table(stdout: &str) -> &str {
    let t = &stdout[stdout.find("| |").expect("a table")..];
    t.split("figure:").next().unwrap_or(t)
}

fn report(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// What identifies each episode and how it ended (wall times differ between runs).
fn ends(r: &serde_json::Value) -> Vec<(u64, String, String, u64, bool)> {
    (r["episodes"].as_array().unwrap().iter())
        .map(|e| {
            (
                e["index"].as_u64().unwrap(),
                e["column"].as_str().unwrap().to_string(),
                e["row"].as_str().unwrap().to_string(),
                e["seed"].as_u64().unwrap(),
                e["success"].as_bool().unwrap(),
            )
        })
        .collect()
}

#[test]
fn a_matrix_run_in_two_shards_and_merged_gives_the_table_of_the_whole_run() {
    for role in [
        "dpdl-sim",
        "dpdl-perception",
        "dpdl-arbiter",
        "dpdl-motion",
        "dpdl-disturb",
    ] {
        bin(role);
    }
    let dir = std::env::temp_dir().join(format!("dpdl-matrix-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = |name: &str| -> PathBuf { dir.join(name) };
    let path = |p: &PathBuf| p.to_str().unwrap().to_string();
    let common = ["eval", "--matrix", MATRIX, "--seeds", "2", "--jobs", "2"];

    let whole = file("whole.json");
    let whole_out = dpdl_run(&[&common[..], &["--json", &path(&whole)]].concat());
    for i in 0..2 {
        let shard = format!("{i}/2");
        let part = path(&file(&format!("part{i}.json")));
        let out = dpdl_run(&[&common[..], &["--shard", &shard, "--json", &part]].concat());
        assert!(out.contains(&format!("Shard {shard} only")), "{out}");
    }
    let merged = file("merged.json");
    let figure = file("merged.svg");
    let merged_out = dpdl_run(&[
        "merge",
        &path(&file("part1.json")),
        &path(&file("part0.json")),
        "--json",
        &path(&merged),
        "--figure",
        &path(&figure),
    ]);

    let (w, m) = (report(&whole), report(&merged));
    assert_eq!(m["cells"], w["cells"]);
    assert_eq!(ends(&m), ends(&w));
    assert_eq!(table(&merged_out), table(&whole_out));
    // Two rows of the Oracle over 2 scenes each; the column this build cannot run is
    // said, not counted.
    assert_eq!(ends(&w).len(), 4);
    assert!(table(&whole_out).contains("n/a: PoseCNN: no perception backend `posecnn`"));
    let svg = std::fs::read_to_string(&figure).unwrap();
    assert!(svg.contains("<svg") && svg.contains("Pick Sugar"), "{svg}");

    // A part given twice is refused, and nothing is written.
    let out = Command::new(env!("CARGO_BIN_EXE_dpdl-run"))
        .current_dir(root())
        .args([
            "merge",
            &path(&file("part0.json")),
            &path(&file("part0.json")),
        ])
        .args(["--json", &path(&file("bad.json"))])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("given twice"));
    assert!(!file("bad.json").exists());
    std::fs::remove_dir_all(&dir).ok();
}
