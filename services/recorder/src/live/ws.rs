//! A server of the Foxglove WebSocket protocol, version 1
//! (`foxglove.websocket.v1`, github.com/foxglove/ws-protocol; also accepted
//! under its newer name `foxglove.sdk.v1`, the same messages): what
//! Foxglove, Lichtblick and PlotJuggler's Foxglove-bridge client connect to.
//!
//! On connect a client gets `serverInfo` and one `advertise` with every
//! channel (protobuf, the schema inline as a base64 FileDescriptorSet); it
//! `subscribe`s and `unsubscribe`s; every message of a subscribed channel
//! reaches it as a binary `messageData` frame (opcode 1, subscription id,
//! log time, payload). A channel may have a latched message, sent to each
//! client at once when it subscribes (the static scene).
//!
//! Each client has its own thread and a bounded queue. [`Server::publish`]
//! never waits: a full queue drops the message for that client (counted);
//! a client whose socket accepts nothing for [`WRITE_TIMEOUT`] is
//! disconnected. Nothing a client does reaches the publisher.

use base64::Engine as _;
use serde::Deserialize;
use std::collections::HashMap;
use std::io::ErrorKind;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;
use tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tungstenite::{Message, WebSocket};

/// The subprotocols accepted, newest name last (the wire format is the same).
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.websocket.v1", "foxglove.sdk.v1"];
/// Messages queued per client before new ones are dropped for it.
pub const CLIENT_QUEUE: usize = 1024;
/// A client whose socket takes nothing for this long is disconnected.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(2);
/// Most clients served at once; more are refused at the handshake.
pub const MAX_CLIENTS: usize = 16;
/// How long a client thread waits for outgoing messages between reads.
const POLL: Duration = Duration::from_millis(10);

/// A channel as advertised.
#[derive(Debug, Clone)]
pub struct ChannelSpec {
    /// Topic, e.g. `/vehicle/pose`.
    pub topic: String,
    /// Schema name, e.g. `foxglove.PoseInFrame`.
    pub schema_name: String,
    /// The FileDescriptorSet defining it.
    pub schema: Vec<u8>,
}

struct Outgoing {
    channel: u32,
    log_time: u64,
    payload: Arc<Vec<u8>>,
}

struct ClientSlot {
    tx: SyncSender<Outgoing>,
    /// Channels this client subscribed to (kept by its thread).
    subscribed: Arc<Mutex<Vec<u32>>>,
    alive: Arc<AtomicBool>,
}

/// A latched message: log time, payload.
type Latched = (u64, Arc<Vec<u8>>);

struct Shared {
    advertise: String,
    server_info: String,
    clients: Mutex<Vec<ClientSlot>>,
    latched: Mutex<HashMap<u32, Latched>>,
    dropped: AtomicU64,
    stop: AtomicBool,
}

/// A running server.
pub struct Server {
    shared: Arc<Shared>,
    addr: SocketAddr,
    acceptor: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for Server {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Server").field("addr", &self.addr).finish()
    }
}

#[derive(Deserialize)]
#[serde(tag = "op", rename_all = "camelCase")]
enum ClientOp {
    Subscribe {
        subscriptions: Vec<Subscription>,
    },
    Unsubscribe {
        #[serde(rename = "subscriptionIds")]
        subscription_ids: Vec<u32>,
    },
    #[serde(other)]
    Other,
}

#[derive(Deserialize)]
struct Subscription {
    id: u32,
    #[serde(rename = "channelId")]
    channel_id: u32,
}

impl Server {
    /// Binds `addr` and serves `channels` (their ids are their indices).
    pub fn start(addr: SocketAddr, name: &str, channels: &[ChannelSpec]) -> std::io::Result<Self> {
        let listener = TcpListener::bind(addr)?;
        let addr = listener.local_addr()?;
        let b64 = base64::engine::general_purpose::STANDARD;
        let advertise = serde_json::json!({
            "op": "advertise",
            "channels": channels.iter().enumerate().map(|(id, c)| serde_json::json!({
                "id": id,
                "topic": c.topic,
                "encoding": "protobuf",
                "schemaName": c.schema_name,
                "schema": b64.encode(&c.schema),
                "schemaEncoding": "protobuf",
            })).collect::<Vec<_>>(),
        })
        .to_string();
        let server_info = serde_json::json!({
            "op": "serverInfo",
            "name": name,
            "capabilities": [],
            "supportedEncodings": [],
            "metadata": {},
            "sessionId": format!("{}", std::process::id()),
        })
        .to_string();
        let shared = Arc::new(Shared {
            advertise,
            server_info,
            clients: Mutex::new(Vec::new()),
            latched: Mutex::new(HashMap::new()),
            dropped: AtomicU64::new(0),
            stop: AtomicBool::new(false),
        });
        // Non-blocking accept, polled, so that stop() ends the thread.
        listener.set_nonblocking(true)?;
        let s = shared.clone();
        let acceptor = std::thread::Builder::new()
            .name("live-accept".into())
            .spawn(move || accept_loop(listener, s))?;
        Ok(Self {
            shared,
            addr,
            acceptor: Some(acceptor),
        })
    }

    /// The address bound (its port, for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Clients connected now.
    pub fn client_count(&self) -> usize {
        let mut clients = self.shared.clients.lock().expect("not poisoned");
        clients.retain(|c| c.alive.load(Ordering::Relaxed));
        clients.len()
    }

    /// Messages dropped for clients that were behind.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// Sends `payload` on `channel` to every client subscribed to it; never waits.
    pub fn publish(&self, channel: u32, log_time: u64, payload: &[u8]) {
        let mut clients = self.shared.clients.lock().expect("not poisoned");
        clients.retain(|c| c.alive.load(Ordering::Relaxed));
        let mut shared_payload: Option<Arc<Vec<u8>>> = None;
        for c in clients.iter() {
            if !c
                .subscribed
                .lock()
                .expect("not poisoned")
                .contains(&channel)
            {
                continue;
            }
            let payload = shared_payload
                .get_or_insert_with(|| Arc::new(payload.to_vec()))
                .clone();
            match c.tx.try_send(Outgoing {
                channel,
                log_time,
                payload,
            }) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                    self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    /// Keeps `payload` as `channel`'s latched message: every client that
    /// subscribes to it from now on gets it first.
    pub fn latch(&self, channel: u32, log_time: u64, payload: &[u8]) {
        self.shared
            .latched
            .lock()
            .expect("not poisoned")
            .insert(channel, (log_time, Arc::new(payload.to_vec())));
    }

    /// Closes every connection and stops accepting.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(a) = self.acceptor.take() {
            let _ = a.join();
        }
        // Dropping the senders ends each client thread.
        self.shared.clients.lock().expect("not poisoned").clear();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn accept_loop(listener: TcpListener, shared: Arc<Shared>) {
    while !shared.stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, peer)) => {
                let connected = {
                    let mut clients = shared.clients.lock().expect("not poisoned");
                    clients.retain(|c| c.alive.load(Ordering::Relaxed));
                    clients.len()
                };
                if connected >= MAX_CLIENTS {
                    tracing::warn!(%peer, "live view: {MAX_CLIENTS} clients already, refused");
                    drop(stream);
                    continue;
                }
                let s = shared.clone();
                let _ = std::thread::Builder::new()
                    .name("live-client".into())
                    .spawn(move || {
                        if let Err(e) = serve_client(stream, &s) {
                            tracing::info!(%peer, "live view: a client left: {e}");
                        }
                    });
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => {
                tracing::warn!("live view: accept failed: {e}");
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    }
}

fn handshake(stream: TcpStream) -> Result<WebSocket<TcpStream>, String> {
    let callback = |req: &Request, mut res: Response| -> Result<Response, ErrorResponse> {
        let offered: Vec<String> = req
            .headers()
            .get_all("sec-websocket-protocol")
            .iter()
            .flat_map(|h| h.to_str().unwrap_or_default().split(','))
            .map(|s| s.trim().to_string())
            .collect();
        let Some(chosen) = SUBPROTOCOLS
            .iter()
            .rev()
            .find(|p| offered.iter().any(|o| o == *p))
        else {
            let mut e = ErrorResponse::new(Some(format!(
                "expected the subprotocol {}",
                SUBPROTOCOLS.join(" or ")
            )));
            *e.status_mut() = tungstenite::http::StatusCode::BAD_REQUEST;
            return Err(e);
        };
        res.headers_mut().insert(
            "sec-websocket-protocol",
            tungstenite::http::HeaderValue::from_static(chosen),
        );
        Ok(res)
    };
    stream.set_nonblocking(false).map_err(|e| e.to_string())?;
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .map_err(|e| e.to_string())?;
    tungstenite::accept_hdr(stream, callback).map_err(|e| e.to_string())
}

fn serve_client(stream: TcpStream, shared: &Arc<Shared>) -> Result<(), String> {
    let mut ws = handshake(stream)?;
    let sock = ws.get_ref();
    sock.set_read_timeout(Some(Duration::from_millis(1)))
        .map_err(|e| e.to_string())?;
    sock.set_write_timeout(Some(WRITE_TIMEOUT))
        .map_err(|e| e.to_string())?;
    let _ = sock.set_nodelay(true);
    let (tx, rx) = sync_channel::<Outgoing>(CLIENT_QUEUE);
    let subscribed = Arc::new(Mutex::new(Vec::new()));
    let alive = Arc::new(AtomicBool::new(true));
    shared
        .clients
        .lock()
        .expect("not poisoned")
        .push(ClientSlot {
            tx,
            subscribed: subscribed.clone(),
            alive: alive.clone(),
        });
    let result = client_loop(&mut ws, shared, &rx, &subscribed);
    alive.store(false, Ordering::Relaxed);
    let _ = ws.close(None);
    let _ = ws.flush();
    result
}

fn frame(sub: u32, log_time: u64, payload: &[u8]) -> Message {
    let mut f = Vec::with_capacity(13 + payload.len());
    f.push(1u8);
    f.extend_from_slice(&sub.to_le_bytes());
    f.extend_from_slice(&log_time.to_le_bytes());
    f.extend_from_slice(payload);
    Message::binary(f)
}

fn client_loop(
    ws: &mut WebSocket<TcpStream>,
    shared: &Arc<Shared>,
    rx: &Receiver<Outgoing>,
    subscribed: &Arc<Mutex<Vec<u32>>>,
) -> Result<(), String> {
    let e = |e: tungstenite::Error| e.to_string();
    ws.send(Message::text(shared.server_info.clone()))
        .map_err(e)?;
    ws.send(Message::text(shared.advertise.clone()))
        .map_err(e)?;
    // channel id → subscription id
    let mut subs: HashMap<u32, u32> = HashMap::new();
    loop {
        // Whatever the client asked.
        match ws.read() {
            Ok(Message::Text(t)) => {
                match serde_json::from_str::<ClientOp>(t.as_str()) {
                    Ok(ClientOp::Subscribe { subscriptions }) => {
                        for s in subscriptions {
                            subs.insert(s.channel_id, s.id);
                            let latched = shared
                                .latched
                                .lock()
                                .expect("not poisoned")
                                .get(&s.channel_id)
                                .cloned();
                            if let Some((t, p)) = latched {
                                ws.write(frame(s.id, t, &p)).map_err(e)?;
                            }
                        }
                    }
                    Ok(ClientOp::Unsubscribe { subscription_ids }) => {
                        subs.retain(|_, sub| !subscription_ids.contains(sub));
                    }
                    Ok(ClientOp::Other) | Err(_) => {}
                }
                *subscribed.lock().expect("not poisoned") = subs.keys().copied().collect();
                ws.flush().map_err(e)?;
            }
            Ok(Message::Close(_)) => return Ok(()),
            Ok(_) => {}
            Err(tungstenite::Error::Io(io))
                if matches!(io.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(err) => return Err(err.to_string()),
        }
        // What is queued for it.
        match rx.recv_timeout(POLL) {
            Ok(first) => {
                let mut next = Some(first);
                while let Some(m) = next {
                    if let Some(&sub) = subs.get(&m.channel) {
                        ws.write(frame(sub, m.log_time, &m.payload)).map_err(e)?;
                    }
                    next = rx.try_recv().ok();
                }
                ws.flush().map_err(e)?;
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return Ok(()),
        }
        if shared.stop.load(Ordering::Relaxed) {
            return Ok(());
        }
    }
}
