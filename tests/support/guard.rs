//! [`Guard`]: a spawned process in a process group of its own, killed with
//! everything it started when the test is done with it.

use crate::lines::Lines;
use crate::procs::{group_members, poll_until};
use nix::sys::signal::{killpg, Signal};
use nix::unistd::Pid;
use std::io::Read;
use std::os::unix::process::CommandExt;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::Duration;

/// How long a killed group may take to disappear.
const GROUP_EXIT: Duration = Duration::from_secs(5);

/// A child process started as the leader of a new process group (its pid is
/// the group id), so that whatever it starts — a launcher's services, a
/// shell's background jobs — is in the group too. Dropping the guard, or a
/// [`Guard::wait_bounded`] that times out, kills the whole group with SIGKILL,
/// reaps the child and waits (bounded) until no member of the group is left.
#[derive(Debug)]
pub struct Guard {
    child: Option<Child>,
    pgid: u32,
}

impl Guard {
    /// Starts `cmd` with piped stdout and stderr.
    pub fn spawn(cmd: &mut Command) -> Self {
        Self::start(cmd.stdout(Stdio::piped()).stderr(Stdio::piped()))
    }

    /// Starts `cmd` with the standard streams it was given.
    pub fn start(cmd: &mut Command) -> Self {
        let child = cmd
            .process_group(0)
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {:?}: {e}", cmd.get_program()));
        let pgid = child.id();
        Guard {
            child: Some(child),
            pgid,
        }
    }

    fn child(&mut self) -> &mut Child {
        self.child
            .as_mut()
            .expect("the process was already waited for")
    }

    /// Process id (also the process group id).
    pub fn pid(&self) -> u32 {
        self.pgid
    }

    /// Sends `sig` to the process (not to its group).
    pub fn signal(&self, sig: Signal) {
        crate::procs::signal(self.pgid, sig);
    }

    /// The exit status if the process has exited, without waiting.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.child().try_wait().expect("try_wait")
    }

    /// The lines of the piped stderr.
    pub fn stderr_lines(&mut self) -> Lines {
        Lines::read(
            self.child()
                .stderr
                .take()
                .expect("stderr piped and not taken"),
        )
    }

    /// Reads the piped stderr up to its first newline, then closes it (as
    /// `… 2>&1 | head -1` does); returns that line.
    pub fn close_stderr_after_first_line(&mut self) -> String {
        let mut pipe = self
            .child()
            .stderr
            .take()
            .expect("stderr piped and not taken");
        let mut line = Vec::new();
        let mut byte = [0u8; 1];
        while let Ok(1) = pipe.read(&mut byte) {
            if byte[0] == b'\n' {
                break;
            }
            line.push(byte[0]);
        }
        drop(pipe);
        String::from_utf8_lossy(&line).into_owned()
    }

    /// The lines of the piped stdout.
    pub fn stdout_lines(&mut self) -> Lines {
        Lines::read(
            self.child()
                .stdout
                .take()
                .expect("stdout piped and not taken"),
        )
    }

    /// Waits at most `limit` for the exit and returns the status with what is
    /// left of the piped stdout and stderr; on timeout kills the group and panics.
    /// A pipe that a surviving member of the group holds open is read for at
    /// most 5 s more: the survivor is left for the test to find.
    pub fn wait_bounded(&mut self, limit: Duration) -> (ExitStatus, String, String) {
        let child = self.child();
        let (stdout, stderr) = (
            read_to_end(child.stdout.take()),
            read_to_end(child.stderr.take()),
        );
        let status = poll_until(limit, Duration::from_millis(10), || self.exited());
        if status.is_none() {
            self.stop();
        }
        self.child = None;
        let text = |rx: mpsc::Receiver<String>| {
            rx.recv_timeout(GROUP_EXIT)
                .unwrap_or_else(|_| "<still open: a process of the group holds it>".into())
        };
        let (stdout, stderr) = (text(stdout), text(stderr));
        match status {
            Some(status) => (status, stdout, stderr),
            None => panic!("process did not exit within {limit:?}; stderr:\n{stderr}"),
        }
    }

    /// Kills the group (SIGKILL), reaps the child and waits until the group is gone.
    pub fn stop(&mut self) {
        // Once the leader is reaped its pid may be reused only when the group is
        // empty too, so the group id still names this group while it has members.
        if self.child.is_some() || !group_members(self.pgid).is_empty() {
            self.kill_group();
        }
        if let Some(mut c) = self.child.take() {
            let _ = c.wait();
        }
        self.wait_group_gone();
    }

    fn kill_group(&self) {
        // The launcher's services live in groups of their own: they are found
        // as descendants first (before their parent dies and init adopts them)
        // and their groups killed too, so nothing of a timed-out test survives.
        let others: Vec<u32> = crate::procs::descendants(self.pgid)
            .into_iter()
            .filter(|&p| p != self.pgid)
            .collect();
        // ESRCH: nothing left in the group.
        let _ = killpg(Pid::from_raw(self.pgid as i32), Signal::SIGKILL);
        for pid in others {
            let _ = killpg(Pid::from_raw(pid as i32), Signal::SIGKILL);
            let _ = nix::sys::signal::kill(Pid::from_raw(pid as i32), Signal::SIGKILL);
        }
    }

    fn wait_group_gone(&self) {
        let gone = poll_until(GROUP_EXIT, Duration::from_millis(10), || {
            group_members(self.pgid).is_empty().then_some(())
        });
        if gone.is_none() {
            // Never panic here: this runs in Drop, maybe while unwinding.
            eprintln!(
                "process group {} still has members {:?} {GROUP_EXIT:?} after SIGKILL",
                self.pgid,
                group_members(self.pgid)
            );
        }
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Reads a pipe to its end in a thread of its own; "" for no pipe.
fn read_to_end(stream: Option<impl Read + Send + 'static>) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut bytes = Vec::new();
        if let Some(mut s) = stream {
            let _ = s.read_to_end(&mut bytes);
        }
        let _ = tx.send(String::from_utf8_lossy(&bytes).into_owned());
    });
    rx
}
