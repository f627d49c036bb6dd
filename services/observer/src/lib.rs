//! `observer`: the Luenberger observer, mocap samples in, state estimates out
//! (the `run` its binary wires).
//!
//! Each mocap sample is folded in after the command of the previous tick (the
//! model input of this one). In lockstep that command comes from another
//! process than the sample and may arrive after it, so the observer waits for
//! it: the result does not depend on scheduling.

use quad_ilc_core::config::ClockMode;
use quad_ilc_core::dynamics::PlantModel;
use quad_ilc_core::msg::{Command, StateEstimate};
use quad_ilc_core::observer::Observer;
use quad_ilc_kit::{secs, topics, ServiceKit, StaleWatch};
use quad_ilc_transport::{mono_ns, Publisher};
use std::time::Duration;

/// Runs the observer until shutdown.
pub fn run(kit: &ServiceKit) -> anyhow::Result<()> {
    let cfg = &kit.cfg;
    let clock = kit.clock();
    let mut observer = Observer::new(
        cfg.observer.clone(),
        cfg.mocap.rate_hz,
        cfg.plant.model == PlantModel::Nominal,
    );
    let out = kit.publisher(topics::ESTIMATE)?;
    let mocap = kit.subscriber(topics::MOCAP)?;
    // The commands are the model input of the next sample: in real time they
    // are read when a sample wakes the observer, and a command never wakes it
    // (the vehicle is the one to wake on it).
    let commands = kit.side_subscriber(topics::COMMAND)?;
    kit.wait_for_subscribers(&[(&out, 1)])?;
    let mut waiter = kit.waiter();
    let mut latency = kit.latency_log();
    let mocap_key = waiter.attach_with_deadline(&mocap, secs(cfg.launch.stale_timeout_s))?;
    if clock == ClockMode::Lockstep {
        waiter.attach(&commands)?;
    }
    tracing::info!("observer running");
    let mut rejected = 0u64;
    let mut stale = StaleWatch::new("mocap sample", kit);
    let mut last_command_tick: Option<u64> = None;
    loop {
        let wake = waiter.wait(Duration::from_secs(1))?;
        if wake.shutdown() {
            return Ok(());
        }
        stale.check(wake.missed_deadline(mocap_key));
        while let Some(c) = commands.try_recv()? {
            take(&c, &mut observer, &mut last_command_tick);
        }
        while let Some(sample) = mocap.try_recv()? {
            let received = mono_ns();
            stale.fresh();
            let tick = sample.header.tick;
            let behind = |last: Option<u64>| last.is_none_or(|t| t + 1 < tick);
            if clock == ClockMode::Lockstep && tick > 0 && behind(last_command_tick) {
                let got = waiter
                    .wait_for(&commands, kit.lockstep_timeout(), |c| {
                        !behind(take(c, &mut observer, &mut last_command_tick))
                    })
                    .map_err(|e| anyhow::anyhow!("no command for tick {}: {e}", tick - 1))?;
                if got.is_none() {
                    return Ok(());
                }
            }
            if sample.tracked == 1 && !sample.is_finite() {
                rejected += 1;
                tracing::warn!(rejected, "rejected a mocap sample with non-finite values");
                let mut blank = sample;
                blank.tracked = 0;
                publish(&out, observer.on_mocap(&blank))?;
                continue;
            }
            let published = publish(&out, observer.on_mocap(&sample))?;
            latency.record(&sample.header, received, published);
        }
    }
}

/// Folds one command into the observer's model input; returns the tick of the
/// latest command seen.
fn take(c: &Command, observer: &mut Observer, last: &mut Option<u64>) -> Option<u64> {
    *last = Some(c.header.tick);
    if c.is_finite() {
        observer.on_command(c);
    }
    *last
}

fn publish(out: &Publisher<StateEstimate>, mut est: StateEstimate) -> anyhow::Result<u64> {
    est.header.publish_mono_ns = mono_ns();
    out.send(&est)?;
    Ok(est.header.publish_mono_ns)
}
