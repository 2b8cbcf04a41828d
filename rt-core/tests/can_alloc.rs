//! The RT paths of the CAN layer allocate nothing: map encode/decode, the loopback and
//! SocketCAN buses, the recording wrapper and the replay bus, checked with
//! `assert_no_alloc` as this test binary's global allocator.

use assert_no_alloc::{AllocDisabler, assert_no_alloc, reset_violation_count, violation_count};
use rt_core::can::map::{self, ArmCard, ArmCmd, BaseCmd, Sonar};
use rt_core::can::trace::{Feed, Recorder, RecordingBus, TraceBus, TraceRecord};
use rt_core::can::{CanBus, CanFrame, loopback, socketcan};

#[global_allocator]
static A: AllocDisabler = AllocDisabler;

fn no_alloc(what: &str, f: impl FnOnce()) {
    reset_violation_count();
    assert_no_alloc(f);
    assert_eq!(violation_count(), 0, "{what} allocated");
}

#[test]
fn the_detector_detects() {
    reset_violation_count();
    assert_no_alloc(|| drop(std::hint::black_box(vec![1u8; 16])));
    assert!(
        violation_count() > 0,
        "assert_no_alloc does not see allocations here"
    );
}

#[test]
fn map_codec_does_not_allocate() {
    let cmd = ArmCmd {
        card: ArmCard::B,
        q: [0.1, -0.2, 0.3],
        enable: true,
        gripper_cmd: 1,
        counter: 5,
    };
    let base = BaseCmd {
        omega_right: 1.0,
        omega_left: -1.0,
        enable: true,
        counter: 2,
    };
    let sonar = Sonar {
        block: 3,
        ranges: [1.0, 2.0, 3.0, 4.0],
    };
    no_alloc("map encode/decode", || {
        for _ in 0..100 {
            for f in [
                cmd.encode().unwrap(),
                base.encode().unwrap(),
                sonar.encode().unwrap(),
            ] {
                let _ = map::decode(&f).unwrap();
            }
            let _ = map::decode(&CanFrame::new(0x7FF, &[0; 8]).unwrap());
            let _ = ArmCmd {
                q: [f64::NAN; 3],
                ..cmd
            }
            .encode();
        }
    });
}

#[test]
fn buses_do_not_allocate() {
    let f = CanFrame::new(0x123, &[1, 2, 3, 4]).unwrap();
    let (mut a, mut b) = loopback::pair::<16>();
    no_alloc("loopback", || {
        for _ in 0..100 {
            a.send(&f).unwrap();
            assert_eq!(b.try_recv_frame().unwrap(), Some(f));
            assert_eq!(b.try_recv_frame().unwrap(), None);
        }
    });
    let (mut a, mut b) = socketcan::unix_datagram_pair().unwrap();
    no_alloc("socketcan", || {
        for _ in 0..100 {
            a.send(&f).unwrap();
            assert_eq!(b.try_recv_frame().unwrap(), Some(f));
            assert_eq!(b.try_recv_frame().unwrap(), None);
        }
    });
}

#[test]
fn recording_and_replay_do_not_allocate() {
    let f = CanFrame::new(0x1A0, &[0; 8]).unwrap();
    let (rec, tap) = Recorder::spawn_writer(std::io::sink(), "can0").unwrap();
    let (a, mut b) = loopback::pair::<16>();
    let mut a = RecordingBus::new(a, tap);
    no_alloc("recording bus", || {
        for _ in 0..100 {
            a.send(&f).unwrap();
            b.send(&f).unwrap();
            assert_eq!(a.try_recv_frame().unwrap(), Some(f));
            let _ = b.try_recv().unwrap();
        }
    });
    let report = rec.finish().unwrap();
    assert_eq!(report.written + report.dropped, 200);

    let records: Vec<TraceRecord> = (0..50)
        .map(|i| TraceRecord::new(1000 + i, "can0", f, None).unwrap())
        .collect();
    let mut replay = TraceBus::new(records, &Feed::All, 100);
    no_alloc("trace bus", || {
        for i in 0..50 {
            replay.advance_to(1000 + i);
            assert_eq!(replay.try_recv_frame().unwrap(), Some(f));
            replay.send(&f).unwrap();
        }
    });
    assert_eq!(replay.sent().len(), 50);
}
