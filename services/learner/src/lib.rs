//! `learner` (the `run` its binary wires): once per period, the Fourier decomposition (11)–(17) of the
//! tracking error and the update law (19), with the speed transfer (29).
//!
//! It consumes the controller's set-point samples and period boundaries and
//! publishes, per period, a status (and, when an iteration completes, a new
//! correction before it; with the identified model, after each measured
//! iteration, the identification state between the two). It runs beside the control loop and never blocks it.

use quad_ilc_core::identification::ChunkAssembler;
use quad_ilc_core::learning::{max_norm, Learner};
use quad_ilc_core::maneuver::Maneuver;
use quad_ilc_core::msg::{Event, SetpointSample};
use quad_ilc_kit::{side_pacer, topics, ServiceKit};
use quad_ilc_transport::{mono_ns, Subscriber};
use std::path::Path;
use std::time::Duration;

/// After a resume: the identified learner takes the latest identification
/// state the controller relayed (a nominal learner has none to take).
fn resume_identification(learner: &mut Learner, relayed: &ChunkAssembler) {
    if learner.identifier().is_none() {
        return;
    }
    match relayed.latest() {
        Some((iteration, state)) => match state.validate() {
            Ok(()) => {
                learner.start_model(state);
                let estimates: usize = state.estimates.iter().map(Vec::len).sum();
                tracing::warn!(
                    iteration,
                    estimates,
                    "resumed the identification state of the earlier learner"
                );
            }
            Err(why) => tracing::warn!(%why, "relayed identification state refused"),
        },
        None => {
            tracing::warn!("no complete identification state relayed: the identifier starts afresh")
        }
    }
}

fn drain(learner: &mut Learner, setpoints: &Subscriber<SetpointSample>) -> anyhow::Result<()> {
    while let Some(s) = setpoints.try_recv()? {
        learner.on_sample(&s);
    }
    Ok(())
}

/// Runs the learner until shutdown, starting from the correction in
/// `corrections_file` (a run's corrections.toml) if given.
pub fn run(kit: &ServiceKit, corrections_file: Option<&Path>) -> anyhow::Result<()> {
    let cfg = &kit.cfg;
    let maneuver = Maneuver::design(&cfg.maneuver)?;
    let mut learner = Learner::new(
        cfg.learning.clone(),
        cfg.experiment.schedule(),
        maneuver.period(),
        cfg.controller.axes(),
        cfg.experiment.control_rate_hz,
    )
    .with_safety(cfg.safety.clone(), maneuver.clone());
    if let Some(start) = quad_ilc_kit::corrections::start_from(corrections_file, cfg, &maneuver)? {
        learner.start_from(&start);
    }
    if let Some(path) = corrections_file {
        if let Some(state) = quad_ilc_kit::corrections::load_identification(path)? {
            learner.start_model(&state);
        }
    }
    let corrections = kit.publisher(topics::CORRECTION)?;
    let statuses = kit.publisher(topics::LEARNER_STATUS)?;
    let identification = kit.publisher(topics::IDENTIFICATION)?;
    // Side consumer of the control rate's stream: in real time it reads the
    // set points every SIDE_CADENCE and at each boundary, never woken per tick.
    let setpoints = kit.side_subscriber(topics::SETPOINT)?;
    let periods = kit.subscriber(topics::PERIOD)?;
    // The controller's correction in force: a restarted learner resumes from it,
    // and its identifier from the state the controller relayed.
    let active = kit.subscriber(topics::ACTIVE_CORRECTION)?;
    let relayed = kit.side_subscriber(topics::ACTIVE_IDENTIFICATION)?;
    let mut relayed_state = ChunkAssembler::new();
    kit.wait_for_subscribers(&[(&corrections, 1), (&statuses, 1)])?;
    let cadence = side_pacer(kit.clock())?;
    let mut waiter = kit.waiter();
    let mut latency = kit.latency_log();
    match &cadence {
        Some(pacer) => {
            waiter.attach_pacer(pacer)?;
        }
        None => {
            waiter.attach(&setpoints)?;
        }
    }
    waiter.attach(&periods)?;
    waiter.attach(&active)?;
    tracing::info!(harmonics = cfg.learning.harmonics, "learner running");
    loop {
        if waiter.wait(Duration::from_secs(1))?.shutdown() {
            return Ok(());
        }
        // Its own states come back too: kept, used only on a resume.
        while let Some(chunk) = relayed.try_recv()? {
            relayed_state.push(&chunk);
        }
        while let Some(c) = active.try_recv()? {
            if learner.resume(&c) {
                tracing::warn!(
                    iteration = c.iteration,
                    lambda = c.lambda,
                    "resumed from the correction the controller is flying"
                );
                resume_identification(&mut learner, &relayed_state);
            }
        }
        drain(&mut learner, &setpoints)?;
        while let Some(b) = periods.try_recv()? {
            let received = mono_ns();
            // Every sample of the ended period was sent before its boundary.
            drain(&mut learner, &setpoints)?;
            let verdict = learner.on_period_end(&b);
            let now = mono_ns();
            if let Some(mut c) = verdict.correction {
                c.header.publish_mono_ns = now;
                corrections.send(&c)?;
            }
            for mut chunk in verdict.identification {
                chunk.header.publish_mono_ns = now;
                identification.send(&chunk)?;
            }
            let mut status = verdict.status;
            status.header.publish_mono_ns = now;
            if status.has(Event::Measured) {
                let max = max_norm(&status.coefficient_norms);
                tracing::info!(
                    iteration = status.iteration,
                    lambda = status.lambda,
                    max_norm_m = max,
                    peak_m = status.peak_error_m,
                    "iteration measured"
                );
            }
            if status.has(Event::Discarded) {
                tracing::warn!(
                    period = status.period_index,
                    missing = status.samples_missing,
                    "measurement discarded: too many missing samples"
                );
            }
            statuses.send(&status)?;
            latency.record(&b.header, received, now);
        }
    }
}
