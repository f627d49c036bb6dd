//! Event-driven waiting over an iceoryx2 `WaitSet`: data, staleness
//! deadlines, fixed-rate intervals and shutdown in one blocking call.

use crate::error::{Result, TransportError};
use crate::pacer::Pacer;
use crate::port::{Attachable, Message, Subscriber};
use crate::signal;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Most attachments (subscribers and intervals) one [`Waiter`] can hold.
pub const MAX_ATTACHMENTS: usize = 64;

/// Longest single block in a listener ([`Waiter`]'s direct path): the
/// latency with which a stop flag set by another thread is seen there
/// (signals interrupt the block at once).
const DIRECT_BLOCK_MAX: Duration = Duration::from_millis(100);

/// How much earlier than [`DIRECT_BLOCK_MAX`] a block may end and still count
/// as having run to it (the receive timeout's scheduler-tick granularity).
const STALL_SLACK: Duration = Duration::from_millis(20);

/// Owns the iceoryx2 `WaitSet` that [`Waiter`]s attach to.
///
/// Split from the [`Waiter`] because iceoryx2's attachment guards borrow the
/// wait set: keep the `Reactor` alive (e.g. on the stack of `run`) and build
/// one `Waiter` on it.
pub struct Reactor {
    waitset: WaitSet<ipc::Service>,
    stop: Arc<AtomicBool>,
}

impl std::fmt::Debug for Reactor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Reactor")
            .field("attachments", &self.waitset.len())
            .finish()
    }
}

impl Reactor {
    /// Creates a wait set that reports SIGINT/SIGTERM.
    pub fn new() -> Result<Self> {
        Self::with_stop(Arc::new(AtomicBool::new(false)))
    }

    /// A wait set that also reports shutdown once `stop` is set (see
    /// [`crate::StopHandle`]).
    pub(crate) fn with_stop(stop: Arc<AtomicBool>) -> Result<Self> {
        // Make sure the signal handlers are installed even without a Transport.
        signal::shutdown_requested();
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| TransportError::Wait {
                detail: format!("cannot create the wait set: {e:?}"),
            })?;
        Ok(Self { waitset, stop })
    }

    /// An empty waiter on this wait set.
    pub fn waiter<'a>(&self) -> Waiter<'_, 'a> {
        Waiter {
            waitset: &self.waitset,
            stop: &self.stop,
            slots: Vec::new(),
            spin: Duration::ZERO,
            to_drain: 0,
            left: 0,
            stalls: 0,
        }
    }
}

/// Identifies one attachment of a [`Waiter`] in a [`Wake`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Key(u8);

impl Key {
    fn bit(self) -> u64 {
        1u64 << self.0
    }
}

/// Why [`Waiter::wait`] returned. Several causes can be reported at once.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Wake {
    data: u64,
    missed: u64,
    ticks: u64,
    publisher_left: u64,
    shutdown: bool,
    timed_out: bool,
}

impl Wake {
    /// The subscriber `key` has at least one unread sample.
    pub fn has_data(&self, key: Key) -> bool {
        self.data & key.bit() != 0
    }

    /// Some attached subscriber has an unread sample.
    pub fn any_data(&self) -> bool {
        self.data != 0
    }

    /// The subscriber `key` received nothing for its whole deadline (it stays
    /// silent: reported again after every further deadline period).
    pub fn missed_deadline(&self, key: Key) -> bool {
        self.missed & key.bit() != 0
    }

    /// The interval or pacer `key` elapsed (periods missed while busy are
    /// coalesced into one report; a [`Pacer`] counts them).
    pub fn ticked(&self, key: Key) -> bool {
        self.ticks & key.bit() != 0
    }

    /// A publisher of the subscriber `key` dropped its port or was found dead.
    pub fn publisher_left(&self, key: Key) -> bool {
        self.publisher_left & key.bit() != 0
    }

    /// SIGINT or SIGTERM was received: leave the loop.
    pub fn shutdown(&self) -> bool {
        self.shutdown
    }

    /// The timeout passed without anything else happening.
    pub fn timed_out(&self) -> bool {
        self.timed_out
    }

    /// Something happened on the attachments in `mask`.
    fn has_news(&self, mask: u64) -> bool {
        (self.data | self.missed | self.ticks | self.publisher_left) & mask != 0
    }
}

enum Slot<'r, 'a> {
    Subscriber(
        &'a dyn Attachable,
        WaitSetGuard<'r, 'a, ipc::Service>,
        Option<Deadline>,
    ),
    Pacer(&'a Pacer, WaitSetGuard<'r, 'a, ipc::Service>),
    // iceoryx2 hands out interval guards with an invariant 'static attachment.
    Interval(WaitSetGuard<'r, 'static, ipc::Service>),
}

/// A staleness deadline, kept by the waiter itself (not by iceoryx2's wait
/// set) so that data found pending needs no pass through the wait set to
/// count as "not stale".
#[derive(Debug, Clone, Copy)]
struct Deadline {
    period: Duration,
    /// Last time the subscriber had news (or the deadline was reported).
    last: Instant,
}

/// Blocks until data arrives on attached subscribers, a deadline is missed,
/// an interval elapses, shutdown is requested or a timeout passes.
///
/// Never busy-waits unless a spin is configured with [`Waiter::set_spin`];
/// wake-ups do not accumulate, and a notification whose data was already
/// read does not produce a `Wake`.
///
/// A wake-up returns as soon as the wait set reports it: the listeners that
/// fired are emptied at the *next* wait, before it blocks, so the two or
/// three system calls that takes are off the path from a sample to the
/// process's reaction. Emptying them right before blocking is also what keeps
/// iceoryx2 0.10's event protocol from losing wake-ups: a notifier whose
/// datagram is read while the listener empties its socket can leave the
/// listener marked "notified" with an empty socket, after which notifiers
/// send nothing; a listener that held events is therefore emptied again
/// before every block until it holds none, and the samples are checked after
/// each emptying, so such a state never ends in a block.
pub struct Waiter<'r, 'a> {
    waitset: &'r WaitSet<ipc::Service>,
    stop: &'r AtomicBool,
    slots: Vec<Slot<'r, 'a>>,
    spin: Duration,
    /// Subscribers whose listeners are emptied before the next block: those
    /// that fired, and those whose last draining found events.
    to_drain: u64,
    /// Publishers seen leaving while draining, reported by the next wake.
    left: u64,
    /// Blocks in a listener that ran to their timeout with a sample pending.
    stalls: u64,
}

impl std::fmt::Debug for Waiter<'_, '_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let topics: Vec<&str> = self
            .slots
            .iter()
            .map(|slot| match slot {
                Slot::Subscriber(sub, _, _) => sub.topic(),
                Slot::Pacer(..) => "<pacer>",
                Slot::Interval(_) => "<interval>",
            })
            .collect();
        f.debug_struct("Waiter")
            .field("attachments", &topics)
            .field("spin", &self.spin)
            .finish()
    }
}

impl<'r, 'a> Waiter<'r, 'a> {
    /// Wakes when `subscriber` receives data.
    pub fn attach<T: Message>(&mut self, subscriber: &'a Subscriber<T>) -> Result<Key> {
        self.attach_subscriber(subscriber, None)
    }

    /// Wakes when `subscriber` receives data, and reports
    /// [`Wake::missed_deadline`] when nothing arrived for `deadline`
    /// (staleness watchdog).
    pub fn attach_with_deadline<T: Message>(
        &mut self,
        subscriber: &'a Subscriber<T>,
        deadline: Duration,
    ) -> Result<Key> {
        self.attach_subscriber(
            subscriber,
            Some(Deadline {
                period: deadline,
                last: Instant::now(),
            }),
        )
    }

    fn attach_subscriber<T: Message>(
        &mut self,
        subscriber: &'a Subscriber<T>,
        deadline: Option<Deadline>,
    ) -> Result<Key> {
        let key = self.next_key()?;
        let Some(listener) = Attachable::listener(subscriber) else {
            return Err(TransportError::Wait {
                detail: format!(
                    "'{}' is a polled subscriber: it has no listener to wait on",
                    subscriber.topic()
                ),
            });
        };
        let guard = self
            .waitset
            .attach_notification(listener)
            .map_err(|e| attach_error(subscriber.topic(), e))?;
        self.slots
            .push(Slot::Subscriber(subscriber, guard, deadline));
        Ok(key)
    }

    /// Reports [`Wake::ticked`] on every tick of `pacer` (absolute grid, no
    /// rounding; missed ticks are counted by the pacer).
    pub fn attach_pacer(&mut self, pacer: &'a Pacer) -> Result<Key> {
        let key = self.next_key()?;
        let guard = self
            .waitset
            .attach_notification(pacer)
            .map_err(|e| attach_error("<pacer>", e))?;
        self.slots.push(Slot::Pacer(pacer, guard));
        Ok(key)
    }

    /// Reports [`Wake::ticked`] every `period` (fixed rate, no drift: ticks
    /// are on a grid starting now). iceoryx2's interval: each tick may come up
    /// to a millisecond late (the wait set rounds its timeout up to whole
    /// milliseconds); pace control loops with [`Waiter::attach_pacer`].
    pub fn interval(&mut self, period: Duration) -> Result<Key> {
        let key = self.next_key()?;
        let guard = self
            .waitset
            .attach_interval(period)
            .map_err(|e| attach_error("<interval>", e))?;
        self.slots.push(Slot::Interval(guard));
        Ok(key)
    }

    /// Blocks in a listener (the direct path of a wait for one subscriber)
    /// that ran to their cap ([`DIRECT_BLOCK_MAX`]) although a sample was
    /// pending: a lost notification, recovered at the cap. Zero unless
    /// iceoryx2's event protocol loses a wake-up. (On this path deadlines
    /// and timeouts are kept to the receive timeout's scheduler tick, 1–10
    /// ms, where the wait set keeps them to about 1 ms.)
    pub fn stalls(&self) -> u64 {
        self.stalls
    }

    /// Before blocking, poll the attached subscribers for up to `spin`
    /// (latency benchmarks; costs a CPU core while spinning). Zero by default.
    pub fn set_spin(&mut self, spin: Duration) {
        self.spin = spin;
    }

    /// Waits at most `timeout` (`Duration::MAX`: forever) for something to
    /// happen; see [`Wake`]. Returns at once if an attached subscriber already
    /// has unread data.
    pub fn wait(&mut self, timeout: Duration) -> Result<Wake> {
        self.wait_on(timeout, u64::MAX)
    }

    /// Lockstep hand-off: reads `subscriber`'s samples in order until `accept`
    /// takes one, and returns it; blocks, event driven, while none is queued.
    /// Samples `accept` turns down are consumed. `Ok(None)`: shutdown was
    /// requested; [`TransportError::TimedOut`] if nothing was accepted within
    /// `timeout`.
    ///
    /// `subscriber` must be attached to this waiter. Only it wakes this call:
    /// data, deadlines and ticks of the other attachments are left for the
    /// next [`Waiter::wait`] (interval ticks elapsed meanwhile are coalesced).
    pub fn wait_for<T: Message>(
        &mut self,
        subscriber: &Subscriber<T>,
        timeout: Duration,
        mut accept: impl FnMut(&T) -> bool,
    ) -> Result<Option<T>> {
        let mask = self.key_of(subscriber)?.bit();
        let end = Instant::now().checked_add(timeout);
        loop {
            while let Some(sample) = subscriber.try_recv()? {
                if accept(&sample) {
                    return Ok(Some(sample));
                }
            }
            let left = remaining(end);
            if left.is_zero() {
                return Err(TransportError::TimedOut {
                    topic: subscriber.topic().to_owned(),
                    timeout,
                });
            }
            if self.wait_on(left, mask)?.shutdown() {
                return Ok(None);
            }
        }
    }

    /// [`Waiter::wait`] that returns only for news on the attachments in
    /// `mask` (or shutdown, or the timeout).
    fn wait_on(&mut self, timeout: Duration, mask: u64) -> Result<Wake> {
        if self.slots.is_empty() {
            return Err(TransportError::Wait {
                detail: "nothing attached to wait for".to_owned(),
            });
        }
        let has_intervals = self.slots.iter().any(|s| matches!(s, Slot::Interval(_)));
        let end = Instant::now().checked_add(timeout);
        loop {
            // Before anything is read or blocked on: empty what fired (see
            // the type's documentation for why here, and why repeatedly).
            let drained = self.drain_listeners()?;
            if signal::latched() || self.stop.load(Ordering::SeqCst) {
                return Ok(Wake {
                    data: self.pending()?,
                    shutdown: true,
                    ..Wake::default()
                });
            }
            if self.left & mask != 0 {
                let mut wake = Wake {
                    data: self.pending()?,
                    publisher_left: std::mem::take(&mut self.left),
                    ..Wake::default()
                };
                self.to_drain |= wake.data;
                let active = wake.data | drained;
                self.update_deadlines(&mut wake, active);
                return Ok(wake);
            }
            // Every subscriber with data, read once: `pending` is its part in `mask`.
            let mut all = self.pending()?;
            if all & mask == 0 && !self.spin.is_zero() {
                let spin_end = Instant::now() + self.spin.min(remaining(end));
                while all & mask == 0 && Instant::now() < spin_end {
                    std::hint::spin_loop();
                    all = self.pending()?;
                }
            }
            let pending = all & mask;
            if pending != 0 && !has_intervals {
                // Data is already there: no pass through the wait set; the
                // pacers are read off the clock.
                let mut wake = Wake {
                    data: all,
                    publisher_left: std::mem::take(&mut self.left),
                    ..Wake::default()
                };
                // Their listeners may hold its notification: empty them next time.
                self.to_drain |= wake.data;
                self.poll_pacers(&mut wake)?;
                let active = wake.data | drained;
                self.update_deadlines(&mut wake, active);
                wake.shutdown = signal::shutdown_requested() || self.stop.load(Ordering::SeqCst);
                return Ok(wake);
            }
            let block = if pending != 0 {
                Duration::ZERO
            } else {
                remaining(end).min(self.until_next_deadline())
            };
            if pending == 0 {
                if let Some(i) = self.direct_slot(mask) {
                    if let Some(wake) = self.wait_direct(i, block, mask, end, drained)? {
                        return Ok(wake);
                    }
                    continue;
                }
            }

            let mut wake = Wake::default();
            let mut fired = 0u64;
            let mut failure = None;
            let result = self
                .waitset
                .wait_and_process_once_with_timeout(
                    |id| {
                        dispatch(&self.slots, id, &mut wake, &mut fired, &mut failure);
                        CallbackProgression::Continue
                    },
                    block,
                )
                .map_err(|e| TransportError::Wait {
                    detail: format!("{e:?}"),
                })?;
            if let Some(e) = failure {
                return Err(e);
            }
            let shutdown = match result {
                WaitSetRunResult::TerminationRequest => {
                    signal::latch();
                    true
                }
                // EINTR means any signal, so ask. Also ask after a normal
                // return: a signal taken by another thread does not interrupt
                // this one, and must not wait for the next call to be seen.
                WaitSetRunResult::Interrupt
                | WaitSetRunResult::StopRequest
                | WaitSetRunResult::AllEventsHandled => signal::shutdown_requested(),
            } || self.stop.load(Ordering::SeqCst);
            wake.data = self.pending()?;
            wake.publisher_left |= std::mem::take(&mut self.left);
            // Emptied at the next wait: what fired, and what holds data found
            // by polling (its notification may still be in the socket).
            self.to_drain |= fired | wake.data;
            let active = wake.data | fired | drained;
            self.update_deadlines(&mut wake, active);
            if shutdown {
                wake.shutdown = true;
                return Ok(wake);
            }
            if wake.has_news(mask) {
                return Ok(wake);
            }
            if remaining(end).is_zero() {
                wake.timed_out = true;
                return Ok(wake);
            }
            // A notification whose data was already read, a foreign signal,
            // a spurious pacer wake-up or news outside `mask`: wait for the
            // rest of the timeout (emptying what fired first).
        }
    }

    /// The one attachment `mask` selects, if it is a subscriber: such a wait
    /// blocks in that subscriber's listener itself ([`Waiter::wait_direct`]).
    fn direct_slot(&self, mask: u64) -> Option<usize> {
        let mut found = None;
        for (i, slot) in self.slots.iter().enumerate() {
            if mask & (1u64 << i) == 0 {
                continue;
            }
            match slot {
                Slot::Subscriber(..) if found.is_none() => found = Some(i),
                _ => return None,
            }
        }
        found
    }

    /// One block of [`Waiter::wait_on`] in the listener of slot `i`, the
    /// only attachment it waits for: one receive on the listener's socket,
    /// where a pass through the wait set costs an `epoll_wait` and its
    /// bookkeeping on top (`examples/hop_probe.rs` measures both). The block
    /// is capped at [`DIRECT_BLOCK_MAX`] so that a shutdown asked for by a
    /// flag, not a signal, is still seen. `Some` wake when it has news for
    /// `mask` (or shutdown, or the timeout); `None`: wait on.
    fn wait_direct(
        &mut self,
        i: usize,
        block: Duration,
        mask: u64,
        end: Option<Instant>,
        drained: u64,
    ) -> Result<Option<Wake>> {
        let Slot::Subscriber(sub, _, _) = &self.slots[i] else {
            return Ok(None);
        };
        let bit = 1u64 << i;
        // A receive timeout below 1 µs is a zero `SO_RCVTIMEO`, which blocks
        // forever: empty instead.
        let started = Instant::now();
        let limit = block.min(DIRECT_BLOCK_MAX);
        let polled = limit < Duration::from_micros(1);
        let (events, left) = if polled {
            sub.drain()?
        } else {
            sub.block(limit)?
        };
        if left {
            self.left |= bit;
        }
        let fired = if events > 0 { bit } else { 0 };
        let mut wake = Wake {
            data: self.pending()?,
            publisher_left: std::mem::take(&mut self.left),
            ..Wake::default()
        };
        // Ran to the cap with a sample there: its notification was lost. (The
        // socket's timeout counts in scheduler ticks, so it may end a few
        // milliseconds early; a block cut short by a deadline is not judged.)
        if events == 0
            && !polled
            && limit == DIRECT_BLOCK_MAX
            && wake.data & bit != 0
            && started.elapsed() + STALL_SLACK >= limit
        {
            self.stalls += 1;
        }
        // As after a wait-set pass: what fired, and what holds data, is
        // emptied before the next block.
        self.to_drain |= fired | wake.data;
        let active = wake.data | fired | drained;
        self.update_deadlines(&mut wake, active);
        if signal::shutdown_requested() || self.stop.load(Ordering::SeqCst) {
            wake.shutdown = true;
            return Ok(Some(wake));
        }
        if wake.has_news(mask) {
            return Ok(Some(wake));
        }
        if remaining(end).is_zero() {
            wake.timed_out = true;
            return Ok(Some(wake));
        }
        Ok(None)
    }

    /// Empties the listeners in `to_drain`; keeps those that held events for
    /// one more round. Returns the subscribers whose listener held events.
    fn drain_listeners(&mut self) -> Result<u64> {
        let mut held = 0u64;
        if self.to_drain == 0 {
            return Ok(0);
        }
        for (i, slot) in self.slots.iter().enumerate() {
            let bit = 1u64 << i;
            if let Slot::Subscriber(sub, _, _) = slot {
                if self.to_drain & bit != 0 {
                    let (events, publisher_left) = sub.drain()?;
                    if events > 0 {
                        held |= bit;
                    }
                    if publisher_left {
                        self.left |= bit;
                    }
                }
            }
        }
        self.to_drain = held;
        Ok(held)
    }

    /// Time until the earliest staleness deadline (`Duration::MAX`: none).
    fn until_next_deadline(&self) -> Duration {
        let now = Instant::now();
        self.slots
            .iter()
            .filter_map(|slot| match slot {
                Slot::Subscriber(_, _, Some(d)) => {
                    Some((d.last + d.period).saturating_duration_since(now))
                }
                _ => None,
            })
            .min()
            .unwrap_or(Duration::MAX)
    }

    /// Resets the deadlines of the subscribers with news (`active`) and
    /// reports the ones that passed; reported deadlines restart, so a silent
    /// source is reported again after every further period.
    fn update_deadlines(&mut self, wake: &mut Wake, active: u64) {
        let now = Instant::now();
        for (i, slot) in self.slots.iter_mut().enumerate() {
            if let Slot::Subscriber(_, _, Some(d)) = slot {
                let bit = 1u64 << i;
                if active & bit != 0 {
                    d.last = now;
                } else if now.saturating_duration_since(d.last) >= d.period {
                    wake.missed |= bit;
                    d.last = now;
                }
            }
        }
    }

    /// Reports the pacers whose next grid point has passed.
    fn poll_pacers(&self, wake: &mut Wake) -> Result<()> {
        for (i, slot) in self.slots.iter().enumerate() {
            if let Slot::Pacer(pacer, _) = slot {
                if pacer.due() && pacer.take()? {
                    wake.ticks |= 1u64 << i;
                }
            }
        }
        Ok(())
    }

    /// The key of an attached subscriber.
    fn key_of<T: Message>(&self, subscriber: &Subscriber<T>) -> Result<Key> {
        let wanted = subscriber as *const Subscriber<T> as *const ();
        self.slots
            .iter()
            .position(|slot| match slot {
                Slot::Subscriber(sub, _, _) => {
                    std::ptr::addr_eq(*sub as *const dyn Attachable, wanted)
                }
                Slot::Pacer(..) | Slot::Interval(_) => false,
            })
            .map(|i| Key(i as u8))
            .ok_or_else(|| TransportError::Wait {
                detail: format!("'{}' is not attached to this waiter", subscriber.topic()),
            })
    }

    fn next_key(&self) -> Result<Key> {
        if self.slots.len() >= MAX_ATTACHMENTS {
            return Err(TransportError::Wait {
                detail: format!("more than {MAX_ATTACHMENTS} attachments"),
            });
        }
        Ok(Key(self.slots.len() as u8))
    }

    /// Bit set of the subscribers with unread data.
    fn pending(&self) -> Result<u64> {
        let mut mask = 0;
        for (i, slot) in self.slots.iter().enumerate() {
            if let Slot::Subscriber(sub, _, _) = slot {
                if sub.has_pending()? {
                    mask |= 1u64 << i;
                }
            }
        }
        Ok(mask)
    }
}

/// Records what one wait-set attachment id means: marks a subscriber whose
/// listener fired (emptied at the next wait), consumes a pacer's expirations.
fn dispatch(
    slots: &[Slot<'_, '_>],
    id: WaitSetAttachmentId<ipc::Service>,
    wake: &mut Wake,
    fired: &mut u64,
    failure: &mut Option<TransportError>,
) {
    for (i, slot) in slots.iter().enumerate() {
        let bit = 1u64 << i;
        match slot {
            Slot::Subscriber(_, guard, _) => {
                if id.has_event_from(guard) {
                    *fired |= bit;
                }
            }
            Slot::Pacer(pacer, guard) => {
                if id.has_event_from(guard) {
                    match pacer.take() {
                        Ok(true) => wake.ticks |= bit,
                        Ok(false) => {}
                        Err(e) => {
                            failure.get_or_insert(e);
                        }
                    }
                }
            }
            Slot::Interval(guard) => {
                if id.has_event_from(guard) {
                    wake.ticks |= bit;
                }
            }
        }
    }
}

fn remaining(end: Option<Instant>) -> Duration {
    match end {
        Some(end) => end.saturating_duration_since(Instant::now()),
        None => Duration::MAX,
    }
}

fn attach_error(topic: &str, e: impl std::fmt::Debug) -> TransportError {
    TransportError::Wait {
        detail: format!("cannot attach '{topic}': {e:?}"),
    }
}
