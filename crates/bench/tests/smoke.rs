//! The benchmark runs end to end and writes the JSON it promises. Timings are not asserted
//! (benchmarks are programs, not timed tests); shape and bookkeeping are.

use std::process::Command;

const BENCH: &str = env!("CARGO_BIN_EXE_dpdl-bench");

#[test]
fn ipc_quick_run_writes_a_row_per_transport_and_size() {
    if cfg!(debug_assertions) {
        // This build of the benchmark is a debug build: it must refuse to measure.
        let out = Command::new(BENCH)
            .args(["ipc", "--quick"])
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("debug build"), "{err}");
        return;
    }
    let json = std::env::temp_dir().join(format!("dpdl-bench-smoke-{}.json", std::process::id()));
    let out = Command::new(BENCH)
        .args([
            "ipc",
            "--sizes",
            "32x32,64x48",
            "--count",
            "40",
            "--rate-hz",
            "400",
        ])
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "dpdl-bench failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let _ = std::fs::remove_file(&json);
    let rows = rows.as_array().expect("a JSON array");
    assert_eq!(rows.len(), 8, "4 transports x 2 sizes");
    let mut seen = Vec::new();
    for r in rows {
        let f = |k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k} in {r}"));
        assert_eq!(
            f("samples") + f("lost"),
            40.0,
            "every frame is received or counted lost: {r}"
        );
        assert!(f("samples") > 0.0, "{r}");
        assert!(
            f("p50_us") <= f("p99_us") && f("p99_us") <= f("p999_us"),
            "{r}"
        );
        assert!(f("p999_us") <= f("max_us") && f("p50_us") > 0.0, "{r}");
        assert!(f("sub_cpu_pct") >= 0.0, "{r}");
        seen.push((
            r["transport"].as_str().unwrap().to_string(),
            f("width") as u32,
            f("height") as u32,
        ));
    }
    for t in ["iox2-waitset", "iox2-poll", "iox2-rate-aware", "uds-copy"] {
        for (w, h) in [(32, 32), (64, 48)] {
            assert!(
                seen.contains(&(t.to_string(), w, h)),
                "missing {t} {w}x{h}: {seen:?}"
            );
        }
    }
}

#[test]
fn reaction_quick_run_follows_each_teleport_through_every_stage() {
    if cfg!(debug_assertions) {
        return;
    }
    let dir = std::env::temp_dir();
    let json = dir.join(format!("dpdl-bench-reaction-{}.json", std::process::id()));
    let plot = dir.join(format!("dpdl-bench-reaction-{}.svg", std::process::id()));
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    // SCHED_FIFO only where this machine permits it (root in CI).
    let variants: Vec<&str> = if dpdl_rt::sched::fifo_permitted(10).is_ok() {
        vec!["normal", "fifo"]
    } else {
        vec!["normal", "rate-aware"]
    };
    let out = Command::new(BENCH)
        .current_dir(&root)
        .args(["reaction", "--count", "3", "--gap-s", "0.3,0.5"])
        .arg("--variants")
        .arg(variants.join(","))
        .arg("--json")
        .arg(&json)
        .arg("--plot")
        .arg(&plot)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "dpdl-bench reaction failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["samples"], 3);
    assert_eq!(v["camera_hz"], 30);
    // Each variant was measured with its own pipeline.
    for w in variants {
        assert_eq!(v["variants"][w]["samples"], 3, "{w}");
    }
    for stage in [
        "frame",
        "perception",
        "arbiter",
        "motion",
        "total",
        "overhead",
    ] {
        let s = &v["stages"][stage];
        let (p50, max) = (s["p50_us"].as_f64().unwrap(), s["max_us"].as_f64().unwrap());
        assert!(p50 > 0.0 && p50 <= max, "{stage}: {s}");
    }
    // Each teleport's stages add up to its total, so the worst total is at most the sum of
    // the worst stages (within the histograms' 0.1 % resolution).
    let sum: f64 = ["frame", "perception", "arbiter", "motion"]
        .iter()
        .map(|s| v["stages"][s]["max_us"].as_f64().unwrap())
        .sum();
    assert!(v["stages"]["total"]["max_us"].as_f64().unwrap() <= sum * 1.005);
    assert!(std::fs::read_to_string(&plot).unwrap().starts_with("<svg"));
}
