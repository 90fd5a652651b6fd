//! Rate-aware waiting for a stream that comes at a known rate (the camera's frames, and the
//! predicates and decisions each frame causes downstream).
//!
//! Blocking on a stream's event costs a scheduler wake-up per message: 70-250 us on a busy
//! 2-core machine, paid once per process on the reaction path. An [`Anticipator`] knows the
//! period and, from the last arrival, when the next message is due; the process sleeps
//! until shortly before that (a timed sleep, its lateness measured and allowed for), then
//! polls for at most `poll_ns` past the due time. If nothing came, the caller blocks on the
//! event as before, and the next arrival sets the schedule again, so a stream that pauses,
//! restarts or shifts its phase costs at most one late message.

use crate::clock::{Clock, MonotonicClock, Wake, monotonic_ns};
use crate::error::RtError;
use crate::ports::Ipc;
use iceoryx2::prelude::*;
use std::collections::VecDeque;
use std::time::Duration;

/// How late this machine wakes a timed sleep: on a virtual machine often 50-200 us and
/// sometimes much more, so a fixed lead either misses messages or polls too long. The lead
/// follows the 90th percentile of the recent wake-ups.
#[derive(Debug, Clone)]
pub struct WakeLateness {
    recent: VecDeque<u64>,
    /// p90 of `recent`, kept up to date by `record` (asked for far more often).
    p90_ns: Option<u64>,
}

impl WakeLateness {
    const WINDOW: usize = 64;
    /// Added to the observed lateness so that a typical wake-up is still early.
    pub const MARGIN_NS: u64 = 50_000;
    /// Never poll longer than this ahead of a message.
    pub const MAX_LEAD_NS: u64 = 2_000_000;

    /// No wake-ups seen yet.
    pub fn new() -> Self {
        Self {
            recent: VecDeque::with_capacity(Self::WINDOW),
            p90_ns: None,
        }
    }

    /// One timed sleep woke `late_ns` after it was asked to.
    pub fn record(&mut self, late_ns: u64) {
        if self.recent.len() == Self::WINDOW {
            self.recent.pop_front();
        }
        self.recent.push_back(late_ns);
        let mut v: Vec<u64> = self.recent.iter().copied().collect();
        v.sort_unstable();
        self.p90_ns = Some(v[(v.len() * 9 / 10).min(v.len() - 1)]);
    }

    /// How long before a message is due to wake: the recent lateness (p90) plus a margin,
    /// at least `min_lead_ns`, at most [`WakeLateness::MAX_LEAD_NS`].
    pub fn lead_ns(&self, min_lead_ns: u64) -> u64 {
        match self.p90_ns {
            None => min_lead_ns,
            Some(p90) => {
                (p90 + Self::MARGIN_NS).clamp(min_lead_ns, Self::MAX_LEAD_NS.max(min_lead_ns))
            }
        }
    }
}

impl Default for WakeLateness {
    fn default() -> Self {
        Self::new()
    }
}

/// What to do next while waiting for the stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// No schedule (nothing arrived yet, or the poll window closed empty): block on the
    /// stream's event.
    Block,
    /// Sleep until this instant (ns, CLOCK_MONOTONIC), when the poll window opens.
    SleepUntil(u64),
    /// Poll until this instant.
    PollUntil(u64),
}

/// Counters of an [`Anticipator`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AnticipateStats {
    /// Messages found by polling.
    pub polled: u64,
    /// Poll windows that closed with nothing (the caller blocked instead).
    pub missed: u64,
    /// Time spent polling in all, ns.
    pub polling_ns: u64,
}

impl std::fmt::Display for AnticipateStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} polled, {} poll windows missed, {:.1} ms polling",
            self.polled,
            self.missed,
            self.polling_ns as f64 / 1e6
        )
    }
}

/// The schedule of one periodic stream; see the module documentation.
#[derive(Debug, Clone)]
pub struct Anticipator {
    period_ns: u64,
    min_lead_ns: u64,
    poll_ns: u64,
    /// Publish time of the newest arrival, ns.
    last_ns: Option<u64>,
    wake: WakeLateness,
    stats: AnticipateStats,
}

impl Anticipator {
    /// A stream at `rate_hz`; poll from at least `min_lead_ns` before a message is due
    /// until `poll_ns` after.
    pub fn new(rate_hz: f64, min_lead_ns: u64, poll_ns: u64) -> Result<Self, crate::RtError> {
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(crate::RtError::InvalidRate(rate_hz));
        }
        Ok(Self {
            period_ns: (1e9 / rate_hz).round() as u64,
            min_lead_ns,
            poll_ns,
            last_ns: None,
            wake: WakeLateness::new(),
            stats: AnticipateStats::default(),
        })
    }

    /// A message published at `publish_ns` arrived (older ones are ignored).
    pub fn arrived(&mut self, publish_ns: u64) {
        if self.last_ns.is_none_or(|l| publish_ns > l) {
            self.last_ns = Some(publish_ns);
        }
    }

    /// When the next message is due, if an arrival set the schedule.
    pub fn due_ns(&self) -> Option<u64> {
        self.last_ns.map(|l| l + self.period_ns)
    }

    /// What to do at `now_ns`.
    pub fn next(&self, now_ns: u64) -> Next {
        let Some(due) = self.due_ns() else {
            return Next::Block;
        };
        let opens = due.saturating_sub(self.wake.lead_ns(self.min_lead_ns));
        let closes = due + self.poll_ns;
        if now_ns < opens {
            Next::SleepUntil(opens)
        } else if now_ns < closes {
            Next::PollUntil(closes)
        } else {
            Next::Block
        }
    }

    /// Waits as scheduled, but not past `deadline_ns`: sleeps until the poll window opens,
    /// then calls `ready` (yielding the CPU between calls) until it says so or the window
    /// closes. True when `ready` said so; false when the caller should block on the event
    /// instead (no schedule, the window closed empty) or its deadline came first.
    pub fn wait<E>(
        &mut self,
        deadline_ns: u64,
        mut ready: impl FnMut() -> Result<bool, E>,
    ) -> Result<bool, E> {
        loop {
            let now = monotonic_ns();
            if now >= deadline_ns {
                return Ok(false);
            }
            match self.next(now) {
                Next::Block => return Ok(false),
                Next::SleepUntil(t) => {
                    if t >= deadline_ns {
                        MonotonicClock.sleep_until(deadline_ns);
                        return Ok(false);
                    }
                    if MonotonicClock.sleep_until(t) == Wake::Reached {
                        self.wake.record(monotonic_ns().saturating_sub(t));
                    }
                }
                Next::PollUntil(closes) => {
                    let until = closes.min(deadline_ns);
                    let started = now;
                    loop {
                        if ready()? {
                            self.stats.polled += 1;
                            self.stats.polling_ns += monotonic_ns() - started;
                            return Ok(true);
                        }
                        let t = monotonic_ns();
                        if t >= until {
                            self.stats.polling_ns += t - started;
                            if until == closes {
                                self.stats.missed += 1;
                                // Nothing this period: block until the stream says
                                // when it comes again.
                                self.last_ns = None;
                            }
                            return Ok(false);
                        }
                        // Two cores, four processes: let the one we wait for run.
                        std::thread::yield_now();
                    }
                }
            }
        }
    }

    /// The counters so far.
    pub fn stats(&self) -> AnticipateStats {
        self.stats
    }
}

/// Waits for a process's next input until `deadline_ns`: rate-aware through `anticipate`
/// when there is one (`ready` says whether the input is there), and blocking on `waitset`
/// otherwise or when the anticipator hands back. The caller drains its ports afterwards.
pub fn wait_for_input(
    waitset: &WaitSet<Ipc>,
    anticipate: Option<&mut Anticipator>,
    deadline_ns: u64,
    ready: impl FnMut() -> Result<bool, RtError>,
) -> Result<(), RtError> {
    if let Some(a) = anticipate
        && a.wait(deadline_ns, ready)?
    {
        return Ok(());
    }
    let now = monotonic_ns();
    if now < deadline_ns {
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_nanos(deadline_ns - now),
            )
            .map_err(|e| RtError::io("WaitSet", "wait", e))?;
    }
    Ok(())
}

/// Blocks on `waitset` until `ready` gives a value, `deadline` passes or a shutdown is
/// asked for (`None` then), checking `ready` first and on every wake-up (and at least
/// every 50 ms, so a value that comes without a notification is not missed for long).
/// The one "wait for X or a deadline" of the sim's lockstep answer and the disturbance
/// tool.
pub fn wait_until<T, E>(
    waitset: &WaitSet<Ipc>,
    deadline: std::time::Instant,
    mut ready: impl FnMut() -> Result<Option<T>, E>,
) -> Result<Option<T>, E>
where
    E: From<RtError>,
{
    loop {
        if let Some(v) = ready()? {
            return Ok(Some(v));
        }
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        if left.is_zero() || crate::shutdown::requested() {
            return Ok(None);
        }
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                left.min(Duration::from_millis(50)),
            )
            .map_err(|e| RtError::io("WaitSet", "wait", e))?;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn nothing_arrived_means_block() {
        let a = Anticipator::new(30.0, 200_000, MS).unwrap();
        assert_eq!(a.next(123), Next::Block);
        assert_eq!(a.due_ns(), None);
    }

    #[test]
    fn the_window_opens_a_lead_before_the_due_time_and_closes_a_poll_after() {
        let mut a = Anticipator::new(50.0, 200_000, MS).unwrap(); // 20 ms period
        a.arrived(100 * MS);
        assert_eq!(a.due_ns(), Some(120 * MS));
        assert_eq!(a.next(101 * MS), Next::SleepUntil(120 * MS - 200_000));
        assert_eq!(a.next(120 * MS - 100_000), Next::PollUntil(121 * MS));
        assert_eq!(a.next(121 * MS), Next::Block);
        // An older message changes nothing; a newer one moves the schedule.
        a.arrived(90 * MS);
        assert_eq!(a.due_ns(), Some(120 * MS));
        a.arrived(121 * MS);
        assert_eq!(a.due_ns(), Some(141 * MS));
    }

    #[test]
    fn the_lead_follows_late_wake_ups() {
        let mut w = WakeLateness::new();
        assert_eq!(w.lead_ns(100_000), 100_000);
        for _ in 0..50 {
            w.record(300_000);
        }
        assert_eq!(w.lead_ns(100_000), 300_000 + WakeLateness::MARGIN_NS);
        for _ in 0..64 {
            w.record(10 * MS);
        }
        assert_eq!(w.lead_ns(100_000), WakeLateness::MAX_LEAD_NS);
    }

    #[test]
    fn a_message_in_the_window_is_found_by_polling() {
        let mut a = Anticipator::new(1000.0, 0, 50 * MS).unwrap(); // 1 ms period
        a.arrived(monotonic_ns());
        let mut calls = 0;
        let found = a
            .wait(monotonic_ns() + 1000 * MS, || {
                calls += 1;
                Ok::<_, ()>(calls == 3)
            })
            .unwrap();
        assert!(found);
        assert_eq!(a.stats().polled, 1);
    }

    #[test]
    fn an_empty_window_hands_back_to_blocking_and_forgets_the_schedule() {
        // Due 50 ms after the arrival, polled for 30 ms: a test thread descheduled, or a
        // sleep woken late, by a few ms on a loaded machine still lands in the window (at
        // 1 kHz with a 1 ms window it often did not, and then nothing was polled at all).
        let mut a = Anticipator::new(20.0, 0, 30 * MS).unwrap();
        a.arrived(monotonic_ns());
        let found = a
            .wait(monotonic_ns() + 1000 * MS, || Ok::<_, ()>(false))
            .unwrap();
        assert!(!found);
        assert_eq!(a.stats().missed, 1);
        assert_eq!(a.next(monotonic_ns()), Next::Block);
    }

    #[test]
    fn the_callers_deadline_comes_first() {
        let mut a = Anticipator::new(1.0, 0, MS).unwrap(); // due in a second
        a.arrived(monotonic_ns());
        let t0 = monotonic_ns();
        let found = a.wait(t0 + 2 * MS, || Ok::<_, ()>(true)).unwrap();
        assert!(!found, "the window opens after the deadline");
        assert!(monotonic_ns() >= t0 + 2 * MS);
    }
}
