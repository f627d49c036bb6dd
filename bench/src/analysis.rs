//! From the latency logs of the four stages of a control chain to per-hop and
//! end-to-end distributions, losses and the jitter of the control period.
//!
//! The same analysis serves the iceoryx2 pipeline and the UDP reference chain:
//! both write one [`LatencyRecord`] per handled sample in every stage.
//!
//! ```text
//! vehicle ──▶ mocap-feed ──▶ observer ──▶ controller ──▶ vehicle
//!          t_v          t_m   (origin)                      receive
//! ```
//!
//! A transport hop is `receive − input publish` in the receiving stage, a
//! compute step `output publish − receive` within a stage, end to end is the
//! vehicle's `receive − origin` (origin: mocap-feed's publish of that tick).

use crate::stats::Dist;
use quad_ilc_kit::latency::LatencyRecord;
use std::collections::BTreeSet;

/// The latency logs of one run of a chain.
#[derive(Debug, Clone, Default)]
pub struct ChainLogs {
    /// mocap-feed: input = the vehicle's state, output = the mocap sample (origin).
    pub mocap: Vec<LatencyRecord>,
    /// observer: input = mocap sample, output = state estimate.
    pub observer: Vec<LatencyRecord>,
    /// controller: input = state estimate, output = command.
    pub controller: Vec<LatencyRecord>,
    /// vehicle: input = command, no output.
    pub vehicle: Vec<LatencyRecord>,
}

/// Kind of a hop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HopKind {
    /// From one process's publish to the next one's receive.
    Transport,
    /// From a process's receive to its own publish.
    Compute,
}

impl HopKind {
    /// `"transport"` or `"compute"`.
    pub fn as_str(self) -> &'static str {
        match self {
            HopKind::Transport => "transport",
            HopKind::Compute => "compute",
        }
    }
}

/// One hop of the chain.
#[derive(Debug, Clone)]
pub struct Hop {
    /// E.g. `"mocap-feed→observer"` or `"observer"`.
    pub name: String,
    /// Transport or compute.
    pub kind: HopKind,
    /// Stage the hop starts in.
    pub from: &'static str,
    /// Stage the hop ends in.
    pub to: &'static str,
    /// True if the hop lies between the origin and the vehicle's receive.
    pub in_end_to_end: bool,
    /// Samples of the upstream stage the downstream one never handled
    /// (transport hops; 0 for compute steps).
    pub lost: u64,
    /// Its durations.
    pub dist: Dist,
}

/// Everything measured on one chain run.
#[derive(Debug, Clone, Default)]
pub struct ChainResult {
    /// Ticks of the measurement window (`last − first + 1` of mocap-feed's).
    pub expected: u64,
    /// Ticks whose command reached the vehicle.
    pub samples: u64,
    /// `expected − samples`.
    pub lost: u64,
    /// Ticks the window should have held at the nominal rate but the vehicle
    /// never ran: those its pacer counted as missed (the process was busy or
    /// descheduled for more than a period), and any the window lacks at its ends.
    pub skipped: u64,
    /// Origin → vehicle receive.
    pub end_to_end: Dist,
    /// The hops in chain order.
    pub hops: Vec<Hop>,
    /// |actual − nominal| interval between consecutive vehicle states.
    pub jitter: Dist,
    /// Actual interval between consecutive vehicle states.
    pub period: Dist,
}

/// Analyses the samples that originated in `[t0, t1]` (mono ns); `period_ns`
/// is the nominal control period.
pub fn analyse(logs: &ChainLogs, window: (u64, u64), period_ns: u64) -> ChainResult {
    let (t0, t1) = window;
    let in_window = |t: u64| t >= t0 && t <= t1;
    // mocap-feed's output publish *is* the origin of a tick.
    let mocap: Vec<&LatencyRecord> = logs
        .mocap
        .iter()
        .filter(|r| in_window(r.output_publish_ns))
        .collect();
    let (Some(lo), Some(hi)) = (
        mocap.iter().map(|r| r.tick).min(),
        mocap.iter().map(|r| r.tick).max(),
    ) else {
        return ChainResult::default();
    };
    let select = |rows: &[LatencyRecord]| -> Vec<LatencyRecord> {
        rows.iter()
            .filter(|r| r.tick >= lo && r.tick <= hi && r.origin_ns != 0)
            .copied()
            .collect()
    };
    let mocap: Vec<LatencyRecord> = mocap.into_iter().copied().collect();
    let observer = select(&logs.observer);
    let controller = select(&logs.controller);
    let vehicle = select(&logs.vehicle);
    let ticks = |rows: &[LatencyRecord]| -> BTreeSet<u64> { rows.iter().map(|r| r.tick).collect() };
    let (t_mocap, t_observer, t_controller, t_vehicle) = (
        ticks(&mocap),
        ticks(&observer),
        ticks(&controller),
        ticks(&vehicle),
    );
    // Ticks the vehicle's pacer missed (it never ran them): not expected of
    // anyone downstream, counted as skipped.
    let never_ran = logs
        .vehicle
        .iter()
        .filter(|r| r.is_missed_tick() && r.tick >= lo && r.tick <= hi)
        .map(|r| r.tick)
        .collect::<BTreeSet<u64>>()
        .len() as u64;
    let expected = (hi - lo + 1).saturating_sub(never_ran);
    let missing = |up: &BTreeSet<u64>, down: &BTreeSet<u64>| up.difference(down).count() as u64;

    let transport = |from: &'static str, to: &'static str, rows: &[LatencyRecord], lost, e2e| {
        let mut dist = Dist::new();
        for r in rows {
            dist.record_between(r.input_publish_ns, r.receive_ns);
        }
        Hop {
            name: format!("{from}→{to}"),
            kind: HopKind::Transport,
            from,
            to,
            in_end_to_end: e2e,
            lost,
            dist,
        }
    };
    let compute = |stage: &'static str, rows: &[LatencyRecord], e2e| {
        let mut dist = Dist::new();
        for r in rows {
            dist.record_between(r.receive_ns, r.output_publish_ns);
        }
        Hop {
            name: stage.to_string(),
            kind: HopKind::Compute,
            from: stage,
            to: stage,
            in_end_to_end: e2e,
            lost: 0,
            dist,
        }
    };
    // The chain from the vehicle round to it: the hop into each stage, then
    // the stage's own compute. What mocap-feed lacks is lost against the
    // expected ticks; the hops after it count against the stage before, and
    // only they are part of the end-to-end latency.
    let chain: [(&'static str, &[LatencyRecord], &BTreeSet<u64>); 4] = [
        ("mocap-feed", &mocap, &t_mocap),
        ("observer", &observer, &t_observer),
        ("controller", &controller, &t_controller),
        ("vehicle", &vehicle, &t_vehicle),
    ];
    let mut hops = Vec::new();
    let mut upstream: (&'static str, Option<&BTreeSet<u64>>) = ("vehicle", None);
    for (stage, rows, stage_ticks) in chain {
        let (up_name, up_ticks) = upstream;
        let lost = up_ticks.map_or(expected - stage_ticks.len() as u64, |up| {
            missing(up, stage_ticks)
        });
        let e2e = up_ticks.is_some();
        hops.push(transport(up_name, stage, rows, lost, e2e));
        if stage != "vehicle" {
            hops.push(compute(stage, rows, e2e));
        }
        upstream = (stage, Some(stage_ticks));
    }

    let mut end_to_end = Dist::new();
    for r in &vehicle {
        end_to_end.record_between(r.origin_ns, r.receive_ns);
    }

    // The vehicle's state publish times are mocap-feed's input publish times.
    let mut states: Vec<(u64, u64)> = mocap.iter().map(|r| (r.tick, r.input_publish_ns)).collect();
    states.sort_unstable();
    states.dedup_by_key(|s| s.0);
    let mut jitter = Dist::new();
    let mut period = Dist::new();
    for pair in states.windows(2) {
        let ((k0, p0), (k1, p1)) = (pair[0], pair[1]);
        if k1 == k0 + 1 && p0 != 0 && p1 > p0 {
            let dt = p1 - p0;
            period.record(dt);
            jitter.record(dt.abs_diff(period_ns));
        }
    }

    let samples = t_vehicle.len() as u64;
    let nominal = ((t1.saturating_sub(t0)) as f64 / period_ns.max(1) as f64).round() as u64;
    ChainResult {
        expected,
        samples,
        lost: expected.saturating_sub(samples),
        skipped: never_ran + nominal.saturating_sub(hi - lo + 1),
        end_to_end,
        hops,
        jitter,
        period,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(tick: u64, origin: u64, input: u64, rx: u64, out: u64) -> LatencyRecord {
        LatencyRecord {
            tick,
            origin_ns: origin,
            input_publish_ns: input,
            receive_ns: rx,
            output_publish_ns: out,
        }
    }

    /// Ticks every 5 ms; each hop 10 µs, each compute 2 µs; tick 3 lost before the vehicle.
    fn logs() -> ChainLogs {
        let mut l = ChainLogs::default();
        for k in 0..5u64 {
            let state = 1_000_000 + k * 5_000_000 + if k == 2 { 20_000 } else { 0 };
            let origin = state + 12_000;
            l.mocap.push(rec(k, 0, state, state + 10_000, origin));
            l.observer
                .push(rec(k, origin, origin, origin + 10_000, origin + 12_000));
            l.controller.push(rec(
                k,
                origin,
                origin + 12_000,
                origin + 22_000,
                origin + 24_000,
            ));
            if k != 3 {
                l.vehicle
                    .push(rec(k, origin, origin + 24_000, origin + 34_000, 0));
            }
        }
        l
    }

    #[test]
    fn hops_end_to_end_loss_and_jitter_by_hand() {
        let r = analyse(&logs(), (1_000_000, 21_012_000), 5_000_000);
        assert_eq!((r.expected, r.samples, r.lost, r.skipped), (5, 4, 1, 0));
        let e2e = r.end_to_end.stats_us();
        assert_eq!((e2e.count, e2e.min, e2e.max), (4, 34.0, 34.0));
        let names: Vec<&str> = r.hops.iter().map(|h| h.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "vehicle→mocap-feed",
                "mocap-feed",
                "mocap-feed→observer",
                "observer",
                "observer→controller",
                "controller",
                "controller→vehicle"
            ]
        );
        for h in &r.hops {
            let s = h.dist.stats_us();
            let want = match h.kind {
                HopKind::Transport => 10.0,
                HopKind::Compute => 2.0,
            };
            assert_eq!((s.min, s.max), (want, want), "{}", h.name);
        }
        assert_eq!(r.hops[6].lost, 1);
        assert_eq!(r.hops[2].lost, 0);
        // Tick 2 is 20 µs late: intervals 5.02 ms and 4.98 ms around it.
        let j = r.jitter.stats_us();
        assert_eq!((j.count, j.min, j.max), (4, 0.0, 20.0));
    }

    #[test]
    fn ticks_the_vehicle_never_ran_are_skipped_not_lost() {
        // The vehicle's pacer missed tick 2: no state, no mocap sample, no
        // command for it; its log says so with a row of zero times.
        let mut l = logs();
        l.mocap.retain(|r| r.tick != 2);
        l.observer.retain(|r| r.tick != 2);
        l.controller.retain(|r| r.tick != 2);
        l.vehicle.retain(|r| r.tick != 2);
        l.vehicle.push(rec(2, 0, 0, 0, 0));
        let r = analyse(&l, (1_000_000, 21_012_000), 5_000_000);
        // Ticks 0..=4 nominal; 2 never ran; 3 lost before the vehicle.
        assert_eq!((r.expected, r.samples, r.lost, r.skipped), (4, 3, 1, 1));
        assert_eq!(r.hops[0].lost, 0, "the missed tick is not a lost state");
    }

    #[test]
    fn the_window_selects_by_origin() {
        // Only ticks 1 and 2 originate inside the window.
        let r = analyse(&logs(), (6_000_000, 11_100_000), 5_000_000);
        assert_eq!((r.expected, r.samples), (2, 2));
        assert_eq!(r.end_to_end.count(), 2);
    }
}
