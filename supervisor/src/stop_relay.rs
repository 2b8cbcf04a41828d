//! The stop relay: an always-open e-stop path that `robot estop|stop|reset` only signals.
//!
//! A stop tool started from a shell pays for its own start-up before its first command
//! goes out: fork/exec, then an iceoryx2 node and two publishers (several ms of file and
//! shared-memory work, at normal priority until the tool has raised itself). The relay
//! is a thread of a long-running process (`robot sim`'s launcher) at SCHED_FIFO that holds
//! those ports open, with the state subscribers that show the command taken. It listens
//! on an abstract Unix socket named after the robot ([`socket_name`]; the kernel removes
//! it with the process, so a killed launcher leaves nothing that blocks a restart). The
//! tool connects, writes one request line and reads two answer lines:
//!
//! ```text
//! tool  → relay   estop <start_ns>          (stop | reset; start_ns: CLOCK_MONOTONIC)
//! relay → tool    sent <first_send_ns>      (right after the first publish)
//! relay → tool    seen <base_ns|-> <arm_ns|->
//! ```
//!
//! Times count from the tool's `start_ns`, as [`StopSender::send_until_seen`] counts
//! them. A tool that finds no relay, or has no `sent` line by the time its own ports are
//! open (it opens them while it waits; [`request`] itself gives up after
//! [`SENT_TIMEOUT`] and returns `None`), publishes the command itself, so the stop works
//! with or without `robot sim`, and a hung relay costs no more than those ports' opening.

use crate::console::{StopKind, StopSeen, StopSender};
use anyhow::{Context, Result, bail};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixListener, UnixStream};
use std::time::Duration;

/// How long the relay waits for a connected tool's request line.
pub const ACK_TIMEOUT: Duration = Duration::from_millis(100);

/// A relay that has not said `sent` within this is taken as absent or hung: [`request`]
/// returns `None`. The relay answers within a millisecond at SCHED_FIFO, under a CPU hog
/// too.
pub const SENT_TIMEOUT: Duration = Duration::from_millis(20);

/// The abstract socket name of `robot`'s stop relay (no file: Linux abstract namespace).
pub fn socket_name(robot: &str) -> String {
    format!("robuter/{robot}/stop-relay")
}

fn address(robot: &str) -> std::io::Result<SocketAddr> {
    SocketAddr::from_abstract_name(socket_name(robot).as_bytes())
}

fn kind_word(kind: StopKind) -> &'static str {
    match kind {
        StopKind::Estop => "estop",
        StopKind::Stop => "stop",
        StopKind::Reset => "reset",
    }
}

/// One request line: the command and the tool's start (CLOCK_MONOTONIC ns).
fn parse_request(line: &str) -> Option<(StopKind, u64)> {
    let mut w = line.split_ascii_whitespace();
    let kind = match w.next()? {
        "estop" => StopKind::Estop,
        "stop" => StopKind::Stop,
        "reset" => StopKind::Reset,
        _ => return None,
    };
    let start = w.next()?.parse().ok()?;
    w.next().is_none().then_some((kind, start))
}

/// The `seen` line's figures.
fn parse_seen(line: &str) -> Option<(Option<u64>, Option<u64>)> {
    let mut w = line.split_ascii_whitespace();
    if w.next()? != "seen" {
        return None;
    }
    let one = |s: &str| -> Option<Option<u64>> {
        if s == "-" {
            Some(None)
        } else {
            s.parse().ok().map(Some)
        }
    };
    let base = one(w.next()?)?;
    let arm = one(w.next()?)?;
    w.next().is_none().then_some((base, arm))
}

/// A bound relay socket; [`StopRelay::serve`] runs the relay on the calling thread.
pub struct StopRelay {
    listener: UnixListener,
    robot: String,
}

impl StopRelay {
    /// Binds `robot`'s relay socket; an error when another process already relays for
    /// that robot id (or abstract sockets are unavailable).
    pub fn bind(robot: &str) -> Result<Self> {
        let listener = UnixListener::bind_addr(&address(robot)?).with_context(|| {
            format!(
                "binding the stop relay's socket @{} (another `robot sim` for this robot id?)",
                socket_name(robot)
            )
        })?;
        Ok(Self {
            listener,
            robot: robot.to_owned(),
        })
    }

    /// Opens the ports (command publishers and state subscribers) and answers requests
    /// one after the other, until the process ends; an error only when the ports cannot
    /// be opened. Call it on a thread of its own, raised to SCHED_FIFO first.
    pub fn serve(self, timeout: Duration) -> Result<()> {
        let mut sender = StopSender::open_watching(&self.robot)?;
        for conn in self.listener.incoming() {
            let Ok(conn) = conn else { continue };
            if let Err(e) = answer(&mut sender, conn, timeout) {
                eprintln!("stop relay: {e:#}");
            }
        }
        Ok(())
    }
}

fn answer(sender: &mut StopSender, conn: UnixStream, timeout: Duration) -> Result<()> {
    // A client that connects and says nothing must not hold the relay.
    conn.set_read_timeout(Some(ACK_TIMEOUT))?;
    let mut line = String::new();
    BufReader::new(&conn)
        .take(128)
        .read_line(&mut line)
        .context("reading a request")?;
    let Some((kind, start_ns)) = parse_request(&line) else {
        bail!("malformed request {line:?}");
    };
    let mut out = &conn;
    let seen = sender.send_until_seen_then(kind, start_ns, timeout, |first_send_ns| {
        // The tool may have gone (Ctrl-C): the command goes out all the same.
        let _ = writeln!(out, "sent {first_send_ns}");
    })?;
    let f = |n: Option<u64>| n.map_or("-".to_owned(), |n| n.to_string());
    let _ = writeln!(out, "seen {} {}", f(seen.base_ns), f(seen.arm_ns));
    Ok(())
}

/// Asks `robot`'s relay to send `kind` (`start_ns`: the tool's start), calling `on_sent`
/// with the relay's first-send time as soon as it says `sent`; `None` when no
/// relay answered within [`SENT_TIMEOUT`] (none listens, or it is hung), so the caller
/// sends the command itself. Waits for the `seen` line up to `timeout` plus a margin.
pub fn request(
    robot: &str,
    kind: StopKind,
    start_ns: u64,
    timeout: Duration,
    on_sent: &mut dyn FnMut(u64),
) -> Result<Option<StopSeen>> {
    let Ok(addr) = address(robot) else {
        return Ok(None);
    };
    let Ok(mut conn) = UnixStream::connect_addr(&addr) else {
        return Ok(None);
    };
    conn.set_write_timeout(Some(SENT_TIMEOUT))?;
    if writeln!(conn, "{} {start_ns}", kind_word(kind)).is_err() {
        return Ok(None);
    }
    conn.set_read_timeout(Some(SENT_TIMEOUT))?;
    let mut lines = BufReader::new(&conn);
    let mut line = String::new();
    let first_send_ns = match lines.read_line(&mut line) {
        Ok(n) if n > 0 => match line.trim().strip_prefix("sent ").map(str::parse::<u64>) {
            Some(Ok(n)) => n,
            _ => return Ok(None),
        },
        _ => return Ok(None),
    };
    on_sent(first_send_ns);
    // From here the command is out: what is left is waiting for the layers to show it.
    conn.set_read_timeout(Some(timeout + Duration::from_secs(1)))?;
    line.clear();
    lines
        .read_line(&mut line)
        .context("the stop relay sent the command but gave no answer")?;
    let (base_ns, arm_ns) = parse_seen(line.trim())
        .with_context(|| format!("the stop relay's answer {line:?} is malformed"))?;
    Ok(Some(StopSeen {
        base_ns,
        arm_ns,
        first_send_ns,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_and_answers_parse_and_refuse_junk() {
        assert_eq!(parse_request("estop 12\n"), Some((StopKind::Estop, 12)));
        assert_eq!(parse_request("reset 0"), Some((StopKind::Reset, 0)));
        assert_eq!(parse_request("stop 5 6"), None);
        assert_eq!(parse_request("go 5"), None);
        assert_eq!(parse_request("estop -1"), None);
        assert_eq!(parse_request(""), None);
        assert_eq!(parse_seen("seen 1 -"), Some((Some(1), None)));
        assert_eq!(parse_seen("seen - 2"), Some((None, Some(2))));
        assert_eq!(parse_seen("seen 1"), None);
        assert_eq!(parse_seen("sent 1 2"), None);
    }

    /// An e-stop request to `robot`'s relay, as the tool makes it.
    fn ask(robot: &str) -> Option<StopSeen> {
        request(
            robot,
            StopKind::Estop,
            0,
            Duration::from_millis(10),
            &mut |_| {},
        )
        .unwrap()
    }

    #[test]
    fn no_relay_means_the_tool_sends_itself() {
        assert!(ask(&format!("no-relay-{}", std::process::id())).is_none());
    }

    #[test]
    fn a_relay_that_never_answers_is_passed_over_within_the_sent_timeout() {
        let robot = format!("mute-relay-{}", std::process::id());
        // Bound but never served: connect succeeds (the backlog), no `sent` line comes.
        let _mute = StopRelay::bind(&robot).unwrap();
        let asked = std::time::Instant::now();
        assert!(ask(&robot).is_none());
        // SENT_TIMEOUT (20 ms) and a margin for a loaded machine; the old 100 ms wait fails.
        assert!(
            asked.elapsed() < Duration::from_millis(90),
            "passed over after {:?}",
            asked.elapsed()
        );
        // A second relay for the same robot id is refused with the reason.
        let e = StopRelay::bind(&robot).err().expect("a second bind fails");
        assert!(format!("{e:#}").contains("another `robot sim`"), "{e:#}");
    }
}
