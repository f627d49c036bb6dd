//! Cost of the compute parts of one control tick and of one learning update,
//! and the speed of the whole in-process experiment.
//!
//! - `controller_step`: the feedback law (5)–(9), `PositionController::compute`.
//! - `observer_update`: one mocap frame into the Luenberger observer, `Observer::on_mocap`.
//! - `learner_update`: one period of samples decomposed by (11)–(17) with N = 10
//!   over three axes, then the update (19): `fourier::decompose` + `learning::update`.
//! - `plant_step`: one 5 ms control tick of the simulated vehicle integrated at
//!   1 kHz, `Plant::advance`.
//! - `ramp_in_process`: the whole `launch/ramp.toml` experiment through
//!   `experiment::run_in_process`; the simulated time is printed as a
//!   `simulated_s` line so `scripts/bench-compute.sh` can report × real time.
//!
//! Run with `cargo bench -p quad-ilc-core --bench compute` (or
//! `scripts/bench-compute.sh` for the summary table).

use criterion::{black_box, criterion_group, criterion_main, BatchSize, Criterion};
use quad_ilc_core::config::Config;
use quad_ilc_core::control::{ControllerConfig, PositionController};
use quad_ilc_core::dynamics::{Plant, PlantConfig};
use quad_ilc_core::experiment::{run_in_process, NoMonitor};
use quad_ilc_core::fourier::{decompose, Spectrum};
use quad_ilc_core::learning::update;
use quad_ilc_core::maneuver::{FigureEightParams, Maneuver};
use quad_ilc_core::math::{Mat3, Quat, Vec3, GRAVITY};
use quad_ilc_core::msg::{Command, Header, MocapSample};
use quad_ilc_core::observer::{Observer, ObserverConfig};
use std::f64::consts::PI;
use std::time::{Duration, Instant};

/// Control rate of the per-tick benches, Hz (the default configuration's).
const RATE_HZ: f64 = 200.0;

fn controller_step(c: &mut Criterion) {
    let law = PositionController::new(ControllerConfig::default());
    let setpoint = Vec3::new(0.4, -0.2, 1.1);
    let position = Vec3::new(0.35, -0.18, 1.0);
    let velocity = Vec3::new(1.2, 0.3, -0.05);
    let r: Mat3 = *Quat::from_euler_angles(0.05, -0.08, 0.3)
        .to_rotation_matrix()
        .matrix();
    c.bench_function("controller_step", |b| {
        b.iter(|| {
            law.compute(
                black_box(&setpoint),
                black_box(&position),
                black_box(&velocity),
                black_box(&r),
            )
        })
    });
}

fn observer_update(c: &mut Criterion) {
    let mut observer = Observer::new(ObserverConfig::default(), RATE_HZ, false);
    let mut tick = 0u64;
    let frame = |tick: u64| {
        let t = tick as f64 / RATE_HZ;
        MocapSample {
            header: Header::new(tick, tick, t, t),
            frame: tick,
            position: [0.5 * t.sin(), 0.3 * (2.0 * t).sin(), 1.0],
            attitude: [1.0, 0.0, 0.0, 0.0],
            tracked: 1,
            reserved: 0,
        }
    };
    // Initialised and with a full history, as in flight.
    for _ in 0..400 {
        observer.on_mocap(&frame(tick));
        tick += 1;
    }
    c.bench_function("observer_update", |b| {
        b.iter(|| {
            let sample = frame(tick);
            tick += 1;
            observer.on_mocap(black_box(&sample))
        })
    });
}

fn learner_update(c: &mut Criterion) {
    let cfg = Config::default();
    let axes = cfg.controller.axes();
    let period = Maneuver::figure_eight(&FigureEightParams::default())
        .expect("paper maneuver")
        .period()
        / cfg.experiment.lambda;
    let omega0 = 2.0 * PI / period;
    let n = (period * RATE_HZ).round() as usize;
    let samples: Vec<(f64, Vec3)> = (0..n)
        .map(|i| {
            let t = i as f64 / RATE_HZ;
            let e = Vec3::new(
                0.05 * (omega0 * t).cos() + 0.01 * (3.0 * omega0 * t).sin(),
                0.04 * (2.0 * omega0 * t).sin(),
                0.01 + 0.005 * (omega0 * t).cos(),
            );
            (t, e)
        })
        .collect();
    let harmonics = 10;
    let mut correction = Spectrum::zeros(harmonics);
    c.bench_function("learner_update", |b| {
        b.iter(|| {
            let error = decompose(black_box(&samples), omega0, harmonics).expect("enough samples");
            update(&mut correction, &error, 0.5, omega0, &axes);
            black_box(&correction);
        })
    });
    println!("learner_update: {n} samples per period (T/λ = {period:.3} s at {RATE_HZ} Hz), N = {harmonics}");
}

fn plant_step(c: &mut Criterion) {
    let cfg = PlantConfig::default();
    assert_eq!(cfg.rate_hz, 1000.0, "the bench is for the 1 kHz default");
    let axes = ControllerConfig::default().axes();
    let mut plant = Plant::new(cfg, axes, Vec3::new(0.0, 0.0, 1.0), Vec3::zeros());
    let hover = Command {
        thrust_mps2: GRAVITY,
        setpoint_position: [0.0, 0.0, 1.0],
        ..Command::default()
    };
    plant.apply(&hover);
    plant.advance(1.0);
    let dt = 1.0 / RATE_HZ;
    c.bench_function("plant_step", |b| {
        b.iter_batched_ref(
            || plant.clone(),
            |p| p.advance(black_box(dt)),
            BatchSize::SmallInput,
        )
    });
}

fn ramp_in_process(c: &mut Criterion) {
    let cfg = Config::from_toml(include_str!("../../launch/ramp.toml"), "launch/ramp.toml")
        .expect("launch/ramp.toml");
    let start = Instant::now();
    let out = run_in_process(&cfg, None, &mut NoMonitor).expect("ramp experiment");
    let wall = start.elapsed().as_secs_f64();
    // Read by scripts/bench-compute.sh.
    println!(
        "ramp_in_process: simulated_s = {:.3} ticks = {} iterations = {} finished = {} (one run: {:.3} s wall, {:.0}x real time)",
        out.sim_time_s,
        out.ticks,
        out.records.len(),
        out.finished,
        wall,
        out.sim_time_s / wall
    );
    let mut group = c.benchmark_group("experiment");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(15));
    group.bench_function("ramp_in_process", |b| {
        b.iter(|| run_in_process(black_box(&cfg), None, &mut NoMonitor).expect("ramp"))
    });
    group.finish();
}

criterion_group!(
    benches,
    controller_step,
    observer_update,
    learner_update,
    plant_step,
    ramp_in_process
);
criterion_main!(benches);
