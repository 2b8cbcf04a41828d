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
