//! An evaluation matrix (`dpdl-run eval --matrix paper`): the columns of the paper's Table
//! II (a perception backend, a motion policy, whether an arbiter runs) against its rows (a
//! task, or a task under a disturbance scenario), each cell over the same seeded scenes,
//! printed beside the paper's figures.
//!
//! The matrix is data, in `config/matrices/<name>.toml`. This module is the pure part: the
//! file, the deterministic list of episodes and its split into shards, the cells counted
//! from the episodes, the table and the figure. Running the episodes is `batch`'s pool.

use crate::names::Perception;
use anyhow::{Context, Result};
use dpdl_motion::PolicyKind;
use dpdl_rt::Refused;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The matrix file: its columns and rows, in the order the table shows them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Matrix {
    /// What the matrix is.
    pub description: String,
    /// Where the paper's figures come from.
    #[serde(default)]
    pub source: Option<String>,
    /// The systems compared.
    pub columns: Vec<Column>,
    /// The tasks (and scenarios) they are compared on.
    pub rows: Vec<Row>,
}

/// One system: a perception backend and a motion policy, with or without the arbiter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Column {
    /// The name in the table (and in the JSON's cells).
    pub name: String,
    /// `dpdl-perception --backend` (or `none`: no perception, no arbiter).
    pub perception: String,
    /// `dpdl-motion --policy`.
    pub motion: String,
    /// Whether the arbiter chooses operators; without it the task's goal is judged from
    /// the world's truth alone.
    #[serde(default = "yes")]
    pub arbiter: bool,
    /// A note printed under the table.
    #[serde(default)]
    pub note: Option<String>,
}

fn yes() -> bool {
    true
}

/// One row: a task, or a disturbance scenario (whose task it is), for some columns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Row {
    /// The name in the table.
    pub label: String,
    /// The task (a scenario's own task when only `scenario` is given).
    #[serde(default)]
    pub task: Option<String>,
    /// A disturbance scenario (a name in config/scenarios).
    #[serde(default)]
    pub scenario: Option<String>,
    /// The columns this row is run for (default: all).
    #[serde(default)]
    pub columns: Option<Vec<String>>,
    /// The paper's success rate per column, %.
    #[serde(default)]
    pub paper: BTreeMap<String, f64>,
}

impl Matrix {
    /// `--matrix NAME`: a file, or a name in `config/matrices`.
    pub fn path_of(name: &str) -> PathBuf {
        crate::setup::named_file(name, "config/matrices")
    }

    /// Reads and checks a matrix file; errors name the file and the key.
    pub fn load(path: &Path) -> Result<Matrix> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| Refused::new(format!("--matrix: cannot read {}: {e}", path.display())))?;
        let m: Matrix = dpdl_toml::from_str(&text, &path.display().to_string())
            .map_err(|e| Refused::new(e.to_string()))?;
        m.check()
            .map_err(|e| Refused::new(format!("{}: {e}", path.display())))?;
        Ok(m)
    }

    fn check(&self) -> Result<(), String> {
        if self.columns.is_empty() || self.rows.is_empty() {
            return Err("a matrix needs at least one column and one row".into());
        }
        for (i, c) in self.columns.iter().enumerate() {
            if self.columns[..i].iter().any(|d| d.name == c.name) {
                return Err(format!("columns: {:?} is named twice", c.name));
            }
        }
        for (i, r) in self.rows.iter().enumerate() {
            if self.rows[..i].iter().any(|d| d.label == r.label) {
                return Err(format!("rows: {:?} is named twice", r.label));
            }
            if r.task.is_none() && r.scenario.is_none() {
                return Err(format!("rows.{}: needs a `task` or a `scenario`", r.label));
            }
            let named = r.columns.iter().flatten().chain(r.paper.keys());
            for c in named {
                if !self.columns.iter().any(|d| &d.name == c) {
                    return Err(format!("rows.{}: no column named {c:?}", r.label));
                }
            }
        }
        Ok(())
    }

    /// Whether `row` is run for `column`.
    pub fn has(&self, row: &Row, column: &Column) -> bool {
        row.columns
            .as_ref()
            .is_none_or(|cs| cs.iter().any(|c| c == &column.name))
    }
}

/// What a column runs, once its names are known to this build.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct System {
    pub perception: Perception,
    pub motion: PolicyKind,
}

impl Column {
    /// The backend and the policy this build has for the column, or why it cannot be run.
    pub fn system(&self) -> Result<System, String> {
        let perception = <Perception as clap::ValueEnum>::from_str(&self.perception, false)
            .map_err(|_| format!("no perception backend `{}` in this build", self.perception))?;
        let motion: PolicyKind = (self.motion.parse())
            .map_err(|_| format!("no motion policy `{}` in this build", self.motion))?;
        if self.arbiter != motion.takes_operators() {
            return Err(format!(
                "arbiter = {}, but motion policy {motion} {} operators",
                self.arbiter,
                if motion.takes_operators() {
                    "follows"
                } else {
                    "takes no"
                }
            ));
        }
        crate::names::check_system(perception, motion)?;
        Ok(System { perception, motion })
    }
}

/// `--shard I/N`: the items whose index is I modulo N (I from 0), so that N machines
/// share a matrix (or a collection) and `merge` joins their parts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("--shard {s:?}: expected I/N with 0 <= I < N (e.g. 0/4)");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count) = (i.trim().parse().map_err(|_| bad())?, n.trim().parse());
        let count: usize = count.map_err(|_| bad())?;
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl Shard {
    /// This shard's part of `items`, with each item's index in the whole list.
    pub fn take<T: Clone>(self, items: &[T]) -> Vec<(usize, T)> {
        (items.iter().cloned().enumerate())
            .filter(|(i, _)| i % self.count == self.index)
            .collect()
    }
}

/// One episode of the matrix, before it runs.
#[derive(Debug, Clone, PartialEq)]
pub struct Item {
    /// Index of the column and the row in the matrix.
    pub column: usize,
    pub row: usize,
    /// The task, and the scenario file, as resolved.
    pub task: String,
    pub scenario: Option<PathBuf>,
    pub seed: u64,
}

/// A row's task and scenario, resolved: (task, scenario file).
pub type Resolved = (String, Option<PathBuf>);

/// Every episode of the matrix in table order (row, then column, then seed), for the
/// columns `runnable` says this build can run; `seeds_of(task)` gives each task's scenes.
pub fn items(
    m: &Matrix,
    resolved: &[Resolved],
    runnable: &[bool],
    seeds_of: &mut dyn FnMut(&str) -> Result<Vec<u64>>,
) -> Result<Vec<Item>> {
    let mut out = Vec::new();
    for (r, (row, (task, scenario))) in m.rows.iter().zip(resolved).enumerate() {
        let seeds = seeds_of(task).with_context(|| format!("the scenes of row {}", row.label))?;
        for (c, column) in m.columns.iter().enumerate() {
            if !runnable[c] || !m.has(row, column) {
                continue;
            }
            for &seed in &seeds {
                out.push(Item {
                    column: c,
                    row: r,
                    task: task.clone(),
                    scenario: scenario.clone(),
                    seed,
                });
            }
        }
    }
    Ok(out)
}

/// How one episode of the matrix ended (the JSON's `episodes`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// Its index in the whole matrix's list of episodes.
    pub index: usize,
    pub column: String,
    pub row: String,
    pub task: String,
    pub scenario: Option<String>,
    pub seed: u64,
    pub success: bool,
    pub reason: String,
    /// The supervisor's whole outcome (`null` when the episode could not be run at all).
    pub outcome: Option<serde_json::Value>,
}

/// A cell of the table (the JSON's `cells`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    pub column: String,
    pub row: String,
    pub task: String,
    pub scenario: Option<String>,
    pub episodes: usize,
    pub successes: usize,
    /// The paper's rate, %, where it gives one.
    pub paper_percent: Option<f64>,
}

/// A column this build cannot run, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Unavailable {
    pub column: String,
    pub why: String,
}

/// A run of the matrix, whole or one shard of it (`--json`), or parts merged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// The matrix as it was run (merge refuses parts of different matrices).
    pub matrix: Matrix,
    pub seeds: u64,
    pub first_seed: u64,
    /// The shard this part is (`null`: the whole matrix, run at once or merged).
    pub shard: Option<Shard>,
    /// Episodes in the whole matrix (all shards).
    pub planned: usize,
    pub cells: Vec<Cell>,
    pub unavailable: Vec<Unavailable>,
    pub episodes: Vec<Episode>,
}

/// The cells, counted from `episodes`, in table order; every cell the matrix runs is
/// there (with 0 episodes if none of its episodes are in this part).
pub fn cells(m: &Matrix, unavailable: &[Unavailable], episodes: &[Episode]) -> Vec<Cell> {
    let mut out = Vec::new();
    for row in &m.rows {
        for column in &m.columns {
            if !m.has(row, column) || unavailable.iter().any(|u| u.column == column.name) {
                continue;
            }
            let of: Vec<&Episode> = (episodes.iter())
                .filter(|e| e.column == column.name && e.row == row.label)
                .collect();
            let first = of.first();
            out.push(Cell {
                column: column.name.clone(),
                row: row.label.clone(),
                task: first
                    .map(|e| e.task.clone())
                    .or(row.task.clone())
                    .unwrap_or_default(),
                scenario: row.scenario.clone(),
                episodes: of.len(),
                successes: of.iter().filter(|e| e.success).count(),
                paper_percent: row.paper.get(&column.name).copied(),
            });
        }
    }
    out
}

impl Report {
    /// Joins the parts of a sharded run: the same matrix, seeds and shard count, every
    /// shard once, every planned episode once.
    pub fn merge(parts: Vec<(PathBuf, Report)>) -> Result<Report> {
        let Some((first_path, first)) = parts.first() else {
            return Err(Refused::new("merge: no parts given").into());
        };
        let count = (first.shard.map(|s| s.count)).ok_or_else(|| {
            Refused::new(format!("merge: {} is not a shard", first_path.display()))
        })?;
        let mut seen = vec![None::<&Path>; count];
        for (path, p) in &parts {
            let same = p.matrix == first.matrix
                && (p.seeds, p.first_seed, p.planned)
                    == (first.seeds, first.first_seed, first.planned)
                && p.unavailable == first.unavailable;
            if !same {
                return Err(Refused::new(format!(
                    "merge: {} is not a part of the same run as {} (matrix, seeds, first seed or columns differ)",
                    path.display(),
                    first_path.display()
                ))
                .into());
            }
            let shard = p.shard.filter(|s| s.count == count).ok_or_else(|| {
                Refused::new(format!(
                    "merge: {} is not a shard of {count}",
                    path.display()
                ))
            })?;
            if let Some(other) = seen[shard.index].replace(path) {
                return Err(Refused::new(format!(
                    "merge: shard {shard} is given twice ({} and {})",
                    other.display(),
                    path.display()
                ))
                .into());
            }
        }
        if let Some(missing) = seen.iter().position(Option::is_none) {
            return Err(Refused::new(format!("merge: shard {missing}/{count} is missing")).into());
        }
        let mut episodes: Vec<Episode> =
            parts.iter().flat_map(|(_, p)| p.episodes.clone()).collect();
        episodes.sort_by_key(|e| e.index);
        let indices: Vec<usize> = episodes.iter().map(|e| e.index).collect();
        if indices != (0..first.planned).collect::<Vec<_>>() {
            return Err(Refused::new(format!(
                "merge: the parts hold {} episodes of the {} planned, or some twice (an interrupted shard?)",
                episodes.len(),
                first.planned
            ))
            .into());
        }
        Ok(Report {
            cells: cells(&first.matrix, &first.unavailable, &episodes),
            shard: None,
            episodes,
            ..first.clone()
        })
    }

    /// The table in Markdown: for each row, ours (successes/episodes) and, where the paper
    /// gives one, the paper's rate; the columns this build cannot run, and the notes, below.
    pub fn table(&self) -> String {
        let m = &self.matrix;
        let mut s = String::new();
        s += "| |";
        for c in &m.columns {
            s += &format!(" {} |", c.name);
        }
        s += "\n|---|";
        s += &"---|".repeat(m.columns.len());
        s += "\n";
        for row in &m.rows {
            s += &format!("| ours, {} |", row.label);
            for c in &m.columns {
                let cell = (self.cells.iter()).find(|x| x.row == row.label && x.column == c.name);
                let text = match cell {
                    Some(x) => format!(
                        "{}/{} ({:.0} %)",
                        x.successes,
                        x.episodes,
                        100.0 * x.successes as f64 / x.episodes.max(1) as f64
                    ),
                    None if !m.has(row, c) => String::new(),
                    None => "n/a".into(),
                };
                s += &format!(" {text} |");
            }
            s += "\n";
            if !row.paper.is_empty() {
                s += &format!("| paper, {} |", row.label);
                for c in &m.columns {
                    match row.paper.get(&c.name) {
                        Some(p) => s += &format!(" {p:.0} |"),
                        None => s += " |",
                    }
                }
                s += "\n";
            }
        }
        if let Some(shard) = self.shard {
            s += &format!(
                "\nShard {shard} only ({} of the {} episodes): join the parts with `scripts/eval merge`.\n",
                self.episodes.len(),
                self.planned
            );
        }
        for u in &self.unavailable {
            s += &format!("\nn/a: {}: {}.", u.column, u.why);
        }
        for c in m.columns.iter().filter(|c| c.note.is_some()) {
            s += &format!("\n{}: {}", c.name, c.note.as_deref().unwrap_or_default());
        }
        s += "\n";
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn matrix() -> Matrix {
        dpdl_toml::from_str(
            r#"
description = "test"
[[columns]]
name = "A"
perception = "oracle"
motion = "expert"
[[columns]]
name = "B"
perception = "posecnn"
motion = "expert"
[[rows]]
label = "Pick"
task = "pick-sugar"
paper = { A = 100, B = 0 }
[[rows]]
label = "Shaken"
scenario = "reactive-pick"
columns = ["A"]
"#,
            "test.toml",
        )
        .expect("a valid matrix")
    }

    fn episode(index: usize, column: &str, row: &str, success: bool) -> Episode {
        Episode {
            index,
            column: column.into(),
            row: row.into(),
            task: "pick-sugar".into(),
            scenario: None,
            seed: index as u64,
            success,
            reason: String::new(),
            outcome: None,
        }
    }

    #[test]
    fn a_shard_takes_every_nth_item_and_the_shards_cover_the_list_once() {
        let items: Vec<u32> = (0..7).collect();
        let parts: Vec<Vec<(usize, u32)>> = (0..3)
            .map(|i| Shard { index: i, count: 3 }.take(&items))
            .collect();
        assert_eq!(parts[1], vec![(1, 1), (4, 4)]);
        let mut all: Vec<usize> = parts.iter().flatten().map(|(i, _)| *i).collect();
        all.sort();
        assert_eq!(all, (0..7).collect::<Vec<_>>());
        assert!("3/3".parse::<Shard>().is_err());
        assert!("1/0".parse::<Shard>().is_err());
        assert!("x".parse::<Shard>().is_err());
        assert_eq!("2/5".parse::<Shard>(), Ok(Shard { index: 2, count: 5 }));
    }

    #[test]
    fn items_follow_the_table_order_and_skip_what_cannot_run() {
        let m = matrix();
        let resolved = vec![
            ("pick-sugar".to_string(), None),
            ("pick-spam".to_string(), Some(PathBuf::from("r.toml"))),
        ];
        let runnable: Vec<bool> = m.columns.iter().map(|c| c.system().is_ok()).collect();
        assert_eq!(runnable, vec![true, false]);
        let got = items(&m, &resolved, &runnable, &mut |_| Ok(vec![3, 5])).expect("items");
        let keys: Vec<(usize, usize, &str, u64)> = (got.iter())
            .map(|i| (i.row, i.column, i.task.as_str(), i.seed))
            .collect();
        assert_eq!(
            keys,
            vec![
                (0, 0, "pick-sugar", 3),
                (0, 0, "pick-sugar", 5),
                (1, 0, "pick-spam", 3),
                (1, 0, "pick-spam", 5)
            ]
        );
    }

    #[test]
    fn a_row_naming_an_unknown_column_is_refused_with_its_label() {
        let mut m = matrix();
        m.rows[1].columns = Some(vec!["C".into()]);
        let e = m.check().expect_err("refused");
        assert!(e.contains("rows.Shaken") && e.contains("\"C\""), "{e}");
    }

    fn report(shard: Option<Shard>, episodes: Vec<Episode>) -> Report {
        let m = matrix();
        let unavailable = vec![Unavailable {
            column: "B".into(),
            why: "no perception backend `posecnn` in this build".into(),
        }];
        Report {
            cells: cells(&m, &unavailable, &episodes),
            matrix: m,
            seeds: 2,
            first_seed: 0,
            shard,
            planned: 4,
            unavailable,
            episodes,
        }
    }

    #[test]
    fn merged_shards_give_the_table_of_the_whole_run() {
        let all = vec![
            episode(0, "A", "Pick", true),
            episode(1, "A", "Pick", false),
            episode(2, "A", "Shaken", true),
            episode(3, "A", "Shaken", true),
        ];
        let whole = report(None, all.clone());
        let part = |i: usize| {
            let mine = all.iter().filter(|e| e.index % 2 == i).cloned().collect();
            (
                PathBuf::from(format!("p{i}.json")),
                report(Some(Shard { index: i, count: 2 }), mine),
            )
        };
        let merged = Report::merge(vec![part(1), part(0)]).expect("merged");
        assert_eq!(merged, whole);
        assert_eq!(merged.table(), whole.table());
        let twice = Report::merge(vec![part(0), part(0)]).expect_err("refused");
        assert!(format!("{twice}").contains("given twice"), "{twice}");
        let missing = Report::merge(vec![part(0)]).expect_err("refused");
        assert!(
            format!("{missing}").contains("shard 1/2 is missing"),
            "{missing}"
        );
    }

    #[test]
    fn the_table_of_a_fixed_report_shows_ours_beside_the_papers_and_what_did_not_run() {
        let text = include_str!("../tests/fixtures/matrix-report.json");
        let r: Report = serde_json::from_str(text).expect("the fixture is a report");
        // The cells are what the episodes say.
        assert_eq!(r.cells, cells(&r.matrix, &r.unavailable, &r.episodes));
        let want = "\
| | Oracle | DPDL |
|---|---|---|
| ours, Pick Sugar | 1/2 (50 %) | n/a |
| paper, Pick Sugar | 100 | 95 |
| ours, Reactivity | 2/2 (100 %) | n/a |
| paper, Reactivity | | 85 |

n/a: DPDL: no motion policy `vtcn` in this build.
";
        assert_eq!(r.table(), want);
    }

    #[test]
    fn a_columns_arbiter_must_agree_with_its_motion_policy() {
        let column = |perception: &str, motion: &str, arbiter: bool| Column {
            name: "c".into(),
            perception: perception.into(),
            motion: motion.into(),
            arbiter,
            note: None,
        };
        let single = column("none", "single", false).system().expect("runs");
        assert_eq!(single.perception, Perception::None);
        assert_eq!(single.motion, PolicyKind::Single);
        let why = column("oracle", "expert", false).system().unwrap_err();
        assert!(why.contains("follows"), "{why}");
        let why = column("none", "single", true).system().unwrap_err();
        assert!(why.contains("takes no"), "{why}");
        let why = column("oracle", "single", false).system().unwrap_err();
        assert!(why.contains("--perception none"), "{why}");
        let why = column("none", "vtcn", true).system().unwrap_err();
        assert!(why.contains("perception"), "{why}");
    }

    #[test]
    fn the_shipped_paper_matrix_holds_the_papers_table_ii() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/matrices/paper.toml");
        let m = Matrix::load(&path).expect("the paper's matrix loads");
        let names: Vec<&str> = m.columns.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "Oracle",
                "Oracle (low level)",
                "Oracle (high level)",
                "Pose estimation",
                "V-TCN (single)",
                "DPDL"
            ]
        );
        // Table II as the paper prints it, row by row, in the columns' order.
        let table: [(&str, [f64; 6]); 5] = [
            ("open-drawer", [100., 95., 75., 100., 0., 70.]),
            ("pick-spam", [100., 100., 100., 0., 50., 90.]),
            ("pick-sugar", [100., 100., 100., 0., 45., 95.]),
            ("put-away-spam", [100., 100., 95., 0., 0., 90.]),
            ("put-away-sugar", [100., 95., 80., 0., 0., 85.]),
        ];
        for (row, (task, rates)) in m.rows.iter().zip(table) {
            assert_eq!(row.task.as_deref(), Some(task));
            let got: Vec<f64> = names.iter().map(|n| row.paper[*n]).collect();
            assert_eq!(got, rates, "{task}");
        }
        let reactive = &m.rows[5];
        assert_eq!(reactive.scenario.as_deref(), Some("reactive-pick"));
        assert_eq!(
            (reactive.paper["DPDL"], reactive.paper["V-TCN (single)"]),
            (85., 30.)
        );
        assert_eq!(m.rows[6].task.as_deref(), Some("put-away-both"));
        assert!(
            m.rows[6].paper.is_empty(),
            "the paper gives no zero-shot rate"
        );
    }

    #[test]
    fn a_wrong_key_in_a_matrix_file_is_refused_naming_the_file_and_the_key() {
        let dir = std::env::temp_dir().join(format!("dpdl-matrix-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a temp dir");
        let path = dir.join("bad.toml");
        let text = "description = \"x\"\n[[columns]]\nname = \"A\"\nperception = \"oracle\"\nmotoin = \"expert\"\n[[rows]]\nlabel = \"P\"\ntask = \"pick-sugar\"\n";
        std::fs::write(&path, text).expect("written");
        let e = Matrix::load(&path).expect_err("refused").to_string();
        assert!(e.contains("bad.toml") && e.contains("motoin"), "{e}");
    }
}
