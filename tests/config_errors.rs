//! Bad configuration: every malformed, unknown or out-of-range key gives a
//! one-line error naming the key (and the accepted range), exit code 2, no panic.

use quad_ilc_test_support as support;
use std::process::Command;

/// (config text, what the one error line must contain)
const BAD: &[(&str, &[&str])] = &[
    ("[plant\nseed = 1\n", &["bad.toml"]),
    ("[wobble]\nx = 1\n", &["wobble"]),
    ("[plant]\nwobble = 1\n", &["wobble", "bad.toml:"]),
    ("[experiment]\niterations = \"many\"\n", &["iterations"]),
    ("[experiment]\nschedule = \"zigzag\"\n", &["zigzag"]),
    (
        "[experiment]\nlambda = -1.0\n",
        &["experiment.lambda", "accepted"],
    ),
    ("[experiment]\nlambda = nan\n", &["experiment.lambda"]),
    (
        "[experiment]\nschedule = \"ramp\"\nlambda_start = 0.9\nlambda_end = 0.8\n",
        &["experiment.lambda_end"],
    ),
    (
        "[learning]\nharmonics = 0\n",
        &["learning.harmonics", "1..=32"],
    ),
    ("[learning]\nharmonics = 33\n", &["learning.harmonics"]),
    ("[learning]\nstep_size = 2.5\n", &["learning.step_size"]),
    ("[learning]\nstep_size = \"fast\"\n", &["fast"]),
    ("[plant]\nmodel = \"toy\"\n", &["toy"]),
    ("[plant]\nrate_hz = 1500\n", &["plant.rate_hz"]),
    ("[plant]\nthrust_gain = 0\n", &["plant.thrust_gain"]),
    ("[mocap]\nrate_hz = 300\n", &["mocap.rate_hz"]),
    ("[mocap]\nlatency_s = -0.1\n", &["mocap.latency_s"]),
    (
        "[observer]\nbandwidth_rad_s = 0\n",
        &["observer.bandwidth_rad_s"],
    ),
    ("[controller]\ntau_xy_s = 0\n", &["controller.tau_xy_s"]),
    (
        "[controller]\nthrust_max_mps2 = 5\n",
        &["controller.thrust_max_mps2"],
    ),
    (
        "[safety]\nguard_step_reduction = 1.5\n",
        &["safety.guard_step_reduction"],
    ),
    ("[maneuver]\nlength_m = -1.0\n", &["length_m"]),
    ("[maneuver]\nthrust_max_mps2 = 9.0\n", &["thrust_max_mps2"]),
    ("[launch]\nclock = \"sundial\"\n", &["sundial"]),
    // Issue 19: a maneuver outside the flight volume is refused, not flown at the wall.
    (
        "[maneuver]\nheight_m = -10.0\n",
        &["maneuver", "flight volume", "z = -10.000"],
    ),
    (
        "[maneuver]\nheight_m = 1e300\n",
        &["maneuver", "flight volume"],
    ),
    (
        "[maneuver]\nlength_m = 9.0\n",
        &["maneuver", "flight volume", "safety.volume_max_m[0]"],
    ),
    // Issue 17: the other kinds of maneuver.
    (
        "[maneuver]\nkind = \"waypoints\"\npoints_m = [[0.0, 0.0, 1.5], [1.0, 0.0, 1.5]]\n",
        &["maneuver", "points_m", "at least 3 points (got 2)"],
    ),
    (
        "[maneuver]\nkind = \"waypoints\"\npoints_m = [[0.0, 0.0, 1.5], [1.0, 0.0, 1.5], [1.0, 0.0, 1.5], [0.0, 1.0, 1.5]]\n",
        &["maneuver", "points_m[2] repeats points_m[1]"],
    ),
    (
        "[maneuver]\nkind = \"circle\"\nlength_m = 3.0\n",
        &["length_m", "kind = \"circle\""],
    ),
    ("[maneuver]\nkind = \"spiral\"\n", &["kind must be one of"]),
    (
        "[maneuver]\nkind = \"lissajous\"\nfrequency = [2, 4, 2]\n",
        &["maneuver", "frequency", "common factor 2"],
    ),
    // No period is slow enough: hovering needs a_min < g.
    (
        "[maneuver]\nkind = \"circle\"\nthrust_min_mps2 = 10.0\n",
        &["maneuver", "thrust_min_mps2", "below g"],
    ),
    (
        "[maneuver]\nkind = \"circle\"\nperiod_s = 1.0\n",
        &["maneuver", "period_s = 1 s breaks thrust_max_mps2"],
    ),
    (
        "[maneuver]\nkind = \"file\"\n",
        &["maneuver.path", "required"],
    ),
    (
        "[maneuver]\nkind = \"file\"\npath = \"open.csv\"\n",
        &["maneuver.path", "open.csv", "not periodic"],
    ),
    (
        "[maneuver]\nkind = \"file\"\npath = \"missing.csv\"\n",
        &["maneuver.path", "missing.csv"],
    ),
    (
        "[maneuver]\nkind = \"file\"\npath = \"sparse.csv\"\nharmonics = 12\n",
        &["maneuver", "sparse.csv", "too sparse"],
    ),
];

fn run(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(support::bin("quad-ilc"))
        .args(args)
        .output()
        .expect("quad-ilc runs");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn every_bad_config_is_one_line_naming_the_key_and_exit_2() {
    let (_, dir) = support::unique("cfg");
    // Sample files of `kind = "file"`, beside the config: one that does not
    // close its loop, one with too few samples for its harmonics.
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("open.csv"),
        "t,x,y,z\n0,1,0,1.5\n1,0,1,1.5\n2,-1,0,1.5\n3,0,-1,1.5\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("sparse.csv"),
        "0,1,0,1.5\n1,0,1,1.5\n2,-1,0,1.5\n3,0,-1,1.5\n4,1,0,1.5\n",
    )
    .unwrap();
    let mut failures = Vec::new();
    for (text, needles) in BAD {
        let path = support::write_config(&dir, "bad.toml", text);
        let out = dir.join("out");
        for sub in ["simulate", "launch"] {
            let (code, stderr) = run(&[
                sub,
                "--config",
                path.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ]);
            let lines: Vec<&str> = stderr.lines().collect();
            let ok = code == Some(2)
                && lines.len() == 1
                && !stderr.contains("panicked")
                && needles.iter().all(|n| lines[0].contains(n));
            if !ok {
                failures.push(format!(
                    "{sub} with {text:?}: exit {code:?}, stderr {stderr:?}"
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn a_missing_config_file_is_one_line_and_exit_2() {
    let (code, stderr) = run(&[
        "simulate",
        "--config",
        "/nonexistent/x.toml",
        "--out",
        "/tmp/unused",
    ]);
    assert_eq!(code, Some(2));
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("/nonexistent/x.toml"));
}

#[test]
fn every_launch_config_in_the_repository_is_valid() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("launch");
    let mut n = 0;
    for dir in [
        root.clone(),
        root.join("section-vi"),
        root.join("identified"),
        root.join("maneuvers"),
    ] {
        for entry in std::fs::read_dir(&dir).unwrap().flatten() {
            let p = entry.path();
            if p.extension().is_some_and(|e| e == "toml") {
                let text = std::fs::read_to_string(&p).unwrap();
                quad_ilc_kit::config_from_text(&text, &p).unwrap_or_else(|e| panic!("{e}"));
                n += 1;
            }
        }
    }
    assert!(n >= 15, "{n}");
}

#[test]
fn a_corrupted_corrections_file_is_one_line_and_exit_2() {
    let (_, dir) = support::unique("badcorr");
    let cfg = support::write_config(&dir, "ok.toml", "[experiment]\niterations = 1\n");
    for (name, text) in [
        ("garbage.toml", "this is not toml {{{"),
        (
            "truncated.toml",
            "format = \"quad-ilc corrections\"\nversion = 1\niteration = 3\n",
        ),
        (
            "nan.toml",
            "format = \"quad-ilc corrections\"\nversion = 1\nlambda = nan\n",
        ),
    ] {
        let bad = support::write_config(&dir, name, text);
        let out = dir.join("out");
        let (code, stderr) = run(&[
            "simulate",
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--corrections",
            bad.to_str().unwrap(),
        ]);
        assert_eq!(code, Some(2), "{name}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{name}: {stderr}");
        assert!(
            stderr.contains(name) && !stderr.contains("panicked"),
            "{name}: {stderr}"
        );
    }
}

#[test]
fn a_non_finite_duration_on_a_service_command_line_is_exit_2_not_a_panic() {
    // Issue 19 (11): `observer --connect-timeout-s nan` used to panic in `secs()`.
    for (service, flag) in [
        ("observer", "--connect-timeout-s"),
        ("controller", "--connect-timeout-s"),
        ("plant-sim", "--command-timeout-s"),
    ] {
        for bad in ["nan", "inf", "-1"] {
            let out = Command::new(support::bin(service))
                .arg(format!("{flag}={bad}"))
                .output()
                .expect("service runs");
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert_eq!(
                out.status.code(),
                Some(2),
                "{service} {flag} {bad}: {stderr}"
            );
            assert!(
                !stderr.contains("panicked"),
                "{service} {flag} {bad}: {stderr}"
            );
            let first = stderr.lines().next().unwrap_or_default();
            assert!(first.contains(flag), "{service} {flag} {bad}: {stderr}");
        }
    }
}

#[test]
fn a_corrections_file_beyond_the_learning_bounds_is_refused_on_load() {
    // Issue 19 (7): a 1000 m coefficient used to be flown clamped at the
    // volume wall, the learner rolling back forever.
    let (prefix, dir) = support::unique("bigcorr");
    let cfg = support::write_config(
        &dir,
        "ok.toml",
        "[experiment]\nlambda = 0.7\niterations = 1\n",
    );
    let first = dir.join("first");
    support::run_ok(&mut support::simulate_cmd(&cfg, &first));
    let good = std::fs::read_to_string(first.join("corrections.toml")).unwrap();
    // The x coefficient of harmonic 1 set to 1000 m (limit max_correction_m = 5 m).
    let at = good.find("k = 1\nre = [").expect("harmonic 1") + "k = 1\nre = [".len();
    let end = at + good[at..].find(',').unwrap();
    let bad = format!("{}1000.0{}", &good[..at], &good[end..]);
    let bad = support::write_config(&dir, "big.toml", &bad);
    for sub in ["simulate", "launch"] {
        let out = dir.join(format!("out-{sub}"));
        let mut args = vec![
            sub,
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--corrections",
            bad.to_str().unwrap(),
        ];
        if sub == "launch" {
            args.extend(["--prefix", &prefix]);
        }
        let (code, stderr) = run(&args);
        assert_eq!(code, Some(2), "{sub}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{sub}: {stderr}");
        for needle in [
            "big.toml",
            "max_correction_m = 5 m",
            "harmonic 1",
            "|c| = 1000",
        ] {
            assert!(stderr.contains(needle), "{sub}: {needle} in {stderr}");
        }
    }
    // The file as learnt still starts a run.
    support::run_ok(
        support::simulate_cmd(&cfg, &dir.join("again"))
            .arg("--corrections")
            .arg(first.join("corrections.toml")),
    );
}

#[test]
fn bad_bench_and_prefix_arguments_and_unbounded_files_are_exit_2() {
    // Issue 19 (11).
    let (_, dir) = support::unique("args");
    let out = dir.join("bench");
    let file = support::write_config(&dir, "a-file", "x");
    let long = "p".repeat(300);
    let no_room = "p".repeat(60);
    let cases: Vec<Vec<&str>> = vec![
        vec!["bench", "--rate", "0"],
        vec!["bench", "--rate", "nan"],
        vec!["bench", "--rate", "1e9"],
        vec!["bench", "--duration", "1e12"],
        vec!["bench", "--duration", "inf"],
        vec!["bench", "--prefix", ""],
        vec!["bench", "--prefix", "a b"],
        vec!["bench", "--prefix", &long],
        vec!["bench", "--prefix", &no_room],
        vec!["bench", "--prefix", "a/b"],
        vec!["bench", "--prefix", "../x"],
        vec!["bench", "--pacer-lead-us", "5000"],
        vec!["bench", "--rate", "1000", "--pacer-lead-us", "1000"],
        vec!["bench", "--pacer-lead-us", "-1"],
        vec!["ctl", "start", "--prefix", "a/b"],
        vec![
            "launch",
            "--config",
            "launch/fixed.toml",
            "--prefix",
            "../x",
        ],
    ];
    for mut args in cases {
        let with_out = ["--out", out.to_str().unwrap()];
        if args[0] != "ctl" {
            args.extend(with_out);
        }
        let (code, stderr) = run(&args);
        assert_eq!(code, Some(2), "{args:?}: {stderr}");
        assert!(stderr.starts_with("error: "), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
    let (code, stderr) = run(&["bench", "--out", file.to_str().unwrap()]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("is a file, not a folder"), "{stderr}");
    // A service refuses a path as its prefix too.
    let o = Command::new(support::bin("observer"))
        .args(["--prefix", "../x"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    // /dev/zero as a config is refused after 4 MiB, not read until memory runs out.
    for sub in ["simulate", "launch"] {
        let (code, stderr) = run(&[sub, "--config", "/dev/zero", "--out", out.to_str().unwrap()]);
        assert_eq!(code, Some(2), "{sub}: {stderr}");
        assert!(stderr.contains("larger than 4 MiB"), "{sub}: {stderr}");
    }
    let (code, stderr) = run(&["maneuver", "--config", "/dev/zero"]);
    assert_eq!(code, Some(2), "{stderr}");
    // A duplicate section is named, in one line.
    let dup = support::write_config(
        &dir,
        "dup.toml",
        "[experiment]\nlambda = 0.7\n[experiment]\n",
    );
    let (code, stderr) = run(&[
        "simulate",
        "--config",
        dup.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(2), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("dup.toml:3") && stderr.contains("duplicate key `experiment`"),
        "{stderr}"
    );
}
