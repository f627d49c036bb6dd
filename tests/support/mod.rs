//! Helpers of the process-level tests: locate the release binaries, give each
//! run its own iceoryx2 prefix and output folder, bound every wait, and kill
//! whatever a test started.
#![allow(missing_docs)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// Folder of the binaries: `$QUAD_ILC_BIN_DIR`, else `target/release` next to
/// the test executable (`target/release/deps/…`).
pub fn bin_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("QUAD_ILC_BIN_DIR") {
        return PathBuf::from(d);
    }
    let exe = std::env::current_exe().expect("test executable");
    let deps = exe.parent().expect("deps dir");
    let dir = deps.parent().expect("profile dir").to_path_buf();
    assert!(
        dir.join("quad-ilc").exists(),
        "binaries not found in {}: run `cargo build --release --workspace` first",
        dir.display()
    );
    dir
}

/// Path of binary `name`.
pub fn bin(name: &str) -> PathBuf {
    bin_dir().join(name)
}

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// A prefix and folder unique to this test run.
pub fn unique(tag: &str) -> (String, PathBuf) {
    let n = COUNTER.fetch_add(1, Ordering::SeqCst);
    let prefix = format!("qtest-{tag}-{}-{n}", std::process::id());
    let dir = std::env::temp_dir().join(&prefix);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    (prefix, dir)
}

/// Writes a config file into `dir`.
pub fn write_config(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write config");
    p
}

/// A child process killed (SIGKILL) when dropped.
#[derive(Debug)]
pub struct Guard(pub Option<Child>);

impl Guard {
    /// Starts `cmd` with piped stdout/stderr.
    pub fn spawn(cmd: &mut Command) -> Self {
        let child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn");
        Guard(Some(child))
    }

    /// Process id.
    pub fn pid(&self) -> u32 {
        self.0.as_ref().expect("running").id()
    }

    /// Waits at most `limit` for the exit; kills and panics on timeout.
    pub fn wait_bounded(&mut self, limit: Duration) -> (ExitStatus, String, String) {
        let mut child = self.0.take().expect("running");
        let start = Instant::now();
        loop {
            if let Some(status) = child.try_wait().expect("try_wait") {
                let out = child.wait_with_output().expect("output");
                return (
                    status,
                    String::from_utf8_lossy(&out.stdout).into_owned(),
                    String::from_utf8_lossy(&out.stderr).into_owned(),
                );
            }
            if start.elapsed() > limit {
                let _ = child.kill();
                let out = child.wait_with_output().expect("output");
                panic!(
                    "process did not exit within {limit:?}; stderr:\n{}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Pids of the processes whose command line mentions `needle` (the run's prefix).
pub fn pids_with(needle: &str) -> Vec<u32> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").expect("/proc").flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if pid == std::process::id() {
            continue;
        }
        if let Ok(cmd) = std::fs::read(entry.path().join("cmdline")) {
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            // A zombie has an empty command line: it is gone.
            if cmd.contains(needle) {
                out.push(pid);
            }
        }
    }
    out
}

/// Waits until no process mentions `needle`, at most `limit`.
pub fn wait_no_processes(needle: &str, limit: Duration) -> Vec<u32> {
    let start = Instant::now();
    loop {
        let pids = pids_with(needle);
        if pids.is_empty() || start.elapsed() > limit {
            return pids;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Files iceoryx2 keeps for services of `prefix` (its default root folder and /dev/shm).
pub fn iceoryx_files(prefix: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for root in ["/tmp/iceoryx2", "/dev/shm"] {
        walk(Path::new(root), prefix, &mut out);
    }
    out
}

fn walk(dir: &Path, needle: &str, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            walk(&p, needle, out);
        } else if let Ok(text) = std::fs::read(&p) {
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            if name.contains(needle)
                || (text.len() < 65536 && String::from_utf8_lossy(&text).contains(needle))
            {
                out.push(p);
            }
        }
    }
}
