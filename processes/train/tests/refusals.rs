//! `dpdl-train` as a process: a request it cannot train on is refused (exit 2, the reason
//! named) before anything is written. (Training itself is tested in `crates/vtcn`.)

use std::process::Command;

fn train(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_dpdl-train"))
        .current_dir(dpdl_test_support::root())
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

#[test]
fn impossible_numbers_and_an_empty_data_directory_are_refused() {
    let empty = std::env::temp_dir().join(format!("dpdl-train-empty-{}", std::process::id()));
    std::fs::create_dir_all(&empty).unwrap();
    let out = empty.join("model");
    let (data, model) = (empty.to_str().unwrap(), out.to_str().unwrap());
    for (extra, says) in [
        (
            vec!["--epochs", "0"],
            "--epochs and --batch must be at least 1",
        ),
        (vec!["--lr=-1"], "--lr above 0"),
        (
            vec!["--input-px", "100"],
            "--input-px 100 must be a multiple of 32",
        ),
        (
            vec!["--channels", "8,0,16,16,16"],
            "--channels takes five widths and --latent and --history one size, each at least 1",
        ),
        (
            vec!["--channels", "8,8,16,16"],
            "--channels takes five widths",
        ),
        (
            vec!["--latent", "0"],
            "--latent and --history one size, each at least 1",
        ),
        (
            vec!["--history", "0"],
            "--latent and --history one size, each at least 1",
        ),
        (vec!["--hand-loss=-1"], "--hand-loss at least 0"),
        (
            vec!["--hand-loss", "1", "--hand-lever-m", "2"],
            "--hand-lever-m in [0, 1]",
        ),
        (vec!["--max-progress", "1.5"], "--max-progress in [0, 1]"),
        (vec!["--pose-aux=-1"], "--pose-aux at least 0"),
        (vec!["--pose-aux=NaN"], "--pose-aux at least 0"),
        (
            vec!["--object-points", "object1,sugar_box"],
            "\"sugar_box\" is not a segmentation class (object1, object2, robot",
        ),
        (
            vec!["--object-points", "object1", "--object-points-weight=-1"],
            "--object-points-weight at least 0",
        ),
        (
            vec!["--crop", "0,0,1"],
            "four fractions left,top,right,bottom",
        ),
        (
            vec!["--crop", "0.5,0,0.4,1"],
            "needs 0 <= left < right <= 1",
        ),
        (vec![], "has no .mcap episodes"),
    ] {
        let mut args = vec!["perception", "--data", data, "--out", model, "--quick"];
        args.extend(extra.iter().copied());
        let (code, err) = train(&args);
        assert_eq!(code, Some(2), "{extra:?}: {err}");
        assert!(err.contains(says), "{extra:?}: {err}");
    }
    assert!(!out.exists(), "nothing was written");
    std::fs::remove_dir_all(&empty).unwrap();
}
