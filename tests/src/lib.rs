//! Helpers for the multi-process system tests: start the controller's processes as
//! deployed (the `robot` binary in its roles), give each test its own robot id, and watch
//! the published frames with timeouts.

use rt_core::services::{self, Ipc, Sub, Topic};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// A robot id unique to this test process and call, so parallel tests never share services.
pub fn unique_robot(tag: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "t{}{}{}",
        tag,
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// A child process of the test, killed (SIGKILL) when dropped.
pub struct Proc {
    /// What it is, for messages.
    pub name: String,
    /// The child.
    pub child: Child,
}

impl Proc {
    /// Starts the `robot` binary `exe` with `args`; its output goes to the test's output.
    pub fn robot(exe: &str, args: &[&str]) -> Self {
        let child = Command::new(exe)
            .args(args)
            .stdin(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("starting robot {args:?}: {e}"));
        Self {
            name: args.join(" "),
            child,
        }
    }

    /// Starts the `robot` binary in an iceoryx2 domain (`ROBUTER_SITE`), its output
    /// (stdout and stderr) written to `log` when given, else to the test's output.
    pub fn robot_in(exe: &str, args: &[&str], site: &str, log: Option<&std::path::Path>) -> Self {
        let mut cmd = Command::new(exe);
        cmd.args(args)
            .env(services::SITE_ENV, site)
            .stdin(Stdio::null());
        if let Some(log) = log {
            let f = std::fs::File::create(log)
                .unwrap_or_else(|e| panic!("creating {}: {e}", log.display()));
            let f2 = f.try_clone().expect("log file handle");
            cmd.stdout(f).stderr(f2);
        }
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("starting robot {args:?} in {site}: {e}"));
        Self {
            name: format!("[{site}] {}", args.join(" ")),
            child,
        }
    }

    /// Sends a signal to the process.
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.child.id() as i32, sig);
        }
    }

    /// Waits for the process to exit, up to `timeout`; its exit code, or `None` on timeout.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<i32> {
        let start = Instant::now();
        while start.elapsed() < timeout {
            if let Ok(Some(st)) = self.child.try_wait() {
                return Some(st.code().unwrap_or(-1));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    /// True while the process runs.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// SIGTERM.
pub const SIGTERM: i32 = 15;
/// SIGKILL.
pub const SIGKILL: i32 = 9;
/// SIGINT (Ctrl-C).
pub const SIGINT: i32 = 2;

/// A test's own iceoryx2 node.
pub fn node(tag: &str) -> iceoryx2::node::Node<Ipc> {
    services::quiet_iceoryx2();
    services::node(&format!("test-{tag}-{}", std::process::id())).expect("test node")
}

/// A test's own iceoryx2 node in a domain (`None`: the default one).
pub fn node_in(tag: &str, domain: &str) -> iceoryx2::node::Node<Ipc> {
    services::quiet_iceoryx2();
    services::node_in(&format!("test-{tag}-{}", std::process::id()), Some(domain))
        .expect("test node")
}

/// Receives every frame on `sub` until `pred` holds for one (returned) or `timeout` passes.
pub fn wait_for<T: Topic>(
    sub: &Sub<T::Frame>,
    timeout: Duration,
    mut pred: impl FnMut(&T::Frame) -> bool,
) -> Option<T::Frame> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        while let Ok(Some(s)) = sub.receive() {
            if pred(s.payload()) {
                return Some(*s.payload());
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    None
}
