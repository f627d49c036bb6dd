//! `plant-sim`: the simulated vehicle (the `run` its binary wires).
//!
//! Publishes the vehicle's true state each control tick and integrates the
//! commands it receives. In lockstep it steps only once the command for the
//! current tick has arrived, so simulated time runs as fast as the pipeline
//! can go; in real time an interval timer paces it and, once commands have
//! come, a command older than the timeout makes it fly its own failsafe
//! (hover and descend) instead of repeating the last command. It starts
//! landed, motors idle, below the maneuver's start point.

use anyhow::Context;
use quad_ilc_core::config::ClockMode;
use quad_ilc_core::control::PositionController;
use quad_ilc_core::dynamics::Plant;
use quad_ilc_core::experiment::{initial_position, tick_time};
use quad_ilc_core::maneuver::Maneuver;
use quad_ilc_core::math::Vec3;
use quad_ilc_core::msg::{self, Command, VehicleState};
use quad_ilc_kit::{secs, topics, ServiceKit};
use quad_ilc_transport::{mono_ns, Pacer};
use std::time::{Duration, Instant};

/// The vehicle's own failsafe: level out, hold the horizontal position, descend
/// at about 0.3 m/s. Uses the truth, as a vehicle's onboard estimator would.
fn failsafe_command(law: &PositionController, s: &VehicleState, hold: &Vec3) -> Command {
    let p = msg::vec3(s.position);
    let setpoint = Vec3::new(
        hold.x,
        hold.y,
        p.z - 0.3 * law.config().tau_z_s * 2.0 * law.config().zeta_z,
    );
    let r = *msg::quat(s.attitude).to_rotation_matrix().matrix();
    let out = law.compute(&setpoint, &p, &msg::vec3(s.velocity), &r);
    Command {
        header: s.header,
        thrust_mps2: out.thrust,
        body_rates: msg::arr3(&out.body_rates),
        setpoint_position: msg::arr3(&setpoint),
        setpoint_velocity: [0.0, 0.0, -0.3],
        fallback: 1,
        reserved: 0,
    }
}

/// Settings of plant-sim beyond the common command line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Commands older than this make the vehicle fly its failsafe (real time), s.
    pub command_timeout_s: f64,
    /// Real time: the pacer's timer fires this long before each tick and the
    /// tick is spun to its grid point (`Pacer::with_lead`), µs; 0: the
    /// config's `scheduling.pacer_lead_us` (itself 0 by default: no spin).
    /// Costs lead ÷ period of a core. Typical 200–1000.
    pub pacer_lead_us: u64,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            command_timeout_s: 0.1,
            pacer_lead_us: 0,
        }
    }
}

/// Runs the vehicle until shutdown: publishes the true state each tick and
/// integrates the commands it receives.
pub fn run(kit: &ServiceKit, opts: &Options) -> anyhow::Result<()> {
    let cfg = &kit.cfg;
    let clock = kit.clock();
    let maneuver = Maneuver::design(&cfg.maneuver).context("maneuver")?;
    let rate = cfg.experiment.control_rate_hz;
    let dt = 1.0 / rate;
    let mut plant = Plant::landed(
        cfg.plant.clone(),
        cfg.controller.axes(),
        initial_position(&maneuver),
    );
    let failsafe_law = PositionController::new(cfg.controller.clone());

    let state_pub = kit.publisher(topics::VEHICLE_STATE)?;
    let commands = kit.subscriber(topics::COMMAND)?;
    kit.wait_for_subscribers(&[(&state_pub, 1)])?;
    // Real time: ticks on an absolute CLOCK_MONOTONIC grid (timerfd), so a
    // late wake-up never shifts the ticks after it; ticks the process was too
    // busy to run are counted, not silently stretched.
    let pacer = match clock {
        ClockMode::RealTime => {
            let lead = match opts.pacer_lead_us {
                0 => cfg.scheduling.pacer_lead_us,
                given => given,
            };
            Some(Pacer::with_lead(secs(dt), Duration::from_micros(lead))?)
        }
        ClockMode::Lockstep => None,
    };
    let mut waiter = kit.waiter();
    let mut latency = kit.latency_log();
    waiter.attach(&commands)?;
    let interval = pacer.as_ref().map(|p| waiter.attach_pacer(p)).transpose()?;
    let (mut missed_counted, mut missed_reported) = (0u64, 0u64);
    let mut last_warning: Option<Instant> = None;
    tracing::info!(?clock, rate_hz = rate, "plant-sim running");

    // None until the first command: a landed vehicle that was never commanded
    // idles on the ground; the failsafe is for commands that stop coming.
    let mut last_command: Option<Instant> = None;
    let mut in_failsafe = false;
    let mut rejected = 0u64;
    let mut hold = Vec3::zeros();
    let mut tick = 0u64;
    loop {
        // Grid points passed since the last tick: more than one when ticks
        // were missed; the vehicle flies through them on the last command.
        let mut steps = 1;
        let t = tick_time(tick, rate);
        let mut state = plant.state_sample(tick, t);
        state.failsafe = u32::from(in_failsafe);
        state.header.publish_mono_ns = mono_ns();
        state_pub.send(&state)?;
        match interval {
            None => {
                // Lockstep: wait for the command of this very tick.
                let cmd = waiter
                    .wait_for(&commands, kit.lockstep_timeout(), |c| c.header.tick == tick)
                    .with_context(|| format!("no command for tick {tick}"))?;
                let Some(cmd) = cmd else {
                    return Ok(());
                };
                if cmd.is_finite() {
                    plant.apply(&cmd);
                } else {
                    rejected += 1;
                    tracing::warn!(tick, rejected, "rejected a command with non-finite values; flying the failsafe for this tick");
                    plant.apply(&failsafe_command(
                        &failsafe_law,
                        &state,
                        &msg::vec3(state.position),
                    ));
                }
            }
            Some(key) => {
                // Real time: take commands as they come until the next tick.
                loop {
                    let wake = waiter.wait(Duration::from_secs(1))?;
                    if wake.shutdown() {
                        return Ok(());
                    }
                    while let Some(c) = commands.try_recv()? {
                        latency.record(&c.header, mono_ns(), 0);
                        if c.is_finite() {
                            if in_failsafe {
                                tracing::warn!(tick, "commands are back; leaving failsafe");
                            }
                            in_failsafe = false;
                            last_command = Some(Instant::now());
                            plant.apply(&c);
                        } else {
                            rejected += 1;
                            tracing::warn!(
                                tick,
                                rejected,
                                "rejected a command with non-finite values"
                            );
                        }
                    }
                    if wake.ticked(key) {
                        break;
                    }
                }
                if let Some(p) = &pacer {
                    steps += p.missed() - missed_counted;
                    missed_counted = p.missed();
                    for skipped in tick + 1..tick + steps {
                        latency.record_missed(skipped);
                    }
                    // Reported at most once a second.
                    if missed_counted > missed_reported
                        && last_warning.is_none_or(|w| w.elapsed() >= Duration::from_secs(1))
                    {
                        last_warning = Some(Instant::now());
                        tracing::warn!(
                            tick,
                            missed = p.missed(),
                            "ticks missed: the process was busy or descheduled for more than a period; the vehicle flew through them"
                        );
                        missed_reported = p.missed();
                    }
                }
                // After a stall of this process itself (ticks missed) the
                // commands sent meanwhile are not yet read: staleness is
                // judged on the next tick that ran on time, not blamed on the
                // controller for a pause the whole machine took (a stall of
                // over three timeouts is judged at once all the same).
                let on_time = steps == 1;
                let timeout = secs(opts.command_timeout_s);
                if last_command.is_some_and(|t| {
                    t.elapsed() > timeout && (on_time || t.elapsed() > 3 * timeout)
                }) {
                    if !in_failsafe {
                        tracing::warn!(
                            tick,
                            "commands stale for more than {} s: failsafe hover-and-descend",
                            opts.command_timeout_s
                        );
                        hold = msg::vec3(state.position);
                    }
                    in_failsafe = true;
                    plant.apply(&failsafe_command(&failsafe_law, &state, &hold));
                }
            }
        }
        for _ in 0..steps {
            plant.advance(dt);
        }
        tick += steps;
    }
}
