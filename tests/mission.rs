//! The flight mission through all processes (issue: fly a whole mission):
//! ground → take-off → hover → entry → learning → exit → hover → land, in
//! lockstep, read back from the run's CSV files and summary.

use quad_ilc_test_support as support;
use std::path::Path;
use std::time::Duration;
use support::{assert_clean, launch_cmd, Guard};

fn read_summary(out: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap()
}

/// The names of the summary's phases, in order, space-separated.
fn phase_names(summary: &serde_json::Value) -> String {
    let names: Vec<&str> = summary["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    names.join(" ")
}

/// Columns of a CSV file by name.
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let names: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows = lines
        .map(|l| {
            l.split(',')
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    (names, rows)
}

fn column(names: &[String], rows: &[Vec<f64>], name: &str) -> Vec<f64> {
    let i = names
        .iter()
        .position(|n| n == name)
        .unwrap_or_else(|| panic!("no column {name} in {names:?}"));
    rows.iter().map(|r| r[i]).collect()
}

#[test]
fn lockstep_mission_flies_from_the_ground_back_to_the_ground_without_a_step() {
    let _machine = support::lockstep();
    // A short ramp: a change of λ and corrections switching at every update.
    let (prefix, dir, cfg) = support::unique_with_config(
        "mission",
        "[experiment]\nschedule = \"ramp\"\nlambda_start = 0.9\nlambda_end = 1.0\nlambda_step = 0.1\niterations_per_step = 2\n",
    );
    let out = dir.join("out");
    let mut g = Guard::spawn(launch_cmd(&cfg, &out, &prefix).arg("--csv"));
    let (status, _, stderr) = g.wait_bounded(Duration::from_secs(300));
    assert!(status.success(), "launch failed:\n{stderr}");

    let summary = read_summary(&out);
    assert_eq!(summary["outcome"], "completed", "{}", summary["phases"]);
    assert_eq!(
        phase_names(&summary),
        "preflight takeoff hover entry learning exit hover land landed"
    );
    // Iteration 0 and two updates at each of the two speeds.
    assert_eq!(summary["iterations"].as_array().unwrap().len(), 5);

    // The vehicle starts on the floor and ends landed.
    let (names, rows) = read_csv(&out.join("csv/vehicle_state.csv"));
    let z = column(&names, &rows, "position.z [m]");
    let speed: Vec<f64> = (0..rows.len())
        .map(|i| {
            ["x", "y", "z"]
                .iter()
                .map(|a| column(&names, &rows[i..=i], &format!("velocity.{a} [m/s]"))[0].powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    assert_eq!(z[0], 0.0);
    let last = rows.len() - 1;
    assert!(
        z[last] < 0.05 && speed[last] < 0.1,
        "ends at z {} m, {} m/s",
        z[last],
        speed[last]
    );
    assert!(z.iter().cloned().fold(0.0, f64::max) > 1.0, "it flew");

    // No step in the set point anywhere: the second difference over a tick
    // stays far below what a switch in one tick makes.
    let (names, rows) = read_csv(&out.join("csv/setpoint.csv"));
    let p: Vec<[f64; 3]> = (0..rows.len())
        .map(|i| {
            let c =
                |a: &str| column(&names, &rows[i..=i], &format!("setpoint_position.{a} [m]"))[0];
            [c("x"), c("y"), c("z")]
        })
        .collect();
    let phase = column(&names, &rows, "phase");
    let dt = 1.0 / 200.0;
    let mut worst = (0.0f64, 0usize);
    for i in 1..p.len() - 1 {
        if !(0..3).all(|a| p[i - 1][a].is_finite()) {
            continue; // before the first estimate: no set point yet
        }
        let d2 = (0..3)
            .map(|a| (p[i + 1][a] - 2.0 * p[i][a] + p[i - 1][a]).powi(2))
            .sum::<f64>()
            .sqrt()
            / (dt * dt);
        if d2 > worst.0 {
            worst = (d2, i);
        }
    }
    println!(
        "largest set-point second difference {:.1} m/s² at tick {} (phase {})",
        worst.0, worst.1, phase[worst.1]
    );
    assert!(
        worst.0 < 400.0,
        "a step of {} m/s² at tick {}",
        worst.0,
        worst.1
    );

    // Entry (3) and exit (5) stay within the vehicle's bounds (3)–(4).
    let (names, rows) = read_csv(&out.join("csv/command.csv"));
    let thrust = column(&names, &rows, "thrust [m/s^2]");
    let wx = column(&names, &rows, "body_rates.x [rad/s]");
    let wy = column(&names, &rows, "body_rates.y [rad/s]");
    for i in 0..thrust.len().min(phase.len()) {
        if phase[i] == 3.0 || phase[i] == 5.0 {
            assert!(thrust[i] < 20.0, "thrust {} at tick {i}", thrust[i]);
            assert!(
                wx[i].hypot(wy[i]) < 600f64.to_radians(),
                "rates at tick {i}"
            );
        }
    }
    assert_clean(&prefix);
}

/// An operator request that the mission must acknowledge.
fn ctl(request: &str, prefix: &str) {
    let out = support::ctl(request, prefix, 30);
    assert!(
        out.status.success(),
        "ctl {request}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn real_time_mission_starts_on_command_and_an_abort_ends_in_a_landing() {
    let _machine = support::real_time();
    let (prefix, dir, cfg) = support::unique_with_config(
        "abort",
        "[experiment]\nlambda = 0.7\niterations = 10\n[launch]\nclock = \"real-time\"\n[mission]\nrequire_operator_start = true\n",
    );
    let out = dir.join("out");
    let mut g = Guard::spawn(&mut launch_cmd(&cfg, &out, &prefix));
    let stderr = g.stderr_lines();
    // Without the start the vehicle stays on the ground.
    let early = stderr.wait_for("operator keys", Duration::from_secs(60));
    assert!(
        early.iter().all(|l| !l.contains("phase takeoff")),
        "{early:?}"
    );
    let quiet: Vec<String> = std::iter::from_fn(|| stderr.next_within(Duration::from_secs(2)))
        .take(20)
        .collect();
    assert!(
        quiet.iter().all(|l| !l.contains("phase takeoff")),
        "took off without a start: {quiet:?}"
    );
    ctl("start", &prefix);
    stderr.wait_for("phase takeoff", Duration::from_secs(30));
    stderr.wait_for("phase learning", Duration::from_secs(60));
    ctl("abort", &prefix);
    let tail = stderr.wait_for("phase landed", Duration::from_secs(60));
    let (status, _, rest) = g.wait_bounded(Duration::from_secs(120));
    assert!(status.success(), "launch failed:\n{tail:?}\n{rest}");
    let summary = read_summary(&out);
    assert_eq!(summary["outcome"], "aborted: operator abort");
    let phases = phase_names(&summary);
    assert!(phases.ends_with("learning abort land landed"), "{phases}");
    assert_clean(&prefix);
}
