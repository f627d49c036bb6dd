//! Progress of a run on stderr: a progress bar (indicatif) with iteration, λ,
//! the largest error-coefficient norm and the peak error when stderr is a
//! terminal; one plain line per measured iteration otherwise (logs, CI).

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use quad_ilc_core::config::Config;
use quad_ilc_core::experiment::Monitor;
use quad_ilc_core::msg::{Event, LearnerStatus};
use quad_ilc_recorder::max_norm;
use std::io::IsTerminal;

/// `eprintln!` that never panics: a line to stderr, a failed write ignored.
/// Progress output never decides a run: with stderr closed (`… 2>&1 | head
/// -1`), the run goes on and writes its results.
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}

/// The progress display of one run.
#[derive(Debug)]
pub struct Progress {
    bar: Option<ProgressBar>,
}

/// Iterations a run of `cfg` measures: every update plus the final measurement.
pub fn total_iterations(cfg: &Config) -> u64 {
    cfg.experiment
        .schedule()
        .levels
        .iter()
        .map(|l| u64::from(l.updates))
        .sum::<u64>()
        + 1
}

impl Progress {
    /// A bar of `total` iterations when stderr is a terminal, plain lines otherwise.
    pub fn new(total: u64) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
            bar.set_style(
                ProgressStyle::with_template(
                    "{spinner} iteration {pos}/{len} [{bar:16}] {wide_msg} {elapsed}",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            bar.set_message("waiting for the first measurement");
            bar.enable_steady_tick(std::time::Duration::from_millis(120));
            bar
        });
        Self { bar }
    }

    /// Prints a line above the bar (or plainly).
    pub fn println(&self, line: &str) {
        match &self.bar {
            Some(bar) => bar.println(line),
            None => crate::say!("{line}"),
        }
    }

    /// Takes one learner verdict.
    pub fn status(&self, s: &LearnerStatus) {
        if s.has(Event::Measured) {
            let n = (s.harmonics as usize).min(quad_ilc_core::msg::MAX_HARMONICS);
            let max = max_norm(&s.coefficient_norms[..=n]);
            let guard = guard_note(s);
            match &self.bar {
                Some(bar) => {
                    bar.set_position(s.iteration + 1);
                    bar.set_message(format!(
                        "λ {:.2}  max|E| {:.2} cm  peak {:.2} cm{guard}",
                        s.lambda,
                        100.0 * max,
                        100.0 * s.peak_error_m
                    ));
                }
                None => crate::say!(
                    "iteration {:3}  λ {:.2}  max|E| {:8.4} m  peak {:8.4} m{guard}",
                    s.iteration,
                    s.lambda,
                    max,
                    s.peak_error_m
                ),
            }
        }
        if s.has(Event::Discarded) {
            self.println(&format!(
                "period {}: measurement discarded ({} samples missing)",
                s.period_index, s.samples_missing
            ));
        }
    }

    /// Removes the bar.
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

/// The guard's and the bounds' tallies so far and this iteration's saturation,
/// `""` while there is nothing to tell: e.g. `  rolled back 1  clipped 2  saturated`.
fn guard_note(s: &LearnerStatus) -> String {
    let mut note = String::new();
    if s.rolled_back_total > 0 {
        note += &format!("  rolled back {}", s.rolled_back_total);
    }
    if s.clipped_total > 0 {
        note += &format!("  clipped {}", s.clipped_total);
    }
    if s.has(Event::Saturated) {
        note += "  saturated";
    }
    if s.z_update_held != 0 {
        note += "  z held";
    }
    note
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.finish();
    }
}

impl Monitor for Progress {
    fn on_status(&mut self, s: &LearnerStatus) {
        self.status(s);
    }
}
