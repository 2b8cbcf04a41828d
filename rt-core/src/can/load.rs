//! CAN bus load of the map at the configured loop rates, and the send dividers the
//! operative loops use, computed from one formula so the two cannot drift apart.
//!
//! Frame length is the worst case with bit stuffing, from Davis, Burns, Bril and Lukkien,
//! "Controller Area Network (CAN) schedulability analysis: Refuted, revisited and revised",
//! Real-Time Systems 35(3), 2007, eq. (3): `C = (g + 8n + 13 + ⌊(g + 8n − 1) / 4⌋) τ_bit`
//! with `g = 34` for standard and `g = 54` for extended identifiers, `n` data bytes. That
//! is `47 + 8n + ⌊(34 + 8n − 1)/4⌋` bits for a standard frame (135 bits for 8 bytes) and
//! `67 + 8n + ⌊(54 + 8n − 1)/4⌋` for an extended one (160 bits for 8 bytes), the 3-bit
//! interframe space included.
//!
//! Rates: a message of an operative loop can only go out on that loop's ticks, so a
//! message with cycle time `T` on a loop at `f` Hz is sent every `N = ⌈f·T⌉`-th cycle
//! ([`loop_divider`]) and its rate is `f / N` (a 2 ms message: 500 Hz on a 1 kHz loop,
//! every cycle = 300 Hz on a 300 Hz loop). The card's answer to a loop message follows at
//! the same rate. Messages on a card's own timer go at `1 / T`.

use super::map::{LoopKind, MESSAGES, MessageDef};
use core::fmt;
use thiserror::Error;

/// Worst-case length on the wire of a data frame with `dlc` bytes, bit stuffing included.
pub const fn frame_bits(dlc: u8, extended: bool) -> u32 {
    let n = if dlc > 8 { 8 } else { dlc as u32 };
    if extended {
        67 + 8 * n + (54 + 8 * n - 1) / 4
    } else {
        47 + 8 * n + (34 + 8 * n - 1) / 4
    }
}

/// Send every N-th cycle of a loop at `loop_hz` so that a message goes out no faster than
/// its cycle time: `N = ⌈loop_hz × cycle_time⌉`, at least 1.
///
/// The operative loops use this, and [`bus_load`] computes with it.
pub fn loop_divider(msg: &MessageDef, loop_hz: f64) -> u32 {
    if !(loop_hz.is_finite() && loop_hz > 0.0) || msg.cycle_time_ms == 0 {
        return 1;
    }
    // A small tolerance keeps an exact product (1000 Hz × 2 ms = 2) from rounding up to 3.
    let n = (loop_hz * f64::from(msg.cycle_time_ms) / 1000.0 - 1e-9).ceil();
    n.clamp(1.0, f64::from(u32::MAX)) as u32
}

/// Frames per second of a message with the base loop at `base_hz` and the arm loop at
/// `arm_hz` (0 when its loop's rate is not positive).
pub fn message_rate_hz(msg: &MessageDef, base_hz: f64, arm_hz: f64) -> f64 {
    let loop_hz = match msg.loop_ {
        LoopKind::Base => base_hz,
        LoopKind::Arm => arm_hz,
        LoopKind::Timer => {
            return if msg.cycle_time_ms == 0 {
                0.0
            } else {
                1000.0 / f64::from(msg.cycle_time_ms)
            };
        }
    };
    if !(loop_hz.is_finite() && loop_hz > 0.0) {
        return 0.0;
    }
    loop_hz / f64::from(loop_divider(msg, loop_hz))
}

/// One message's share of the bus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusLoadRow {
    /// Message name.
    pub name: &'static str,
    /// CAN id.
    pub id: u32,
    /// Data length (bytes).
    pub dlc: u8,
    /// Frames per second.
    pub rate_hz: f64,
    /// Worst-case frame length (bits).
    pub bits: u32,
    /// `rate_hz × bits`.
    pub bits_per_s: f64,
}

/// The bus load of the whole map at given loop rates.
#[derive(Debug, Clone, PartialEq)]
pub struct BusLoad {
    /// Bus bit rate (bit/s).
    pub bitrate: u32,
    /// Base loop rate used (Hz).
    pub base_hz: f64,
    /// Arm loop rate used (Hz).
    pub arm_hz: f64,
    /// One row per message of the map, in DBC order.
    pub rows: Vec<BusLoadRow>,
    /// Sum of the rows (bit/s).
    pub total_bits_per_s: f64,
    /// `total_bits_per_s / bitrate` (1.0 = saturated).
    pub load: f64,
}

/// Why a bus load was refused.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum BusLoadError {
    /// The load exceeds the allowed fraction of the bit rate.
    #[error("CAN bus load {:.1} % exceeds the allowed {:.1} %", load * 100.0, max * 100.0)]
    TooHigh {
        /// Computed load (fraction).
        load: f64,
        /// Allowed load (fraction).
        max: f64,
    },
    /// The bit rate is zero.
    #[error("CAN bit rate is zero")]
    ZeroBitrate,
}

/// The worst-case load of every message of the map on a bus at `bitrate` bit/s, with the
/// base loop at `base_hz` and the arm loop at `arm_hz`.
pub fn bus_load(bitrate: u32, base_hz: f64, arm_hz: f64) -> BusLoad {
    let rows: Vec<BusLoadRow> = MESSAGES
        .iter()
        .map(|m| {
            let rate_hz = message_rate_hz(m, base_hz, arm_hz);
            let bits = frame_bits(m.dlc, false);
            BusLoadRow {
                name: m.name,
                id: m.id,
                dlc: m.dlc,
                rate_hz,
                bits,
                bits_per_s: rate_hz * f64::from(bits),
            }
        })
        .collect();
    let total_bits_per_s = rows.iter().map(|r| r.bits_per_s).sum();
    let load = if bitrate == 0 {
        f64::INFINITY
    } else {
        total_bits_per_s / f64::from(bitrate)
    };
    BusLoad {
        bitrate,
        base_hz,
        arm_hz,
        rows,
        total_bits_per_s,
        load,
    }
}

impl BusLoad {
    /// `Ok` when the load is at most `max_fraction` of the bit rate (e.g. 0.7).
    pub fn check(&self, max_fraction: f64) -> Result<(), BusLoadError> {
        if self.bitrate == 0 {
            return Err(BusLoadError::ZeroBitrate);
        }
        if self.load.is_nan() || max_fraction.is_nan() || self.load > max_fraction {
            return Err(BusLoadError::TooHigh {
                load: self.load,
                max: max_fraction,
            });
        }
        Ok(())
    }
}

impl fmt::Display for BusLoad {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "CAN bus load at {} kbit/s, base loop {} Hz, arm loop {} Hz (worst case, bit stuffing):",
            self.bitrate / 1000,
            self.base_hz,
            self.arm_hz
        )?;
        writeln!(
            f,
            "  {:<14} {:>5} {:>3} {:>9} {:>5} {:>10} {:>7}",
            "message", "id", "dlc", "rate/Hz", "bits", "bit/s", "load"
        )?;
        for r in &self.rows {
            let share = if self.bitrate == 0 {
                f64::INFINITY
            } else {
                r.bits_per_s / f64::from(self.bitrate)
            };
            writeln!(
                f,
                "  {:<14} 0x{:03X} {:>3} {:>9.1} {:>5} {:>10.0} {:>6.2}%",
                r.name,
                r.id,
                r.dlc,
                r.rate_hz,
                r.bits,
                r.bits_per_s,
                share * 100.0
            )?;
        }
        write!(
            f,
            "  {:<14} {:>5} {:>3} {:>9} {:>5} {:>10.0} {:>6.2}%",
            "total",
            "",
            "",
            "",
            "",
            self.total_bits_per_s,
            self.load * 100.0
        )
    }
}
