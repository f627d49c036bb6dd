//! The one process supervisor of the project (`quad-ilc launch`, the bench).
//!
//! [`Supervisor::spawn`] starts a child in its own process group, stdout and
//! stderr appended to its log file (or stdout read line by line, see
//! [`ChildSpec::stdout_lines`]); [`Supervisor::pid`] names its pid,
//! [`Supervisor::poll`] reports each exit once, by name and signal, and
//! [`Supervisor::stop`] / [`Supervisor::shutdown`] take children down:
//! SIGTERM to the group, a grace period, then SIGKILL. `Drop` does the same,
//! so no child (nor anything it started) outlives the supervisor.

use anyhow::{bail, Context};
use nix::sys::signal::{killpg, Signal};
use nix::unistd::Pid;
use std::fs::OpenOptions;
use std::io::{BufRead, BufReader};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Grace period of the shutdown run by `Drop`.
pub const DEFAULT_GRACE: Duration = Duration::from_secs(2);

/// Environment variable overriding the directory of the service binaries.
pub const BIN_DIR_ENV: &str = "QUAD_ILC_BIN_DIR";

/// Poll period while waiting for children to exit.
const POLL: Duration = Duration::from_millis(10);

/// How to start one child process.
#[derive(Debug, Clone)]
pub struct ChildSpec {
    /// Name used in reports and by [`Supervisor::pid`] (e.g. `"controller"`).
    pub name: String,
    /// Executable (see [`find_binary`]).
    pub program: PathBuf,
    /// Command-line arguments.
    pub args: Vec<String>,
    /// Extra environment variables.
    pub env: Vec<(String, String)>,
    /// File receiving stderr, and stdout unless `stdout_lines` (appended to,
    /// created if missing).
    pub log_path: PathBuf,
    /// Read stdout line by line ([`Supervisor::next_line`]) instead of logging it.
    pub stdout_lines: bool,
    /// Working folder of the child (created if missing); `None`: the launcher's.
    pub cwd: Option<PathBuf>,
}

impl ChildSpec {
    /// `program args…`, all output appended to `log_path`.
    pub fn new(
        name: impl Into<String>,
        program: PathBuf,
        args: Vec<String>,
        log_path: PathBuf,
    ) -> Self {
        Self {
            name: name.into(),
            program,
            args,
            env: Vec::new(),
            log_path,
            stdout_lines: false,
            cwd: None,
        }
    }
}

/// A child that exited, as reported by [`Supervisor::poll`].
#[derive(Debug, Clone)]
pub struct ChildExit {
    /// The child's [`ChildSpec::name`].
    pub name: String,
    /// How it ended.
    pub status: ExitStatus,
    /// True unless it exited with status 0.
    pub abnormal: bool,
}

impl std::fmt::Display for ChildExit {
    /// "learner exited with status 3", "controller was killed by signal 9 (SIGKILL)".
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let name = &self.name;
        match (self.status.code(), self.status.signal()) {
            (Some(0), _) if !self.abnormal => write!(f, "{name} exited normally (status 0)"),
            (Some(code), _) => write!(f, "{name} exited with status {code}"),
            (None, Some(signal)) => {
                let signal_name = Signal::try_from(signal).map_or("unknown signal", Signal::as_str);
                let core = if self.status.core_dumped() {
                    ", core dumped"
                } else {
                    ""
                };
                write!(
                    f,
                    "{name} was killed by signal {signal} ({signal_name}{core})"
                )
            }
            (None, None) => write!(f, "{name} ended with {:?}", self.status),
        }
    }
}

/// What [`Supervisor::next_line`] got.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Line {
    /// One line of the child's stdout.
    Text(String),
    /// No line within the timeout.
    Timeout,
    /// Stdout is closed (the child exited) or is not read.
    Closed,
}

struct Running {
    name: String,
    child: Child,
    lines: Option<mpsc::Receiver<String>>,
    /// Set once the child has been reaped.
    exit: Option<ExitStatus>,
    /// Set once the exit has been returned by `poll`.
    reported: bool,
}

/// The running children, in start order.
#[derive(Default)]
pub struct Supervisor {
    children: Vec<Running>,
}

impl std::fmt::Debug for Supervisor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut list = f.debug_list();
        for running in &self.children {
            list.entry(&(&running.name, running.child.id(), running.exit));
        }
        list.finish()
    }
}

impl Supervisor {
    /// No children yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Starts every child in order. If one fails to start, the ones already
    /// started are shut down.
    pub fn spawn_all(specs: Vec<ChildSpec>) -> anyhow::Result<Supervisor> {
        // Built up in place: an early return drops it, which stops the others.
        let mut supervisor = Supervisor::new();
        for spec in specs {
            supervisor.spawn(spec)?;
        }
        Ok(supervisor)
    }

    /// Starts one child in a process group of its own; returns its pid.
    pub fn spawn(&mut self, spec: ChildSpec) -> anyhow::Result<u32> {
        let mut child = start(&spec)?;
        let pid = child.id();
        tracing::info!(name = %spec.name, pid, log = %spec.log_path.display(), "started");
        let lines = child.stdout.take().map(|stdout| {
            let (tx, rx) = mpsc::channel();
            std::thread::spawn(move || {
                for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                    if tx.send(line).is_err() {
                        break;
                    }
                }
            });
            rx
        });
        self.children.push(Running {
            name: spec.name,
            child,
            lines,
            exit: None,
            reported: false,
        });
        Ok(pid)
    }

    /// The pid of the child `name` while it has not been reaped.
    pub fn pid(&mut self, name: &str) -> Option<u32> {
        let running = self.children.iter_mut().find(|r| r.name == name)?;
        running.reap();
        running.exit.is_none().then(|| running.child.id())
    }

    /// The names of the children, in start order.
    pub fn names(&self) -> Vec<String> {
        self.children.iter().map(|r| r.name.clone()).collect()
    }

    /// The first child that exited since the last call, without blocking.
    pub fn poll(&mut self) -> Option<ChildExit> {
        for running in &mut self.children {
            running.reap();
            if let (Some(status), false) = (running.exit, running.reported) {
                running.reported = true;
                return Some(ChildExit {
                    name: running.name.clone(),
                    status,
                    abnormal: !status.success(),
                });
            }
        }
        None
    }

    /// Waits up to `limit` for every child to exit by itself; true if they did.
    pub fn wait_all_exited(&mut self, limit: Duration) -> bool {
        let start = Instant::now();
        loop {
            if self.alive(None) == 0 {
                return true;
            }
            if start.elapsed() >= limit {
                return false;
            }
            std::thread::sleep(POLL);
        }
    }

    /// The next line the child `name` printed on stdout, waiting up to `timeout`.
    pub fn next_line(&mut self, name: &str, timeout: Duration) -> Line {
        let Some(rx) = self
            .children
            .iter()
            .find(|r| r.name == name)
            .and_then(|r| r.lines.as_ref())
        else {
            return Line::Closed;
        };
        match rx.recv_timeout(timeout) {
            Ok(line) => Line::Text(line),
            Err(mpsc::RecvTimeoutError::Timeout) => Line::Timeout,
            Err(mpsc::RecvTimeoutError::Disconnected) => Line::Closed,
        }
    }

    /// Stops the children named in `names` together: SIGTERM to their
    /// process groups, up to `grace` for them to exit, then SIGKILL.
    pub fn stop(&mut self, names: &[&str], grace: Duration) {
        let only = Some(names);
        for running in self.selected(only) {
            running.reap();
            if running.exit.is_none() {
                running.signal(Signal::SIGTERM);
            }
        }
        let start = Instant::now();
        while self.alive(only) > 0 && start.elapsed() < grace {
            std::thread::sleep(POLL);
        }
        for running in self.selected(only) {
            if running.exit.is_some() {
                continue;
            }
            tracing::warn!(name = %running.name, ?grace, "did not stop after SIGTERM; sending SIGKILL");
            running.signal(Signal::SIGKILL);
            match running.child.wait() {
                Ok(status) => running.exit = Some(status),
                Err(e) => tracing::warn!(name = %running.name, error = %e, "cannot reap"),
            }
        }
    }

    /// Stops every child (see [`Supervisor::stop`]).
    pub fn shutdown(&mut self, grace: Duration) {
        let names = self.names();
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        self.stop(&names, grace);
    }

    fn selected<'a>(
        &'a mut self,
        only: Option<&'a [&'a str]>,
    ) -> impl Iterator<Item = &'a mut Running> + 'a {
        self.children
            .iter_mut()
            .filter(move |r| only.is_none_or(|names| names.contains(&r.name.as_str())))
    }

    fn alive(&mut self, only: Option<&[&str]>) -> usize {
        let mut alive = 0;
        for running in self.selected(only) {
            running.reap();
            alive += usize::from(running.exit.is_none());
        }
        alive
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        self.shutdown(DEFAULT_GRACE);
    }
}

impl Running {
    /// Records the exit status if the child has exited (never blocks).
    fn reap(&mut self) {
        if self.exit.is_some() {
            return;
        }
        match self.child.try_wait() {
            Ok(status) => self.exit = status,
            Err(e) => tracing::warn!(name = %self.name, error = %e, "cannot query child"),
        }
    }

    /// Signals the child's process group. Only called before the child is
    /// reaped: its pid is still the group's id, not reused by another process.
    fn signal(&self, signal: Signal) {
        let Ok(pid) = i32::try_from(self.child.id()) else {
            return;
        };
        if let Err(e) = killpg(Pid::from_raw(pid), signal) {
            tracing::warn!(name = %self.name, ?signal, error = %e, "cannot signal child");
        }
    }
}

fn start(spec: &ChildSpec) -> anyhow::Result<Child> {
    if let Some(dir) = spec.log_path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create log directory {}", dir.display()))?;
    }
    let open = || {
        OpenOptions::new()
            .create(true)
            .append(true)
            .open(&spec.log_path)
            .with_context(|| format!("cannot open log file {}", spec.log_path.display()))
    };
    let stdout = if spec.stdout_lines {
        Stdio::piped()
    } else {
        open()?.into()
    };
    let mut command = Command::new(&spec.program);
    if let Some(dir) = &spec.cwd {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create the folder {}", dir.display()))?;
        command.current_dir(dir);
    }
    command
        .args(&spec.args)
        .envs(spec.env.iter().map(|(k, v)| (k, v)))
        // Services exit with the launcher (see `quad_ilc_kit::exit_with_parent`).
        .env(quad_ilc_kit::PARENT_PID_ENV, std::process::id().to_string())
        .stdin(Stdio::null())
        .stdout(stdout)
        .stderr(open()?)
        .process_group(0)
        .spawn()
        .with_context(|| format!("cannot start {} ({})", spec.name, spec.program.display()))
}

/// Path of the binary `name`: next to the current executable, or in
/// `$QUAD_ILC_BIN_DIR` if set.
pub fn find_binary(name: &str) -> anyhow::Result<PathBuf> {
    let dir = match std::env::var_os(BIN_DIR_ENV) {
        Some(dir) => PathBuf::from(dir),
        None => {
            let exe = std::env::current_exe().context("cannot locate the quad-ilc executable")?;
            match exe.parent() {
                Some(dir) => dir.to_path_buf(),
                None => bail!("the quad-ilc executable {} has no directory", exe.display()),
            }
        }
    };
    find_binary_in(name, &dir)
}

fn find_binary_in(name: &str, dir: &Path) -> anyhow::Result<PathBuf> {
    let file = format!("{name}{}", std::env::consts::EXE_SUFFIX);
    let mut candidates = vec![dir.join(&file)];
    // Test executables live in target/<profile>/deps, the binaries one up.
    if dir.file_name().is_some_and(|d| d == "deps") {
        if let Some(parent) = dir.parent() {
            candidates.push(parent.join(&file));
        }
    }
    match candidates.into_iter().find(|path| path.is_file()) {
        Some(path) => Ok(path),
        None => bail!(
            "service binary '{name}' not found in {}; build with `cargo build --release --workspace`",
            dir.display()
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nix::sys::signal::kill;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// Bound of every wait for a child.
    const PATIENCE: Duration = Duration::from_secs(10);

    fn scratch_dir() -> PathBuf {
        static N: AtomicUsize = AtomicUsize::new(0);
        let dir = std::env::temp_dir().join(format!(
            "quad-ilc-supervisor-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn sh(name: &str, script: &str, dir: &Path) -> ChildSpec {
        ChildSpec::new(
            name,
            PathBuf::from("/bin/sh"),
            vec!["-c".to_owned(), script.to_owned()],
            dir.join(format!("{name}.log")),
        )
    }

    /// Polls until a child exits, at most PATIENCE.
    fn next_exit(supervisor: &mut Supervisor) -> ChildExit {
        let start = Instant::now();
        loop {
            if let Some(exit) = supervisor.poll() {
                return exit;
            }
            assert!(start.elapsed() < PATIENCE, "no child exited");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn is_gone(pid: u32) -> bool {
        // Reaped children no longer exist (ESRCH).
        kill(Pid::from_raw(pid as i32), None).is_err()
    }

    /// Shuts the one child of `supervisor` down with `patience` and asserts
    /// that `signal` ended it and that it is gone; removes `dir`.
    fn assert_shut_down_by(
        mut supervisor: Supervisor,
        patience: Duration,
        signal: Signal,
        dir: PathBuf,
    ) {
        let pid = supervisor.children[0].child.id();
        supervisor.shutdown(patience);
        let status = supervisor.children[0].exit.expect("reaped");
        assert_eq!(status.signal(), Some(signal as i32));
        assert!(is_gone(pid));
        drop(supervisor);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn exit_status_is_reported_by_name() {
        let dir = scratch_dir();
        let mut supervisor = Supervisor::spawn_all(vec![
            sh("observer", "exec sleep 30", &dir),
            sh("learner", "exit 3", &dir),
        ])
        .unwrap();
        let exit = next_exit(&mut supervisor);
        assert_eq!(exit.name, "learner");
        assert_eq!(exit.status.code(), Some(3));
        assert!(exit.abnormal);
        assert_eq!(exit.to_string(), "learner exited with status 3");
        assert!(supervisor.poll().is_none(), "reported once");
        drop(supervisor);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_clean_exit_is_not_abnormal() {
        let dir = scratch_dir();
        let mut supervisor = Supervisor::spawn_all(vec![sh("plant-sim", "exit 0", &dir)]).unwrap();
        let exit = next_exit(&mut supervisor);
        assert!(!exit.abnormal);
        assert_eq!(exit.to_string(), "plant-sim exited normally (status 0)");
        drop(supervisor);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn sigkill_is_reported() {
        let dir = scratch_dir();
        let mut supervisor =
            Supervisor::spawn_all(vec![sh("controller", "kill -9 $$", &dir)]).unwrap();
        let exit = next_exit(&mut supervisor);
        assert_eq!(exit.name, "controller");
        assert_eq!(exit.status.signal(), Some(9));
        assert!(exit.abnormal);
        assert_eq!(
            exit.to_string(),
            "controller was killed by signal 9 (SIGKILL)"
        );
        drop(supervisor);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn shutdown_terminates_a_sleeping_child() {
        let dir = scratch_dir();
        let supervisor =
            Supervisor::spawn_all(vec![sh("mocap-feed", "exec sleep 30", &dir)]).unwrap();
        assert_shut_down_by(supervisor, PATIENCE, Signal::SIGTERM, dir);
    }

    #[test]
    fn shutdown_kills_a_child_that_ignores_sigterm() {
        let dir = scratch_dir();
        // Ignored signals stay ignored across exec.
        let supervisor = Supervisor::spawn_all(vec![sh(
            "stubborn",
            "trap '' TERM; echo ready; exec sleep 30",
            &dir,
        )])
        .unwrap();
        let log = dir.join("stubborn.log");
        let start = Instant::now();
        while !std::fs::read_to_string(&log).unwrap().contains("ready") {
            assert!(start.elapsed() < PATIENCE, "child did not start");
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_shut_down_by(supervisor, Duration::from_millis(100), Signal::SIGKILL, dir);
    }

    #[test]
    fn drop_takes_children_down() {
        let dir = scratch_dir();
        let supervisor =
            Supervisor::spawn_all(vec![sh("observer", "exec sleep 30", &dir)]).unwrap();
        let pid = supervisor.children[0].child.id();
        drop(supervisor);
        assert!(is_gone(pid));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn output_and_environment_go_to_the_appended_log() {
        let dir = scratch_dir();
        let mut spec = sh(
            "learner",
            "echo out $QUAD_ILC_TEST_VALUE; echo err >&2",
            &dir,
        );
        spec.env
            .push(("QUAD_ILC_TEST_VALUE".to_owned(), "42".to_owned()));
        for _ in 0..2 {
            let mut supervisor = Supervisor::spawn_all(vec![spec.clone()]).unwrap();
            assert!(!next_exit(&mut supervisor).abnormal);
        }
        let log = std::fs::read_to_string(&spec.log_path).unwrap();
        assert_eq!(log.matches("out 42\n").count(), 2, "{log}");
        assert_eq!(log.matches("err\n").count(), 2, "{log}");
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_failed_start_is_an_error_and_stops_the_others() {
        let dir = scratch_dir();
        let mut missing = sh("observer", "", &dir);
        missing.program = dir.join("does-not-exist");
        let err = Supervisor::spawn_all(vec![sh("plant-sim", "exec sleep 30", &dir), missing])
            .unwrap_err();
        assert!(
            format!("{err:#}").contains("cannot start observer"),
            "{err:#}"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn pids_are_named_and_stdout_lines_are_read() {
        let dir = scratch_dir();
        let mut supervisor = Supervisor::new();
        let mut talker = sh(
            "recorder",
            "echo ready; echo complete n=1; exec sleep 30",
            &dir,
        );
        talker.stdout_lines = true;
        let pid = supervisor.spawn(talker).unwrap();
        assert_eq!(supervisor.pid("recorder"), Some(pid));
        assert_eq!(supervisor.pid("nobody"), None);
        assert_eq!(
            supervisor.next_line("recorder", PATIENCE),
            Line::Text("ready".into())
        );
        assert_eq!(
            supervisor.next_line("recorder", PATIENCE),
            Line::Text("complete n=1".into())
        );
        assert_eq!(
            supervisor.next_line("recorder", Duration::from_millis(10)),
            Line::Timeout
        );
        supervisor.stop(&["recorder"], PATIENCE);
        assert_eq!(supervisor.pid("recorder"), None);
        assert_eq!(supervisor.next_line("recorder", PATIENCE), Line::Closed);
        drop(supervisor);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn teardown_reaches_the_whole_process_group() {
        let dir = scratch_dir();
        // The shell starts a grandchild and waits for it.
        let file = dir.join("grandchild.pid");
        let script = format!("sleep 30 & echo $! > {}; wait", file.display());
        let mut supervisor = Supervisor::spawn_all(vec![sh("observer", &script, &dir)]).unwrap();
        let start = Instant::now();
        let grandchild = loop {
            if let Some(pid) = std::fs::read_to_string(&file)
                .ok()
                .and_then(|t| t.trim().parse::<i32>().ok())
            {
                break pid;
            }
            assert!(start.elapsed() < PATIENCE, "no grandchild");
            std::thread::sleep(Duration::from_millis(5));
        };
        supervisor.shutdown(PATIENCE);
        // The grandchild is not ours to reap: wait for it to be gone (or a zombie of init).
        let start = Instant::now();
        while std::fs::read_to_string(format!("/proc/{grandchild}/stat"))
            .is_ok_and(|s| !s.contains(") Z "))
        {
            assert!(start.elapsed() < PATIENCE, "grandchild survived");
            std::thread::sleep(Duration::from_millis(5));
        }
        drop(supervisor);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn binaries_are_found_next_to_the_executable() {
        let dir = scratch_dir();
        std::fs::write(dir.join("observer"), b"").unwrap();
        assert_eq!(
            find_binary_in("observer", &dir).unwrap(),
            dir.join("observer")
        );
        let deps = dir.join("deps");
        std::fs::create_dir_all(&deps).unwrap();
        assert_eq!(
            find_binary_in("observer", &deps).unwrap(),
            dir.join("observer")
        );
        let err = find_binary_in("learner", &dir).unwrap_err().to_string();
        assert!(
            err.starts_with("service binary 'learner' not found in "),
            "{err}"
        );
        assert!(
            err.ends_with("build with `cargo build --release --workspace`"),
            "{err}"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }
}
