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
