//! Section VI in one process: runs launch configs (optionally with overrides)
//! and prints one line per run with the outcome the paper reports.
//!
//! ```text
//! cargo run --release -p quad-ilc-core --example section_vi -- \
//!     launch/section-vi/fixed.toml launch/section-vi/direct.toml --set 'safety.guard = true'
//! ```
//!
//! `--set KEY=VALUE` (TOML value, dotted key) overrides every config; `--label`
//! names the column; `--cell` prints one tab-separated line per run with the
//! outcome by issue 14's criteria (converges: every norm of the last iteration
//! < 2 cm and its peak < 5 cm, < 10 cm after a ramp; fails: the largest norm
//! never fell below 10 cm or ended above it); `--verbose` prints every
//! iteration and the thrust the nominal maneuver needs at each λ. Used by
//! `scripts/section-vi.sh`.

use quad_ilc_core::config::Config;
use quad_ilc_core::experiment::{run_in_process, Monitor, TickRecord};
use quad_ilc_core::learning::IterationRecord;
use quad_ilc_core::maneuver::Maneuver;
use quad_ilc_core::msg::Event;
use std::process::ExitCode;

/// The largest thrust command of each period, m/s².
#[derive(Default)]
struct ThrustLog {
    period: u64,
    max: Vec<f64>,
}

impl Monitor for ThrustLog {
    fn on_tick(&mut self, t: &TickRecord<'_>) {
        if self.max.is_empty() || t.setpoint.period_index != self.period {
            self.period = t.setpoint.period_index;
            self.max.push(0.0);
        }
        let m = self.max.last_mut().expect("pushed");
        *m = m.max(t.command.thrust_mps2);
    }
}

/// The largest thrust and body rate the nominal maneuver needs on this vehicle
/// (actual thrust, drag included, no feedback), per λ of the schedule.
fn print_needs(cfg: &Config) {
    let Ok(m) = Maneuver::design(&cfg.maneuver) else {
        return;
    };
    for level in cfg.experiment.schedule().levels {
        let lambda = level.lambda;
        let period = m.period() / lambda;
        let (mut thrust, mut rate) = (0.0f64, 0.0f64);
        for i in 0..4000 {
            let s = m.sample_scaled(period * i as f64 / 4000.0, lambda);
            thrust = thrust.max(cfg.plant.thrust_needed(s.acceleration, s.velocity).0);
            rate = rate.max(m.inputs(&s).1);
        }
        println!(
            "  λ {lambda:.2}: nominal maneuver needs thrust {thrust:.2} m/s² (vehicle {:.2}, law {:.2} commanded = {:.2} actual), rate {:.0} °/s (vehicle {:.0})",
            cfg.plant.thrust_max_mps2,
            cfg.controller.thrust_max_mps2,
            cfg.controller.thrust_max_mps2 * cfg.plant.thrust_gain,
            rate.to_degrees(),
            cfg.plant.rate_max_dps
        );
    }
}

fn max_norm(r: &IterationRecord) -> f64 {
    r.coefficient_norms_m.iter().cloned().fold(0.0, f64::max)
}

/// Sets `dotted` (e.g. `plant.profile`) to `value` in `table`.
fn set(table: &mut toml::Table, dotted: &str, value: toml::Value) {
    let mut parts: Vec<&str> = dotted.split('.').collect();
    let last = parts.pop().expect("non-empty key");
    let mut t = table;
    for p in parts {
        t = t
            .entry(p)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .expect("a table");
    }
    t.insert(last.to_string(), value);
}

fn main() -> ExitCode {
    let mut files = Vec::new();
    let mut sets = Vec::new();
    let mut label = String::new();
    let mut verbose = false;
    let mut cell = false;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--set" => sets.push(args.next().unwrap_or_default()),
            "--label" => label = args.next().unwrap_or_default(),
            "--verbose" => verbose = true,
            "--cell" => cell = true,
            _ => files.push(a),
        }
    }
    for file in &files {
        let text = match std::fs::read_to_string(file) {
            Ok(t) => t,
            Err(e) => {
                eprintln!("{file}: {e}");
                return ExitCode::FAILURE;
            }
        };
        let mut table: toml::Table = match text.parse() {
            Ok(t) => t,
            Err(e) => {
                eprintln!("{file}: {e}");
                return ExitCode::FAILURE;
            }
        };
        for s in &sets {
            let Some((k, v)) = s.split_once('=') else {
                eprintln!("--set {s}: expected KEY=VALUE");
                return ExitCode::FAILURE;
            };
            let value: toml::Table = match format!("v = {}", v.trim()).parse() {
                Ok(t) => t,
                Err(e) => {
                    eprintln!("--set {s}: {e}");
                    return ExitCode::FAILURE;
                }
            };
            set(&mut table, k.trim(), value["v"].clone());
        }
        // A `kind = "file"` maneuver's samples, relative to the config file.
        let base = std::path::Path::new(file.as_str())
            .parent()
            .map(std::path::Path::to_path_buf)
            .unwrap_or_default();
        let read = |name: &str| -> Result<(String, String), String> {
            let p = base.join(name);
            let text = std::fs::read_to_string(&p).map_err(|e| format!("{}: {e}", p.display()))?;
            Ok((p.display().to_string(), text))
        };
        let cfg = match Config::from_toml_with(&table.to_string(), file, &read) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("{e}");
                return ExitCode::FAILURE;
            }
        };
        if verbose {
            print_needs(&cfg);
        }
        let mut thrust = ThrustLog::default();
        let out = match run_in_process(&cfg, None, &mut thrust) {
            Ok(o) => o,
            Err(e) => {
                eprintln!("{file}: {e}");
                return ExitCode::FAILURE;
            }
        };
        if verbose {
            for r in &out.records {
                println!(
                    "  {:>3} λ {:.2} γ {:.3} max‖E‖ {:>8.2} cm (k = {}) peak {:>8.1} cm sat {:?} share {:.2}{}{}",
                    r.index,
                    r.lambda,
                    r.step_size,
                    100.0 * max_norm(r),
                    (0..r.coefficient_norms_m.len())
                        .max_by(|&a, &b| r.coefficient_norms_m[a].total_cmp(&r.coefficient_norms_m[b]))
                        .unwrap_or(0),
                    100.0 * r.peak_error_m,
                    r.saturated_samples,
                    r.saturated_error_share,
                    if r.rolled_back { " rolled back" } else { "" },
                    if r.clipped { " clipped" } else { "" },
                );
            }
        }
        let Some(last) = out.records.last() else {
            eprintln!("{file}: no iteration measured");
            return ExitCode::FAILURE;
        };
        let count = |event: Event| out.statuses.iter().filter(|s| s.has(event)).count();
        let lowest = out
            .records
            .iter()
            .map(max_norm)
            .fold(f64::INFINITY, f64::min);
        let sat_dominated = count(Event::Saturated);
        let z_held = out.statuses.iter().filter(|s| s.z_update_held != 0).count();
        if cell {
            // One table cell: the outcome by issue 14's criteria, then the numbers.
            let ramp = out.records.iter().any(|r| r.lambda != last.lambda);
            let converged = last.coefficient_norms_m.iter().all(|&n| n < 0.02)
                && last.peak_error_m < if ramp { 0.10 } else { 0.05 };
            let failed = lowest >= 0.10 || max_norm(last) >= 0.10;
            let verdict = if converged {
                "converges"
            } else if failed {
                "fails"
            } else {
                "neither"
            };
            let guard = match (count(Event::RolledBack), count(Event::Clipped)) {
                (0, 0) => String::new(),
                (r, c) => format!(", {r} rollbacks, {c} clipped"),
            };
            println!(
                "{}\t{label}\t{verdict}: last max‖E‖ {:.1} cm, peak {:.1} cm (lowest max‖E‖ {:.1} cm{guard})",
                file.rsplit('/').next().unwrap_or(file),
                100.0 * max_norm(last),
                100.0 * last.peak_error_m,
                100.0 * lowest,
            );
            continue;
        }
        println!(
            "{:<24} {:<28} it {:>3} | max‖E‖ first {:>7.1} cm, lowest {:>7.1} cm, last {:>7.2} cm | peak last {:>7.1} cm | rollbacks {:>2} clipped {:>2} sat-dominated {:>2} z-held {:>2}{}",
            file.rsplit('/').next().unwrap_or(file),
            label,
            last.index,
            100.0 * max_norm(&out.records[0]),
            100.0 * lowest,
            100.0 * max_norm(last),
            100.0 * last.peak_error_m,
            count(Event::RolledBack),
            count(Event::Clipped),
            sat_dominated,
            z_held,
            if out.finished { "" } else { " (time limit)" },
        );
        if verbose {
            let n = thrust.max.len();
            println!(
                "  largest thrust command in the last periods: {:?} m/s²",
                &thrust.max[n.saturating_sub(3)..]
            );
        }
    }
    ExitCode::SUCCESS
}
