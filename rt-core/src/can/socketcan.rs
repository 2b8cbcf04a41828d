//! The robot's bus: a Linux SocketCAN raw socket (`socketcan` crate), non-blocking.
//!
//! [`SocketCanBus::open`] binds to an interface (`can0`); [`SocketCanBus::from_fd`] wraps
//! any socket descriptor that speaks 16-byte `struct can_frame` records, which is how
//! [`unix_datagram_pair`] runs the real read and write paths on a kernel without AF_CAN
//! (tests, CI). Error frames the controller reports are counted and skipped, never handed
//! to the caller as data.

use super::{CAN_MAX_DLEN, CanBus, CanBusError, CanFrame, RxFrame};
use ::socketcan::{CanSocket, EmbeddedFrame, ExtendedId, Id, Socket, StandardId};
use std::io;
use std::os::fd::OwnedFd;

/// A non-blocking SocketCAN endpoint.
#[derive(Debug)]
pub struct SocketCanBus {
    socket: CanSocket,
    error_frames: u64,
}

impl SocketCanBus {
    /// Opens a raw CAN socket on `iface` (e.g. `can0`) in non-blocking mode.
    pub fn open(iface: &str) -> io::Result<Self> {
        Self::from_socket(CanSocket::open(iface)?)
    }

    /// Wraps a socket descriptor carrying `struct can_frame` records (non-blocking is set).
    pub fn from_fd(fd: OwnedFd) -> io::Result<Self> {
        Self::from_socket(CanSocket::from(fd))
    }

    fn from_socket(socket: CanSocket) -> io::Result<Self> {
        socket.set_nonblocking(true)?;
        Ok(Self {
            socket,
            error_frames: 0,
        })
    }

    /// Error frames received (and skipped) since open.
    pub fn error_frames(&self) -> u64 {
        self.error_frames
    }
}

/// Two connected endpoints over a Unix datagram socket pair, running the real SocketCAN
/// read/write code on a kernel without AF_CAN. Socket options (filters, loopback) do not
/// apply there.
pub fn unix_datagram_pair() -> io::Result<(SocketCanBus, SocketCanBus)> {
    let (a, b) = std::os::unix::net::UnixDatagram::pair()?;
    Ok((
        SocketCanBus::from_fd(OwnedFd::from(a))?,
        SocketCanBus::from_fd(OwnedFd::from(b))?,
    ))
}

/// Our frame as a `socketcan` frame; `None` when it cannot be represented.
pub fn to_socketcan(f: &CanFrame) -> Option<::socketcan::CanFrame> {
    if usize::from(f.len) > CAN_MAX_DLEN {
        return None;
    }
    let id: Id = if f.extended {
        ExtendedId::new(f.id)?.into()
    } else {
        StandardId::new(u16::try_from(f.id).ok()?)?.into()
    };
    if f.rtr {
        ::socketcan::CanFrame::new_remote(id, usize::from(f.len))
    } else {
        ::socketcan::CanFrame::new(id, f.payload())
    }
}

/// A `socketcan` data or remote frame as ours; `None` for an error frame.
pub fn from_socketcan(f: &::socketcan::CanFrame) -> Option<CanFrame> {
    let (id, extended) = match f.id() {
        Id::Standard(s) => (u32::from(s.as_raw()), false),
        Id::Extended(e) => (e.as_raw(), true),
    };
    match f {
        ::socketcan::CanFrame::Data(d) => {
            let mut out = CanFrame::new(0, d.data())?;
            out.id = id;
            out.extended = extended;
            Some(out)
        }
        ::socketcan::CanFrame::Remote(r) => {
            CanFrame::new_remote(id, extended, r.dlc().min(CAN_MAX_DLEN) as u8)
        }
        ::socketcan::CanFrame::Error(_) => None,
    }
}

fn errno(e: &io::Error) -> i32 {
    e.raw_os_error().unwrap_or(0)
}

fn is_disconnect(e: &io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(
            libc::ECONNREFUSED
                | libc::EPIPE
                | libc::ENOTCONN
                | libc::ENETDOWN
                | libc::ENODEV
                | libc::ENXIO
        )
    ) || e.kind() == io::ErrorKind::UnexpectedEof
}

impl CanBus for SocketCanBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanBusError> {
        frame.validate()?;
        let f = to_socketcan(frame).ok_or(CanBusError::Malformed)?;
        match self.socket.write_frame(&f) {
            Ok(()) => Ok(()),
            Err(e)
                if e.kind() == io::ErrorKind::WouldBlock
                    || e.raw_os_error() == Some(libc::ENOBUFS) =>
            {
                Err(CanBusError::TxFull)
            }
            Err(e) if is_disconnect(&e) => Err(CanBusError::Disconnected),
            Err(e) => Err(CanBusError::Io(errno(&e))),
        }
    }

    /// The stamp is the time of receipt (`CLOCK_MONOTONIC`): `socketcan` 4's `read_frame`
    /// gives no kernel timestamp.
    fn try_recv(&mut self) -> Result<Option<RxFrame>, CanBusError> {
        loop {
            match self.socket.read_frame() {
                Ok(f) => match from_socketcan(&f) {
                    Some(frame) => {
                        return Ok(Some(RxFrame {
                            frame,
                            stamp_ns: crate::cycle::now_ns(),
                        }));
                    }
                    None => self.error_frames += 1,
                },
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) if is_disconnect(&e) => return Err(CanBusError::Disconnected),
                Err(e) => return Err(CanBusError::Io(errno(&e))),
            }
        }
    }
}
