//! The one conformance suite of the [`CanBus`] concept, run against every implementation
//! that can run on this machine (`rt-core/tests/can_conformance.rs`): loopback, SocketCAN
//! over a Unix datagram pair, the iceoryx2 sim bus, and the candump text format.
//!
//! Each check takes two connected endpoints `a` and `b` and a `settle` function called
//! between polls while waiting for a frame (a no-op for in-memory buses, a short sleep for
//! the others). Waiting is bounded ([`POLL_ATTEMPTS`]), so a broken bus fails, never hangs.
//! A check returns a [`SuiteFailure`] saying what went wrong.

use super::{CanBus, CanBusError, CanFrame};
use core::fmt;

/// How many times a check polls (calling `settle` in between) before it gives up.
pub const POLL_ATTEMPTS: usize = 2000;

/// What an implementation supports beyond standard data frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Capabilities {
    /// Carries 29-bit identifiers.
    pub extended: bool,
    /// Carries remote (RTR) frames.
    pub remote: bool,
    /// Frames sent back to back in the burst check (must fit the receive queue).
    pub burst: usize,
}

impl Capabilities {
    /// Everything, with a burst of 32 frames.
    pub const FULL: Capabilities = Capabilities {
        extended: true,
        remote: true,
        burst: 32,
    };
}

/// A failed conformance check.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SuiteFailure {
    /// Which check.
    pub check: &'static str,
    /// What happened.
    pub detail: String,
}

impl fmt::Display for SuiteFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "CAN conformance check `{}` failed: {}",
            self.check, self.detail
        )
    }
}

impl std::error::Error for SuiteFailure {}

fn fail(check: &'static str, detail: impl Into<String>) -> SuiteFailure {
    SuiteFailure {
        check,
        detail: detail.into(),
    }
}

/// The frames the suite sends: every DLC 0..=8 with a distinct pattern, the standard id
/// extremes, and (per `caps`) extended ids and remote frames. The trace round-trip test
/// uses the same set.
pub fn test_frames(caps: Capabilities) -> Vec<CanFrame> {
    let mut v = Vec::new();
    for dlc in 0..=8u8 {
        let payload: Vec<u8> = (0..dlc).map(|i| 0xA0 ^ (i * 0x11) ^ dlc).collect();
        v.extend(CanFrame::new(0x100 + u32::from(dlc), &payload));
    }
    v.extend(CanFrame::new(0x000, &[0x00]));
    v.extend(CanFrame::new(0x7FF, &[0xFF; 8]));
    if caps.extended {
        v.extend(CanFrame::new_extended(
            0x1FFF_FFFF,
            &[1, 2, 3, 4, 5, 6, 7, 8],
        ));
        v.extend(CanFrame::new_extended(0x0000_0000, &[]));
        v.extend(CanFrame::new_extended(0x0000_0123, &[0x42]));
    }
    if caps.remote {
        v.extend(CanFrame::new_remote(0x123, false, 0));
        v.extend(CanFrame::new_remote(0x456, false, 8));
        if caps.extended {
            v.extend(CanFrame::new_remote(0x1234_5678, true, 3));
        }
    }
    v
}

/// Polls `bus` until a frame arrives or [`POLL_ATTEMPTS`] polls have passed.
pub fn recv_within<B: CanBus>(
    bus: &mut B,
    settle: &mut impl FnMut(),
) -> Result<Option<CanFrame>, CanBusError> {
    for _ in 0..POLL_ATTEMPTS {
        if let Some(f) = bus.try_recv()? {
            return Ok(Some(f.frame));
        }
        settle();
    }
    Ok(None)
}

fn expect_silent<B: CanBus>(
    check: &'static str,
    who: &str,
    bus: &mut B,
    settle: &mut impl FnMut(),
) -> Result<(), SuiteFailure> {
    for _ in 0..10 {
        settle();
    }
    match bus.try_recv() {
        Ok(None) => Ok(()),
        other => Err(fail(
            check,
            format!("{who}: expected nothing, got {other:?}"),
        )),
    }
}

fn transfer<A: CanBus, B: CanBus>(
    check: &'static str,
    tx: &mut A,
    rx: &mut B,
    frames: &[CanFrame],
    settle: &mut impl FnMut(),
) -> Result<(), SuiteFailure> {
    for f in frames {
        tx.send(f)
            .map_err(|e| fail(check, format!("send {f:?}: {e}")))?;
    }
    for (i, f) in frames.iter().enumerate() {
        match recv_within(rx, settle) {
            Ok(Some(got)) if got == *f => {}
            Ok(Some(got)) => {
                return Err(fail(
                    check,
                    format!("frame {i}: sent {f:?}, received {got:?}"),
                ));
            }
            Ok(None) => return Err(fail(check, format!("frame {i} ({f:?}) never arrived"))),
            Err(e) => return Err(fail(check, format!("receive frame {i}: {e}"))),
        }
    }
    Ok(())
}

/// Nothing to receive on a fresh pair: `try_recv` gives `Ok(None)` on both ends.
pub fn check_empty<A: CanBus, B: CanBus>(
    a: &mut A,
    b: &mut B,
    mut settle: impl FnMut(),
) -> Result<(), SuiteFailure> {
    expect_silent("empty", "a", a, &mut settle)?;
    expect_silent("empty", "b", b, &mut settle)
}

/// Every frame of [`test_frames`] goes from `a` to `b` unchanged, and `a` does not
/// receive its own frames.
pub fn check_frames<A: CanBus, B: CanBus>(
    a: &mut A,
    b: &mut B,
    caps: Capabilities,
    mut settle: impl FnMut(),
) -> Result<(), SuiteFailure> {
    for f in test_frames(caps) {
        transfer("frames", a, b, &[f], &mut settle)?;
    }
    expect_silent("own frames", "a (the sender)", a, &mut settle)
}

/// A burst of `caps.burst` frames arrives complete and in order, in both directions, and
/// neither sender hears itself.
pub fn check_burst<A: CanBus, B: CanBus>(
    a: &mut A,
    b: &mut B,
    caps: Capabilities,
    mut settle: impl FnMut(),
) -> Result<(), SuiteFailure> {
    let burst: Vec<CanFrame> = (0..caps.burst)
        .filter_map(|i| {
            let i = i as u32;
            CanFrame::new(
                0x200 + (i % 0x400),
                &[(i & 0xFF) as u8, (i >> 8) as u8, 0x5A],
            )
        })
        .collect();
    transfer("burst a→b", a, b, &burst, &mut settle)?;
    expect_silent("burst a→b", "a (the sender)", a, &mut settle)?;
    transfer("burst b→a", b, a, &burst, &mut settle)?;
    expect_silent("burst b→a", "b (the sender)", b, &mut settle)
}

/// Traffic both ways at once: frames sent by both ends before either receives arrive at
/// the other end only.
pub fn check_both_directions<A: CanBus, B: CanBus>(
    a: &mut A,
    b: &mut B,
    mut settle: impl FnMut(),
) -> Result<(), SuiteFailure> {
    const CHECK: &str = "both directions";
    let fa = CanFrame::new(0x321, &[0xAA, 0x01]).ok_or_else(|| fail(CHECK, "frame"))?;
    let fb = CanFrame::new(0x322, &[0xBB, 0x02, 0x03]).ok_or_else(|| fail(CHECK, "frame"))?;
    a.send(&fa)
        .map_err(|e| fail(CHECK, format!("a send: {e}")))?;
    b.send(&fb)
        .map_err(|e| fail(CHECK, format!("b send: {e}")))?;
    match recv_within(b, &mut settle) {
        Ok(Some(f)) if f == fa => {}
        other => return Err(fail(CHECK, format!("b expected {fa:?}, got {other:?}"))),
    }
    match recv_within(a, &mut settle) {
        Ok(Some(f)) if f == fb => {}
        other => return Err(fail(CHECK, format!("a expected {fb:?}, got {other:?}"))),
    }
    expect_silent(CHECK, "a", a, &mut settle)?;
    expect_silent(CHECK, "b", b, &mut settle)
}

/// Malformed frames (length 9, standard id above 0x7FF, extended id above 29 bits) are
/// refused with [`CanBusError::Malformed`] and nothing reaches the peer.
pub fn check_malformed<A: CanBus, B: CanBus>(
    a: &mut A,
    b: &mut B,
    mut settle: impl FnMut(),
) -> Result<(), SuiteFailure> {
    const CHECK: &str = "malformed";
    let good = CanFrame::new(0x123, &[1, 2, 3]).ok_or_else(|| fail(CHECK, "frame"))?;
    let bad = [
        CanFrame { len: 9, ..good },
        CanFrame { len: 255, ..good },
        CanFrame { id: 0x800, ..good },
        CanFrame {
            id: 0x2000_0000,
            extended: true,
            ..good
        },
        CanFrame {
            len: 9,
            rtr: true,
            ..good
        },
    ];
    for f in &bad {
        match a.send(f) {
            Err(CanBusError::Malformed) => {}
            other => {
                return Err(fail(
                    CHECK,
                    format!("a.send({f:?}) gave {other:?}, expected Malformed"),
                ));
            }
        }
        match b.send(f) {
            Err(CanBusError::Malformed) => {}
            other => {
                return Err(fail(
                    CHECK,
                    format!("b.send({f:?}) gave {other:?}, expected Malformed"),
                ));
            }
        }
    }
    expect_silent(CHECK, "b", b, &mut settle)?;
    expect_silent(CHECK, "a", a, &mut settle)
}

/// Runs every check on a fresh, connected pair of endpoints.
pub fn run_suite<A: CanBus, B: CanBus>(
    a: &mut A,
    b: &mut B,
    caps: Capabilities,
    mut settle: impl FnMut(),
) -> Result<(), SuiteFailure> {
    check_empty(a, b, &mut settle)?;
    check_frames(a, b, caps, &mut settle)?;
    check_frames(b, a, caps, &mut settle)?;
    check_burst(a, b, caps, &mut settle)?;
    check_both_directions(a, b, &mut settle)?;
    check_malformed(a, b, &mut settle)?;
    check_empty(a, b, &mut settle)
}
