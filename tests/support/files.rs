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

/// What every test's folder is named from: `qtest-{tag}-{pid}-{n}`.
const FOLDER_PREFIX: &str = "qtest-";

/// An iceoryx2 prefix unique to this call (tag, test process id, counter) and
/// an empty temporary folder of the same name.
///
/// The folders stay after the test, so a failure's logs and outputs can be
/// read; the first call of each test process removes those of earlier runs
/// ([`remove_stale_folders`]), so the suite leaves only its last run's.
pub fn unique(tag: &str) -> (String, PathBuf) {
    static SWEEP: std::sync::Once = std::sync::Once::new();
    SWEEP.call_once(|| {
        remove_stale_folders(&std::env::temp_dir());
    });
    let n = COUNTER.fetch_add(1, Ordering::SeqCst);
    let prefix = format!("{FOLDER_PREFIX}{tag}-{}-{n}", std::process::id());
    let dir = std::env::temp_dir().join(&prefix);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    // Who ran this test process (cargo): the folder is kept while it runs.
    let parent = std::os::unix::process::parent_id();
    std::fs::write(dir.join(RUN_FILE), parent.to_string()).expect("run file");
    (prefix, dir)
}

/// The file in a test folder with the id of the process that started the
/// test process (`cargo test`, one per run of the suite).
const RUN_FILE: &str = ".test-run";

/// Removes the test folders in `dir` ([`unique`]'s `qtest-{tag}-{pid}-{n}`)
/// of earlier runs: those whose test process has ended and whose run (the
/// process that started it, `cargo test`) has ended too. The folders of the
/// run in progress, of its earlier test binaries included, are kept. Returns
/// how many were removed.
pub fn remove_stale_folders(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(pid) = name.to_str().and_then(folder_pid) else {
            continue;
        };
        let running = |pid: u32| Path::new(&format!("/proc/{pid}")).exists();
        let run = std::fs::read_to_string(entry.path().join(RUN_FILE))
            .ok()
            .and_then(|t| t.trim().parse::<u32>().ok());
        if pid != std::process::id()
            && !running(pid)
            && !run.is_some_and(running)
            && entry.file_type().is_ok_and(|t| t.is_dir())
            && std::fs::remove_dir_all(entry.path()).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

/// The test process id in a folder name of [`unique`], if it is one.
fn folder_pid(name: &str) -> Option<u32> {
    let rest = name.strip_prefix(FOLDER_PREFIX)?;
    let mut fields = rest.rsplit('-');
    fields.next()?.parse::<u32>().ok()?;
    let pid = fields.next()?.parse().ok()?;
    // A tag before the pid, of at least one character.
    fields.next().filter(|t| !t.is_empty())?;
    Some(pid)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_folders_of_finished_test_processes_are_removed() {
        let base = std::env::temp_dir().join(format!("qsweep-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        std::fs::create_dir_all(&base).unwrap();
        // A process that has ended (and been reaped): its pid is free.
        let mut child = Command::new("true").spawn().unwrap();
        child.wait().unwrap();
        let gone = child.id();
        let me = std::process::id();
        let names = [
            format!("qtest-pipeline-{gone}-0"),      // removed
            format!("qtest-closed-stderr-{gone}-3"), // removed: a tag with a dash
            format!("qtest-mine-{me}-1"),            // this process: kept
            "qtest-init-1-0".to_string(),            // pid 1 runs: kept
            format!("qtest-{gone}-0"),               // no tag: not ours, kept
            format!("other-{gone}-0"),               // not ours, kept
            format!("qtest-earlier-{gone}-2"),       // its run goes on: kept
            format!("qtest-old-{gone}-4"),           // its run has ended: removed
        ];
        for n in &names {
            std::fs::create_dir_all(base.join(n).join("logs")).unwrap();
        }
        std::fs::write(base.join(&names[6]).join(RUN_FILE), me.to_string()).unwrap();
        std::fs::write(base.join(&names[7]).join(RUN_FILE), gone.to_string()).unwrap();
        // A file of that name is not a test folder.
        std::fs::write(base.join(format!("qtest-file-{gone}-9")), "x").unwrap();
        assert_eq!(remove_stale_folders(&base), 3);
        let left: Vec<bool> = names.iter().map(|n| base.join(n).exists()).collect();
        assert_eq!(left, [false, false, true, true, true, true, true, false]);
        assert!(base.join(format!("qtest-file-{gone}-9")).exists());
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn folder_names_give_their_process_id() {
        assert_eq!(folder_pid("qtest-bf-rates-27620-0"), Some(27620));
        assert_eq!(folder_pid("qtest-abort-28083-1"), Some(28083));
        assert_eq!(folder_pid("qtest-28083-1"), None);
        assert_eq!(folder_pid("qtest-abort-x-1"), None);
        assert_eq!(folder_pid("qtest-abort-28083-"), None);
        assert_eq!(folder_pid("iceoryx2"), None);
    }
}
