//! Process-level tests of what a run leaves in its output folder (issue 5):
//! the recording (read back with the `mcap`, `prost-reflect` and `csv` crates,
//! readers this project did not write: every message is decoded by the schema
//! the file itself carries), the figures, report.md and the corrections file,
//! for `simulate` and lockstep `launch`, and `--corrections`.
//!
//! Each launch uses its own iceoryx2 prefix and folder and bounds its time.

use prost_reflect::{DescriptorPool, DynamicMessage, SerializeOptions};
use quad_ilc_core::corrections::CorrectionsFile;
use quad_ilc_test_support as support;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::Duration;
use support::{assert_clean, Guard};

const SHORT_FIXED: &str = "[experiment]\nschedule = \"fixed\"\nlambda = 0.7\niterations = 3\n";

/// The CSV files of a recording, and whether each holds one row per control tick.
const CSV_FILES: [(&str, bool); 8] = [
    ("vehicle_state.csv", true),
    ("mocap.csv", true),
    ("estimate.csv", true),
    ("command.csv", true),
    ("setpoint.csv", true),
    ("learner_status.csv", false),
    ("corrections.csv", false),
    ("identification.csv", false),
];

fn simulate(config: &Path, out: &Path, extra: &[&str]) -> Output {
    support::simulate_cmd(config, out)
        .args(extra)
        .output()
        .expect("simulate runs")
}

fn simulate_ok(config: &Path, out: &Path, extra: &[&str]) {
    support::run_ok(support::simulate_cmd(config, out).args(extra));
}

fn launch(
    config: &Path,
    out: &Path,
    prefix: &str,
    extra: &[&str],
) -> (std::process::ExitStatus, String) {
    let mut g = Guard::spawn(support::launch_cmd(config, out, prefix).args(extra));
    let (status, _, stderr) = g.wait_bounded(Duration::from_secs(240));
    (status, stderr)
}

/// [`launch`] starting from the learnt correction in `corrections`.
fn launch_from(
    config: &Path,
    out: &Path,
    prefix: &str,
    corrections: &str,
) -> (std::process::ExitStatus, String) {
    launch(config, out, prefix, &["--corrections", corrections])
}

/// The measured iterations of summary.json.
fn summary(out: &Path) -> Vec<Value> {
    let v: Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    v["iterations"].as_array().unwrap().clone()
}

fn norms(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn max(v: &[f64]) -> f64 {
    v.iter().cloned().fold(0.0, f64::max)
}

/// Reads the MCAP with the `mcap` crate, and decodes every message with
/// `prost-reflect` by its channel's schema (a protobuf FileDescriptorSet), into
/// JSON with the proto field names: messages per topic, schema per topic.
struct Mcap {
    messages: BTreeMap<String, Vec<Value>>,
    schemas: BTreeMap<String, (String, String, String)>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
}

fn read_mcap(path: &Path) -> Mcap {
    let bytes = std::fs::read(path).expect("recording.mcap");
    let mut m = Mcap {
        messages: BTreeMap::new(),
        schemas: BTreeMap::new(),
        metadata: BTreeMap::new(),
    };
    let options = SerializeOptions::new()
        .use_proto_field_name(true)
        .stringify_64_bit_integers(false)
        .skip_default_fields(false);
    let mut descriptors = BTreeMap::new();
    for msg in mcap::MessageStream::new(&bytes).expect("valid mcap") {
        let msg = msg.expect("valid message");
        let ch = &msg.channel;
        let schema = ch.schema.as_ref().expect("every channel has a schema");
        m.schemas.entry(ch.topic.clone()).or_insert_with(|| {
            (
                schema.name.clone(),
                schema.encoding.clone(),
                ch.message_encoding.clone(),
            )
        });
        let desc = descriptors.entry(schema.id).or_insert_with(|| {
            assert_eq!(schema.encoding, "protobuf", "{}", ch.topic);
            DescriptorPool::decode(schema.data.as_ref())
                .expect("the schema is a FileDescriptorSet")
                .get_message_by_name(&schema.name)
                .unwrap_or_else(|| panic!("{} is in its own schema", schema.name))
        });
        let value = DynamicMessage::decode(desc.clone(), msg.data.as_ref())
            .unwrap_or_else(|e| panic!("{}: {e}", ch.topic));
        let json = value
            .serialize_with_options(serde_json::value::Serializer, &options)
            .expect("json");
        m.messages.entry(ch.topic.clone()).or_default().push(json);
    }
    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("summary present");
    let stats = summary.stats.expect("statistics");
    let total: usize = m.messages.values().map(Vec::len).sum();
    assert_eq!(stats.message_count as usize, total);
    for index in &summary.metadata_indexes {
        let meta = mcap::read::metadata(&bytes, index).expect("metadata");
        m.metadata.insert(meta.name.clone(), meta.metadata.clone());
    }
    m
}

fn csv_rows(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let mut r = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header: Vec<String> = r.headers().unwrap().iter().map(str::to_string).collect();
    let rows: Vec<Vec<String>> = r
        .records()
        .map(|rec| rec.unwrap().iter().map(str::to_string).collect())
        .collect();
    for row in &rows {
        assert_eq!(row.len(), header.len(), "{}", path.display());
    }
    (header, rows)
}

/// Every output exists, parses and carries the numbers of summary.json.
fn check_outputs(out: &Path) {
    let iterations = summary(out);
    assert!(!iterations.is_empty());

    // MCAP: protobuf, Foxglove schemas for the poses, the learner status carries the norms.
    let m = read_mcap(&out.join("recording.mcap"));
    for (topic, schema) in support::RECORDING_CHANNELS {
        let (name, enc, msg_enc) = &m.schemas[topic];
        assert_eq!(name, schema, "{topic}");
        assert_eq!(
            (enc.as_str(), msg_enc.as_str()),
            ("protobuf", "protobuf"),
            "{topic}"
        );
    }
    let states = &m.messages["/vehicle/state"];
    let ticks = states.len();
    for topic in ["/mocap", "/estimate", "/command", "/setpoint"] {
        assert_eq!(
            m.messages[topic].len(),
            ticks,
            "{topic}: one message per tick, none lost"
        );
    }
    // The poses: every 4th tick at the default 50 Hz of 200 Hz, from tick 0,
    // repeating the samples' (single-precision) values.
    let poses = &m.messages["/vehicle/pose"];
    assert_eq!(poses.len(), ticks.div_ceil(4), "/vehicle/pose");
    assert_eq!(m.messages["/estimate/pose"].len(), poses.len());
    let pose = &poses[25];
    assert_eq!(pose["frame_id"], "world");
    assert_eq!(
        pose["timestamp"], "1970-01-01T00:00:00.500Z",
        "tick 100 at 200 Hz"
    );
    let state = &states[100];
    assert_eq!(state["header"]["tick"], 100);
    // The samples' `float`s against the poses' `double`s, in single precision.
    let f32_of = |v: &Value| v.as_f64().map(|x| x as f32);
    for axis in ["x", "y", "z"] {
        let p = &pose["pose"]["position"][axis];
        assert_eq!(f32_of(p), f32_of(&state["position"][axis]), "{axis}");
        let exact = p.as_f64().unwrap();
        assert_eq!(exact, f64::from(exact as f32), "single-precision value");
    }
    assert_eq!(
        f32_of(&pose["pose"]["orientation"]["w"]),
        f32_of(&state["attitude"]["w"])
    );
    let measured: Vec<&Value> = m.messages["/learner/status"]
        .iter()
        .filter(|s| s["measured"] == true)
        .collect();
    assert_eq!(measured.len(), iterations.len());
    for (s, it) in measured.iter().zip(&iterations) {
        assert_eq!(s["iteration"], it["index"]);
        assert_eq!(
            norms(&s["coefficient_norms_m"]),
            norms(&it["coefficient_norms_m"])
        );
        assert_eq!(s["peak_error_m"].as_f64(), it["peak_error_m"].as_f64());
    }
    assert_eq!(
        m.messages["/correction"].len(),
        iterations.len() - 1,
        "one correction per update"
    );
    assert!(m.metadata["quad-ilc.config"]["toml"].contains("[experiment]"));
    assert_eq!(m.metadata["quad-ilc.recording"]["/vehicle/state lost"], "0");

    // CSV: one file per stream, a header with units, the same norms.
    for (f, per_tick) in CSV_FILES {
        let (header, rows) = csv_rows(&out.join("csv").join(f));
        assert_eq!(header[0], "time [s]", "{f}");
        if per_tick {
            assert_eq!(rows.len(), ticks, "{f}");
        }
    }
    let (header, rows) = csv_rows(&out.join("csv/learner_status.csv"));
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("column {name}"))
    };
    let measured_rows: Vec<&Vec<String>> =
        rows.iter().filter(|r| r[col("measured")] == "1").collect();
    assert_eq!(measured_rows.len(), iterations.len());
    for (row, it) in measured_rows.iter().zip(&iterations) {
        let n = norms(&it["coefficient_norms_m"]);
        for (k, v) in n.iter().enumerate() {
            assert_eq!(row[col(&format!("E_{k} [m]"))].parse::<f64>().unwrap(), *v);
        }
    }
    assert!(
        header.contains(&"position.x [m]".to_string())
            || csv_rows(&out.join("csv/vehicle_state.csv"))
                .0
                .contains(&"position.x [m]".to_string())
    );

    // Figures: SVG and PNG of Fig. 3, Fig. 4 (fixed speed) and the tracking error.
    for stem in [
        "fig3_horizontal_plane",
        "fig4_coefficient_norms",
        "tracking_error",
    ] {
        let png = std::fs::read(out.join(format!("figures/{stem}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{stem}.png");
        let svg = std::fs::read_to_string(out.join(format!("figures/{stem}.svg"))).unwrap();
        assert!(
            svg.contains("<svg") && svg.contains("<text"),
            "{stem}.svg has text"
        );
    }

    // report.md: every iteration's numbers, beside the paper's.
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("| paper |") && report.contains("4.7 s"),
        "{report}"
    );
    for it in &iterations {
        let n = norms(&it["coefficient_norms_m"]);
        let row = format!(
            "| {} | {:.2} | {:.3} | {:.3} | {:.3} | {:.3} |",
            it["index"],
            it["lambda"].as_f64().unwrap(),
            it["period_s"].as_f64().unwrap(),
            it["step_size"].as_f64().unwrap(),
            100.0 * max(&n),
            100.0 * it["peak_error_m"].as_f64().unwrap()
        );
        assert!(report.contains(&row), "report lacks {row}:\n{report}");
    }

    // corrections.toml: versioned, the last iteration's correction.
    let corrections = std::fs::read_to_string(out.join("corrections.toml")).unwrap();
    assert!(
        corrections.contains("format = \"quad-ilc corrections\"")
            && corrections.contains("version = 1")
    );
    assert!(
        corrections.contains(&format!("iteration = {}", iterations.len() - 1)),
        "{corrections}"
    );
    assert!(corrections.contains("harmonics = 10") && corrections.contains("[maneuver]"));
}

fn files_of(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v
}

#[test]
fn simulate_leaves_a_recording_figures_report_and_corrections_that_carry_its_numbers() {
    let (_, dir) = support::unique("out-sim");
    let cfg = support::write_config(&dir, "short.toml", SHORT_FIXED);
    let out = dir.join("sim");
    simulate_ok(&cfg, &out, &["--csv"]);
    check_outputs(&out);
}

/// `simulate`'s and lockstep `launch`'s summary.json and recording.mcap are
/// the same bytes (the recorder restores the in-process order).
fn same_summary_and_recording(sim: &Path, run: &Path) {
    assert_eq!(
        std::fs::read(sim.join("summary.json")).unwrap(),
        std::fs::read(run.join("summary.json")).unwrap()
    );
    assert!(
        std::fs::read(sim.join("recording.mcap")).unwrap()
            == std::fs::read(run.join("recording.mcap")).unwrap(),
        "recording.mcap differs between simulate and lockstep launch"
    );
}

#[test]
fn lockstep_launch_records_the_same_bytes_as_simulate() {
    let (prefix, dir) = support::unique("out-launch");
    let cfg = support::write_config(&dir, "short.toml", SHORT_FIXED);
    simulate_ok(&cfg, &dir.join("sim"), &["--csv"]);
    let (status, stderr) = launch(&cfg, &dir.join("launch"), &prefix, &["--csv"]);
    assert!(status.success(), "launch failed:\n{stderr}");
    let (sim, run) = (dir.join("sim"), dir.join("launch"));
    check_outputs(&run);
    assert!(run.join("logs/recorder.log").exists());
    same_summary_and_recording(&sim, &run);
    for (f, _) in CSV_FILES {
        assert!(
            std::fs::read(sim.join("csv").join(f)).unwrap()
                == std::fs::read(run.join("csv").join(f)).unwrap(),
            "csv/{f} differs"
        );
    }
    for f in files_of(&sim.join("figures")) {
        let name = f.file_name().unwrap();
        assert!(
            std::fs::read(&f).unwrap() == std::fs::read(run.join("figures").join(name)).unwrap(),
            "{name:?} differs"
        );
    }
    assert_eq!(
        std::fs::read(sim.join("corrections.toml")).unwrap(),
        std::fs::read(run.join("corrections.toml")).unwrap()
    );
    assert_clean(&prefix);
}

#[test]
fn a_maneuver_from_a_file_flies_through_the_pipeline_as_in_one_process() {
    // Issue 17: the samples file is named relative to the config; every
    // process of the run reads it again from OUT/config.toml (absolute).
    let (prefix, dir) = support::unique("out-file");
    let csv = Path::new(env!("CARGO_MANIFEST_DIR")).join("launch/maneuvers/bean.csv");
    std::fs::create_dir_all(dir.join("cfg")).unwrap();
    std::fs::copy(&csv, dir.join("cfg/loop.csv")).unwrap();
    let cfg = support::write_config(
        &dir.join("cfg"),
        "file.toml",
        &format!("{SHORT_FIXED}[maneuver]\nkind = \"file\"\npath = \"loop.csv\"\n"),
    );
    simulate_ok(&cfg, &dir.join("sim"), &[]);
    let (status, stderr) = launch(&cfg, &dir.join("launch"), &prefix, &[]);
    assert!(status.success(), "launch failed:\n{stderr}");
    let (sim, run) = (dir.join("sim"), dir.join("launch"));
    same_summary_and_recording(&sim, &run);
    let resolved = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(resolved.contains("kind = \"file\""), "{resolved}");
    assert!(
        resolved.contains("cfg/loop.csv"),
        "an absolute path: {resolved}"
    );
    let report = std::fs::read_to_string(run.join("report.md")).unwrap();
    assert!(report.contains("- maneuver: file ("), "{report}");
    // The path climbs and dips: a side view beside Fig. 3.
    assert!(run.join("figures/side_view.png").exists());
    assert!(run.join("figures/fig3_horizontal_plane.svg").exists());
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["maneuver"]["kind"], "file");
    assert_eq!(summary["iterations"].as_array().unwrap().len(), 4);
    assert_clean(&prefix);
}

/// A prefix and folder for `tag`, and the corrections file of a first
/// `simulate` with `config` in `first/`.
fn first_run(tag: &str, config: &str) -> (String, PathBuf, String) {
    let (prefix, dir) = support::unique(tag);
    let cfg = support::write_config(&dir, "short.toml", config);
    simulate_ok(&cfg, &dir.join("first"), &[]);
    assert!(!dir.join("first/csv").exists(), "csv/ only with --csv");
    let file = dir.join("first/corrections.toml");
    let file = file.to_str().expect("a UTF-8 temp path").to_owned();
    (prefix, dir, file)
}

#[test]
fn corrections_from_a_run_start_the_next_one_near_convergence_in_simulate_and_launch() {
    let (prefix, dir, file) = first_run("out-corr", SHORT_FIXED);
    let file_arg = file.as_str();
    let one = support::write_config(
        &dir,
        "one.toml",
        "[experiment]\nlambda = 0.7\niterations = 1\n",
    );
    simulate_ok(&one, &dir.join("again"), &["--corrections", file_arg]);
    let from_zero = max(&norms(
        &summary(&dir.join("first"))[0]["coefficient_norms_m"],
    ));
    let resumed = summary(&dir.join("again"));
    let from_file = max(&norms(&resumed[0]["coefficient_norms_m"]));
    assert!(
        from_file < 0.05 * from_zero,
        "iteration 0 from the file {from_file} m vs from zero {from_zero} m"
    );
    let report = std::fs::read_to_string(dir.join("again/report.md")).unwrap();
    assert!(
        report.contains("started from the corrections in"),
        "{report}"
    );

    // The controller and the learner start from it too: launch reproduces it.
    let (status, stderr) = launch_from(&one, &dir.join("launched"), &prefix, file_arg);
    assert!(status.success(), "launch --corrections failed:\n{stderr}");
    assert_eq!(
        std::fs::read(dir.join("again/summary.json")).unwrap(),
        std::fs::read(dir.join("launched/summary.json")).unwrap()
    );
    assert_clean(&prefix);
}

#[test]
fn the_identified_model_is_saved_with_the_corrections_and_resumed_in_simulate_and_launch() {
    let learner = "[learning]\nmodel = \"identified\"\n";
    let (prefix, dir, file) = first_run(
        "out-ident",
        &format!("[experiment]\nlambda = 0.7\niterations = 3\n{learner}"),
    );
    let text = std::fs::read_to_string(&file).unwrap();
    assert_eq!(text.matches("[[model]]").count(), 3, "{text}");
    let saved = summary(&dir.join("first"));
    let fit = saved.last().unwrap()["model"].clone();
    assert!(fit[0]["points"].as_u64().unwrap() > 0, "{fit}");
    let one = support::write_config(
        &dir,
        "one.toml",
        &format!("[experiment]\nlambda = 0.7\niterations = 1\n{learner}"),
    );
    simulate_ok(&one, &dir.join("again"), &["--corrections", file.as_str()]);
    // The next run's first iteration carries the saved fit, bit for bit.
    assert_eq!(summary(&dir.join("again"))[0]["model"], fit);
    let (status, stderr) = launch_from(&one, &dir.join("launched"), &prefix, file.as_str());
    assert!(status.success(), "launch --corrections failed:\n{stderr}");
    assert_eq!(
        std::fs::read(dir.join("again/summary.json")).unwrap(),
        std::fs::read(dir.join("launched/summary.json")).unwrap()
    );
    // The estimates are saved too ([[estimate]]), x, y and z, and a run from
    // the file continues them: each with at least the observations it had.
    // Launch saves them from the recording's learner/identification stream,
    // the same bytes as simulate from the learner in process.
    let state = |path: &Path| {
        let text = std::fs::read_to_string(path).unwrap();
        CorrectionsFile::parse(&text, "corrections.toml")
            .unwrap()
            .identification()
            .expect("an identification state")
    };
    let saved = state(Path::new(&file));
    assert!(saved.estimates.iter().all(|e| !e.is_empty()), "{text}");
    let most = saved
        .estimates
        .iter()
        .flatten()
        .map(|e| e.observations)
        .max();
    assert!(most >= Some(2), "{most:?}");
    let again = state(&dir.join("again/corrections.toml"));
    for (axis, list) in saved.estimates.iter().enumerate() {
        for e in list {
            let now = again.estimates[axis].iter().find(|a| a.omega == e.omega);
            assert!(
                now.is_some_and(|a| a.observations >= e.observations),
                "axis {axis} ω {} not resumed",
                e.omega
            );
        }
    }
    assert_eq!(
        std::fs::read(dir.join("again/corrections.toml")).unwrap(),
        std::fs::read(dir.join("launched/corrections.toml")).unwrap()
    );
    // The stream itself: the same bytes in both recordings, and decoded by the
    // schema the file carries, the estimates of the saved state.
    same_summary_and_recording(&dir.join("again"), &dir.join("launched"));
    let m = read_mcap(&dir.join("first/recording.mcap"));
    assert_eq!(
        m.schemas["/learner/identification"].0,
        "quad_ilc.IdentificationChunk"
    );
    let chunks = &m.messages["/learner/identification"];
    let last = chunks.last().unwrap()["iteration"].as_u64().unwrap();
    let mut decoded = 0;
    for c in chunks
        .iter()
        .filter(|c| c["iteration"].as_u64() == Some(last))
    {
        let axis = c["axis"].as_u64().unwrap() as usize;
        let first = c["first"].as_u64().unwrap() as usize;
        for (i, e) in c["estimates"].as_array().unwrap().iter().enumerate() {
            let saved_e = &saved.estimates[axis][first + i];
            assert_eq!(e["omega_radps"].as_f64().unwrap(), saved_e.omega);
            assert_eq!(e["re"].as_f64().unwrap(), saved_e.g.re);
            assert_eq!(e["gain"].as_f64().unwrap(), saved_e.g.norm());
            decoded += 1;
        }
    }
    let total: usize = saved.estimates.iter().map(Vec::len).sum();
    assert_eq!(decoded, total);
    // The nominal learner writes no model.
    let (_, dir2, nominal) = first_run("out-nomodel", "[experiment]\niterations = 1\n");
    let nominal = std::fs::read_to_string(&nominal).unwrap();
    assert!(!nominal.contains("[[model]]") && !nominal.contains("[[estimate]]"));
    let _ = std::fs::remove_dir_all(dir2);
    assert_clean(&prefix);
}

#[test]
fn corrections_for_another_harmonic_count_or_maneuver_are_refused_with_exit_2() {
    let (prefix, dir, file) = first_run("out-refuse", "[experiment]\niterations = 1\n");
    let file_arg = file.as_str();
    let cases = [
        (
            "harmonics.toml",
            "[experiment]\niterations = 1\n[learning]\nharmonics = 5\n",
            "harmonics",
        ),
        (
            "maneuver.toml",
            "[experiment]\niterations = 1\n[maneuver]\nlength_m = 5.0\n",
            "another maneuver",
        ),
        (
            "circle.toml",
            "[experiment]\niterations = 1\n[maneuver]\nkind = \"circle\"\n",
            "this experiment flies circle (",
        ),
    ];
    for (name, text, needle) in cases {
        let other = support::write_config(&dir, name, text);
        let o = simulate(&other, &dir.join("refused"), &["--corrections", file_arg]);
        assert_eq!(o.status.code(), Some(2), "{name}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(err.lines().count(), 1, "one line: {err}");
        assert!(
            err.starts_with("error: ") && err.contains(needle) && err.contains("corrections.toml"),
            "{err}"
        );

        let (status, stderr) = launch_from(&other, &dir.join("refused-launch"), &prefix, file_arg);
        assert_eq!(status.code(), Some(2), "launch {name}: {stderr}");
        assert!(stderr.contains(needle), "{stderr}");
        assert!(support::pids_with(&prefix).is_empty(), "nothing started");
    }
    assert_clean(&prefix);
}
