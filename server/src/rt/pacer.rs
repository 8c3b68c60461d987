//! Absolute-deadline pacing of the tick: deadline k is `start + k·T` on CLOCK_MONOTONIC.
//!
//! Policies ([`Policy`]): `sleep` (`clock_nanosleep(TIMER_ABSTIME)` to the deadline),
//! `sleep-spin` (sleep to `deadline − spin`, then spin on the clock), `spin` (spin only).
//! Missed-deadline policy: a tick that cannot start before the *next* deadline has missed
//! its own; the pacer skips to the next deadline still in the future and counts every
//! deadline skipped. There is never a burst of catch-up ticks. A tick that starts late but
//! before the next deadline runs, and its lateness is its period error.
//!
//! Thread and timing contract: called by the worker once per tick; never allocates, locks
//! or logs.

use std::time::Duration;

/// How the worker waits for a deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Policy {
    /// `clock_nanosleep` to the deadline.
    Sleep,
    /// `clock_nanosleep` to shortly before the deadline, then spin.
    SleepSpin,
    /// Spin on the clock.
    Spin,
}

impl Policy {
    /// The default, chosen by measurement on the development VM (docs/PERFORMANCE.md
    /// "Realtime loop"): sleeping wakes 20–60 µs late, so only spinning meets a 20 µs p99.
    pub const DEFAULT: Policy = Policy::Spin;

    /// Parse `sleep`, `sleep-spin` or `spin`.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "sleep" => Ok(Self::Sleep),
            "sleep-spin" => Ok(Self::SleepSpin),
            "spin" => Ok(Self::Spin),
            _ => Err(format!("unknown policy {s:?}: sleep, sleep-spin or spin")),
        }
    }

    /// The name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Sleep => "sleep",
            Self::SleepSpin => "sleep-spin",
            Self::Spin => "spin",
        }
    }
}

/// CLOCK_MONOTONIC now (ns).
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleep until the absolute CLOCK_MONOTONIC time `t_ns`.
#[inline]
pub fn sleep_until_ns(t_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: valid timespec; a null remainder is allowed with TIMER_ABSTIME. EINTR just
    // returns early, which the caller's spin or the next wait absorbs.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

/// What one wait produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wake {
    /// How late the tick starts after its deadline (ns, ≥ 0).
    pub lateness_ns: u64,
    /// Deadlines skipped before this one (missed).
    pub missed: u64,
}

/// The deadline clock of one run.
#[derive(Debug, Clone)]
pub struct Pacer {
    policy: Policy,
    period_ns: u64,
    spin_ns: u64,
    next_ns: u64,
    /// Deadlines missed so far.
    pub missed: u64,
}

/// How long `sleep-spin` spins before a deadline: clock_nanosleep's p99 lateness here.
pub const DEFAULT_SPIN: Duration = Duration::from_micros(40);

impl Pacer {
    /// A pacer whose first deadline is one period from now.
    pub fn new(policy: Policy, rate_hz: f64, spin: Duration) -> Self {
        let period_ns = (1e9 / rate_hz).round().max(1.0) as u64;
        Self {
            policy,
            period_ns,
            spin_ns: spin.as_nanos() as u64,
            next_ns: now_ns() + period_ns,
            missed: 0,
        }
    }

    /// The period (ns).
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Start the deadlines again one period from now (after an idle pause).
    pub fn restart(&mut self) {
        self.next_ns = now_ns() + self.period_ns;
    }

    /// Wait for the next deadline; skip (and count) the deadlines already past.
    #[inline]
    pub fn wait(&mut self) -> Wake {
        let deadline = self.next_ns;
        match self.policy {
            Policy::Sleep => sleep_until_ns(deadline),
            Policy::SleepSpin => {
                if deadline > self.spin_ns {
                    sleep_until_ns(deadline - self.spin_ns);
                }
                spin_until(deadline);
            }
            Policy::Spin => spin_until(deadline),
        }
        let now = now_ns();
        let late = now.saturating_sub(deadline);
        // Deadlines whose successor has passed too are missed; the tick runs now for the
        // latest deadline passed, less than one period late.
        let missed = late / self.period_ns;
        let start = deadline + missed * self.period_ns;
        self.missed += missed;
        self.next_ns = start + self.period_ns;
        Wake {
            lateness_ns: now - start,
            missed,
        }
    }
}

#[inline]
fn spin_until(t_ns: u64) {
    while now_ns() < t_ns {
        std::hint::spin_loop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skips_missed_deadlines_without_catching_up() {
        let mut p = Pacer::new(Policy::Spin, 10_000.0, DEFAULT_SPIN);
        p.wait();
        // The first wait may itself have missed some, if this thread was descheduled.
        let before = p.missed;
        std::thread::sleep(Duration::from_millis(2));
        let asked = now_ns();
        let w = p.wait();
        // At least 2 ms late at 100 µs periods: at least ~20 deadlines skipped; the tick
        // runs for the latest deadline passed, and the next one lies after the moment the
        // wait was asked for (no burst of catch-up ticks).
        assert!(w.missed >= 15, "{w:?}");
        assert!(w.lateness_ns < p.period_ns(), "{w:?}");
        assert!(p.next_ns > asked);
        assert_eq!(p.missed - before, w.missed);
    }

    #[test]
    fn policies_parse() {
        for p in [Policy::Sleep, Policy::SleepSpin, Policy::Spin] {
            assert_eq!(Policy::parse(p.name()), Ok(p));
        }
        assert!(Policy::parse("nap").is_err());
    }
}
