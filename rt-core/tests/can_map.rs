//! The CAN map: every signal of the generated table round-trips at its resolution, typed
//! messages round-trip, bad frames and values are refused, and the generated table agrees
//! with a fresh parse of `config/robuter.dbc`.

use rt_core::can::CanFrame;
use rt_core::can::map::{
    self, ArmCard, ArmCmd, ArmStateMsg, BaseCmd, BaseEnc, BaseStatus, CanMapError, EffortForce,
    EffortTorque, LoopKind, MESSAGES, Message, SignalDef, Sonar, decode, decode_raw, decode_signal,
    encode_raw, encode_signal, ids,
};

/// xorshift64*: deterministic "random" values without a dependency.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn range(&mut self, lo: i64, hi: i64) -> i64 {
        let span = (hi - lo) as u64 + 1;
        lo + (self.next() % span) as i64
    }
}

fn phys(s: &SignalDef, raw: i64) -> f64 {
    raw as f64 * s.factor + s.offset
}

fn assert_round_trip(m: &str, s: &SignalDef, x: f64, raw: i64) {
    // Other bits set to ones, to catch a codec that clobbers its neighbours.
    let mut d = [0xFFu8; 8];
    encode_signal(s, x, &mut d).unwrap_or_else(|e| panic!("{m}.{}: encode {x}: {e}", s.name));
    assert_eq!(decode_raw(s, &d), raw, "{m}.{}: raw of {x}", s.name);
    let y = decode_signal(s, &d);
    assert!(
        (y - x).abs() <= s.factor * 1e-6,
        "{m}.{}: {x} decoded as {y}",
        s.name
    );
    // Only the signal's bits changed.
    let word = u64::from_le_bytes(d);
    let mask = ((1u64 << s.len) - 1) << s.start_bit;
    assert_eq!(
        word | mask,
        u64::MAX,
        "{m}.{}: bits outside the signal changed",
        s.name
    );
    // Re-encoding the decoded value gives the same bytes.
    let mut d2 = [0xFFu8; 8];
    encode_signal(s, y, &mut d2).unwrap();
    assert_eq!(d, d2, "{m}.{}: re-encode of {y}", s.name);
}

#[test]
fn every_signal_round_trips_at_its_resolution() {
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let mut checked = 0;
    for m in MESSAGES.iter() {
        assert!(!m.signals.is_empty(), "{} has no signal", m.name);
        for s in m.signals {
            assert!(s.raw_min <= s.raw_max);
            assert!(
                (phys(s, s.raw_min) - s.min).abs() <= s.factor * 1e-6,
                "{}.{} min",
                m.name,
                s.name
            );
            assert!(
                (phys(s, s.raw_max) - s.max).abs() <= s.factor * 1e-6,
                "{}.{} max",
                m.name,
                s.name
            );
            let mut raws = vec![s.raw_min, s.raw_max];
            if s.raw_min <= 0 && 0 <= s.raw_max {
                raws.push(0);
            }
            raws.extend((0..500).map(|_| rng.range(s.raw_min, s.raw_max)));
            for raw in raws {
                assert_round_trip(m.name, s, phys(s, raw), raw);
            }
            // A value within half a resolution rounds to the nearest step.
            let x = phys(s, s.raw_max) - 0.3 * s.factor;
            let mut d = [0u8; 8];
            encode_signal(s, x, &mut d).unwrap();
            assert_eq!(decode_raw(s, &d), s.raw_max);
            checked += 1;
        }
    }
    let expected: usize = MESSAGES.iter().map(|m| m.signals.len()).sum();
    assert_eq!(checked, expected);
    assert!(checked >= 60, "only {checked} signals");
}

#[test]
fn out_of_range_and_non_finite_values_are_refused() {
    for m in MESSAGES.iter() {
        for s in m.signals {
            let mut d = [0x5Au8; 8];
            let above = phys(s, s.raw_max) + s.factor;
            let below = phys(s, s.raw_min) - s.factor;
            for x in [above, below, 1e300, -1e300] {
                assert_eq!(
                    encode_signal(s, x, &mut d),
                    Err(CanMapError::OutOfRange { signal: s.name }),
                    "{}.{} {x}",
                    m.name,
                    s.name
                );
            }
            for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                assert_eq!(
                    encode_signal(s, x, &mut d),
                    Err(CanMapError::NotFinite { signal: s.name })
                );
            }
            assert_eq!(
                encode_raw(s, s.raw_max + 1, &mut d),
                Err(CanMapError::OutOfRange { signal: s.name })
            );
            assert_eq!(
                d, [0x5A; 8],
                "a refused value must leave the frame untouched"
            );
        }
    }
}

#[test]
fn intel_layout_and_twos_complement_by_hand() {
    // OmegaRight = -1.000 rad/s → raw -1000 = 0xFC18 little-endian in bytes 0..2.
    let f = BaseCmd {
        omega_right: -1.0,
        omega_left: 0.5,
        enable: true,
        counter: 0xA,
    }
    .encode()
    .unwrap();
    assert_eq!(f.id, 0x110);
    assert_eq!(f.len, 6);
    assert_eq!(f.payload(), &[0x18, 0xFC, 0xF4, 0x01, 0x01, 0x0A]);
    // HardStop at bits 51..54 of ARM_A_STATE: byte 6 bits 3..5.
    let f = ArmStateMsg {
        card: ArmCard::A,
        hard_stop: 0b101,
        ..Default::default()
    }
    .encode()
    .unwrap();
    assert_eq!(f.data[6], 0b101 << 3);
    // Ticks wrap as int32.
    let f = BaseEnc {
        ticks_right: i32::MIN,
        ticks_left: -1,
    }
    .encode()
    .unwrap();
    assert_eq!(f.payload(), &[0, 0, 0, 0x80, 0xFF, 0xFF, 0xFF, 0xFF]);
}

fn typed_examples() -> Vec<Message> {
    let mut v = vec![
        Message::BaseCmd(BaseCmd {
            omega_right: 3.125,
            omega_left: -2.5,
            enable: true,
            counter: 7,
        }),
        Message::BaseEnc(BaseEnc {
            ticks_right: 123_456_789,
            ticks_left: -42,
        }),
        Message::BaseStatus(BaseStatus {
            omega_right: -0.001,
            omega_left: 32.767,
            motors_enabled: true,
            watchdog_tripped: false,
            fault: true,
            counter: 15,
        }),
        Message::EffortForce(EffortForce {
            f: [1.25, -327.67, 0.0],
            counter: 3,
        }),
        Message::EffortTorque(EffortTorque {
            t: [0.001, -0.5, 32.767],
            counter: 9,
        }),
    ];
    for card in ArmCard::ALL {
        let g = if card == ArmCard::B { 2 } else { 0 };
        v.push(Message::ArmCmd(ArmCmd {
            card,
            q: [1.2345, -3.2767, 0.0001],
            enable: true,
            gripper_cmd: g,
            counter: 1,
        }));
        v.push(Message::ArmState(ArmStateMsg {
            card,
            q: [-0.6789, 3.2767, 0.0],
            motors_enabled: true,
            watchdog_tripped: true,
            fault: false,
            hard_stop: 0b110,
            gripper_state: if card == ArmCard::B { 3 } else { 0 },
            counter: 14,
        }));
    }
    for block in 0..map::SONAR_BLOCKS as u8 {
        v.push(Message::Sonar(Sonar {
            block,
            ranges: [0.0, 0.25 * f64::from(block), 65.535, 4.321],
        }));
    }
    v
}

fn close(a: &Message, b: &Message) -> bool {
    // Values were chosen on the resolution grid; compare after formatting at 4 decimals.
    format!("{a:.4?}") == format!("{b:.4?}")
}

#[test]
fn typed_messages_round_trip_and_cover_the_map() {
    let mut seen = std::collections::BTreeSet::new();
    for m in typed_examples() {
        let f = m.encode().unwrap_or_else(|e| panic!("{m:?}: {e}"));
        let def = map::message_def(f.id).expect("encoded id is in the map");
        assert_eq!(f.len, def.dlc);
        assert!(!f.extended && !f.rtr);
        let back = decode(&f).unwrap();
        assert!(close(&m, &back), "{m:?} came back as {back:?}");
        seen.insert(f.id);
    }
    let all: std::collections::BTreeSet<u32> = MESSAGES.iter().map(|m| m.id).collect();
    assert_eq!(seen, all, "every message of the DBC has a typed codec");
}

#[test]
fn every_message_of_the_table_decodes() {
    // A frame of zeros (and of ones) with the right DLC decodes for every message: a new
    // message in the DBC without a typed decoder fails here.
    for m in MESSAGES.iter() {
        for fill in [0x00u8, 0xFF] {
            let f = CanFrame::new(m.id, &vec![fill; usize::from(m.dlc)]).unwrap();
            decode(&f).unwrap_or_else(|e| panic!("{}: {e}", m.name));
        }
    }
}

#[test]
fn bad_frames_are_refused() {
    assert_eq!(
        decode(&CanFrame::new(0x7FF, &[0; 8]).unwrap()),
        Err(CanMapError::UnknownId(0x7FF))
    );
    assert_eq!(
        decode(&CanFrame::new(0x111, &[0; 8]).unwrap()),
        Err(CanMapError::UnknownId(0x111))
    );
    assert_eq!(
        decode(&CanFrame::new(ids::ARM_A_STATE, &[0; 7]).unwrap()),
        Err(CanMapError::WrongLength {
            id: ids::ARM_A_STATE,
            expected: 8,
            got: 7
        })
    );
    assert_eq!(
        decode(&CanFrame::new(ids::BASE_CMD, &[0; 8]).unwrap()),
        Err(CanMapError::WrongLength {
            id: ids::BASE_CMD,
            expected: 6,
            got: 8
        })
    );
    assert_eq!(
        decode(&CanFrame::new_extended(ids::BASE_ENC, &[0; 8]).unwrap()),
        Err(CanMapError::ExtendedId(ids::BASE_ENC))
    );
    assert_eq!(
        decode(&CanFrame::new_remote(ids::BASE_ENC, false, 8).unwrap()),
        Err(CanMapError::RemoteFrame(ids::BASE_ENC))
    );
    // A corrupt length from shared memory does not panic.
    let f = CanFrame {
        len: 200,
        ..CanFrame::new(ids::BASE_ENC, &[0; 8]).unwrap()
    };
    assert!(decode(&f).is_err());
}

#[test]
fn bad_typed_values_are_refused() {
    let nan = BaseCmd {
        omega_right: f64::NAN,
        ..Default::default()
    };
    assert_eq!(
        nan.encode(),
        Err(CanMapError::NotFinite {
            signal: "OmegaRight"
        })
    );
    let fast = BaseCmd {
        omega_left: 40.0,
        ..Default::default()
    };
    assert_eq!(
        fast.encode(),
        Err(CanMapError::OutOfRange {
            signal: "OmegaLeft"
        })
    );
    let joint = ArmCmd {
        card: ArmCard::B,
        q: [0.0, 3.3, 0.0],
        ..Default::default()
    };
    assert_eq!(
        joint.encode(),
        Err(CanMapError::OutOfRange { signal: "Q5" })
    );
    let counter = ArmCmd {
        counter: 16,
        ..Default::default()
    };
    assert_eq!(
        counter.encode(),
        Err(CanMapError::OutOfRange { signal: "Counter" })
    );
    let grip_a = ArmCmd {
        card: ArmCard::A,
        gripper_cmd: 1,
        ..Default::default()
    };
    assert_eq!(
        grip_a.encode(),
        Err(CanMapError::OutOfRange {
            signal: "GripperCmd"
        })
    );
    let grip_b = ArmCmd {
        card: ArmCard::B,
        gripper_cmd: 3,
        ..Default::default()
    };
    assert_eq!(
        grip_b.encode(),
        Err(CanMapError::OutOfRange {
            signal: "GripperCmd"
        })
    );
    assert_eq!(
        Sonar {
            block: 6,
            ranges: [0.0; 4]
        }
        .encode(),
        Err(CanMapError::NoSuchSonarBlock(6))
    );
    assert_eq!(
        Sonar {
            block: 0,
            ranges: [0.0, -0.01, 0.0, 0.0]
        }
        .encode(),
        Err(CanMapError::OutOfRange { signal: "Range1" })
    );
    assert_eq!(map::next_counter(15), 0);
    assert_eq!(map::next_counter(3), 4);
}

fn numeric(v: &can_dbc::NumericValue) -> f64 {
    match v {
        can_dbc::NumericValue::Uint(u) => *u as f64,
        can_dbc::NumericValue::Int(i) => *i as f64,
        can_dbc::NumericValue::Double(d) => *d,
    }
}

#[test]
fn generated_table_agrees_with_the_dbc() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/robuter.dbc");
    let text = std::fs::read_to_string(path).unwrap();
    let dbc = can_dbc::Dbc::try_from(text.as_str()).unwrap();
    assert_eq!(dbc.messages.len(), MESSAGES.len());
    for (m, g) in dbc.messages.iter().zip(MESSAGES.iter()) {
        assert_eq!(m.id.raw(), g.id, "{}", m.name);
        assert_eq!(m.name, g.name);
        assert_eq!(m.size, u64::from(g.dlc), "{}", m.name);
        assert_eq!(m.transmitter.as_deref(), Some(g.sender), "{}", m.name);
        let cycle = match dbc.message_attribute(m.id, "GenMsgCycleTime") {
            Some(can_dbc::AttributeValue::Uint(u)) => *u,
            other => panic!("{}: cycle time {other:?}", m.name),
        };
        assert_eq!(cycle, u64::from(g.cycle_time_ms), "{}", m.name);
        let loop_ = match dbc.message_attribute(m.id, "RobuterLoop") {
            Some(can_dbc::AttributeValue::String(s)) => s.clone(),
            other => panic!("{}: loop {other:?}", m.name),
        };
        let expected = match g.loop_ {
            LoopKind::Base => "base",
            LoopKind::Arm => "arm",
            LoopKind::Timer => "",
        };
        assert_eq!(loop_, expected, "{}", m.name);
        assert_eq!(m.signals.len(), g.signals.len(), "{}", m.name);
        for (s, gs) in m.signals.iter().zip(g.signals) {
            let what = format!("{}.{}", m.name, s.name);
            assert_eq!(s.name, gs.name, "{what}");
            assert_eq!(s.start_bit, u64::from(gs.start_bit), "{what}");
            assert_eq!(s.size, u64::from(gs.len), "{what}");
            assert_eq!(s.byte_order, can_dbc::ByteOrder::LittleEndian, "{what}");
            assert_eq!(
                s.value_type == can_dbc::ValueType::Signed,
                gs.signed,
                "{what}"
            );
            assert_eq!(s.factor, gs.factor, "{what}");
            assert_eq!(s.offset, gs.offset, "{what}");
            assert_eq!(numeric(&s.min), gs.min, "{what}");
            assert_eq!(numeric(&s.max), gs.max, "{what}");
            assert_eq!(s.unit, gs.unit, "{what}");
            let vals = dbc
                .value_descriptions_for_signal(m.id, &s.name)
                .unwrap_or(&[]);
            assert_eq!(vals.len(), gs.values.len(), "{what}");
            for (v, gv) in vals.iter().zip(gs.values) {
                assert_eq!((v.id, v.description.as_str()), (gv.raw, gv.text), "{what}");
            }
        }
    }
    assert_eq!(map::DBC_BITRATE, 1_000_000);
    // The brief's ids.
    let expect = [
        ("BASE_CMD", 0x110),
        ("BASE_ENC", 0x190),
        ("BASE_STATUS", 0x191),
        ("ARM_A_CMD", 0x120),
        ("ARM_A_STATE", 0x1A0),
        ("ARM_B_CMD", 0x130),
        ("ARM_B_STATE", 0x1B0),
        ("EFFORT_FORCE", 0x1C0),
        ("EFFORT_TORQUE", 0x1C1),
        ("SONAR_0", 0x1D0),
        ("SONAR_5", 0x1D5),
    ];
    for (name, id) in expect {
        assert_eq!(
            MESSAGES.iter().find(|m| m.name == name).map(|m| m.id),
            Some(id),
            "{name}"
        );
    }
    let grip = map::msg::ARM_B_CMD.signal("GripperCmd").unwrap();
    assert_eq!(
        grip.values.iter().map(|v| v.text).collect::<Vec<_>>(),
        ["hold", "open", "close"]
    );
}
