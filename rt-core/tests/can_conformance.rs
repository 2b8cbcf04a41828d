//! The one CAN bus conformance suite against every implementation that runs here.

use rt_core::can::conformance::{Capabilities, run_suite, test_frames};
use rt_core::can::sim::SimCanBus;
use rt_core::can::trace::{
    Direction, Recorder, RecordingBus, TraceReader, TraceRecord, TraceWriteError, TraceWriter,
    parse_line,
};
use rt_core::can::{CanBus, CanBusError, CanFrame, loopback, socketcan};
use rt_core::frames::agent;
use rt_core::services;
use std::cell::RefCell;
use std::rc::Rc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

fn no_settle() {}

#[test]
fn loopback_pair() {
    let (mut a, mut b) = loopback::pair::<64>();
    run_suite(&mut a, &mut b, Capabilities::FULL, no_settle).unwrap();
}

#[test]
fn loopback_hub_broadcasts_to_every_other_endpoint() {
    let hub = loopback::LoopbackHub::<64>::new();
    let (mut a, mut b, mut c) = (hub.endpoint(), hub.endpoint(), hub.endpoint());
    run_suite(&mut a, &mut b, Capabilities::FULL, || {
        // The third endpoint hears everything; drain it so its queue never fills.
        while let Ok(Some(_)) = c.try_recv() {}
    })
    .unwrap();

    let hub = loopback::LoopbackHub::<8>::new();
    let (mut a, mut b, mut c) = (hub.endpoint(), hub.endpoint(), hub.endpoint());
    let f = CanFrame::new(0x42, &[1]).unwrap();
    a.send(&f).unwrap();
    assert_eq!(b.try_recv_frame(), Ok(Some(f)));
    assert_eq!(c.try_recv_frame(), Ok(Some(f)));
    assert_eq!(a.try_recv_frame(), Ok(None));
    // A full receiver refuses the send for everyone: deterministic lockstep.
    for _ in 0..8 {
        a.send(&f).unwrap();
    }
    assert_eq!(b.pending(), 8);
    assert_eq!(c.try_recv_frame(), Ok(Some(f)));
    assert_eq!(a.send(&f), Err(CanBusError::TxFull));
    assert_eq!((b.pending(), c.pending()), (8, 7));
}

#[test]
fn socketcan_over_unix_datagrams() {
    let (mut a, mut b) = socketcan::unix_datagram_pair().unwrap();
    run_suite(&mut a, &mut b, Capabilities::FULL, no_settle).unwrap();
    assert_eq!(a.error_frames(), 0);
}

#[test]
fn socketcan_peer_gone_is_disconnected_and_full_is_txfull() {
    let (mut a, b) = socketcan::unix_datagram_pair().unwrap();
    let f = CanFrame::new(0x100, &[0; 8]).unwrap();
    // Nobody reads b: the socket buffer fills and send reports TxFull, never blocks.
    let mut full = false;
    for _ in 0..100_000 {
        match a.send(&f) {
            Ok(()) => {}
            Err(CanBusError::TxFull) => {
                full = true;
                break;
            }
            Err(e) => panic!("{e}"),
        }
    }
    assert!(full, "send never reported TxFull");
    drop(b);
    assert_eq!(a.send(&f), Err(CanBusError::Disconnected));
}

#[test]
fn socketcan_open_fails_cleanly_without_can0() {
    // This kernel has no AF_CAN: opening must be an error, not a panic.
    assert!(socketcan::SocketCanBus::open("can0").is_err());
}

static ROBOT: AtomicU32 = AtomicU32::new(0);

fn unique_robot(tag: &str) -> String {
    format!(
        "conf{tag}{}x{}",
        std::process::id(),
        ROBOT.fetch_add(1, Ordering::Relaxed)
    )
}

#[test]
fn iceoryx2_sim_bus() {
    services::quiet_iceoryx2();
    let robot = unique_robot("sim");
    let na = services::node("conf_a").unwrap();
    let nb = services::node("conf_b").unwrap();
    let mut a = SimCanBus::open(&na, &robot, agent::OLMRA).unwrap();
    let mut b = SimCanBus::open(&nb, &robot, agent::SIM_PLANT).unwrap();
    run_suite(&mut a, &mut b, Capabilities::FULL, || {
        std::thread::sleep(Duration::from_micros(50))
    })
    .unwrap();
    assert_eq!(a.dropped_malformed(), 0);
    assert!(a.sent() > 0);
}

#[test]
fn iceoryx2_sim_bus_third_node_sniffs_everything() {
    services::quiet_iceoryx2();
    let robot = unique_robot("sniff");
    let n = services::node("conf_sniff").unwrap();
    let mut a = SimCanBus::open(&n, &robot, agent::OLMRA).unwrap();
    let mut b = SimCanBus::open(&n, &robot, agent::SIM_PLANT).unwrap();
    let mut sniffer = SimCanBus::open(&n, &robot, agent::HARNESS).unwrap();
    let fa = CanFrame::new(0x110, &[1, 2, 3, 4, 5, 6]).unwrap();
    let fb = CanFrame::new(0x190, &[9; 8]).unwrap();
    a.send(&fa).unwrap();
    b.send(&fb).unwrap();
    assert_eq!(b.try_recv_frame(), Ok(Some(fa)));
    assert_eq!(a.try_recv_frame(), Ok(Some(fb)));
    assert_eq!(sniffer.try_recv_frame(), Ok(Some(fa)));
    assert_eq!(sniffer.try_recv_frame(), Ok(Some(fb)));
    assert_eq!(sniffer.try_recv_frame(), Ok(None));
}

/// One end of a bus made of candump text: `send` writes a line with [`TraceWriter`], the
/// peer's `try_recv` parses it with [`parse_line`].
struct TextEnd {
    out: Rc<RefCell<Vec<u8>>>,
    inp: Rc<RefCell<Vec<u8>>>,
    pos: usize,
    t_us: u64,
}

fn text_pair() -> (TextEnd, TextEnd) {
    let ab = Rc::new(RefCell::new(Vec::new()));
    let ba = Rc::new(RefCell::new(Vec::new()));
    (
        TextEnd {
            out: ab.clone(),
            inp: ba.clone(),
            pos: 0,
            t_us: 1_699_999_999_000_000,
        },
        TextEnd {
            out: ba,
            inp: ab,
            pos: 0,
            t_us: 1_700_000_000_000_000,
        },
    )
}

impl CanBus for TextEnd {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanBusError> {
        self.t_us += 137;
        let rec = TraceRecord::new(self.t_us, "can0", *frame, Some(Direction::Tx)).unwrap();
        let mut out = self.out.borrow_mut();
        match TraceWriter::new(&mut *out).write(&rec) {
            Ok(()) => Ok(()),
            Err(TraceWriteError::Malformed) => Err(CanBusError::Malformed),
            Err(TraceWriteError::Io(_)) => Err(CanBusError::Io(0)),
        }
    }

    fn try_recv(&mut self) -> Result<Option<rt_core::can::RxFrame>, CanBusError> {
        let inp = self.inp.borrow();
        let rest = &inp[self.pos..];
        let Some(nl) = rest.iter().position(|&c| c == b'\n') else {
            return Ok(None);
        };
        self.pos += nl + 1;
        match parse_line(&rest[..nl]) {
            Ok(Some(r)) => Ok(Some(rt_core::can::RxFrame {
                frame: r.frame,
                stamp_ns: r.t_us * 1000,
            })),
            _ => Err(CanBusError::Malformed),
        }
    }
}

#[test]
fn candump_text_as_a_bus() {
    let (mut a, mut b) = text_pair();
    run_suite(&mut a, &mut b, Capabilities::FULL, no_settle).unwrap();
}

#[test]
fn trace_writer_then_reader_gives_the_same_frames_and_times() {
    let frames = test_frames(Capabilities::FULL);
    let records: Vec<TraceRecord> = frames
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let dir = [None, Some(Direction::Rx), Some(Direction::Tx)][i % 3];
            TraceRecord::new(
                1_699_999_999_123_456 + 1013 * i as u64,
                if i % 2 == 0 { "can0" } else { "vcan1" },
                *f,
                dir,
            )
            .unwrap()
        })
        .collect();
    let mut w = TraceWriter::new(Vec::new());
    for r in &records {
        w.write(r).unwrap();
    }
    let bytes = w.into_inner();
    let back: Vec<TraceRecord> = TraceReader::new(&bytes[..])
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(back, records);
    // And writing what was read gives the same bytes.
    let mut w = TraceWriter::new(Vec::new());
    for r in &back {
        w.write(r).unwrap();
    }
    assert_eq!(w.into_inner(), bytes);
}

#[test]
fn recording_bus_passes_the_suite_and_logs_both_directions() {
    let dir = std::env::temp_dir().join(format!("rt_core_can_conf_{}.log", std::process::id()));
    let (rec, tap) = Recorder::spawn(&dir).unwrap();
    let (a, mut b) = loopback::pair::<64>();
    let mut a = RecordingBus::new(a, tap);
    run_suite(&mut a, &mut b, Capabilities::FULL, no_settle).unwrap();
    let report = rec.finish().unwrap();
    assert_eq!(report.dropped, 0);
    let log: Vec<TraceRecord> = TraceReader::open(&dir)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    std::fs::remove_file(&dir).ok();
    assert_eq!(log.len() as u64, report.written);
    let n = test_frames(Capabilities::FULL).len();
    let tx = log.iter().filter(|r| r.dir == Some(Direction::Tx)).count();
    let rx = log.iter().filter(|r| r.dir == Some(Direction::Rx)).count();
    // a sent the test frames, the burst and one frame; received the same from b.
    assert_eq!(tx, n + 32 + 1);
    assert_eq!(rx, n + 32 + 1);
    assert!(
        log.windows(2).all(|w| w[0].t_us <= w[1].t_us),
        "time stamps go forward"
    );
    assert!(log.iter().all(|r| r.iface == "can0"));
}
