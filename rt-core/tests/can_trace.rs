//! candump logs: parsing, byte-identical round trip, errors with line numbers, no panic
//! on any input, the recorder's drop counting, and replay on a virtual clock.

use proptest::prelude::*;
use rt_core::can::map::{BaseCmd, BaseEnc, ids};
use rt_core::can::trace::{
    Direction, Feed, RECORDER_CAPACITY, Recorder, RecordingBus, TraceBus, TraceError,
    TraceErrorKind, TraceReader, TraceRecord, TraceWriter, parse_line,
};
use rt_core::can::{CanBus, CanBusError, CanFrame, loopback};
use std::io::Write;
use std::sync::{Arc, Barrier, Mutex};

const LOG: &str = "\
(1699999999.123456) can0 110#E803E8030100
(1699999999.123789) can0 190#0100000002000000 R
(1699999999.124001) can0 1FFFFFFF#0102 T
(1700000000.000000) vcan1 7FF#
(1700000000.000001) can0 123#R
(1700000000.000002) can0 456#R8
(1700000000.000003) can0 00000000#R3
(0.000000) can0 000#0011223344556677
";

#[test]
fn parses_the_documented_forms() {
    let recs: Vec<TraceRecord> = TraceReader::new(LOG.as_bytes())
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(recs.len(), 8);
    assert_eq!(recs[0].t_us, 1_699_999_999_123_456);
    assert_eq!(recs[0].iface, "can0");
    assert_eq!(
        recs[0].frame,
        CanFrame::new(0x110, &[0xE8, 0x03, 0xE8, 0x03, 0x01, 0x00]).unwrap()
    );
    assert_eq!(recs[0].dir, None);
    assert_eq!(recs[1].dir, Some(Direction::Rx));
    assert_eq!(
        recs[2].frame,
        CanFrame::new_extended(0x1FFF_FFFF, &[1, 2]).unwrap()
    );
    assert_eq!(recs[2].dir, Some(Direction::Tx));
    assert_eq!(recs[3].frame, CanFrame::new(0x7FF, &[]).unwrap());
    assert_eq!(recs[3].iface, "vcan1");
    assert_eq!(
        recs[4].frame,
        CanFrame::new_remote(0x123, false, 0).unwrap()
    );
    assert_eq!(
        recs[5].frame,
        CanFrame::new_remote(0x456, false, 8).unwrap()
    );
    assert_eq!(recs[6].frame, CanFrame::new_remote(0, true, 3).unwrap());
    assert_eq!(recs[7].t_us, 0);
}

#[test]
fn well_formed_log_round_trips_byte_for_byte() {
    let mut w = TraceWriter::new(Vec::new());
    for r in TraceReader::new(LOG.as_bytes()) {
        w.write(&r.unwrap()).unwrap();
    }
    assert_eq!(String::from_utf8(w.into_inner()).unwrap(), LOG);
}

#[test]
fn errors_name_the_line_and_the_reason() {
    let log = "\
(1.000000) can0 110#00

(2.000000) can0 110#0
(3.000000) can0 1100#00
(4.00000) can0 110#00
(5.000000) can0 800#00
(6.000000) can0 20000001#0000000000000000
(7.000000) can0 110##1AABB
(8.000000) can0 110#R9
(9.000000) can0 110#001122334455667788
(10.000000) can0 110#GG
(11.000000) can0 110#00 X
(12.000000) can0 110#00 R extra
(13.000000) a_very_long_interface_name 110#00
(14.000000) can0
(15.000000) can0 11000
(16.000000) can0 110#1122334455667788_9
(17.000000) can0 110#00
";
    let got: Vec<Result<TraceRecord, TraceError>> = TraceReader::new(log.as_bytes()).collect();
    use TraceErrorKind as K;
    let expect: &[(u64, K)] = &[
        (3, K::OddData),
        (4, K::BadIdWidth),
        (5, K::BadTimestamp),
        (6, K::IdOutOfRange),
        (7, K::ErrorFrame),
        (8, K::CanFd),
        (9, K::BadRemoteDlc),
        (10, K::DataTooLong),
        (11, K::BadDataHex),
        (12, K::BadDirection),
        (13, K::TrailingField),
        (14, K::BadInterface),
        (15, K::MissingFrame),
        (16, K::MissingHash),
        (17, K::DlcSuffix),
    ];
    assert!(got[0].is_ok());
    assert!(
        got.last().unwrap().is_ok(),
        "the reader goes on after a bad line"
    );
    let errors: Vec<(u64, K)> = got
        .iter()
        .filter_map(|r| r.as_ref().err())
        .map(|e| (e.line, e.kind))
        .collect();
    assert_eq!(errors, expect);
    let e = got[1].as_ref().unwrap_err();
    assert_eq!(
        e.to_string(),
        "line 3: data has an odd number of hex digits"
    );
}

#[test]
fn long_and_non_ascii_lines_are_errors() {
    let mut log = Vec::new();
    log.extend_from_slice(b"(1.000000) can0 110#00\n");
    log.extend(std::iter::repeat_n(b'A', 10_000));
    log.extend_from_slice(b"\n(2.000000) can0 1\xC3\xA9#00\n(3.000000) can0 110#01\r\n");
    let got: Vec<_> = TraceReader::new(&log[..]).collect();
    assert_eq!(got.len(), 4);
    assert_eq!(
        got[1].as_ref().unwrap_err(),
        &TraceError {
            line: 2,
            kind: TraceErrorKind::LineTooLong
        }
    );
    assert_eq!(
        got[2].as_ref().unwrap_err(),
        &TraceError {
            line: 3,
            kind: TraceErrorKind::NotAscii
        }
    );
    assert_eq!(
        got[3].as_ref().unwrap().frame,
        CanFrame::new(0x110, &[1]).unwrap()
    );
}

fn arb_frame() -> impl Strategy<Value = CanFrame> {
    prop_oneof![
        (0u32..=0x7FF, proptest::collection::vec(any::<u8>(), 0..=8))
            .prop_map(|(id, d)| CanFrame::new(id, &d).unwrap()),
        (
            0u32..=0x1FFF_FFFF,
            proptest::collection::vec(any::<u8>(), 0..=8)
        )
            .prop_map(|(id, d)| CanFrame::new_extended(id, &d).unwrap()),
        (0u32..=0x7FF, 0u8..=8).prop_map(|(id, n)| CanFrame::new_remote(id, false, n).unwrap()),
    ]
}

proptest! {
    #[test]
    fn random_bytes_never_panic(lines in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..120), 0..20)) {
        let mut log = Vec::new();
        for l in &lines {
            log.extend_from_slice(l);
            log.push(b'\n');
        }
        let newlines = log.iter().filter(|&&c| c == b'\n').count();
        for (i, r) in TraceReader::new(&log[..]).enumerate() {
            if let Err(e) = r {
                prop_assert!(e.line >= 1 && e.line as usize <= newlines, "{i}: {e}");
            }
        }
    }

    #[test]
    fn candump_like_text_never_panics(line in "[()0-9.a-zA-Z# _\\-RT]{0,60}") {
        let _ = parse_line(line.as_bytes());
    }

    #[test]
    fn mutated_valid_lines_never_panic(rec in arb_frame(), pos in 0usize..60, byte in any::<u8>()) {
        let mut line = TraceRecord::new(1_700_000_000_000_000, "can0", rec, None).unwrap().to_string().into_bytes();
        let p = pos % (line.len() + 1);
        line.insert(p, byte);
        let _ = parse_line(&line);
        line.remove(p);
        if !line.is_empty() {
            line.remove(p % line.len());
            let _ = parse_line(&line);
        }
    }

    #[test]
    fn random_records_round_trip(frames in proptest::collection::vec((arb_frame(), 0u64..10_000_000_000_000_000, 0u8..3), 0..30)) {
        let recs: Vec<TraceRecord> = frames.iter().map(|(f, t, d)| {
            TraceRecord::new(*t, "can0", *f, [None, Some(Direction::Rx), Some(Direction::Tx)][usize::from(*d)]).unwrap()
        }).collect();
        let mut w = TraceWriter::new(Vec::new());
        for r in &recs {
            w.write(r).unwrap();
        }
        let bytes = w.into_inner();
        let back: Vec<TraceRecord> = TraceReader::new(&bytes[..]).collect::<Result<_, _>>().unwrap();
        prop_assert_eq!(&back, &recs);
        let mut w = TraceWriter::new(Vec::new());
        for r in &back {
            w.write(r).unwrap();
        }
        prop_assert_eq!(w.into_inner(), bytes);
    }
}

#[test]
fn writer_refuses_malformed_frames() {
    let f = CanFrame {
        len: 9,
        ..CanFrame::new(1, &[]).unwrap()
    };
    let rec = TraceRecord::new(0, "can0", f, None).unwrap();
    assert!(TraceWriter::new(Vec::new()).write(&rec).is_err());
    assert!(TraceRecord::new(0, "", f, None).is_none());
    assert!(TraceRecord::new(0, "can 0", f, None).is_none());
    assert!(TraceRecord::new(0, "sixteen_chars_xx", f, None).is_none());
}

/// A writer that blocks until released, to fill the recorder's queue.
struct Gate {
    barrier: Arc<Barrier>,
    passed: bool,
    out: Arc<Mutex<Vec<u8>>>,
}

impl Write for Gate {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if !self.passed {
            self.barrier.wait();
            self.passed = true;
        }
        self.out.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[test]
fn a_full_recorder_queue_drops_and_counts_never_blocks() {
    let barrier = Arc::new(Barrier::new(2));
    let out = Arc::new(Mutex::new(Vec::new()));
    let gate = Gate {
        barrier: barrier.clone(),
        passed: false,
        out: out.clone(),
    };
    let (rec, tap) = Recorder::spawn_writer(gate, "can0").unwrap();
    let (a, mut b) = loopback::pair::<4>();
    let mut a = RecordingBus::with_clock(a, tap, || 42);
    let f = CanFrame::new(0x1C0, &[0; 8]).unwrap();
    let total = RECORDER_CAPACITY + 1000;
    for _ in 0..total {
        a.send(&f).unwrap();
        b.try_recv().unwrap();
    }
    // The writer took at most one record before blocking; the rest filled the queue.
    let dropped = a.dropped();
    assert!((999..=1000).contains(&dropped), "dropped {dropped}");
    barrier.wait();
    let report = rec.finish().unwrap();
    assert_eq!(report.dropped, dropped);
    assert_eq!(report.written + report.dropped, total as u64);
    let text = String::from_utf8(out.lock().unwrap().clone()).unwrap();
    assert_eq!(text.lines().count() as u64, report.written);
    assert_eq!(
        text.lines().next(),
        Some("(0.000042) can0 1C0#0000000000000000 T")
    );
}

fn rec(t_us: u64, f: CanFrame, dir: Option<Direction>) -> TraceRecord {
    TraceRecord::new(t_us, "can0", f, dir).unwrap()
}

#[test]
fn trace_bus_replays_on_a_virtual_clock() {
    let cmd = BaseCmd {
        omega_right: 1.0,
        omega_left: 1.0,
        enable: true,
        counter: 0,
    }
    .encode()
    .unwrap();
    let enc = |t: i32| {
        BaseEnc {
            ticks_right: t,
            ticks_left: -t,
        }
        .encode()
        .unwrap()
    };
    let log = vec![
        rec(1_000, cmd, Some(Direction::Tx)),
        rec(1_100, enc(1), Some(Direction::Rx)),
        rec(6_000, cmd, Some(Direction::Tx)),
        rec(6_100, enc(2), Some(Direction::Rx)),
    ];
    // Feed the base card's frames (as OLMRA would receive them).
    let mut bus = TraceBus::new(log.clone(), &Feed::SentBy(vec!["BASE"]), 8);
    assert_eq!(bus.remaining(), 2);
    assert_eq!(bus.start_us(), 1_100);
    assert_eq!(bus.try_recv_frame(), Ok(None));
    bus.advance_to(1_099);
    assert_eq!(bus.try_recv_frame(), Ok(None));
    bus.advance_to(1_100);
    assert_eq!(bus.try_recv_frame(), Ok(Some(enc(1))));
    assert_eq!(bus.try_recv_frame(), Ok(None));
    bus.send(&cmd).unwrap();
    bus.advance_by(10_000);
    assert_eq!(bus.try_recv_frame(), Ok(Some(enc(2))));
    assert!(bus.is_finished());
    assert_eq!(bus.try_recv_frame(), Err(CanBusError::Disconnected));
    bus.advance_to(5); // never backwards
    assert_eq!(bus.now_us(), 11_100);
    assert_eq!(bus.sent(), &[rec(1_100, cmd, Some(Direction::Tx))]);

    assert_eq!(
        TraceBus::new(log.clone(), &Feed::Received, 0).remaining(),
        2
    );
    assert_eq!(
        TraceBus::new(log.clone(), &Feed::Ids(vec![ids::BASE_CMD]), 0).remaining(),
        2
    );
    assert_eq!(TraceBus::new(log.clone(), &Feed::All, 0).remaining(), 4);
    let mut full = TraceBus::new(log, &Feed::All, 1);
    full.send(&cmd).unwrap();
    assert_eq!(full.send(&cmd), Err(CanBusError::TxFull));
    assert_eq!(
        full.send(&CanFrame { len: 9, ..cmd }),
        Err(CanBusError::Malformed)
    );
    assert_eq!(full.take_sent().len(), 1);
    assert!(full.sent().is_empty());
}

#[test]
fn one_bus_refuses_a_time_jump_and_another_interface_naming_the_line() {
    use rt_core::can::trace::MAX_TRACE_GAP_US;
    let read = |log: &str| -> Vec<Result<TraceRecord, TraceError>> {
        TraceReader::new(log.as_bytes()).one_bus().collect()
    };
    // One digit inserted in the second stamp: a valid line ~2,900 years later.
    let log = "\
(1699999999.123456) can0 110#00
(16999999999.123789) can0 110#00
(1699999999.124001) can0 110#00
";
    let got = read(log);
    assert!(got[0].is_ok() && got[2].is_ok(), "{got:?}");
    let e = got[1].as_ref().unwrap_err();
    assert_eq!(e.line, 2);
    assert!(
        matches!(
            e.kind,
            TraceErrorKind::TimeJump {
                from_us: 1_699_999_999_123_456,
                to_us: 16_999_999_999_123_789
            }
        ),
        "{e}"
    );
    assert!(e.to_string().starts_with("line 2: time stamp jumps"), "{e}");
    // Backward too; a gap of exactly the limit is taken.
    let log = format!(
        "(100.000000) can0 110#00\n(50.000000) can0 110#00\n({}.000000) can0 110#00\n",
        100 + MAX_TRACE_GAP_US / 1_000_000
    );
    let got = read(&log);
    assert_eq!(got[1].as_ref().unwrap_err().line, 2);
    assert!(got[2].is_ok(), "{got:?}");
    // A corrupted interface name.
    let got = read("(1.000000) can0 110#00\n(1.000100) cbn0 110#00\n");
    let e = got[1].as_ref().unwrap_err();
    assert_eq!((e.line, e.kind), (2, TraceErrorKind::OtherInterface));
    // The plain reader reads the format only.
    assert!(TraceReader::new(log.as_bytes()).all(|r| r.is_ok()));
}
