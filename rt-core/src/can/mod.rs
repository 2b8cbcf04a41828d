//! The CAN bus concept: one frame type, one trait, and its implementations
//! (SocketCAN for the robot, the simulated bus for the sim plant, in-memory loopback for
//! lockstep, candump logs for record and replay), plus the RobuTER/ULM CAN map and bus load.

use thiserror::Error;

/// Largest payload of a classic CAN frame, in bytes.
pub const CAN_MAX_DLEN: usize = 8;

/// One classic CAN 2.0 frame as it travels on every bus implementation.
///
/// Plain data, so it can cross iceoryx2 and be compared byte for byte in replay tests.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct CanFrame {
    /// 11-bit (standard) or 29-bit (extended) identifier, without flag bits.
    pub id: u32,
    /// Number of valid bytes in `data` (0..=8).
    pub len: u8,
    /// `true` for a 29-bit identifier.
    pub extended: bool,
    /// `true` for a remote-transmission request (no data).
    pub rtr: bool,
    /// Reserved, always 0 (keeps the layout explicit).
    pub _reserved: u8,
    /// Payload; bytes past `len` are 0.
    pub data: [u8; CAN_MAX_DLEN],
}

impl CanFrame {
    /// A standard-id data frame; `None` when the id exceeds 11 bits or the payload 8 bytes.
    pub fn new(id: u32, payload: &[u8]) -> Option<Self> {
        if id > 0x7FF || payload.len() > CAN_MAX_DLEN {
            return None;
        }
        let mut data = [0u8; CAN_MAX_DLEN];
        data[..payload.len()].copy_from_slice(payload);
        Some(Self {
            id,
            len: payload.len() as u8,
            extended: false,
            rtr: false,
            _reserved: 0,
            data,
        })
    }

    /// The valid part of the payload.
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(CAN_MAX_DLEN as u8))]
    }

    /// An extended-id (29-bit) data frame; `None` when the id or the payload is too large.
    pub fn new_extended(id: u32, payload: &[u8]) -> Option<Self> {
        if id > CAN_EFF_MAX {
            return None;
        }
        let mut f = Self::new(0, payload)?;
        f.id = id;
        f.extended = true;
        Some(f)
    }

    /// A remote (RTR) frame asking for `dlc` bytes; `data` stays 0, `len` is the DLC.
    pub fn new_remote(id: u32, extended: bool, dlc: u8) -> Option<Self> {
        let max = if extended { CAN_EFF_MAX } else { CAN_SFF_MAX };
        if id > max || usize::from(dlc) > CAN_MAX_DLEN {
            return None;
        }
        Some(Self {
            id,
            len: dlc,
            extended,
            rtr: true,
            _reserved: 0,
            data: [0; CAN_MAX_DLEN],
        })
    }

    /// Checks what every bus requires before sending: `len` at most 8 and the id within 11
    /// (standard) or 29 (extended) bits; otherwise [`CanBusError::Malformed`].
    pub fn validate(&self) -> Result<(), CanBusError> {
        let max = if self.extended {
            CAN_EFF_MAX
        } else {
            CAN_SFF_MAX
        };
        if usize::from(self.len) > CAN_MAX_DLEN || self.id > max {
            return Err(CanBusError::Malformed);
        }
        Ok(())
    }
}

/// Largest standard (11-bit) identifier.
pub const CAN_SFF_MAX: u32 = 0x7FF;
/// Largest extended (29-bit) identifier.
pub const CAN_EFF_MAX: u32 = 0x1FFF_FFFF;

/// Why a bus operation failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum CanBusError {
    /// The transmit queue is full; the frame was not sent.
    #[error("CAN transmit queue full")]
    TxFull,
    /// The peer or interface is gone (closed socket, dead process, end of trace).
    #[error("CAN bus disconnected")]
    Disconnected,
    /// A frame could not be represented on this bus (bad length or id).
    #[error("malformed CAN frame")]
    Malformed,
    /// An operating-system error, with its errno.
    #[error("CAN I/O error (errno {0})")]
    Io(i32),
}

/// A received frame with its receive stamp.
///
/// The stamp is in the bus's own clock, and only differences between frames of one bus
/// mean anything (a card's period, the time between two encoder frames): the sim bus gives
/// the sending card's `CLOCK_MONOTONIC` stamp, the loopback bus its hub's virtual time,
/// a trace the recorded time, SocketCAN the time of receipt (`CLOCK_MONOTONIC`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct RxFrame {
    /// The frame.
    pub frame: CanFrame,
    /// When it was sent or received, in the bus's clock (ns).
    pub stamp_ns: u64,
}

impl core::ops::Deref for RxFrame {
    type Target = CanFrame;

    fn deref(&self) -> &CanFrame {
        &self.frame
    }
}

/// A CAN bus endpoint: non-blocking send and receive of whole frames.
///
/// Both calls must never block, allocate or take a lock: they run inside the RT cycle.
pub trait CanBus {
    /// Queues one frame for transmission.
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanBusError>;
    /// Takes the next received frame with its receive stamp, `Ok(None)` when none is
    /// waiting.
    fn try_recv(&mut self) -> Result<Option<RxFrame>, CanBusError>;
    /// [`try_recv`](Self::try_recv) without the stamp.
    fn try_recv_frame(&mut self) -> Result<Option<CanFrame>, CanBusError> {
        Ok(self.try_recv()?.map(|r| r.frame))
    }
}

impl<B: CanBus + ?Sized> CanBus for &mut B {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanBusError> {
        (**self).send(frame)
    }
    fn try_recv(&mut self) -> Result<Option<RxFrame>, CanBusError> {
        (**self).try_recv()
    }
}

pub mod conformance;
pub mod load;
pub mod loopback;
pub mod map;
pub mod replay;
pub mod sim;
pub mod socketcan;
pub mod trace;
