//! The processes of a jitter turn: the `robot` binary (the launcher, built by
//! `cargo build --release -p robot`) started in its roles (`sim-plant run`, `operative
//! base|arm`) as the launcher starts them, their output kept for the report, and the CPU
//! mask of the bench's own thread.

use std::io::Read;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How to get the launcher when it is missing.
pub const BUILD_HINT: &str = "build it first: cargo build --release -p robot";

/// The `robot` binary: `--robot-bin` if given, else next to the bench in the same cargo
/// profile folder (a bench runs as `target/<profile>/deps/<name>-<hash>`, the launcher is
/// `target/<profile>/robot`).
pub fn robot_binary(given: Option<&str>) -> Result<PathBuf, String> {
    let path = match given {
        Some(p) => PathBuf::from(p),
        None => {
            let exe = std::env::current_exe().map_err(|e| format!("locating the bench: {e}"))?;
            exe.parent()
                .and_then(Path::parent)
                .map(|profile| profile.join("robot"))
                .ok_or_else(|| format!("no profile folder above {}", exe.display()))?
        }
    };
    if path.is_file() {
        Ok(path)
    } else {
        Err(format!("no launcher at {}: {BUILD_HINT}", path.display()))
    }
}

/// How old a file is (its modification time), for the start line.
pub fn age(path: &Path) -> Option<Duration> {
    std::fs::metadata(path)
        .ok()?
        .modified()
        .ok()?
        .elapsed()
        .ok()
}

/// A child process, SIGTERMed if the bench dies (`PR_SET_PDEATHSIG`, as the launcher
/// does) and killed when dropped while it still runs.
pub struct Child {
    /// What it is, for messages (`sim-plant`, `operative base`).
    pub name: String,
    child: std::process::Child,
    stdout: Option<JoinHandle<String>>,
    stderr: Option<JoinHandle<String>>,
}

/// What a child printed and how it ended.
#[derive(Debug, Default)]
pub struct Output {
    /// Its exit status; `None` when it had to be killed.
    pub status: Option<ExitStatus>,
    /// Its standard output.
    pub stdout: String,
    /// Its standard error.
    pub stderr: String,
}

fn collect(pipe: Option<impl Read + Send + 'static>) -> Option<JoinHandle<String>> {
    pipe.map(|mut p| {
        std::thread::spawn(move || {
            let mut text = String::new();
            let _ = p.read_to_string(&mut text);
            text
        })
    })
}

impl Child {
    /// Starts `exe` with `args`, on every CPU whatever the bench's own thread is pinned to
    /// (the loops pin themselves, as deployed).
    pub fn spawn(exe: &Path, name: &str, args: &[String]) -> Result<Self, String> {
        let mut cmd = Command::new(exe);
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let all = cpu_set(0..online_cpus());
        // SAFETY: prctl and sched_setaffinity are async-signal-safe system calls; the
        // closure only calls them between fork and exec, on a set built before the fork.
        unsafe {
            cmd.pre_exec(move || {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &all);
                Ok(())
            });
        }
        let mut child = cmd
            .spawn()
            .map_err(|e| format!("starting {} {name}: {e}", exe.display()))?;
        Ok(Self {
            name: name.to_owned(),
            stdout: collect(child.stdout.take()),
            stderr: collect(child.stderr.take()),
            child,
        })
    }

    /// Whether it still runs.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Sends SIGTERM (the processes stop their loop, publish a last status and exit).
    pub fn terminate(&self) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.child.id() as i32, libc::SIGTERM);
        }
    }

    /// Waits up to `timeout` for the exit (SIGKILL after it) and returns what it printed.
    pub fn finish(mut self, timeout: Duration) -> Output {
        let start = Instant::now();
        let mut status = None;
        while start.elapsed() < timeout {
            if let Ok(Some(s)) = self.child.try_wait() {
                status = Some(s);
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        if status.is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        let text =
            |h: Option<JoinHandle<String>>| h.and_then(|h| h.join().ok()).unwrap_or_default();
        Output {
            status,
            stdout: text(self.stdout.take()),
            stderr: text(self.stderr.take()),
        }
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        if self.running() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// CPUs online.
pub fn online_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn cpu_set(cpus: impl Iterator<Item = usize>) -> libc::cpu_set_t {
    // SAFETY: cpu_set_t is plain bits: all zeroes is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for c in cpus {
        // SAFETY: CPU_SET only writes bit `c` of the set; `c` is below CPU_SETSIZE (1024)
        // for every CPU this machine has.
        unsafe { libc::CPU_SET(c, &mut set) };
    }
    set
}

/// Pins the calling thread to `cpus` (all online CPUs to undo a pinning); false when the
/// OS refuses.
pub fn pin_current_thread(cpus: impl Iterator<Item = usize>) -> bool {
    let set = cpu_set(cpus);
    // SAFETY: sched_setaffinity(0) on the calling thread with a set that lives across the
    // call and its size.
    unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0 }
}
