//! Paths: the binaries under test, a fresh prefix and folder per run, config
//! files, and the files iceoryx2 keeps for a prefix.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicU32, Ordering};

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

/// `quad-ilc launch --config CONFIG --out OUT --prefix PREFIX`.
pub fn launch_cmd(config: &Path, out: &Path, prefix: &str) -> Command {
    let mut c = Command::new(bin("quad-ilc"));
    c.args(["launch", "--config"])
        .arg(config)
        .arg("--out")
        .arg(out)
        .args(["--prefix", prefix]);
    c
}

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// An iceoryx2 prefix unique to this call (tag, test process id, counter) and
/// an empty temporary folder of the same name.
pub fn unique(tag: &str) -> (String, PathBuf) {
    let n = COUNTER.fetch_add(1, Ordering::SeqCst);
    let prefix = format!("qtest-{tag}-{}-{n}", std::process::id());
    let dir = std::env::temp_dir().join(&prefix);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    (prefix, dir)
}

/// [`unique`], with the configuration `text` written into the folder as
/// `config.toml`: (prefix, folder, config file).
pub fn unique_with_config(tag: &str, text: &str) -> (String, PathBuf, PathBuf) {
    let (prefix, dir) = unique(tag);
    let config = write_config(&dir, "config.toml", text);
    (prefix, dir, config)
}

/// Runs `cmd` to its end and asserts that it succeeded (its stderr in the
/// message); returns its output.
pub fn run_ok(cmd: &mut Command) -> Output {
    let output = cmd.output().expect("the command starts");
    assert!(
        output.status.success(),
        "{cmd:?} failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

/// The command `quad-ilc simulate --config <config> --out <out>`.
pub fn simulate_cmd(config: &Path, out: &Path) -> Command {
    let mut cmd = Command::new(bin("quad-ilc"));
    cmd.args(["simulate", "--config"])
        .arg(config)
        .arg("--out")
        .arg(out);
    cmd
}

/// Runs the binary `name` with `--config <config>` and `args` to its end.
pub fn run_with_config(name: &str, config: &Path, args: &[&str]) -> Output {
    Command::new(bin(name))
        .arg("--config")
        .arg(config)
        .args(args)
        .output()
        .expect("the binary starts")
}

/// Writes a config file into `dir`.
pub fn write_config(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write config");
    p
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

/// `quad-ilc ctl REQUEST --prefix PREFIX --wait WAIT_S`: an operator request to
/// a running launch, which returns once the mission acknowledged it (bounded
/// by `--wait`). Returns its output.
pub fn ctl(request: &str, prefix: &str, wait_s: u32) -> Output {
    Command::new(bin("quad-ilc"))
        .args(["ctl", request, "--prefix", prefix, "--wait"])
        .arg(wait_s.to_string())
        .output()
        .expect("quad-ilc ctl starts")
}
