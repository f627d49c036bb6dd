//! The MAVLink connection: a blocking receiver thread feeding a channel, and
//! sends from the main loop (the `mavlink` crate locks reading and writing
//! separately, so the two never wait for each other).

use anyhow::Context;
use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{MavConnection, MavHeader};
use std::io::ErrorKind;
use std::sync::mpsc::{self, Receiver, TryRecvError};
use std::sync::Arc;
use std::time::{Duration, Instant};

type Conn = mavlink::Connection<MavMessage>;

/// An open MAVLink connection.
pub struct Link {
    conn: Arc<Conn>,
    rx: Receiver<Received>,
    send_errors: u64,
    last_error_log: Option<Instant>,
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link")
            .field("send_errors", &self.send_errors)
            .finish()
    }
}

/// What the receiver thread hands over.
#[derive(Debug)]
pub enum Received {
    /// A parsed message.
    Message(MavHeader, Box<MavMessage>),
    /// The connection ended (TCP closed, serial device gone); no more messages.
    Closed(String),
}

impl Link {
    /// Opens `url` (`udpin:`, `udpout:`, `udpbcast:`, `tcpin:`, `tcpout:`, `serial:`)
    /// and starts the receiver thread.
    pub fn open(url: &str) -> anyhow::Result<Link> {
        let mut conn: Conn = mavlink::connect::<MavMessage>(url)
            .with_context(|| format!("cannot open the MAVLink connection {url}"))?;
        conn.set_allow_recv_any_version(true);
        let conn = Arc::new(conn);
        let (tx, rx) = mpsc::channel();
        let reader = conn.clone();
        std::thread::Builder::new()
            .name("mavlink-rx".into())
            .spawn(move || receive(&reader, &tx))
            .context("cannot start the MAVLink receiver thread")?;
        Ok(Link {
            conn,
            rx,
            send_errors: 0,
            last_error_log: None,
        })
    }

    /// The next received message, without blocking.
    pub fn try_recv(&self) -> Option<Received> {
        match self.rx.try_recv() {
            Ok(r) => Some(r),
            Err(TryRecvError::Empty) => None,
            Err(TryRecvError::Disconnected) => Some(Received::Closed("receiver stopped".into())),
        }
    }

    /// Sends one message; failures are counted and logged at most once a second
    /// (a vehicle that is not listening yet must not stop the bridge).
    pub fn send(&mut self, header: &MavHeader, message: &MavMessage) {
        if let Err(e) = self.conn.send(header, message) {
            self.send_errors += 1;
            let now = Instant::now();
            if self
                .last_error_log
                .is_none_or(|t| now.duration_since(t) > Duration::from_secs(1))
            {
                tracing::warn!(errors = self.send_errors, "MAVLink send failed: {e}");
                self.last_error_log = Some(now);
            }
        }
    }
}

fn receive(conn: &Conn, tx: &mpsc::Sender<Received>) {
    loop {
        match conn.recv() {
            Ok((header, message)) => {
                if tx
                    .send(Received::Message(header, Box::new(message)))
                    .is_err()
                {
                    return;
                }
            }
            // A corrupt or unknown frame: skip it.
            Err(MessageReadError::Parse(_)) => {}
            Err(MessageReadError::Io(e)) => match e.kind() {
                ErrorKind::UnexpectedEof | ErrorKind::BrokenPipe | ErrorKind::NotConnected => {
                    let _ = tx.send(Received::Closed(e.to_string()));
                    return;
                }
                // Timeouts, ICMP "port unreachable" of a UDP peer not up yet, …
                _ => std::thread::sleep(Duration::from_millis(5)),
            },
        }
    }
}
