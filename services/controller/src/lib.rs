//! `controller` (the `run` its binary wires): the flight mission and the
//! high-rate feedback loop (5)–(9) on its set point, p̂ = p*(λt) + p̄(t) while
//! learning.
//!
//! One command per state estimate. Corrections from the learner are handed to
//! the mission, which blends them in over the settle periods. In real time the
//! loop never waits for the learner; in lockstep, at each period boundary, it
//! waits for the learner's verdict on the period that ended (which may carry a
//! correction), exactly as the in-process reference does. Every change of
//! flight phase is published on `mission/status`; operator requests arrive on
//! `operator/command`.

use anyhow::Context;
use quad_ilc_core::config::ClockMode;
use quad_ilc_core::experiment::{ControllerStage, VehicleReport};
use quad_ilc_core::maneuver::Maneuver;
use quad_ilc_core::mission::{OperatorCommand, Phase, PreflightChecks};
use quad_ilc_core::msg::{
    Correction, Header, IdentificationChunk, LearnerStatus, MissionStatus, OperatorRequest,
    PeriodBoundary, SetpointSample, VehicleLink,
};
use quad_ilc_kit::{secs, topics, ServiceKit};
use quad_ilc_transport::{mono_ns, Publisher, Subscriber, Waiter};
use std::path::Path;
use std::time::Duration;

fn drain_corrections(
    stage: &mut ControllerStage,
    corrections: &Subscriber<Correction>,
) -> anyhow::Result<()> {
    while let Some(c) = corrections.try_recv()? {
        if let Err(why) = c.validate() {
            tracing::warn!(iteration = c.iteration, %why, "rejected a malformed correction");
            continue;
        }
        tracing::info!(
            iteration = c.iteration,
            lambda = c.lambda,
            from_period = c.apply_from_period,
            "correction received"
        );
        if let Err(why) = stage.install(&c) {
            tracing::warn!(iteration = c.iteration, %why, "correction refused by the mission");
        }
    }
    Ok(())
}

/// Runs the feedback loop until shutdown, starting from the correction in
/// `corrections` (a run's corrections.toml) if given.
pub fn run(kit: &ServiceKit, corrections_file: Option<&Path>) -> anyhow::Result<()> {
    let cfg = &kit.cfg;
    let clock = kit.clock();
    let maneuver = Maneuver::design(&cfg.maneuver)?;
    let mut stage = ControllerStage::new(cfg, maneuver.clone())?;
    if let Some(path) = corrections_file {
        let start = quad_ilc_kit::corrections::load_start(path, cfg, &maneuver)?.1;
        stage.start_from(&start)?;
    }
    let commands = kit.publisher(topics::COMMAND)?;
    let setpoints = kit.publisher(topics::SETPOINT)?;
    let periods = kit.publisher(topics::PERIOD)?;
    let active = kit.publisher(topics::ACTIVE_CORRECTION)?;
    // The learner's identification state, relayed for a learner that restarts.
    let identification = kit.side_subscriber(topics::IDENTIFICATION)?;
    let active_identification = kit.publisher(topics::ACTIVE_IDENTIFICATION)?;
    let mission_status = kit.publisher(topics::MISSION_STATUS)?;
    // Operator requests and corrections are read after each tick's
    // estimates in real time (side inputs): only the estimates wake the loop.
    let operator = kit.side_subscriber(topics::OPERATOR)?;
    // On hardware the mission waits for the vehicle's own report of armed and
    // OFFBOARD (`mission.require_armed_offboard`) and watches the link.
    let link = matches!(
        cfg.launch.vehicle.as_str(),
        "mavlink-bridge" | "betaflight-bridge"
    )
    .then(|| kit.subscriber(topics::LINK))
    .transpose()?;
    if link.is_some() {
        stage.vehicle(VehicleReport {
            link_healthy: false,
            armed: false,
            offboard: false,
        });
    }
    let estimates = kit.subscriber(topics::ESTIMATE)?;
    let corrections = kit.side_subscriber(topics::CORRECTION)?;
    let statuses = kit.subscriber(topics::LEARNER_STATUS)?;
    // The vehicle and the observer take commands; the learner takes the rest.
    kit.wait_for_subscribers(&[(&commands, 2), (&setpoints, 1), (&periods, 1)])?;
    let mut waiter = kit.waiter();
    let mut latency = kit.latency_log();
    let est_key = waiter.attach_with_deadline(&estimates, secs(cfg.launch.stale_timeout_s))?;
    if clock == ClockMode::Lockstep {
        waiter.attach(&corrections)?;
        waiter.attach(&operator)?;
    }
    // The learner's verdicts wake only the lockstep hand-off, never the loop.
    let status_reactor = kit.transport.reactor()?;
    let mut status_waiter = status_reactor.waiter();
    status_waiter.attach(&statuses)?;
    let side = SideInputs {
        corrections: &corrections,
        identification: (&identification, &active_identification),
        statuses: (clock == ClockMode::RealTime).then_some(&statuses),
        link: link.as_ref(),
        operator: &operator,
        heartbeat_timeout_s: cfg.mavlink.heartbeat_timeout_s,
    };
    tracing::info!(?clock, "controller running");
    let mut stale_reported = false;
    let mut preflight: Option<PreflightChecks> = None;
    let mut rejected = 0u64;
    let mut drops = DropReport::default();
    loop {
        let wake = waiter.wait(Duration::from_secs(1))?;
        if wake.shutdown() {
            drops.finish(&setpoints, &periods, &mission_status);
            return Ok(());
        }
        if wake.missed_deadline(est_key) && clock == ClockMode::RealTime && !stale_reported {
            tracing::warn!("no state estimate for {} s", cfg.launch.stale_timeout_s);
            stale_reported = true;
        }
        // Lockstep reads the side inputs first, as the in-process reference
        // does; real time after this wake's estimates, so they cost the
        // critical path nothing (they take effect one tick later at most).
        if clock == ClockMode::Lockstep {
            side.take(&mut stage)?;
        }
        while let Some(est) = estimates.try_recv()? {
            let received = mono_ns();
            stale_reported = false;
            if !est.is_finite() {
                // The stage falls back on such an estimate; count and report it.
                rejected += 1;
                tracing::warn!(
                    tick = est.header.tick,
                    rejected,
                    "estimate with non-finite values: flying the fallback"
                );
            }
            let at_boundary = stage.begin_tick(&est);
            // Logged when what preflight waits for changes (not per tick).
            let checks = stage.preflight();
            if stage.mission().phase() == Phase::Preflight && preflight != Some(checks) {
                let missing = checks.missing().join(", ");
                tracing::info!(%missing, "preflight: waiting for");
                preflight = Some(checks);
            }
            if let Some(tr) = stage.transition() {
                let m = stage.mission();
                tracing::info!(from = %tr.from, to = %tr.to, reason = %tr.reason, "phase");
                let mut header = Header::new(0, est.header.tick, est.header.time_s, f64::NAN);
                header.publish_mono_ns = mono_ns();
                mission_status.send(&MissionStatus::of(
                    header,
                    &tr,
                    m.abort_reason(),
                    m.outcome(),
                ))?;
            }
            // Lockstep: the boundary goes out, and the learner's verdict on
            // the period comes back, before this tick's command (as in the
            // in-process reference). Real time: after the command.
            if let Some(boundary) = at_boundary.filter(|_| clock == ClockMode::Lockstep) {
                let mut b = boundary;
                b.header.publish_mono_ns = mono_ns();
                periods.send(&b)?;
                if !await_verdict(
                    &mut stage,
                    &mut status_waiter,
                    &statuses,
                    &corrections,
                    b.ended_period,
                    kit.lockstep_timeout(),
                )? {
                    return Ok(());
                }
            }
            let (mut cmd, mut sp) = stage.finish_tick();
            let now = mono_ns();
            cmd.header.publish_mono_ns = now;
            sp.header.publish_mono_ns = now;
            // The critical path first: the command wakes the vehicle.
            commands.send(&cmd)?;
            setpoints.send(&sp)?;
            latency.record(&est.header, received, now);
            if let Some(boundary) = at_boundary.filter(|_| clock == ClockMode::RealTime) {
                let mut b = boundary;
                b.header.publish_mono_ns = mono_ns();
                periods.send(&b)?;
            }
            if at_boundary.is_some() {
                // The correction now in force, for a learner that (re)starts;
                // the relayed identification's history reaches a new learner
                // before it (the learner reads it when the correction arrives).
                active_identification.update_connections()?;
                active.send(&stage.active_correction())?;
            }
            drops.check(&setpoints, &periods, &mission_status);
        }
        if clock == ClockMode::RealTime {
            side.take(&mut stage)?;
        }
    }
}

/// Real time: what the loop did not deliver to a stalled side consumer
/// (`Overflow::Drop` on `setpoint`, `period`, `mission/status`), warned about
/// when it starts and every 10 000 more, and totalled at the end.
#[derive(Debug, Default)]
struct DropReport {
    reported: u64,
}

impl DropReport {
    fn counts(
        setpoints: &Publisher<SetpointSample>,
        periods: &Publisher<PeriodBoundary>,
        mission: &Publisher<MissionStatus>,
    ) -> [u64; 3] {
        [setpoints.dropped(), periods.dropped(), mission.dropped()]
    }

    fn check(
        &mut self,
        setpoints: &Publisher<SetpointSample>,
        periods: &Publisher<PeriodBoundary>,
        mission: &Publisher<MissionStatus>,
    ) {
        let [s, p, m] = Self::counts(setpoints, periods, mission);
        let total = s + p + m;
        if total > 0 && (self.reported == 0 || total >= self.reported + 10_000) {
            tracing::warn!(
                setpoint = s,
                period = p,
                mission_status = m,
                "a side consumer (learner, recorder or launcher) is not keeping up: samples dropped for it, the loop goes on"
            );
            self.reported = total;
        }
    }

    fn finish(
        &self,
        setpoints: &Publisher<SetpointSample>,
        periods: &Publisher<PeriodBoundary>,
        mission: &Publisher<MissionStatus>,
    ) {
        let [s, p, m] = Self::counts(setpoints, periods, mission);
        if s + p + m > 0 {
            tracing::warn!(
                setpoint = s,
                period = p,
                mission_status = m,
                "samples dropped for stalled side consumers over the run"
            );
        }
    }
}

/// The controller's inputs besides the estimates: corrections, the learner's
/// statuses (real time) and identification state (relayed), the vehicle's
/// link (hardware) and operator requests.
struct SideInputs<'a> {
    corrections: &'a Subscriber<Correction>,
    /// The learner's identification chunks, and their relay (latest values).
    identification: (
        &'a Subscriber<IdentificationChunk>,
        &'a Publisher<IdentificationChunk>,
    ),
    /// Read here in real time only (lockstep waits for each verdict).
    statuses: Option<&'a Subscriber<LearnerStatus>>,
    link: Option<&'a Subscriber<VehicleLink>>,
    operator: &'a Subscriber<OperatorRequest>,
    heartbeat_timeout_s: f64,
}

impl SideInputs<'_> {
    fn take(&self, stage: &mut ControllerStage) -> anyhow::Result<()> {
        drain_corrections(stage, self.corrections)?;
        let (chunks, relay) = self.identification;
        while let Some(c) = chunks.try_recv()? {
            relay.send(&c)?;
        }
        if let Some(statuses) = self.statuses {
            while let Some(s) = statuses.try_recv()? {
                stage.on_status(&s);
            }
        }
        if let Some(link) = self.link {
            while let Some(l) = link.try_recv()? {
                stage.vehicle(VehicleReport {
                    link_healthy: l.heartbeat_age_s >= 0.0
                        && l.heartbeat_age_s < self.heartbeat_timeout_s,
                    armed: l.armed == 1,
                    offboard: l.offboard == 1,
                });
            }
        }
        while let Some(r) = self.operator.try_recv()? {
            let command = OperatorCommand::of(&r);
            tracing::info!(?command, "operator request");
            stage.operator(command);
        }
        Ok(())
    }
}

/// Lockstep: waits for the learner's status on `period`; installs the correction
/// published with it. Returns false on shutdown.
fn await_verdict(
    stage: &mut ControllerStage,
    waiter: &mut Waiter<'_, '_>,
    statuses: &Subscriber<LearnerStatus>,
    corrections: &Subscriber<Correction>,
    period: u64,
    timeout: Duration,
) -> anyhow::Result<bool> {
    let verdict = waiter
        .wait_for(statuses, timeout, |s| s.period_index == period)
        .with_context(|| format!("no learner verdict on period {period}"))?;
    let Some(verdict) = verdict else {
        return Ok(false);
    };
    stage.on_status(&verdict);
    // The learner publishes a correction before the status that announces it.
    drain_corrections(stage, corrections)?;
    Ok(true)
}
