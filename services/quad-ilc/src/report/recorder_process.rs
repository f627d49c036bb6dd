//! The `recorder` process of `quad-ilc launch`: started before the pipeline,
//! followed through the lines it prints on stdout (`ready`, `complete …`,
//! `stopped …`), stopped after the pipeline. `Drop` stops it too.

use crate::supervisor::{find_binary, ChildExit};
use anyhow::Context;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use std::fs::OpenOptions;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// The running recorder.
#[derive(Debug)]
pub struct RecorderProcess {
    child: Child,
    lines: mpsc::Receiver<String>,
    exit: Option<ExitStatus>,
    reported: bool,
    /// The last `complete …`/`stopped …` line.
    pub last_report: Option<String>,
}

impl RecorderProcess {
    /// Starts `recorder` with `args`, stderr appended to `log`.
    pub fn spawn(args: &[String], log: &Path) -> anyhow::Result<Self> {
        let program = find_binary("recorder")?;
        let log_file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .with_context(|| format!("cannot open log file {}", log.display()))?;
        let mut child = Command::new(&program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(log_file)
            .spawn()
            .with_context(|| format!("cannot start recorder ({})", program.display()))?;
        let stdout = child.stdout.take().context("recorder stdout")?;
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Ok(Self {
            child,
            lines,
            exit: None,
            reported: false,
            last_report: None,
        })
    }

    /// The recorder's exit, reported once, without blocking.
    pub fn poll(&mut self) -> Option<ChildExit> {
        if self.exit.is_none() {
            self.exit = self.child.try_wait().ok().flatten();
        }
        match (self.exit, self.reported) {
            (Some(status), false) => {
                self.reported = true;
                Some(ChildExit {
                    name: "recorder".into(),
                    status,
                    abnormal: !status.success(),
                })
            }
            _ => None,
        }
    }

    /// Waits up to `timeout` for a line starting with `word`; false if it
    /// did not come (or the recorder exited) or `give_up` turned true.
    pub fn wait_for(
        &mut self,
        word: &str,
        timeout: Duration,
        give_up: &mut dyn FnMut() -> bool,
    ) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            match self.lines.recv_timeout(Duration::from_millis(20)) {
                Ok(line) => {
                    let hit = line.starts_with(word);
                    self.note(line);
                    if hit {
                        return true;
                    }
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => return false,
                Err(mpsc::RecvTimeoutError::Timeout) => {}
            }
            if Instant::now() >= deadline || give_up() {
                return false;
            }
        }
    }

    fn note(&mut self, line: String) {
        if line.starts_with("complete") || line.starts_with("stopped") {
            self.last_report = Some(line);
        }
    }

    /// SIGTERM, then up to `grace` for it to close its files, then SIGKILL.
    pub fn stop(&mut self, grace: Duration) {
        if self.exit.is_none() {
            self.exit = self.child.try_wait().ok().flatten();
        }
        if self.exit.is_none() {
            if let Ok(pid) = i32::try_from(self.child.id()) {
                let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
            }
            let start = Instant::now();
            while self.exit.is_none() && start.elapsed() < grace {
                std::thread::sleep(Duration::from_millis(10));
                self.exit = self.child.try_wait().ok().flatten();
            }
            if self.exit.is_none() {
                tracing::warn!("recorder did not stop after SIGTERM; sending SIGKILL");
                let _ = self.child.kill();
                self.exit = self.child.wait().ok();
            }
        }
        while let Ok(line) = self.lines.recv_timeout(Duration::from_millis(50)) {
            self.note(line);
        }
    }
}

impl Drop for RecorderProcess {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(5));
    }
}
