//! A fixed-rate loop on absolute deadlines.
//!
//! Tick k is due at `start + k * period`. Deadlines never depend on when the previous tick
//! actually ran, so the loop does not drift. A tick whose deadline has already passed by a
//! whole period or more when the loop asks for it is skipped (counted, never replayed in a
//! burst): after an overrun the loop resumes at the latest due tick.

use crate::clock::{Clock, Wake};
use crate::stats::LatencyHistogram;

/// One tick handed to the loop body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// Tick number since the loop started (gaps where ticks were skipped).
    pub index: u64,
    /// When this tick was due, ns on the loop's clock.
    pub deadline_ns: u64,
    /// When the loop woke for it, ns (>= `deadline_ns`).
    pub woke_ns: u64,
    /// Ticks skipped just before this one because the loop ran late.
    pub skipped: u64,
}

/// Counters of a [`RateLoop`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RateStats {
    /// Ticks handed out.
    pub ticks: u64,
    /// Times the loop found one or more deadlines already missed.
    pub overruns: u64,
    /// Ticks skipped in total.
    pub skipped: u64,
}

/// A loop that runs at `rate_hz` against a [`Clock`].
pub struct RateLoop<C: Clock> {
    clock: C,
    period_ns: u64,
    start_ns: u64,
    next_index: u64,
    stats: RateStats,
    jitter: LatencyHistogram,
}

impl<C: Clock> RateLoop<C> {
    /// A loop whose tick 0 is due now. `rate_hz` must be positive.
    pub fn new(clock: C, rate_hz: f64) -> Result<Self, crate::RtError> {
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(crate::RtError::InvalidRate(rate_hz));
        }
        let start_ns = clock.now_ns();
        Ok(Self::starting_at(
            clock,
            (1e9 / rate_hz).round() as u64,
            start_ns,
        ))
    }

    /// A loop with an explicit period and start time (tick 0 is due at `start_ns`).
    pub fn starting_at(clock: C, period_ns: u64, start_ns: u64) -> Self {
        Self {
            clock,
            period_ns: period_ns.max(1),
            start_ns,
            next_index: 0,
            stats: RateStats::default(),
            jitter: LatencyHistogram::new(),
        }
    }

    /// The loop's period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The clock the loop runs on.
    pub fn clock(&self) -> &C {
        &self.clock
    }

    /// Waits for the next tick. `None` when the wait was cut short (a signal, a stalled
    /// simulated clock): check for shutdown, then call again; no tick is lost by that.
    pub fn wait(&mut self) -> Option<Tick> {
        let due = self.start_ns + self.next_index * self.period_ns;
        let mut now = self.clock.now_ns();
        if now < due {
            if self.clock.sleep_until(due) == Wake::Early {
                return None;
            }
            now = self.clock.now_ns().max(due);
        }
        // The latest tick whose deadline has passed: skip any before it.
        let latest_due = (now - self.start_ns) / self.period_ns;
        let skipped = latest_due - self.next_index;
        if skipped > 0 {
            self.stats.overruns += 1;
            self.stats.skipped += skipped;
        }
        let index = latest_due;
        let deadline_ns = self.start_ns + index * self.period_ns;
        self.next_index = index + 1;
        self.stats.ticks += 1;
        self.jitter.record_ns(now - deadline_ns);
        Some(Tick {
            index,
            deadline_ns,
            woke_ns: now,
            skipped,
        })
    }

    /// Tick, overrun and skip counts so far.
    pub fn stats(&self) -> RateStats {
        self.stats
    }

    /// Wake-up lateness of every tick (woke - deadline).
    pub fn jitter(&self) -> &LatencyHistogram {
        &self.jitter
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    /// A clock that only moves when told: sleeps jump to the deadline plus a set lateness.
    struct FakeClock {
        now: Cell<u64>,
        wake_late_ns: Cell<u64>,
    }

    impl FakeClock {
        fn at(t: u64) -> Self {
            Self {
                now: Cell::new(t),
                wake_late_ns: Cell::new(0),
            }
        }
    }

    impl Clock for &FakeClock {
        fn now_ns(&self) -> u64 {
            self.now.get()
        }
        fn sleep_until(&self, deadline_ns: u64) -> Wake {
            self.now
                .set(self.now.get().max(deadline_ns) + self.wake_late_ns.get());
            Wake::Reached
        }
    }

    #[test]
    fn deadlines_are_absolute_and_do_not_drift_with_work() {
        let clock = FakeClock::at(1_000);
        let mut rl = RateLoop::starting_at(&clock, 100, 1_000);
        for k in 0..10 {
            let t = rl.wait().unwrap();
            assert_eq!(t.index, k);
            assert_eq!(t.deadline_ns, 1_000 + k * 100);
            // Work of 60 ns each tick must not push later deadlines.
            clock.now.set(clock.now.get() + 60);
        }
        assert_eq!(rl.stats().overruns, 0);
        assert_eq!(clock.now.get(), 1_000 + 9 * 100 + 60);
    }

    #[test]
    fn late_ticks_are_skipped_not_replayed() {
        let clock = FakeClock::at(0);
        let mut rl = RateLoop::starting_at(&clock, 100, 0);
        assert_eq!(rl.wait().unwrap().index, 0);
        // The body of tick 0 takes 350 ns: ticks 1, 2 are missed, tick 3 is due.
        clock.now.set(350);
        let t = rl.wait().unwrap();
        assert_eq!(
            (t.index, t.deadline_ns, t.skipped, t.woke_ns),
            (3, 300, 2, 350)
        );
        // The next one is tick 4 at 400, not a burst of 1, 2.
        let t = rl.wait().unwrap();
        assert_eq!((t.index, t.deadline_ns, t.skipped), (4, 400, 0));
        assert_eq!(
            rl.stats(),
            RateStats {
                ticks: 3,
                overruns: 1,
                skipped: 2
            }
        );
    }

    #[test]
    fn slightly_late_wakeups_count_as_jitter_not_overruns() {
        let clock = FakeClock::at(0);
        clock.wake_late_ns.set(30);
        let mut rl = RateLoop::starting_at(&clock, 100, 0);
        for k in 0..5 {
            let t = rl.wait().unwrap();
            assert_eq!(t.index, k);
        }
        assert_eq!(rl.stats().overruns, 0);
        let j = rl.jitter().summary();
        assert_eq!(j.samples, 5);
        // Tick 0 was due "now" and ran at once; the others woke 30 ns late.
        assert!(j.max_us > 0.0299 && j.max_us < 0.0301, "{j:?}");
    }

    #[test]
    fn invalid_rates_are_refused() {
        let clock = FakeClock::at(0);
        assert!(RateLoop::new(&clock, 0.0).is_err());
        assert!(RateLoop::new(&clock, f64::NAN).is_err());
        assert_eq!(RateLoop::new(&clock, 120.0).unwrap().period_ns(), 8_333_333);
    }
}
