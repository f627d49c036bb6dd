//! Restores the canonical order of a run's samples from the pipeline's topics.
//!
//! The recorder process drains eight subscribers; what it reads interleaves
//! differently on every run. The [`Assembler`] holds the samples of each tick
//! until all five tick streams have delivered it, then hands out, for tick k:
//! the corrections, identification chunks and statuses published at k, then vehicle state, mocap,
//! estimate, command and set point of k — the order of
//! [`quad_ilc_core::experiment::run_in_process`]. In lockstep nothing is lost
//! (the topics block), so the result is the in-process sequence exactly,
//! provided each drain pass reads the tick streams before the learner's (a
//! status for tick k is published before the command of tick k).
//!
//! In real time a tick stream may lose samples: with `give_up_after = Some(n)`
//! a tick is handed out incomplete once some stream is `n` ticks past it, and
//! the missing samples are counted as lost.
//!
//! The first set point of the landed phase, at tick L, ends the recording:
//! samples from tick L + 1 on are dropped (as `run_in_process` stops after
//! tick L, the touchdown), and [`Assembler::complete`] turns true once every
//! tick stream has passed L.

use crate::{Recorded, Stream};
use quad_ilc_core::mission::Phase;
use std::collections::BTreeMap;

const TICK_STREAMS: usize = 5;

/// Reorders samples into the canonical order (see the module documentation).
#[derive(Debug, Default)]
pub struct Assembler {
    slots: BTreeMap<u64, [Option<Recorded>; TICK_STREAMS]>,
    pending: Vec<Recorded>,
    newest: [Option<u64>; TICK_STREAMS],
    emitted_through: Option<u64>,
    give_up_after: Option<u64>,
    end: Option<u64>,
    lost: [u64; crate::Stream::COUNT],
}

impl Assembler {
    /// An assembler that waits for every sample (lockstep), or gives a missing
    /// one up once another stream is `give_up_after` ticks ahead (real time).
    pub fn new(give_up_after: Option<u64>) -> Self {
        Self {
            give_up_after,
            ..Self::default()
        }
    }

    /// The tick after the touchdown (the first landed set point), once seen.
    pub fn end(&self) -> Option<u64> {
        self.end
    }

    /// Samples known lost so far, per [`Stream`] index.
    pub fn lost(&self) -> [u64; crate::Stream::COUNT] {
        self.lost
    }

    /// Takes one sample.
    pub fn push(&mut self, r: Recorded) {
        let tick = r.tick();
        let stream = r.stream() as usize;
        if self.end.is_some_and(|e| tick >= e) {
            if stream < TICK_STREAMS {
                self.newest[stream] = Some(self.newest[stream].map_or(tick, |n| n.max(tick)));
            }
            return;
        }
        if stream >= TICK_STREAMS {
            self.pending.push(r);
            return;
        }
        self.newest[stream] = Some(self.newest[stream].map_or(tick, |n| n.max(tick)));
        if self.emitted_through.is_some_and(|e| tick <= e) {
            // Too late (real time): its tick was handed out without it.
            return;
        }
        if is_landed(&r) {
            let end = tick + 1;
            self.end = Some(end);
            self.slots.retain(|&t, _| t < end);
            self.pending.retain(|p| p.tick() < end);
        }
        self.slots.entry(tick).or_default()[stream] = Some(r);
    }

    /// True once the end of the run is seen and every sample before it handed out.
    pub fn complete(&self) -> bool {
        match self.end {
            None => false,
            Some(end) => {
                self.passed(end.saturating_sub(1))
                    && self.slots.is_empty()
                    && self.pending.is_empty()
            }
        }
    }

    fn passed(&self, tick: u64) -> bool {
        self.newest.iter().all(|n| n.is_some_and(|n| n >= tick))
    }

    /// Appends to `out` every sample that can be handed out now.
    pub fn pop_ready(&mut self, out: &mut Vec<Recorded>) {
        let newest_any = self.newest.iter().flatten().max().copied();
        let end_reached = self.end.is_some_and(|e| self.passed(e.saturating_sub(1)));
        while let Some((&tick, slot)) = self.slots.iter().next() {
            let complete = slot.iter().all(Option::is_some);
            let given_up = match (self.give_up_after, newest_any) {
                (Some(lag), Some(newest)) => newest >= tick + lag,
                _ => false,
            };
            if !(complete || given_up || end_reached) {
                break;
            }
            let slot = self.slots.remove(&tick).unwrap_or_default();
            if let Some(prev) = self.emitted_through {
                for s in 0..TICK_STREAMS {
                    self.lost[s] += tick.saturating_sub(prev + 1);
                }
            }
            self.emit_pending(tick, out);
            for (s, r) in slot.into_iter().enumerate() {
                match r {
                    Some(r) => out.push(r),
                    None => self.lost[s] += 1,
                }
            }
            self.emitted_through = Some(tick);
        }
        let through = match (self.emitted_through, self.end) {
            (_, Some(end)) if end_reached => Some(end),
            (through, _) => through,
        };
        if let Some(t) = through {
            self.emit_pending(t, out);
        }
    }

    /// Appends everything still held, in order (the run stopped early).
    pub fn flush(&mut self, out: &mut Vec<Recorded>) {
        while let Some((&tick, _)) = self.slots.iter().next() {
            let slot = self.slots.remove(&tick).unwrap_or_default();
            self.emit_pending(tick, out);
            out.extend(slot.into_iter().flatten());
            self.emitted_through = Some(tick);
        }
        self.emit_pending(u64::MAX, out);
    }

    /// Hands out the learner's samples of ticks ≤ `tick`: by tick, a tick's
    /// corrections, then its identification chunks (in arrival order), then
    /// its statuses (the learner's publish order).
    fn emit_pending(&mut self, tick: u64, out: &mut Vec<Recorded>) {
        if self.pending.iter().all(|r| r.tick() > tick) {
            return;
        }
        let mut ready: Vec<Recorded> = Vec::new();
        self.pending.retain(|r| {
            if r.tick() <= tick {
                ready.push(*r);
                false
            } else {
                true
            }
        });
        ready.sort_by_key(|r| (r.tick(), learner_order(r.stream())));
        out.extend(ready);
    }
}

/// The learner's publish order within a tick: correction, identification, status.
fn learner_order(s: Stream) -> u8 {
    match s {
        Stream::Correction => 0,
        Stream::Identification => 1,
        _ => 2,
    }
}

fn is_landed(r: &Recorded) -> bool {
    matches!(r, Recorded::Setpoint(s) if s.phase == Phase::Landed.code())
}

#[cfg(test)]
mod tests {
    use super::*;
    use quad_ilc_core::msg::{
        Command, Correction, Event, Header, LearnerStatus, MocapSample, SetpointSample,
        StateEstimate, VehicleState,
    };

    fn h(tick: u64) -> Header {
        Header::new(tick, tick, tick as f64 / 200.0, 0.0)
    }

    /// A sample of `$ty` (defaults) at `tick`, as `Recorded::$stream`.
    macro_rules! at_tick {
        ($stream:ident, $ty:ident, $tick:expr) => {
            Recorded::$stream($ty {
                header: h($tick),
                ..Default::default()
            })
        };
    }

    fn tick_samples(tick: u64) -> Vec<Recorded> {
        tick_samples_in(tick, Phase::Learning)
    }

    fn tick_samples_in(tick: u64, phase: Phase) -> Vec<Recorded> {
        vec![
            at_tick!(State, VehicleState, tick),
            at_tick!(Mocap, MocapSample, tick),
            at_tick!(Estimate, StateEstimate, tick),
            at_tick!(Command, Command, tick),
            Recorded::Setpoint(SetpointSample {
                header: h(tick),
                phase: phase.code(),
                ..Default::default()
            }),
        ]
    }

    /// Ticks from `landed` on are on the ground.
    fn flown(tick: u64, landed: u64) -> Vec<Recorded> {
        let phase = if tick >= landed {
            Phase::Landed
        } else {
            Phase::Learning
        };
        tick_samples_in(tick, phase)
    }

    fn status(tick: u64, event: Event) -> Recorded {
        Recorded::Status(LearnerStatus {
            header: h(tick),
            events: event.bit(),
            ..Default::default()
        })
    }

    fn correction(tick: u64) -> Recorded {
        at_tick!(Correction, Correction, tick)
    }

    /// The in-process order of ticks 0..=landed with a boundary (correction and
    /// status) at tick 2, the finished status at 3 and the touchdown at `landed`.
    fn canonical(landed: u64) -> Vec<Recorded> {
        let mut v = Vec::new();
        for t in 0..=landed {
            if t == 2 {
                v.push(correction(2));
                v.push(status(2, Event::Measured));
            }
            if t == 3 {
                v.push(status(3, Event::Finished));
            }
            v.extend(flown(t, landed));
        }
        v
    }

    #[test]
    fn any_interleaving_of_the_streams_comes_out_in_canonical_order() {
        // Read stream by stream (the worst interleaving a drain pass makes):
        // all tick streams up to the touchdown and beyond, then the learner's.
        let mut a = Assembler::new(None);
        let mut out = Vec::new();
        for stream in 0..5 {
            for t in 0..7 {
                a.push(flown(t, 5)[stream]);
            }
        }
        a.push(correction(2));
        a.push(status(2, Event::Measured));
        a.push(status(3, Event::Finished));
        a.pop_ready(&mut out);
        assert!(a.complete());
        assert_eq!(out, canonical(5));
    }

    #[test]
    fn a_status_waits_for_the_samples_of_its_tick() {
        let mut a = Assembler::new(None);
        let mut out = Vec::new();
        for t in 0..2 {
            for r in tick_samples(t) {
                a.push(r);
            }
        }
        // Tick 2: the learner's verdict is in, the command is not yet.
        a.push(correction(2));
        a.push(status(2, Event::Measured));
        for r in &tick_samples(2)[..3] {
            a.push(*r);
        }
        a.pop_ready(&mut out);
        assert_eq!(out.len(), 10);
        for r in &tick_samples(2)[3..] {
            a.push(*r);
        }
        a.push(status(3, Event::Finished));
        for t in 3..5 {
            for r in flown(t, 4) {
                a.push(r);
            }
        }
        // The plant is a tick ahead; the controller has landed at tick 4.
        for r in &flown(5, 4)[..1] {
            a.push(*r);
        }
        a.pop_ready(&mut out);
        assert!(a.complete());
        assert_eq!(out, canonical(4));
        assert_eq!(a.lost(), [0; Stream::COUNT]);
    }

    #[test]
    fn the_recording_is_not_complete_before_the_touchdown_tick_is_whole() {
        let mut a = Assembler::new(None);
        let mut out = Vec::new();
        for t in 0..4 {
            for r in flown(t, 3) {
                if !(t == 3 && matches!(r, Recorded::Mocap(_))) {
                    a.push(r);
                }
            }
        }
        a.pop_ready(&mut out);
        assert!(!a.complete(), "tick 3's mocap sample is missing");
        a.push(flown(3, 3)[1]);
        a.pop_ready(&mut out);
        assert!(a.complete());
        assert_eq!(out.len(), 4 * 5);
    }

    #[test]
    fn real_time_gives_a_lost_sample_up_and_counts_it() {
        let mut a = Assembler::new(Some(3));
        let mut out = Vec::new();
        for t in 0..6 {
            for (s, r) in tick_samples(t).into_iter().enumerate() {
                if !(t == 1 && s == 3) {
                    a.push(r);
                }
            }
        }
        a.pop_ready(&mut out);
        assert_eq!(out.len(), 6 * 5 - 1);
        assert_eq!(a.lost()[Stream::Command as usize], 1);
    }
}
