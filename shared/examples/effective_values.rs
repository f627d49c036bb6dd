//! The identified loop against a direct measurement of it (issue 15): runs a
//! config with `learning.model = "identified"` in one process, takes the
//! identifier's last fit of (τ, ζ, d) per axis, and measures the same loop by
//! a sinusoidal sweep at hover (`quad_ilc_core::sweep`) at the frequencies the
//! flight excited (kλΩ0 for the schedule's λ and k = 1..N). Prints both fits
//! with their ±2σ intervals and whether they agree within them.
//!
//! ```text
//! cargo run --release -p quad-ilc-core --example effective_values -- launch/identified/ramp.toml
//! ```
//!
//! `--no-trust-region` flies the config with
//! `learning.identification.trust_region = false` (every step flown as (19)
//! computes it: larger excursions, so a better excited fit). `--until-lambda
//! L` takes the last fit measured at λ ≤ L (and sweeps those levels'
//! frequencies): the loop before the thrust starts to saturate, as linear as
//! the sweep's hover.

use quad_ilc_core::config::Config;
use quad_ilc_core::experiment::{run_in_process, NoMonitor};
use quad_ilc_core::identification::FittedAxis;
use quad_ilc_core::maneuver::Maneuver;
use quad_ilc_core::sweep::{fit_sweep, frequency_response, SweepConfig};
use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let unchecked = args.iter().any(|a| a == "--no-trust-region");
    let until = match args.iter().position(|a| a == "--until-lambda") {
        Some(i) => match args.get(i + 1).and_then(|v| v.parse::<f64>().ok()) {
            Some(l) => l,
            None => {
                eprintln!("error: --until-lambda needs a number");
                return ExitCode::from(2);
            }
        },
        None => f64::INFINITY,
    };
    let path = args
        .iter()
        .enumerate()
        .find(|(i, a)| !a.starts_with("--") && (*i == 0 || args[i - 1] != "--until-lambda"))
        .map(|(_, a)| a.clone())
        .unwrap_or_else(|| "launch/identified/ramp.toml".into());
    match run(&path, unchecked, until) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(path: &str, unchecked: bool, until: f64) -> Result<(), Box<dyn std::error::Error>> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{path}: {e}"))?;
    let mut cfg = Config::from_toml(&text, path)?;
    if unchecked {
        cfg.learning.identification.trust_region = false;
    }
    let maneuver = Maneuver::design(&cfg.maneuver)?;
    let out = run_in_process(&cfg, None, &mut NoMonitor)?;
    let last = out
        .statuses
        .iter()
        .rev()
        .find(|s| s.model == 1 && s.lambda <= until)
        .ok_or("the run has no identified fit (learning.model = \"identified\"?)")?;
    let omega0 = 2.0 * std::f64::consts::PI / maneuver.period();
    let mut omegas: Vec<f64> = Vec::new();
    for level in cfg.experiment.schedule().levels {
        if level.lambda > until {
            continue;
        }
        for k in 1..=cfg.learning.harmonics {
            omegas.push(k as f64 * level.lambda * omega0);
        }
    }
    omegas.sort_by(f64::total_cmp);
    omegas.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    println!(
        "{path}: {} iterations, last fit at λ {:.2}; sweep at {} frequencies {:.2}–{:.2} rad/s",
        out.records.len(),
        last.lambda,
        omegas.len(),
        omegas[0],
        omegas[omegas.len() - 1]
    );
    println!(
        "axis | identified τ / ζ / d (±2σ) | sweep τ / ζ / d (±2σ) | agree within the intervals"
    );
    for axis in 0..3 {
        let identified = FittedAxis {
            tau_s: last.model_tau_s[axis],
            zeta: last.model_zeta[axis],
            delay_s: last.model_delay_s[axis],
            ci: last.model_ci[axis],
            points: last.model_points[axis],
        };
        let points = frequency_response(&cfg, axis, &omegas, &SweepConfig::default())?;
        let sweep = fit_sweep(&points, &cfg, axis).ok_or("the sweep fit failed")?;
        let agree = |a: f64, b: f64, ca: f64, cb: f64| (a - b).abs() <= (ca * ca + cb * cb).sqrt();
        let verdict = [
            agree(identified.tau_s, sweep.tau_s, identified.ci[0], sweep.ci[0]),
            agree(identified.zeta, sweep.zeta, identified.ci[1], sweep.ci[1]),
            agree(
                identified.delay_s,
                sweep.delay_s,
                identified.ci[2],
                sweep.ci[2],
            ),
        ]
        .map(|ok| if ok { "yes" } else { "no" });
        println!(
            "{} | {} | {} | τ {}, ζ {}, d {}",
            ["x", "y", "z"][axis],
            show(&identified),
            show(&sweep),
            verdict[0],
            verdict[1],
            verdict[2]
        );
    }
    Ok(())
}

fn show(f: &FittedAxis) -> String {
    format!(
        "{:.3} ± {:.3} s / {:.2} ± {:.2} / {:.1} ± {:.1} ms",
        f.tau_s,
        f.ci[0],
        f.zeta,
        f.ci[1],
        f.delay_s * 1e3,
        f.ci[2] * 1e3
    )
}
