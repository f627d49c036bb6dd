//! The benchmark's outputs: the terminal table, `bench.json` and the plots.
//!
//! `bench.json` (all latencies in µs, each statistics object being
//! `{count, min, p50, p90, p99, p999, max, mean}`):
//!
//! ```text
//! schema_version, tool,
//! machine {cpu_model, cores, kernel, clocksource, loadavg_at_start, loadavg_at_end},
//! rate_hz, period_us, duration_s, warmup_s, strategies [..],
//! …every field of a run (below), for the first strategy…,
//! runs: [ run, … ]   one per strategy, in order
//!
//! run = strategy, spin_us, spin_processes, pinned (any placement but free),
//!       placement ("free" | "spread" | "chain"), fifo_priority (0: normal),
//!       pacer_lead_us (0: the vehicle's tick is the timer's wake-up),
//!       samples, lost, expected, skipped_ticks   commands received / missing / ticks
//!                                             run in the window / ticks the vehicle never ran
//!       end_to_end_us, hops [ {name, kind, from, to, in_end_to_end, lost, …stats} ],
//!       jitter_us (|interval − period|), period_actual_us,
//!       cpu_time_s {process: s}, cpu_percent {process: % of one core in the window},
//!       learner_update_us,
//!       udp_samples, udp_lost, udp_expected, udp_skipped_ticks, udp_end_to_end_us, udp_hops,
//!       udp_jitter_us,
//!       udp_cpu_time_s, udp_cpu_percent,
//!       ipc_floor_us (one way, back to back), ipc_floor_rtt_us,
//!       ipc_paced_us (one way, one ping per period), ipc_paced_rtt_us, ipc_samples, ipc_lost,
//!       ipc_pinned (ping and pong pinned: cores 0 and 1 with spin or spread,
//!       both on core 0 with chain)
//! ```

use crate::analysis::{ChainResult, HopKind};
use crate::machine::Machine;
use crate::procs::CpuUse;
use crate::stats::{Dist, Stats};
use crate::{Plan, StrategyResult};
use anyhow::Context;
use quad_ilc_outputs::chart::{color, LineChart, Scale, Series};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Version of the `bench.json` layout.
pub const SCHEMA_VERSION: u32 = 1;

/// Pixel size of the latency charts.
const CHART_SIZE: (u32, u32) = (1100, 700);

#[derive(Debug, Serialize)]
struct HopJson {
    name: String,
    kind: &'static str,
    from: &'static str,
    to: &'static str,
    in_end_to_end: bool,
    lost: u64,
    #[serde(flatten)]
    stats: Stats,
}

/// A figure per process name (CPU time, CPU share).
type PerProcess = BTreeMap<String, f64>;

#[derive(Debug, Serialize)]
struct RunJson {
    strategy: &'static str,
    spin_us: u64,
    spin_processes: Vec<String>,
    pinned: bool,
    placement: &'static str,
    fifo_priority: u8,
    pacer_lead_us: u64,
    samples: u64,
    lost: u64,
    expected: u64,
    skipped_ticks: u64,
    end_to_end_us: Stats,
    hops: Vec<HopJson>,
    jitter_us: Stats,
    period_actual_us: Stats,
    cpu_time_s: PerProcess,
    cpu_percent: PerProcess,
    learner_update_us: Stats,
    udp_samples: u64,
    udp_lost: u64,
    udp_expected: u64,
    udp_skipped_ticks: u64,
    udp_end_to_end_us: Stats,
    udp_hops: Vec<HopJson>,
    udp_jitter_us: Stats,
    udp_cpu_time_s: PerProcess,
    udp_cpu_percent: PerProcess,
    ipc_floor_us: Stats,
    ipc_floor_rtt_us: Stats,
    ipc_paced_us: Stats,
    ipc_paced_rtt_us: Stats,
    ipc_samples: u64,
    ipc_lost: u64,
    ipc_pinned: bool,
}

#[derive(Debug, Serialize)]
struct BenchJson<'a> {
    schema_version: u32,
    tool: &'static str,
    machine: &'a Machine,
    rate_hz: f64,
    period_us: f64,
    duration_s: f64,
    warmup_s: f64,
    strategies: Vec<&'static str>,
    #[serde(flatten)]
    primary: &'a RunJson,
    runs: &'a [RunJson],
}

fn hops_json(chain: &ChainResult) -> Vec<HopJson> {
    chain
        .hops
        .iter()
        .map(|h| HopJson {
            name: h.name.clone(),
            kind: h.kind.as_str(),
            from: h.from,
            to: h.to,
            in_end_to_end: h.in_end_to_end,
            lost: h.lost,
            stats: h.dist.stats_us(),
        })
        .collect()
}

fn cpu_maps(cpu: &[CpuUse], window_s: f64) -> (PerProcess, PerProcess) {
    let total = cpu.iter().map(|c| (c.name.clone(), c.total_s)).collect();
    let percent = cpu
        .iter()
        .map(|c| (c.name.clone(), 100.0 * c.window_s / window_s.max(1e-9)))
        .collect();
    (total, percent)
}

fn run_json(plan: &Plan, r: &StrategyResult) -> RunJson {
    let window = plan.duration.as_secs_f64();
    let (cpu_time_s, cpu_percent) = cpu_maps(&r.pipeline_cpu, window);
    let (udp_cpu_time_s, udp_cpu_percent) = cpu_maps(&r.udp_cpu, window);
    let spins = r.strategy == crate::Strategy::Spin;
    RunJson {
        strategy: r.strategy.name(),
        spin_us: if spins { plan.spin_us } else { 0 },
        spin_processes: if spins {
            plan.spin_processes.clone()
        } else {
            Vec::new()
        },
        pinned: plan.placement != crate::Placement::Free,
        placement: plan.placement.name(),
        fifo_priority: plan.fifo,
        pacer_lead_us: u64::try_from(plan.pacer_lead.as_micros()).unwrap_or(u64::MAX),
        samples: r.pipeline.samples,
        lost: r.pipeline.lost,
        expected: r.pipeline.expected,
        skipped_ticks: r.pipeline.skipped,
        end_to_end_us: r.pipeline.end_to_end.stats_us(),
        hops: hops_json(&r.pipeline),
        jitter_us: r.pipeline.jitter.stats_us(),
        period_actual_us: r.pipeline.period.stats_us(),
        cpu_time_s,
        cpu_percent,
        learner_update_us: r.learner_update.stats_us(),
        udp_samples: r.udp.samples,
        udp_lost: r.udp.lost,
        udp_expected: r.udp.expected,
        udp_skipped_ticks: r.udp.skipped,
        udp_end_to_end_us: r.udp.end_to_end.stats_us(),
        udp_hops: hops_json(&r.udp),
        udp_jitter_us: r.udp.jitter.stats_us(),
        udp_cpu_time_s,
        udp_cpu_percent,
        ipc_floor_us: r.ipc.hot_one_way.stats_us(),
        ipc_floor_rtt_us: r.ipc.hot_rtt.stats_us(),
        ipc_paced_us: r.ipc.paced_one_way.stats_us(),
        ipc_paced_rtt_us: r.ipc.paced_rtt.stats_us(),
        ipc_samples: r.ipc.sent,
        ipc_lost: r.ipc.lost,
        ipc_pinned: r.ipc.pinned,
    }
}

/// Writes `bench.json`; returns its path.
pub fn write_json(
    plan: &Plan,
    machine: &Machine,
    results: &[StrategyResult],
) -> anyhow::Result<PathBuf> {
    let runs: Vec<RunJson> = results.iter().map(|r| run_json(plan, r)).collect();
    let primary = runs.first().context("no strategy was run")?;
    let doc = BenchJson {
        schema_version: SCHEMA_VERSION,
        tool: "quad-ilc bench",
        machine,
        rate_hz: plan.rate_hz,
        period_us: 1e6 / plan.rate_hz,
        duration_s: plan.duration.as_secs_f64(),
        warmup_s: plan.warmup.as_secs_f64(),
        strategies: results.iter().map(|r| r.strategy.name()).collect(),
        primary,
        runs: &runs,
    };
    let path = plan.out.join("bench.json");
    let text = serde_json::to_string_pretty(&doc)?;
    std::fs::write(&path, text + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

fn row(label: &str, samples: u64, lost: Option<u64>, s: &Stats) {
    let lost = lost.map_or_else(|| "-".to_string(), |l| l.to_string());
    println!(
        "  {label:<34} {samples:>8} {lost:>6} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
        s.min, s.p50, s.p90, s.p99, s.p999, s.max
    );
}

fn chain_rows(title: &str, chain: &ChainResult) {
    row(
        &format!("{title} end to end"),
        chain.end_to_end.count(),
        Some(chain.lost),
        &chain.end_to_end.stats_us(),
    );
    for h in &chain.hops {
        let label = match (h.kind, h.in_end_to_end) {
            (HopKind::Transport, true) => format!("  {}", h.name),
            (HopKind::Compute, true) => format!("    {} (compute)", h.name),
            (HopKind::Transport, false) => format!("  ({})", h.name),
            (HopKind::Compute, false) => format!("    ({} compute)", h.name),
        };
        let lost = (h.kind == HopKind::Transport).then_some(h.lost);
        row(&label, h.dist.count(), lost, &h.dist.stats_us());
    }
}

fn cpu_line(title: &str, cpu: &[CpuUse], window_s: f64) {
    let parts: Vec<String> = cpu
        .iter()
        .map(|c| {
            format!(
                "{} {:.2} s ({:.1} %)",
                c.name,
                c.total_s,
                100.0 * c.window_s / window_s.max(1e-9)
            )
        })
        .collect();
    println!("  {title}: {}", parts.join(", "));
}

/// Prints the results as a table on stdout.
pub fn print_table(plan: &Plan, machine: &Machine, results: &[StrategyResult]) {
    let window = plan.duration.as_secs_f64();
    println!();
    println!(
        "quad-ilc bench — {} Hz ({:.0} µs period), {} s per series — {}, {} cores, kernel {}, load {:.2} at start, {:.2} at end",
        plan.rate_hz,
        1e6 / plan.rate_hz,
        window,
        machine.cpu_model,
        machine.cores,
        machine.kernel,
        machine.loadavg_at_start[0],
        machine.loadavg_at_end[0]
    );
    for r in results {
        println!();
        let spin = if r.strategy == crate::Strategy::Spin {
            format!(
                " (spin {} µs in {}; ping-pong both sides)",
                plan.spin_us,
                plan.spin_processes.join(",")
            )
        } else {
            String::new()
        };
        let pinned = match (plan.placement, r.ipc.pinned) {
            (crate::Placement::Spread, _) => {
                ", placement spread (alternating cores along the chain)".to_owned()
            }
            (crate::Placement::Chain, _) => {
                ", placement chain (critical chain on core 0, learner on the last)".to_owned()
            }
            (crate::Placement::Free, true) => ", ping-pong pinned to cores 0/1".to_owned(),
            (crate::Placement::Free, false) => String::new(),
        } + &if plan.fifo > 0 {
            format!(", SCHED_FIFO {}", plan.fifo)
        } else {
            String::new()
        } + &if plan.pacer_lead.is_zero() {
            String::new()
        } else {
            format!(
                ", ticks spun from {} µs before",
                plan.pacer_lead.as_micros()
            )
        };
        println!("strategy {}{spin}{pinned}", r.strategy.name());
        println!(
            "  {:<34} {:>8} {:>6} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
            "latency (µs)", "samples", "lost", "min", "p50", "p90", "p99", "p99.9", "max"
        );
        chain_rows("iceoryx2 pipeline", &r.pipeline);
        row(
            "  learner update (period end)",
            r.learner_update.count(),
            None,
            &r.learner_update.stats_us(),
        );
        chain_rows("UDP chain", &r.udp);
        let ipc_row = |label: &str, d: &Dist| row(label, d.count(), None, &d.stats_us());
        ipc_row("iceoryx2 ping-pong one way, paced", &r.ipc.paced_one_way);
        ipc_row("  round trip, paced", &r.ipc.paced_rtt);
        ipc_row("iceoryx2 ping-pong one way, b2b", &r.ipc.hot_one_way);
        ipc_row("  round trip, back to back", &r.ipc.hot_rtt);
        ipc_row("control period jitter |Δt − T|", &r.pipeline.jitter);
        ipc_row("UDP chain period jitter", &r.udp.jitter);
        println!("  CPU time (total, and share of one core while measured):");
        cpu_line("pipeline", &r.pipeline_cpu, window);
        cpu_line("UDP relays", &r.udp_cpu, window);
        cpu_line("ping-pong", &r.ipc.cpu, window);
        for (name, c) in [("pipeline", &r.pipeline), ("UDP chain", &r.udp)] {
            if c.skipped > 0 {
                println!(
                    "  {name}: the vehicle ran {} of the {} ticks of the window (late timer)",
                    c.expected,
                    c.expected + c.skipped
                );
            }
        }
        if r.ipc.lost > 0 {
            println!("  ping-pong: {} of {} pongs lost", r.ipc.lost, r.ipc.sent);
        }
    }
    println!();
}

/// A curve of the latency charts: solid and wide (`solid`), else dashed.
fn line(series: Series, solid: bool) -> Series {
    if solid {
        series.width(3)
    } else {
        series.dashed(true)
    }
}

/// Writes `latency.svg/png` (end to end of every chain and the floors) and
/// `hops.svg/png` (every transport hop of the first strategy).
pub fn write_plots(
    plan: &Plan,
    machine: &Machine,
    results: &[StrategyResult],
) -> anyhow::Result<Vec<PathBuf>> {
    let mut latency = LineChart::new(format!(
        "End-to-end latency, {} Hz — {}, {} cores",
        plan.rate_hz, machine.cpu_model, machine.cores
    ))
    .labels("latency (µs)", "fraction of samples ≥ latency")
    .scales(Scale::Log, Scale::Log);
    for (i, r) in results.iter().enumerate() {
        let s = r.strategy.name();
        let curves = [
            (
                "iceoryx2 pipeline, mocap → vehicle",
                &r.pipeline.end_to_end,
                true,
            ),
            ("UDP chain, mocap → vehicle", &r.udp.end_to_end, true),
            ("iceoryx2 one way, paced", &r.ipc.paced_one_way, false),
            ("iceoryx2 one way, back to back", &r.ipc.hot_one_way, false),
        ];
        for (k, (what, dist, solid)) in curves.into_iter().enumerate() {
            let series =
                Series::new(format!("{what} ({s})"), dist.ccdf_us()).color(color(4 * i + k));
            latency = latency.series(line(series, solid));
        }
    }
    let mut written = Vec::new();
    written.extend(latency.write(&plan.out.join("latency"), CHART_SIZE)?);

    if let Some(r) = results.first() {
        let mut hops = LineChart::new(format!(
            "Per-hop transport latency, {} Hz, {} (solid: iceoryx2, dashed: UDP)",
            plan.rate_hz,
            r.strategy.name()
        ))
        .labels("latency (µs)", "fraction of samples ≥ latency")
        .scales(Scale::Log, Scale::Log);
        let transport = |c: &ChainResult| -> Vec<(String, Vec<(f64, f64)>)> {
            c.hops
                .iter()
                .filter(|h| h.kind == HopKind::Transport)
                .map(|h| (h.name.clone(), h.dist.ccdf_us()))
                .collect()
        };
        for (k, ((name, ipc), (_, udp))) in transport(&r.pipeline)
            .into_iter()
            .zip(transport(&r.udp))
            .enumerate()
        {
            let color = color(k);
            hops = hops
                .series(line(
                    Series::new(format!("{name} iceoryx2"), ipc).color(color),
                    true,
                ))
                .series(line(
                    Series::new(format!("{name} UDP"), udp).color(color),
                    false,
                ));
        }
        written.extend(hops.write(&plan.out.join("hops"), CHART_SIZE)?);
    }
    Ok(written)
}
