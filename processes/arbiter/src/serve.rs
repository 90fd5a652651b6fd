//! The arbiter's step (its plan, thresholds and pacing from the command line) and its
//! loop over its ports.

use crate::{Cli, offline, trace};
use anyhow::Result;
use anyhow::bail;
use dpdl_codec::WireArbiter;
use dpdl_rt::ports::Ipc;
use dpdl_rt::{Anticipator, Reader, Refusals, Writer, monotonic_ns, shutdown, wait_for_input};
use dpdl_symbolic::{Arbiter, ArbiterSettings, ArbiterStep, GroundTask, Limits, SearchKind};
use iceoryx2::prelude::WaitSet;
use shm_types::{OperatorCommand, PredicateState};
use std::fs::File;
use std::io::BufWriter;
use std::time::{Duration, Instant};

/// The loop: every predicate state answered, the last answer repeated at the heartbeat
/// rate when none comes. Returns how many predicate states were refused.
pub fn serve(
    waitset: &WaitSet<Ipc>,
    mut anticipate: Option<Anticipator>,
    (predicates, operator): (&Reader<PredicateState>, &Writer<OperatorCommand>),
    wire: &mut WireArbiter,
    mut trace: Option<&mut BufWriter<File>>,
    heartbeat_period: Duration,
) -> Result<u64> {
    let (hash, facts) = (wire.table().hash(), wire.arbiter().task().num_facts());
    let mut last_sent = Instant::now();
    let mut refused = Refusals::new("dpdl-arbiter", "a predicate state");
    while !shutdown::requested() {
        // At most 500 ms, so that shutdown is noticed.
        let deadline_ns = monotonic_ns() + 500_000_000;
        wait_for_input(waitset, anticipate.as_mut(), deadline_ns, || {
            predicates.has_samples()
        })?;
        // Due by the clock, not by the interval's event (a rate-aware wait does not
        // take events while it sleeps).
        let beat = last_sent.elapsed() >= heartbeat_period;
        operator.serve_late_joiners()?;
        let mut newest = None;
        predicates.drain(|p| newest = Some(*p))?;
        let send = match &newest {
            Some(p) => {
                if let Some(a) = anticipate.as_mut() {
                    a.arrived(p.header.publish_ns);
                }
                match wire.answer(p, beat) {
                    Ok(answer) => {
                        if let Some(w) = trace.as_mut() {
                            trace::write(w, wire.arbiter(), p, answer)?;
                        }
                        answer.publish.then_some(answer.command)
                    }
                    Err(why) => {
                        let expected = format!("expected table {hash:#018x}, {facts} facts");
                        refused.log(format_args!("{why} ({expected})"));
                        None
                    }
                }
            }
            None => wire.last().copied().filter(|_| beat),
        };
        if let Some(cmd) = send {
            operator.publish(&cmd)?;
            last_sent = Instant::now();
        }
    }
    Ok(refused.count())
}

/// The arbiter of the task's initial plan behind its wire step (and how many operators
/// that plan has), with the command line's thresholds and pacing.
pub fn wire_arbiter(
    cli: &Cli,
    a: &ArbiterSettings,
    ground: GroundTask,
    search: SearchKind,
    publish_every: bool,
) -> Result<(WireArbiter, usize)> {
    let mut thresholds = a.thresholds();
    if let Some(enter) = cli.enter_threshold {
        if !(thresholds.stay..=1.0).contains(&enter) {
            bail!(
                "--enter-threshold must be within stay_threshold ({})..=1, not {enter}",
                thresholds.stay
            );
        }
        thresholds.enter = enter;
    }
    let facts = ground.num_facts();
    anyhow::ensure!(
        facts <= shm_types::MAX_PREDICATES,
        "the domain has {facts} ground facts; the wire carries at most {}",
        shm_types::MAX_PREDICATES
    );
    let initial = offline::plan_or_unsolvable(&ground, search)?;
    let arbiter = Arbiter::with_plan(ground, &initial.ops, thresholds, search, Limits::default())?;
    let step = paced(cli, a.confirm_s, ArbiterStep::new(arbiter, publish_every))?;
    Ok((WireArbiter::new(step), initial.ops.len()))
}

/// The step with the debounce (`--confirm-s`, else the configured one) and, when
/// collecting, the demonstration pacing, in that order.
fn paced(cli: &Cli, configured_confirm_s: f64, step: ArbiterStep) -> Result<ArbiterStep> {
    let confirm_s = cli.confirm_s.unwrap_or(configured_confirm_s);
    if !(confirm_s.is_finite() && (0.0..=60.0).contains(&confirm_s)) {
        bail!("--confirm-s must be within 0..=60 s, not {confirm_s}");
    }
    let mut step = step.with_debounce(confirm_s);
    if confirm_s > 0.0 {
        eprintln!(
            "dpdl-arbiter: a change of operator is published once chosen for {confirm_s} s of sim time (the goal's being reached at once)"
        );
    }
    if let Some(max_s) = cli.dwell_max_s {
        if !(max_s.is_finite() && (0.0..=60.0).contains(&max_s)) {
            bail!("--dwell-max-s must be within 0..=60 s, not {max_s}");
        }
        step = step.with_pacing(max_s, cli.dwell_seed);
        eprintln!(
            "dpdl-arbiter: demonstration pacing: each change of choice held 0..{max_s} s of sim time"
        );
    }
    Ok(step)
}
