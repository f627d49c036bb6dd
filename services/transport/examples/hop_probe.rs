//! Where the time of one paced iceoryx2 hop goes: a sender process publishes
//! a `Command` every period (timerfd-paced) and a receiver process wakes on
//! it; both stamp each step with `CLOCK_MONOTONIC`. Prints the median and
//! p99 of each step. A measurement, never an assertion.
//!
//! ```sh
//! cargo run --release -p quad-ilc-transport --example hop_probe -- --rate 200 --seconds 5 --wake waitset
//! taskset -c 0 target/release/examples/hop_probe --wake listener   # both on one core
//! ```
//!
//! `--wake waitset`: the receiver blocks in an iceoryx2 `WaitSet` (epoll) as
//! the services' `Waiter` does; `--wake listener`: in the listener's own
//! blocking wait (one socket receive, no epoll). Raw iceoryx2 ports with the
//! default service settings, so the figures are iceoryx2's, not this crate's.

use iceoryx2::prelude::*;
use quad_ilc_core::msg::{Command, Header};
use quad_ilc_transport::{mono_ns, Pacer, Reactor};
use std::io::Write;
use std::time::Duration;

fn arg(args: &[String], flag: &str, default: &str) -> String {
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1))
        .cloned()
        .unwrap_or_else(|| default.to_owned())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let rate: f64 = arg(&args, "--rate", "200").parse()?;
    let seconds: f64 = arg(&args, "--seconds", "5").parse()?;
    let wake = arg(&args, "--wake", "waitset");
    let role = arg(&args, "--role", "parent");
    let prefix = arg(
        &args,
        "--prefix",
        &format!("qilc-probe-{}", std::process::id()),
    );
    let n = (rate * seconds) as u64;
    match role.as_str() {
        "sender" => sender(&prefix, rate, n),
        "receiver" => receiver(&prefix, &wake, n),
        _ => parent(&prefix, rate, seconds, &wake),
    }
}

fn parent(
    prefix: &str,
    rate: f64,
    seconds: f64,
    wake: &str,
) -> Result<(), Box<dyn std::error::Error>> {
    let exe = std::env::current_exe()?;
    let spawn = |role: &str| {
        std::process::Command::new(&exe)
            .args([
                "--role",
                role,
                "--prefix",
                prefix,
                "--rate",
                &rate.to_string(),
                "--seconds",
                &seconds.to_string(),
                "--wake",
                wake,
            ])
            .stdout(std::process::Stdio::piped())
            .spawn()
    };
    let receiver = spawn("receiver")?;
    std::thread::sleep(Duration::from_millis(300));
    let sender = spawn("sender")?;
    let s = String::from_utf8(sender.wait_with_output()?.stdout)?;
    let r = String::from_utf8(receiver.wait_with_output()?.stdout)?;
    let parse = |text: &str| -> std::collections::BTreeMap<u64, Vec<u64>> {
        text.lines()
            .filter_map(|l| {
                let v: Vec<u64> = l.split(',').filter_map(|x| x.parse().ok()).collect();
                (v.len() > 1).then(|| (v[0], v[1..].to_vec()))
            })
            .collect()
    };
    let (s, r) = (parse(&s), parse(&r));
    let mut steps: Vec<(&str, Vec<f64>)> = [
        "send (loan, write, deliver)",
        "notify",
        "sent → woken",
        "woken → drained",
        "drained → received",
        "one way (publish → received)",
    ]
    .iter()
    .map(|n| (*n, Vec::new()))
    .collect();
    for (seq, sv) in &s {
        let Some(rv) = r.get(seq) else { continue };
        let d = |a: u64, b: u64| b.saturating_sub(a) as f64 / 1e3;
        let (t0, t1, t2) = (sv[0], sv[1], sv[2]);
        let (t3, t4, t5) = (rv[0], rv[1], rv[2]);
        for (i, v) in [
            d(t0, t1),
            d(t1, t2),
            d(t2, t3),
            d(t3, t4),
            d(t4, t5),
            d(t0, t5),
        ]
        .into_iter()
        .enumerate()
        {
            steps[i].1.push(v);
        }
    }
    println!(
        "hop probe: {rate} Hz, {seconds} s, wake by {wake}: {} hops",
        steps[0].1.len()
    );
    for (name, mut v) in steps {
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            v.get(((v.len() as f64 - 1.0) * p) as usize)
                .copied()
                .unwrap_or(0.0)
        };
        println!("  {name:32} p50 {:7.1} µs   p99 {:7.1} µs", q(0.5), q(0.99));
    }
    Ok(())
}

type PubSub =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, Command, ()>;
type Event = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

/// A node and the probe's two services (data and event) on `prefix`.
fn open(prefix: &str) -> Result<(Node<ipc::Service>, PubSub, Event), Box<dyn std::error::Error>> {
    let node = NodeBuilder::new().create::<ipc::Service>()?;
    let service = node
        .service_builder(&format!("{prefix}/raw").as_str().try_into()?)
        .publish_subscribe::<Command>()
        .open_or_create()?;
    let event = node
        .service_builder(&format!("{prefix}/raw.event").as_str().try_into()?)
        .event()
        .open_or_create()?;
    Ok((node, service, event))
}

fn sender(prefix: &str, rate: f64, n: u64) -> Result<(), Box<dyn std::error::Error>> {
    let (_node, service, event) = open(prefix)?;
    let publisher = service.publisher_builder().create()?;
    let notifier = event.notifier_builder().create()?;
    let pacer = Pacer::new(Duration::from_secs_f64(1.0 / rate))?;
    let reactor = Reactor::new()?;
    let mut waiter = reactor.waiter();
    waiter.attach_pacer(&pacer)?;
    // Let the receiver connect.
    for _ in 0..(rate as u64 / 5).max(1) {
        waiter.wait(Duration::from_secs(1))?;
    }
    let mut out = String::new();
    for seq in 0..n {
        if waiter.wait(Duration::from_secs(1))?.shutdown() {
            break;
        }
        let t0 = mono_ns();
        let sample = publisher.loan_uninit()?;
        let sample = sample.write_payload(Command {
            header: Header::new(seq, seq, 0.0, 0.0),
            ..Command::default()
        });
        sample.send()?;
        let t1 = mono_ns();
        notifier.notify()?;
        let t2 = mono_ns();
        out.push_str(&format!("{seq},{t0},{t1},{t2}\n"));
    }
    std::io::stdout().write_all(out.as_bytes())?;
    Ok(())
}

fn receiver(prefix: &str, wake: &str, n: u64) -> Result<(), Box<dyn std::error::Error>> {
    let (_node, service, event) = open(prefix)?;
    let subscriber = service.subscriber_builder().create()?;
    let listener = event.listener_builder().create()?;
    let waitset = WaitSetBuilder::new().create::<ipc::Service>()?;
    let _guard = (wake == "waitset")
        .then(|| waitset.attach_notification(&listener))
        .transpose()?;
    let mut out = String::new();
    let mut got = 0;
    let end = std::time::Instant::now() + Duration::from_secs_f64(n as f64 / 10.0 + 10.0);
    while got < n && std::time::Instant::now() < end {
        let (t3, t4) = match wake {
            "listener" => {
                let mut t3 = 0;
                listener.timed_wait(
                    |_| {
                        if t3 == 0 {
                            t3 = mono_ns();
                        }
                    },
                    Duration::from_millis(200),
                )?;
                if t3 == 0 {
                    continue;
                }
                (t3, mono_ns())
            }
            _ => {
                let mut t3 = 0;
                waitset.wait_and_process_once_with_timeout(
                    |_| {
                        t3 = mono_ns();
                        CallbackProgression::Continue
                    },
                    Duration::from_millis(200),
                )?;
                if t3 == 0 {
                    continue;
                }
                listener.try_wait(|_| {})?;
                (t3, mono_ns())
            }
        };
        while let Some(sample) = subscriber.receive()? {
            let t5 = mono_ns();
            out.push_str(&format!("{},{t3},{t4},{t5}\n", sample.header.seq));
            got += 1;
        }
    }
    std::io::stdout().write_all(out.as_bytes())?;
    Ok(())
}
