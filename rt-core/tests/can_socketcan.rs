//! SocketCAN specifics over a Unix datagram pair: the kernel's 16-byte `struct can_frame`
//! layout is what goes on the wire, and error frames are counted and skipped.

use rt_core::can::socketcan::SocketCanBus;
use rt_core::can::{CanBus, CanFrame};
use std::os::fd::OwnedFd;
use std::os::unix::net::UnixDatagram;

/// `struct can_frame`: can_id (with EFF/RTR/ERR flags), len, 3 pad bytes, 8 data bytes.
fn raw(can_id: u32, len: u8, data: [u8; 8]) -> [u8; 16] {
    let mut b = [0u8; 16];
    b[..4].copy_from_slice(&can_id.to_ne_bytes());
    b[4] = len;
    b[8..].copy_from_slice(&data);
    b
}

#[test]
fn kernel_layout_both_ways_and_error_frames_skipped() {
    let (ours, theirs) = UnixDatagram::pair().unwrap();
    let mut bus = SocketCanBus::from_fd(OwnedFd::from(ours)).unwrap();

    // Kernel → us: an error frame (skipped), an extended data frame, a remote frame.
    theirs
        .send(&raw(0x2000_0004, 8, [0, 0x0C, 0, 0, 0, 0, 0, 0]))
        .unwrap();
    theirs
        .send(&raw(
            0x8000_0000 | 0x1ABC_DEF0,
            2,
            [0xAA, 0xBB, 0, 0, 0, 0, 0, 0],
        ))
        .unwrap();
    theirs.send(&raw(0x4000_0000 | 0x123, 4, [0; 8])).unwrap();
    assert_eq!(
        bus.try_recv_frame(),
        Ok(Some(
            CanFrame::new_extended(0x1ABC_DEF0, &[0xAA, 0xBB]).unwrap()
        ))
    );
    assert_eq!(bus.error_frames(), 1);
    assert_eq!(
        bus.try_recv_frame(),
        Ok(Some(CanFrame::new_remote(0x123, false, 4).unwrap()))
    );
    assert_eq!(bus.try_recv_frame(), Ok(None));

    // Us → kernel: the same layout.
    bus.send(&CanFrame::new(0x7FF, &[1, 2, 3]).unwrap())
        .unwrap();
    let mut buf = [0u8; 64];
    let n = theirs.recv(&mut buf).unwrap();
    assert_eq!(&buf[..n], &raw(0x7FF, 3, [1, 2, 3, 0, 0, 0, 0, 0]));
    bus.send(&CanFrame::new_extended(0x1234, &[9]).unwrap())
        .unwrap();
    let n = theirs.recv(&mut buf).unwrap();
    assert_eq!(&buf[..n], &raw(0x8000_1234, 1, [9, 0, 0, 0, 0, 0, 0, 0]));
}
