//! The TCP side of the ping-pong: loopback, `TCP_NODELAY`, the same number of bytes as the
//! iceoryx2 frame each way, the sequence number in the first 8. Blocking (`read_exact`,
//! `write_all`) or busy (non-blocking socket, spin on `WouldBlock`). A camera message does
//! the iceoryx2 case's pixel work: every pixel painted into the send buffer (at the
//! offset they have in the frame, the reported pixel time in bytes 8..16), every pixel of
//! a received message read and checked.

use super::frames::{CAMERA_PIXELS, CAMERA_PIXELS_OFFSET, WorkMeter, paint, verify};
use super::{Case, Link, LinkError, Payload, Wait};
use rt_core::cycle::now_ns;
use std::io::{self, ErrorKind, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::time::Duration;

/// One end of a TCP ping-pong.
pub struct TcpLink {
    stream: TcpStream,
    buf: Vec<u8>,
    busy: bool,
    /// Camera messages: the meter of the pixel work.
    pixels: Option<WorkMeter>,
}

fn io_err(e: &io::Error) -> LinkError {
    match e.kind() {
        ErrorKind::WouldBlock | ErrorKind::TimedOut => LinkError::Timeout,
        ErrorKind::UnexpectedEof | ErrorKind::ConnectionReset | ErrorKind::BrokenPipe => {
            LinkError::Closed
        }
        _ => LinkError::Io(e.raw_os_error().unwrap_or(0)),
    }
}

impl TcpLink {
    fn new(stream: TcpStream, case: Case, timeout_ns: u64) -> io::Result<Self> {
        stream.set_nodelay(true)?;
        let busy = case.wait == Wait::Busy;
        if busy {
            stream.set_nonblocking(true)?;
        } else {
            stream.set_read_timeout(Some(Duration::from_nanos(timeout_ns)))?;
        }
        let pixels = (case.payload == Payload::Camera).then(|| {
            assert_eq!(case.payload_bytes(), CAMERA_PIXELS_OFFSET + CAMERA_PIXELS);
            WorkMeter::default()
        });
        Ok(Self {
            stream,
            buf: vec![0u8; case.payload_bytes()],
            busy,
            pixels,
        })
    }
}

/// Accepts the pong side's connection (the ping side).
pub fn accept(listener: TcpListener, case: Case, timeout_ns: u64) -> io::Result<TcpLink> {
    listener.set_nonblocking(true)?;
    let deadline = now_ns() + 4 * timeout_ns;
    let stream = loop {
        match listener.accept() {
            Ok((s, _)) => break s,
            Err(e) if e.kind() == ErrorKind::WouldBlock && now_ns() < deadline => {
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(e) => return Err(e),
        }
    };
    stream.set_nonblocking(false)?;
    TcpLink::new(stream, case, timeout_ns)
}

/// Connects to the ping side on `port` (the pong side).
pub fn connect(port: u16, case: Case, timeout_ns: u64) -> io::Result<TcpLink> {
    let stream = TcpStream::connect(("127.0.0.1", port))?;
    TcpLink::new(stream, case, timeout_ns)
}

impl Link for TcpLink {
    fn needs_handshake(&self) -> bool {
        false
    }

    fn take_work_ns(&mut self) -> u64 {
        self.pixels.as_mut().map_or(0, WorkMeter::take)
    }

    fn send(&mut self, seq: u64) -> Result<(), LinkError> {
        self.buf[..8].copy_from_slice(&seq.to_le_bytes());
        if let Some(meter) = &mut self.pixels {
            let t0 = now_ns();
            paint(&mut self.buf[CAMERA_PIXELS_OFFSET..], seq);
            let ns = now_ns() - t0;
            meter.painted(ns);
            let report = meter.to_report() + ns;
            self.buf[8..16].copy_from_slice(&report.to_le_bytes());
        }
        if !self.busy {
            return self.stream.write_all(&self.buf).map_err(|e| io_err(&e));
        }
        let mut off = 0;
        while off < self.buf.len() {
            match self.stream.write(&self.buf[off..]) {
                Ok(0) => return Err(LinkError::Closed),
                Ok(n) => off += n,
                Err(e) if e.kind() == ErrorKind::WouldBlock => {}
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(io_err(&e)),
            }
        }
        Ok(())
    }

    fn recv(&mut self, min: u64, timeout_ns: u64) -> Result<u64, LinkError> {
        loop {
            if self.busy {
                let deadline = now_ns() + timeout_ns;
                let mut off = 0;
                let mut spins = 0u32;
                while off < self.buf.len() {
                    match self.stream.read(&mut self.buf[off..]) {
                        Ok(0) => return Err(LinkError::Closed),
                        Ok(n) => off += n,
                        Err(e) if e.kind() == ErrorKind::WouldBlock => {
                            spins = spins.wrapping_add(1);
                            if spins.is_multiple_of(4096) && now_ns() > deadline {
                                return Err(LinkError::Timeout);
                            }
                        }
                        Err(e) if e.kind() == ErrorKind::Interrupted => {}
                        Err(e) => return Err(io_err(&e)),
                    }
                }
            } else {
                self.stream
                    .read_exact(&mut self.buf)
                    .map_err(|e| io_err(&e))?;
            }
            let mut seq = [0u8; 8];
            seq.copy_from_slice(&self.buf[..8]);
            let seq = u64::from_le_bytes(seq);
            if seq >= min {
                if let Some(meter) = &mut self.pixels {
                    let own = verify(&self.buf[CAMERA_PIXELS_OFFSET..], seq)?;
                    let mut peer = [0u8; 8];
                    peer.copy_from_slice(&self.buf[8..16]);
                    meter.checked(own, u64::from_le_bytes(peer));
                }
                return Ok(seq);
            }
        }
    }
}
