//! Fixed-rate pacing from an absolute-deadline clock: a `timerfd` on
//! `CLOCK_MONOTONIC` whose expirations lie on the grid `start + k·period`.
//!
//! Attached to a [`Waiter`](crate::Waiter) (see
//! [`Waiter::attach_pacer`](crate::Waiter::attach_pacer)) it wakes the wait
//! set through its file descriptor, so a tick is as late as the kernel's
//! timer wake-up and no later: the wait set's own timeout (which iceoryx2
//! 0.10 rounds up to whole milliseconds for `epoll`) plays no part. Ticks
//! that elapse while the process is busy are counted as missed, never
//! silently stretched: the grid stays where it was.

use crate::error::{Result, TransportError};
use iceoryx2_bb_posix::file_descriptor::{FileDescriptor, FileDescriptorBased};
use iceoryx2_bb_posix::file_descriptor_set::SynchronousMultiplexing;
use nix::errno::Errno;
use nix::sys::time::TimeSpec;
use nix::sys::timerfd::{ClockId, Expiration, TimerFd, TimerFlags, TimerSetTimeFlags};
use std::cell::Cell;
use std::os::fd::{AsFd, AsRawFd};
use std::time::Duration;

/// A periodic timer on an absolute grid, waited on through a
/// [`Waiter`](crate::Waiter).
pub struct Pacer {
    timer: TimerFd,
    // A non-owning view of the timer's descriptor for iceoryx2's wait set.
    fd: FileDescriptor,
    period_ns: u64,
    /// How long before each grid point the timer fires; the tick is then
    /// spun to the grid point ([`Pacer::with_lead`]), ns.
    lead_ns: u64,
    /// `CLOCK_MONOTONIC` of the next grid point not yet reported, ns.
    next_ns: Cell<u64>,
    ticks: Cell<u64>,
    missed: Cell<u64>,
}

impl std::fmt::Debug for Pacer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pacer")
            .field("period_ns", &self.period_ns)
            .field("ticks", &self.ticks.get())
            .field("missed", &self.missed.get())
            .finish()
    }
}

impl FileDescriptorBased for Pacer {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.fd
    }
}

impl SynchronousMultiplexing for Pacer {}

fn timer_error(what: &str, e: Errno) -> TransportError {
    TransportError::Wait {
        detail: format!("pacer: {what}: {e}"),
    }
}

/// `CLOCK_MONOTONIC`, ns (the clock of [`crate::mono_ns`]).
fn now_ns() -> u64 {
    crate::mono_ns()
}

impl Pacer {
    /// Ticks every `period` (≥ 1 µs), the first one `period` from now.
    ///
    /// Also lowers the calling thread's timer slack to the minimum (1 ns), so
    /// the kernel does not defer its other timed waits by the default 50 µs.
    pub fn new(period: Duration) -> Result<Self> {
        Self::with_lead(period, Duration::ZERO)
    }

    /// [`Pacer::new`] whose timer fires `lead` before each grid point; the
    /// tick is then reported by spinning on the clock to the grid point
    /// itself. A tick is then as late as the spin (about a microsecond), not
    /// as the kernel's timer wake-up, which on a virtual machine after a
    /// few milliseconds of idle can come hundreds of microseconds late. It
    /// costs `lead ÷ period` of a core: a busy wait, for those who ask for
    /// it (plant-sim's `--pacer-lead-us`). `lead` must be below `period`.
    pub fn with_lead(period: Duration, lead: Duration) -> Result<Self> {
        if lead >= period && !lead.is_zero() {
            return Err(TransportError::Wait {
                detail: format!("pacer: lead {lead:?} is not below the period {period:?}"),
            });
        }
        if period < Duration::from_micros(1) {
            return Err(TransportError::Wait {
                detail: format!("pacer: period {period:?} is below 1 µs"),
            });
        }
        minimal_timer_slack();
        let timer = TimerFd::new(
            ClockId::CLOCK_MONOTONIC,
            TimerFlags::TFD_NONBLOCK | TimerFlags::TFD_CLOEXEC,
        )
        .map_err(|e| timer_error("cannot create the timerfd", e))?;
        let fd = FileDescriptor::non_owning_new(timer.as_fd().as_raw_fd()).ok_or_else(|| {
            TransportError::Wait {
                detail: "pacer: the timerfd is not a valid descriptor".to_owned(),
            }
        })?;
        let period_ns = u64::try_from(period.as_nanos()).unwrap_or(u64::MAX);
        let pacer = Self {
            timer,
            fd,
            period_ns,
            lead_ns: u64::try_from(lead.as_nanos()).unwrap_or(u64::MAX),
            next_ns: Cell::new(0),
            ticks: Cell::new(0),
            missed: Cell::new(0),
        };
        pacer.restart()?;
        Ok(pacer)
    }

    /// Moves the grid so the next tick is one period from now (after a pause
    /// that should not count as missed ticks).
    pub fn restart(&self) -> Result<()> {
        let first = now_ns().saturating_add(self.period_ns);
        self.arm(first)?;
        self.next_ns.set(first);
        Ok(())
    }

    /// Arms the timer for the grid point `point` (and every period after
    /// it), `lead` early; an alarm already past fires at once.
    fn arm(&self, point: u64) -> Result<()> {
        self.timer
            .set(
                Expiration::IntervalDelayed(
                    timespec(point - self.lead_ns),
                    timespec(self.period_ns),
                ),
                TimerSetTimeFlags::TFD_TIMER_ABSTIME,
            )
            .map_err(|e| timer_error("cannot arm the timerfd", e))
    }

    /// The period.
    pub fn period(&self) -> Duration {
        Duration::from_nanos(self.period_ns)
    }

    /// Ticks reported so far (each [`Wake::ticked`](crate::Wake::ticked)
    /// reports one, however many grid points passed).
    pub fn ticks(&self) -> u64 {
        self.ticks.get()
    }

    /// Grid points that passed without being reported because the process
    /// was busy (or descheduled) for more than a period: the process ran
    /// fewer ticks than the clock says by this many.
    pub fn missed(&self) -> u64 {
        self.missed.get()
    }

    /// `CLOCK_MONOTONIC` of the grid point the last reported tick stood for, ns.
    pub fn last_tick_ns(&self) -> u64 {
        self.next_ns.get().saturating_sub(self.period_ns)
    }

    /// True if the timer has fired for the next grid point: the point, less
    /// the lead, has passed (reads the clock only; no system call with the
    /// vDSO). With a lead, [`Pacer::take`] then spins to the point itself,
    /// so a waiter that finds data pending in that window returns up to the
    /// lead later.
    pub(crate) fn due(&self) -> bool {
        now_ns() >= self.next_ns.get() - self.lead_ns
    }

    /// Consumes the expirations: true if at least one grid point passed.
    pub(crate) fn take(&self) -> Result<bool> {
        let mut buf = [0u8; 8];
        match nix::unistd::read(self.timer.as_fd(), &mut buf) {
            Ok(8) => {
                let expirations = u64::from_ne_bytes(buf);
                if expirations == 0 {
                    return Ok(false);
                }
                // The grid point of the last expiry (each fires `lead` early).
                let latest = self
                    .next_ns
                    .get()
                    .saturating_add((expirations - 1).saturating_mul(self.period_ns));
                let point = if self.lead_ns > 0 && expirations >= 2 && now_ns() < latest {
                    // The last expiry is the early alarm of a grid point still
                    // ahead: report the one before it, which has passed (late,
                    // not missed), and re-arm so the alarm ahead fires again.
                    self.arm(latest)?;
                    latest - self.period_ns
                } else {
                    latest
                };
                let reported = (point - self.next_ns.get()) / self.period_ns + 1;
                self.ticks.set(self.ticks.get() + 1);
                self.missed.set(self.missed.get() + reported - 1);
                if self.lead_ns > 0 {
                    // The timer fired `lead` early: spin to the grid point.
                    while now_ns() < point {
                        std::hint::spin_loop();
                    }
                }
                self.next_ns.set(point + self.period_ns);
                Ok(true)
            }
            Ok(_) | Err(Errno::EAGAIN) | Err(Errno::EINTR) => Ok(false),
            Err(e) => Err(timer_error("cannot read the timerfd", e)),
        }
    }
}

fn timespec(ns: u64) -> TimeSpec {
    TimeSpec::from_duration(Duration::from_nanos(ns))
}

/// Lowers the calling thread's timer slack to 1 ns (the kernel's default is
/// 50 µs, by which it may defer a timed wait to batch wake-ups). Best effort:
/// a refusal changes nothing but timing.
pub fn minimal_timer_slack() {
    if let Err(e) = nix::sys::prctl::set_timerslack(1) {
        tracing::debug!("cannot lower the timer slack: {e}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_busy_process_counts_the_ticks_it_missed() {
        let pacer = Pacer::new(Duration::from_millis(2)).unwrap();
        let origin = pacer.last_tick_ns();
        assert!(!pacer.take().unwrap(), "no tick before the first period");
        std::thread::sleep(Duration::from_millis(11));
        assert!(pacer.due());
        assert!(pacer.take().unwrap());
        assert_eq!(pacer.ticks(), 1);
        // At least 5 grid points passed (2, 4, 6, 8, 10 ms): one reported,
        // the others missed, and the grid stays where it was.
        assert!(pacer.missed() >= 4, "missed {}", pacer.missed());
        assert_eq!(
            pacer.last_tick_ns() - origin,
            (pacer.ticks() + pacer.missed()) * 2_000_000
        );
    }

    #[test]
    fn the_grid_does_not_drift() {
        let pacer = Pacer::new(Duration::from_millis(1)).unwrap();
        let start = pacer.last_tick_ns();
        let mut n = 0;
        while n < 20 {
            std::thread::sleep(Duration::from_micros(300));
            if pacer.take().unwrap() {
                n += 1;
            }
        }
        let reported = pacer.ticks() + pacer.missed();
        assert_eq!(pacer.last_tick_ns(), start + reported * 1_000_000);
    }

    #[test]
    fn a_pacer_with_lead_fires_early_and_reports_the_tick_at_its_grid_point() {
        let pacer = Pacer::with_lead(Duration::from_millis(10), Duration::from_millis(3)).unwrap();
        let point = pacer.next_ns.get();
        // 1 ms before the grid point the timer (armed 3 ms early) has fired.
        while now_ns() + 1_000_000 < point {
            std::thread::sleep(Duration::from_micros(200));
        }
        assert!(pacer.due());
        assert!(pacer.take().unwrap());
        assert!(now_ns() >= point, "reported before its grid point");
        assert_eq!(pacer.last_tick_ns(), point);
        // The grid stays on start + k·period.
        let mut n = 1;
        while n < 5 {
            if pacer.take().unwrap() {
                n += 1;
            } else {
                std::thread::sleep(Duration::from_micros(300));
            }
        }
        let reported = pacer.ticks() + pacer.missed();
        assert_eq!(pacer.last_tick_ns(), point + (reported - 1) * 10_000_000);
    }

    #[test]
    fn a_late_tick_with_lead_is_run_late_not_counted_as_missed() {
        // Late by 5 ms of a 10 ms period with a 6 ms lead: the alarm of the
        // next grid point has fired too, but that point is still ahead.
        let pacer = Pacer::with_lead(Duration::from_millis(10), Duration::from_millis(6)).unwrap();
        let first = pacer.next_ns.get();
        while now_ns() < first + 5_000_000 {
            std::thread::sleep(Duration::from_micros(200));
        }
        assert!(
            now_ns() < first + 10_000_000,
            "slept past the next grid point"
        );
        assert!(pacer.take().unwrap());
        assert_eq!((pacer.ticks(), pacer.missed()), (1, 0));
        assert_eq!(pacer.last_tick_ns(), first);
        // The next one comes at its own grid point, re-armed.
        let mut spins = 0;
        while !pacer.take().unwrap() {
            spins += 1;
            assert!(spins < 1000, "the re-armed alarm never fired");
            std::thread::sleep(Duration::from_micros(100));
        }
        assert!(now_ns() >= first + 10_000_000);
        assert_eq!((pacer.ticks(), pacer.missed()), (2, 0));
        assert_eq!(pacer.last_tick_ns(), first + 10_000_000);
    }

    #[test]
    fn a_lead_not_below_the_period_is_refused() {
        let err = Pacer::with_lead(Duration::from_millis(1), Duration::from_millis(1)).unwrap_err();
        assert!(err.to_string().contains("not below the period"), "{err}");
    }

    #[test]
    fn periods_below_a_microsecond_are_refused() {
        assert!(Pacer::new(Duration::from_nanos(10)).is_err());
    }
}
