//! The arbiter's subcommands without IPC: print a plan, the fact table, or the task as
//! PDDL.

use crate::{Cli, Loaded, load};
use anyhow::{Context, Result};
use dpdl_rt::Refused;
use dpdl_symbolic::{Domain, GroundTask, Limits, Problem, RldsChain, SearchKind, plan};
use std::path::{Path, PathBuf};

#[derive(clap::Subcommand)]
pub enum Command {
    /// Print a plan (no IPC): the task's RLDS chain, or with --domain/--problem any PDDL problem.
    Plan {
        /// A PDDL domain (with --problem), instead of a task.
        #[arg(long, requires = "problem")]
        domain: Option<PathBuf>,
        /// A PDDL problem for --domain.
        #[arg(long, requires = "domain")]
        problem: Option<PathBuf>,
        /// Also print the ground fact table (the wire order of predicate bits).
        #[arg(long)]
        facts: bool,
    },
    /// Print the ground fact and operator table as JSON (no IPC): the wire order of
    /// `PredicateState` bits, the operators and their arguments as `OperatorCommand`s
    /// number them, and the table hash, for processes written outside this workspace.
    Facts,
    /// Write the task as standard PDDL (domain.pddl without :run-condition, problem.pddl)
    /// into a directory, for outside planners such as Fast Downward.
    Export {
        /// Directory to write into (created if missing).
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn plan_or_unsolvable(task: &GroundTask, search: SearchKind) -> Result<dpdl_symbolic::Plan> {
    match plan(task, &task.init, &task.goal, search, Limits::default()) {
        Ok(p) => Ok(p),
        Err(e @ dpdl_symbolic::SymbolicError::NoPlan(_)) => Err(anyhow::Error::new(Refused::new(
            "the problem is unsolvable",
        ))
        .context(e.to_string())),
        Err(e) => Err(e.into()),
    }
}

pub fn plan_pddl(domain: &Path, problem: &Path, search: SearchKind) -> Result<()> {
    let d = Domain::load(domain)?;
    let p = Problem::load(problem, &d)?;
    let t = GroundTask::new(&d, &p)?;
    let pl = plan_or_unsolvable(&t, search)?;
    for &o in &pl.ops {
        println!("{}", t.ops[o]);
    }
    println!("plan length: {}", pl.ops.len());
    Ok(())
}

pub fn plan_task(cli: &Cli, facts: bool) -> Result<()> {
    let Loaded {
        task,
        ground: t,
        search,
        ..
    } = load(cli)?;
    let pl = plan_or_unsolvable(&t, search)?;
    let chain = RldsChain::regress(&t, &pl.ops, &t.goal)?;
    println!("task {}: {}", task.name, task.description);
    println!(
        "start: {}",
        t.init
            .iter()
            .map(|f| t.facts[f].to_string())
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!(
        "plan ({} operators, {search:?}, {} states expanded), lowest priority first:",
        pl.ops.len(),
        pl.expanded
    );
    print!("{}", chain.describe(&t));
    if facts {
        println!(
            "ground facts (wire order of PredicateState bits), table hash {:#018x}:",
            t.table_hash()
        );
        print!("{}", t.fact_table());
    }
    Ok(())
}

pub fn print_facts(cli: &Cli) -> Result<()> {
    let Loaded {
        task, ground: t, ..
    } = load(cli)?;
    let facts: Vec<_> = t
        .facts
        .iter()
        .map(|f| serde_json::json!({"predicate": f.predicate, "args": f.args}))
        .collect();
    // The operator table too, as commands number it: a process outside this workspace
    // decodes `OperatorCommand`s with it (examples/python/dpdl_wire.py `OperatorTable`).
    let wire = dpdl_codec::OperatorTable::new(&t);
    let operators: Vec<_> = t
        .ops
        .iter()
        .enumerate()
        .map(|(i, o)| {
            serde_json::json!({
                "name": o.name,
                "args": o.args,
                "arg_objects": wire.wire_args(i).unwrap_or_default(),
            })
        })
        .collect();
    let objects: Vec<_> = t.objects.iter().map(|o| &o.name).collect();
    let table = serde_json::json!({
        "task": task.name,
        "table_hash": t.table_hash(),
        "facts": facts,
        "objects": objects,
        "operators": operators,
    });
    println!("{table}");
    Ok(())
}

pub fn export(cli: &Cli, out: &Path) -> Result<()> {
    let Loaded { domain, task, .. } = load(cli)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let write = |name: &str, text: String| {
        let path = out.join(name);
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
    };
    write("domain.pddl", domain.to_pddl(false))?;
    write("problem.pddl", task.problem.to_pddl(&domain))?;
    println!("wrote {0}/domain.pddl and {0}/problem.pddl", out.display());
    Ok(())
}
