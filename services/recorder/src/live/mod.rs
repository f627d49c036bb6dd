//! The live view: a Foxglove WebSocket server (`[launch] live`, `quad-ilc
//! launch --live`) in the recorder process, fed from the samples it records.
//!
//! The recorder hands each ordered sample to [`LiveView::offer`], which keeps
//! what a viewer needs and passes it on through a bounded queue without ever
//! waiting: when the queue is full the sample is dropped and counted. A
//! thread of its own encodes and publishes to the WebSocket server
//! ([`ws`]: the Foxglove WebSocket protocol v1), which queues per client and
//! drops messages for, then disconnects, a client that does not keep up. The
//! control loop never waits for a viewer, in lockstep or in real time.
//!
//! | topic | schema | rate |
//! |---|---|---|
//! | `/vehicle/pose` | `foxglove.PoseInFrame` | the recording's pose ticks (`[recording] pose_rate_hz`, default 50 Hz) |
//! | `/setpoint/pose` | `foxglove.PoseInFrame` | 50 Hz |
//! | `/setpoint` | `quad_ilc.SetpointSample` (tracking error and its norm, phase, λ) | 50 Hz |
//! | `/learner/status` | `quad_ilc.LearnerStatus` (coefficient norms per harmonic) | one per period |
//! | `/correction` | `quad_ilc.Correction` | one per update |
//! | `/tf` | `foxglove.FrameTransform` (`world` → `vehicle`, `world` → `setpoint`) | 50 Hz |
//! | `/scene` | `foxglove.SceneUpdate` | the nominal path at once to every new subscriber; set-point path and vehicle trail of the last period and the error vector at 10 Hz |
//!
//! The pose, sample, status and correction messages are the bytes the
//! recording holds for the same tick (same encoding, same log time), so a
//! live client and `recording.mcap` agree to the bit.

pub mod ws;

use crate::mcap_out::{ns_of, FRAME};
use crate::proto::{self, DESCRIPTORS, POSE_IN_FRAME};
use crate::{RecordError, Recorded};
use fg::schemas::{
    line_primitive::Type as LineType, Color, FrameTransform, LinePrimitive, Point3, Quaternion,
    SceneEntity, SceneUpdate, Timestamp, Vector3,
};
use fg::Encode;
use foxglove_sdk as fg;
use prost::Message;
use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;

/// Rate of the pose, sample and transform channels, Hz.
pub const POSE_RATE_HZ: f64 = 50.0;
/// Rate of the scene's moving entities, Hz.
pub const SCENE_RATE_HZ: f64 = 10.0;
/// Depth of the queue between the recorder and the live thread, samples.
const QUEUE: usize = 4096;
/// Default address of `--live` without one: loopback only.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// What the live view needs to know of the run.
#[derive(Debug, Clone)]
pub struct LiveMeta {
    /// Control rate, Hz.
    pub control_rate_hz: f64,
    /// Nominal period T at λ = 1, s.
    pub nominal_period_s: f64,
    /// One period of p*, m.
    pub nominal_path: Vec<[f64; 3]>,
    /// Real time: the monotonic-clock stamps are kept (lockstep: zeroed, as
    /// in the recording).
    pub wall_clock: bool,
    /// The recording's pose ticks (`[recording] pose_rate_hz`): every this
    /// many ticks; 0 (no poses recorded): [`POSE_RATE_HZ`].
    pub pose_every: u64,
}

enum Item {
    Sample(Recorded),
}

/// A running live view (module documentation).
pub struct LiveView {
    tx: Option<SyncSender<Item>>,
    worker: Option<JoinHandle<()>>,
    server: Option<Arc<ws::Server>>,
    port: u16,
    every: u64,
    scene_every: u64,
    wall_clock: bool,
    dropped: Arc<AtomicU64>,
}

impl std::fmt::Debug for LiveView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveView")
            .field("port", &self.port)
            .finish()
    }
}

/// The channels, in the order of their ids.
const VEHICLE_POSE: u32 = 0;
const SETPOINT_POSE: u32 = 1;
const SETPOINT: u32 = 2;
const STATUS: u32 = 3;
const CORRECTION: u32 = 4;
const TF: u32 = 5;
const SCENE: u32 = 6;

fn sdk_schema<T: Encode>(topic: &str) -> ws::ChannelSpec {
    let s = T::get_schema().expect("Foxglove schemas carry their descriptors");
    ws::ChannelSpec {
        topic: topic.into(),
        schema_name: s.name,
        schema: s.data.into_owned(),
    }
}

fn ours(topic: &str, schema: &str) -> ws::ChannelSpec {
    ws::ChannelSpec {
        topic: topic.into(),
        schema_name: schema.into(),
        schema: DESCRIPTORS.to_vec(),
    }
}

/// The advertised channels (module documentation), ids in order.
pub fn channels() -> Vec<ws::ChannelSpec> {
    vec![
        ours("/vehicle/pose", POSE_IN_FRAME),
        ours("/setpoint/pose", POSE_IN_FRAME),
        ours("/setpoint", "quad_ilc.SetpointSample"),
        ours("/learner/status", "quad_ilc.LearnerStatus"),
        ours("/correction", "quad_ilc.Correction"),
        sdk_schema::<FrameTransform>("/tf"),
        sdk_schema::<SceneUpdate>("/scene"),
    ]
}

fn encoded<T: Encode>(m: &T) -> Vec<u8> {
    let mut buf = Vec::new();
    m.encode(&mut buf).expect("a Vec grows");
    buf
}

fn point(p: [f64; 3]) -> Point3 {
    Point3 {
        x: p[0],
        y: p[1],
        z: p[2],
    }
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

fn line(points: Vec<Point3>, thickness: f64, c: Option<Color>) -> LinePrimitive {
    LinePrimitive {
        r#type: LineType::LineStrip as i32,
        thickness,
        scale_invariant: true,
        points,
        color: c,
        ..Default::default()
    }
}

fn entity(id: &str, time_ns: u64, lines: Vec<LinePrimitive>) -> SceneEntity {
    SceneEntity {
        timestamp: Some(Timestamp::new(
            (time_ns / 1_000_000_000) as u32,
            (time_ns % 1_000_000_000) as u32,
        )),
        frame_id: FRAME.into(),
        id: id.into(),
        lines,
        ..Default::default()
    }
}

impl LiveView {
    /// Serves the live view on `addr` (`host:port`; port 0: any free one).
    /// Fails at once if the address cannot be bound.
    pub fn start(addr: &str, meta: &LiveMeta) -> Result<Self, RecordError> {
        let sock: SocketAddr = addr
            .parse()
            .map_err(|_| RecordError::Format(format!("launch.live: {addr:?} is not host:port")))?;
        let nominal = SceneUpdate {
            deletions: Vec::new(),
            entities: vec![entity(
                "nominal",
                0,
                vec![line(
                    meta.nominal_path.iter().map(|p| point(*p)).collect(),
                    2.0,
                    color(0.1, 0.1, 0.1, 0.8),
                )],
            )],
        };
        let server = ws::Server::start(sock, "quad-ilc", &channels()).map_err(|e| {
            RecordError::Format(format!("launch.live: cannot serve on {addr}: {e}"))
        })?;
        // A client that connects mid-run gets the nominal path at once.
        server.latch(SCENE, 0, &encoded(&nominal));
        let server = Arc::new(server);
        let port = server.local_addr().port();
        let (tx, rx) = sync_channel(QUEUE);
        let every = match meta.pose_every {
            0 => (meta.control_rate_hz / POSE_RATE_HZ).round().max(1.0) as u64,
            n => n,
        };
        let scene_every = (meta.control_rate_hz / SCENE_RATE_HZ).round().max(1.0) as u64;
        let state = Worker {
            server: server.clone(),
            meta: meta.clone(),
            every,
            scene_every,
            trail: VecDeque::new(),
            setpoints: VecDeque::new(),
            last_error: None,
            lambda: 1.0,
        };
        let worker = std::thread::Builder::new()
            .name("live-view".into())
            .spawn(move || state.run(rx))
            .map_err(|e| RecordError::Format(format!("live view thread: {e}")))?;
        Ok(Self {
            tx: Some(tx),
            worker: Some(worker),
            server: Some(server),
            port,
            every,
            scene_every,
            wall_clock: meta.wall_clock,
            dropped: Arc::new(AtomicU64::new(0)),
        })
    }

    /// The port it serves on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Samples dropped because the live thread was behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Offers a recorded sample; never waits (module documentation).
    pub fn offer(&self, r: &Recorded) {
        let tick = r.tick();
        let wanted = match r {
            Recorded::State(_) => tick.is_multiple_of(self.every),
            Recorded::Setpoint(_) => {
                tick.is_multiple_of(self.every) || tick.is_multiple_of(self.scene_every)
            }
            Recorded::Status(_) | Recorded::Correction(_) => true,
            _ => false,
        };
        if !wanted {
            return;
        }
        let r = if self.wall_clock {
            *r
        } else {
            r.without_wall_clock()
        };
        if let Some(tx) = &self.tx {
            match tx.try_send(Item::Sample(r)) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                    self.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    /// Stops the server and the thread; returns the samples dropped.
    pub fn stop(mut self) -> u64 {
        self.shutdown();
        self.dropped()
    }

    fn shutdown(&mut self) {
        self.tx.take();
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
        if let Some(s) = self.server.take() {
            if let Ok(s) = Arc::try_unwrap(s) {
                s.stop();
            }
        }
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        self.shutdown();
    }
}

struct Worker {
    server: Arc<ws::Server>,
    meta: LiveMeta,
    every: u64,
    scene_every: u64,
    /// Vehicle positions of the last period: (time s, position).
    trail: VecDeque<(f64, [f64; 3])>,
    /// Set points of the last period.
    setpoints: VecDeque<(f64, [f64; 3])>,
    /// Nominal and measured position of the last set-point sample.
    last_error: Option<([f64; 3], [f64; 3])>,
    /// λ of the last set-point sample.
    lambda: f64,
}

impl Worker {
    fn run(mut self, rx: Receiver<Item>) {
        let mut buf = Vec::with_capacity(512);
        for Item::Sample(r) in rx {
            self.publish(&r, &mut buf);
        }
    }

    /// The log time of `tick`, ns: the recording's.
    fn log_time(&self, tick: u64) -> u64 {
        ns_of(tick as f64 / self.meta.control_rate_hz)
    }

    #[allow(clippy::too_many_arguments)]
    fn pose(
        &self,
        channel: u32,
        tick: u64,
        time_s: f64,
        p: [f64; 3],
        q: [f64; 4],
        buf: &mut Vec<u8>,
    ) {
        buf.clear();
        Message::encode(&proto::pose_in_frame(ns_of(time_s), FRAME, p, q), buf)
            .expect("a Vec grows");
        self.server.publish(channel, self.log_time(tick), buf);
    }

    fn transform(&self, child: &str, tick: u64, p: [f64; 3], q: [f64; 4]) {
        let ns = self.log_time(tick);
        let tf = FrameTransform {
            timestamp: Some(Timestamp::new(
                (ns / 1_000_000_000) as u32,
                (ns % 1_000_000_000) as u32,
            )),
            parent_frame_id: FRAME.into(),
            child_frame_id: child.into(),
            translation: Some(Vector3 {
                x: p[0],
                y: p[1],
                z: p[2],
            }),
            rotation: Some(Quaternion {
                w: q[0],
                x: q[1],
                y: q[2],
                z: q[3],
            }),
        };
        self.server.publish(TF, ns, &encoded(&tf));
    }

    /// Keeps one period (at the current λ) of `points`.
    fn keep(points: &mut VecDeque<(f64, [f64; 3])>, t: f64, p: [f64; 3], period: f64) {
        points.push_back((t, p));
        while points.front().is_some_and(|(t0, _)| t - t0 > period) {
            points.pop_front();
        }
    }

    fn publish(&mut self, r: &Recorded, buf: &mut Vec<u8>) {
        let tick = r.tick();
        let on_pose = tick.is_multiple_of(self.every);
        let ns = self.log_time(tick);
        match r {
            Recorded::State(s) if on_pose => {
                let t = s.header.time_s;
                self.pose(VEHICLE_POSE, tick, t, s.position, s.attitude, buf);
                self.transform("vehicle", tick, s.position, s.attitude);
                let period = self.meta.nominal_period_s / self.lambda;
                Self::keep(&mut self.trail, t, s.position, period);
            }
            Recorded::Setpoint(s) => {
                let t = s.header.time_s;
                if on_pose {
                    let id = [1.0, 0.0, 0.0, 0.0];
                    self.pose(SETPOINT_POSE, tick, t, s.setpoint_position, id, buf);
                    self.transform("setpoint", tick, s.setpoint_position, id);
                    buf.clear();
                    proto::encode(r, buf);
                    self.server.publish(SETPOINT, ns, buf);
                    if s.lambda > 1e-3 {
                        self.lambda = s.lambda;
                    }
                    let period = self.meta.nominal_period_s / self.lambda;
                    Self::keep(&mut self.setpoints, t, s.setpoint_position, period);
                    if s.measured_valid == 1 {
                        self.last_error = Some((s.nominal_position, s.measured_position));
                    }
                }
                if tick.is_multiple_of(self.scene_every) {
                    self.scene(tick);
                }
            }
            Recorded::Status(_) => {
                buf.clear();
                proto::encode(r, buf);
                self.server.publish(STATUS, ns, buf);
            }
            Recorded::Correction(_) => {
                buf.clear();
                proto::encode(r, buf);
                self.server.publish(CORRECTION, ns, buf);
            }
            _ => {}
        }
    }

    fn scene(&self, tick: u64) {
        let ns = self.log_time(tick);
        let pts = |q: &VecDeque<(f64, [f64; 3])>| q.iter().map(|(_, p)| point(*p)).collect();
        let mut entities = vec![
            entity(
                "setpoint_path",
                ns,
                vec![line(
                    pts(&self.setpoints),
                    2.0,
                    color(0.12, 0.35, 0.85, 0.9),
                )],
            ),
            entity(
                "vehicle_trail",
                ns,
                vec![line(pts(&self.trail), 3.0, color(0.85, 0.15, 0.15, 0.9))],
            ),
        ];
        if let Some((nominal, measured)) = self.last_error {
            entities.push(entity(
                "error",
                ns,
                vec![line(
                    vec![point(nominal), point(measured)],
                    5.0,
                    color(1.0, 0.55, 0.0, 1.0),
                )],
            ));
        }
        let update = SceneUpdate {
            deletions: Vec::new(),
            entities,
        };
        self.server.publish(SCENE, ns, &encoded(&update));
    }
}
