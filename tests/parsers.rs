//! Parsers never panic: every configuration, domain, task and scenario file the project
//! ships, mutated a few hundred ways (cut short, bytes flipped, bytes and tokens inserted,
//! seeded), gives a value or an error naming the file, and never a panic. (The MCAP
//! reader's counterpart is in crates/dataset/tests/roundtrip.rs.)

use dpdl_test_support::root;
use rand::{Rng, SeedableRng};
use std::path::Path;

/// Tokens that break parsers in interesting places.
const TOKENS: &[&str] = &[
    "(",
    ")",
    "[",
    "]",
    "{",
    "}",
    "=",
    "\"",
    "'",
    "\n",
    "#",
    ";",
    ":",
    ",",
    ".",
    "-",
    "?",
    "\u{e9}",
    "\u{1F980}",
    "\0",
    "nan",
    "inf",
    "-1e999",
    "1e309",
    "18446744073709551616",
    "(and",
    "(not",
    ":parameters",
    ":precondition",
    "[[events]]",
    "x = ",
];

/// `text` mutated: the `k`-th of a seeded series of cuts, flips and insertions. The result
/// may not be UTF-8; parsers that take `&str` get it lossily.
fn mutate(text: &[u8], k: u64) -> Vec<u8> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(k);
    let mut b = text.to_vec();
    match k % 4 {
        0 => b.truncate(rng.random_range(0..=b.len())),
        1 => {
            for _ in 0..rng.random_range(1..4) {
                let i = rng.random_range(0..b.len());
                b[i] ^= 1 << rng.random_range(0..8);
            }
        }
        2 => {
            let i = rng.random_range(0..=b.len());
            let t = TOKENS[rng.random_range(0..TOKENS.len())];
            b.splice(i..i, t.bytes());
        }
        _ => {
            // A whole line duplicated or removed.
            let lines: Vec<&[u8]> = text.split(|c| *c == b'\n').collect();
            let n = rng.random_range(0..lines.len());
            let mut out: Vec<&[u8]> = lines.clone();
            if rng.random_bool(0.5) {
                out.insert(n, lines[n]);
            } else {
                out.remove(n);
            }
            b = out.join(&b'\n');
        }
    }
    b
}

/// Runs `parse` on 300 mutations of `file` (each written to a scratch file, since some
/// parsers only load), and checks that none panics; returns how many were refused.
fn never_panics(file: &str, parse: impl Fn(&Path) -> Result<(), String>) -> usize {
    let text = std::fs::read(root().join(file)).unwrap();
    let scratch = std::env::temp_dir().join(format!(
        "dpdl-parsers-{}-{}",
        std::process::id(),
        file.replace('/', "_")
    ));
    let mut refused = 0;
    for k in 0..300 {
        let bytes = mutate(&text, k);
        std::fs::write(&scratch, &bytes).unwrap();
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| parse(&scratch)));
        match outcome {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                let named = scratch.file_name().unwrap().to_string_lossy().to_string();
                assert!(
                    e.contains(&named),
                    "{file} mutation {k}: the error does not name the file: {e}"
                );
                refused += 1;
            }
            Err(_) => panic!(
                "{file} mutation {k} panicked the parser; the input:\n{}",
                String::from_utf8_lossy(&bytes)
            ),
        }
    }
    let _ = std::fs::remove_file(&scratch);
    refused
}

#[test]
fn the_pipeline_configuration_parser_never_panics() {
    let refused = never_panics("config/pipeline.toml", |p| {
        dpdl_rt::PipelineConfig::load(p)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
    assert!(
        refused > 50,
        "{refused}: the mutations should break most files"
    );
}

#[test]
fn the_scene_parser_never_panics() {
    let refused = never_panics("config/kitchen.toml", |p| {
        dpdl_kitchen::KitchenConfig::load(p)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
    assert!(refused > 50, "{refused}");
}

#[test]
fn the_pddl_parser_never_panics() {
    let refused = never_panics("config/domain/kitchen.pddl", |p| {
        dpdl_symbolic::Domain::load(p)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
    assert!(refused > 50, "{refused}");
}

#[test]
fn the_task_parser_never_panics() {
    let domain = dpdl_symbolic::Domain::load(root().join("config/domain/kitchen.pddl")).unwrap();
    for task in ["put-away-both", "open-drawer"] {
        let refused = never_panics(&format!("config/tasks/{task}.toml"), |p| {
            dpdl_symbolic::Task::load(p, &domain)
                .map(|_| ())
                .map_err(|e| e.to_string())
        });
        assert!(refused > 50, "{task}: {refused}");
    }
}

#[test]
fn the_scenario_parser_never_panics() {
    let scene = dpdl_kitchen::KitchenConfig::load(root().join("config/kitchen.toml")).unwrap();
    for scenario in ["zero-shot", "reactive-pick"] {
        let refused = never_panics(&format!("config/scenarios/{scenario}.toml"), |p| {
            dpdl_disturb::Scenario::load(p, &scene)
                .map(|_| ())
                .map_err(|e| e.to_string())
        });
        assert!(refused > 50, "{scenario}: {refused}");
    }
}
