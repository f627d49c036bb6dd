//! The `quad-ilc maneuver` command line contract.

use quad_ilc_core::maneuver::{FigureEightParams, Maneuver};
use std::process::{Command, Output};

fn quad_ilc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_quad-ilc"))
        .arg("maneuver")
        .args(args)
        .output()
        .expect("run quad-ilc")
}

fn within(value: f64, target: f64, rel: f64) -> bool {
    (value - target).abs() <= rel * target
}

#[test]
fn maneuver_json_has_the_paper_numbers() {
    let out = quad_ilc(&["--json"]);
    assert!(out.status.success(), "{out:?}");
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(stdout.trim_end().lines().count(), 1, "{stdout}");
    let json: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON object");
    let obj = json.as_object().expect("an object");
    // Every key of the library's summary (whose key list its own unit test
    // pins), then the kind, identity and feasibility report.
    let design = Maneuver::figure_eight(&FigureEightParams::default()).expect("default design");
    let library = serde_json::to_value(design.summary()).expect("summary serialises");
    for k in library.as_object().expect("an object").keys() {
        assert!(obj.contains_key(k), "{k} missing from {json}");
    }
    assert_eq!(obj["kind"], "figure-eight");
    assert_eq!(obj["identity"], design.identity());
    assert_eq!(obj["feasibility"]["feasible"], true);
    let get = |k: &str| obj[k].as_f64().unwrap_or_else(|| panic!("{k} is a number"));
    // The paper rounds to T = 3.3 s, 4 m/s mean and 6 m/s top speed.
    assert!(within(get("period_s"), 3.3, 0.02), "{json}");
    assert!(within(get("mean_speed_mps"), 4.0, 0.02), "{json}");
    assert!(within(get("max_speed_mps"), 6.0, 0.02), "{json}");
    assert!(within(get("circle_time_s"), 0.710, 0.01), "{json}");
    assert!(within(get("spline_time_s"), 0.933, 0.01), "{json}");
    assert!(get("max_thrust_mps2") <= 17.65 * (1.0 + 1e-6), "{json}");
    assert!(get("max_rate_dps") <= 500.0 * (1.0 + 1e-6), "{json}");
}

#[test]
fn maneuver_options_change_the_design() {
    let out = quad_ilc(&[
        "--length",
        "3",
        "--radius",
        "0.5",
        "--thrust-max",
        "15",
        "--json",
    ]);
    assert!(out.status.success(), "{out:?}");
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // A shorter course (the paper's path is 13.3 m long).
    let length = json["path_length_m"].as_f64().unwrap();
    assert!(length > 8.0 && length < 12.0, "{json}");
    assert!(json["max_thrust_mps2"].as_f64().unwrap() <= 15.0 * (1.0 + 1e-6));
}

#[test]
fn maneuver_text_summary() {
    let out = quad_ilc(&[]);
    assert!(out.status.success(), "{out:?}");
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert!(stdout.lines().count() > 3, "{stdout}");
    assert!(stdout.contains("period"), "{stdout}");
    assert!(
        stdout.contains("3.28") || stdout.contains("3.29"),
        "{stdout}"
    );
}

fn assert_rejected(args: &[&str], parameter: &str) {
    let out = quad_ilc(args);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {out:?}");
    assert!(out.stdout.is_empty(), "{args:?}: {out:?}");
    let stderr = String::from_utf8(out.stderr).unwrap();
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "{args:?}: {stderr}");
    assert!(lines[0].starts_with("error: "), "{stderr}");
    assert!(lines[0].contains(parameter), "{args:?}: {stderr}");
}

#[test]
fn maneuver_rejects_bad_parameters() {
    assert_rejected(&["--length", "-1"], "length_m");
    assert_rejected(&["--thrust-max", "9"], "thrust_max_mps2");
    assert_rejected(&["--radius", "0", "--json"], "radius_m");
    assert_rejected(&["--rate-max", "NaN"], "rate_max_dps");
    assert_rejected(&["--thrust-min", "12"], "thrust_min_mps2");
    assert_rejected(&["--rate-max", "211"], "rate_max_dps");
}

#[test]
fn maneuver_json_for_every_kind() {
    let out = quad_ilc(&["--kind", "circle", "--radius", "1.0", "--json"]);
    assert!(out.status.success(), "{out:?}");
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["kind"], "circle");
    // A level circle at constant speed v: thrust sqrt((v²/r)² + g²) = a_max.
    let v = json["max_speed_mps"].as_f64().unwrap();
    let thrust = ((v * v / 1.0f64).powi(2) + 9.81f64.powi(2)).sqrt();
    assert!((thrust - 17.65).abs() < 1e-3, "{json}");
    assert!(json["circle_time_s"].is_null());
    let t = json["period_s"].as_f64().unwrap();
    assert!((t - 2.0 * std::f64::consts::PI / v).abs() < 1e-6, "{json}");
    for args in [
        &[
            "--kind",
            "lissajous",
            "--amplitude",
            "1.5,0.75,0.3",
            "--frequency",
            "1,2,1",
            "--json",
        ][..],
        &[
            "--kind",
            "waypoints",
            "--points",
            "0,0,1.5;2,1,1.5;0,2,1.5;-2,1,1.5",
            "--json",
        ][..],
        &[
            "--kind", "circle", "--plane", "xz", "--center", "0,0,2", "--json",
        ][..],
    ] {
        let out = quad_ilc(args);
        assert!(out.status.success(), "{args:?}: {out:?}");
        let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert!(json["period_s"].as_f64().unwrap() > 0.5, "{json}");
    }
    // The same keys from a config file.
    let cfg = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../launch/maneuvers/file.toml"
    );
    let out = quad_ilc(&["--config", cfg, "--json"]);
    assert!(out.status.success(), "{out:?}");
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["kind"], "file");
}

#[test]
fn maneuver_rejects_bad_kinds_and_keys() {
    assert_rejected(
        &["--kind", "waypoints", "--points", "0,0,1;1,0,1"],
        "points_m",
    );
    assert_rejected(
        &["--kind", "waypoints", "--points", "0,0,1;1,0,1;1,0,1;0,1,1"],
        "points_m[2] repeats points_m[1]",
    );
    assert_rejected(&["--kind", "circle", "--length", "3"], "length_m");
    assert_rejected(&["--kind", "spiral"], "kind");
    assert_rejected(&["--kind", "circle", "--period", "1.0"], "period_s");
    assert_rejected(&["--kind", "file"], "path");
    assert_rejected(
        &["--kind", "file", "--file", "/nonexistent.csv"],
        "/nonexistent.csv",
    );
    assert_rejected(
        &["--kind", "lissajous", "--frequency", "2,4,2"],
        "frequency",
    );
    assert_rejected(
        &["--kind", "circle", "--thrust-min", "10"],
        "thrust_min_mps2",
    );
}
