//! Bus load: the frame-length formula, the loop dividers and the default figures.

use rt_core::can::load::{BusLoadError, bus_load, frame_bits, loop_divider, message_rate_hz};
use rt_core::can::map::{MESSAGES, msg};

#[test]
fn frame_length_formula_on_known_frames() {
    // Davis et al. 2007: 47 + 8n + ⌊(34 + 8n − 1)/4⌋ (standard), 67 + 8n + ⌊(54 + 8n − 1)/4⌋.
    assert_eq!(frame_bits(8, false), 135);
    assert_eq!(frame_bits(0, false), 55);
    assert_eq!(frame_bits(6, false), 115);
    assert_eq!(frame_bits(1, false), 65);
    assert_eq!(frame_bits(8, true), 160);
    assert_eq!(frame_bits(0, true), 80);
    for n in 0..=8u8 {
        let n32 = u32::from(n);
        assert_eq!(frame_bits(n, false), 47 + 8 * n32 + (34 + 8 * n32 - 1) / 4);
        assert_eq!(frame_bits(n, true), 67 + 8 * n32 + (54 + 8 * n32 - 1) / 4);
    }
}

#[test]
fn loop_dividers() {
    // A 2 ms message: every 2nd cycle at 1 kHz (500 Hz), every cycle at 300 and 500 Hz.
    assert_eq!(loop_divider(&msg::ARM_A_CMD, 1000.0), 2);
    assert_eq!(loop_divider(&msg::ARM_A_CMD, 500.0), 1);
    assert_eq!(loop_divider(&msg::ARM_A_CMD, 300.0), 1);
    assert_eq!(loop_divider(&msg::ARM_A_CMD, 1500.0), 3);
    assert_eq!(message_rate_hz(&msg::ARM_A_CMD, 200.0, 1000.0), 500.0);
    assert_eq!(message_rate_hz(&msg::ARM_A_CMD, 200.0, 300.0), 300.0);
    // A 5 ms message on the base loop.
    assert_eq!(loop_divider(&msg::BASE_CMD, 200.0), 1);
    assert_eq!(loop_divider(&msg::BASE_CMD, 1000.0), 5);
    assert_eq!(loop_divider(&msg::BASE_CMD, 333.0), 2);
    assert_eq!(message_rate_hz(&msg::BASE_CMD, 333.0, 0.0), 166.5);
    // Timer messages ignore the loops.
    assert_eq!(message_rate_hz(&msg::SONAR_0, 1000.0, 1000.0), 25.0);
    assert_eq!(message_rate_hz(&msg::EFFORT_FORCE, 0.0, 0.0), 250.0);
    // Nonsense rates do not panic.
    assert_eq!(loop_divider(&msg::BASE_CMD, f64::NAN), 1);
    assert_eq!(message_rate_hz(&msg::BASE_CMD, -5.0, 0.0), 0.0);
}

#[test]
fn default_rates_are_well_under_70_percent() {
    let l = bus_load(1_000_000, 200.0, 500.0);
    println!("{l}");
    assert_eq!(l.rows.len(), MESSAGES.len());
    assert!(l.load < 0.5, "load {}", l.load);
    l.check(0.7).unwrap();
    // By hand: 200×115 + 200×135 + 50×135 + 4×500×135 + 2×250×135 + 6×25×135.
    let expected = 200.0 * 115.0
        + 200.0 * 135.0
        + 50.0 * 135.0
        + 4.0 * 500.0 * 135.0
        + 2.0 * 250.0 * 135.0
        + 6.0 * 25.0 * 135.0;
    assert!(
        (l.total_bits_per_s - expected).abs() < 1e-6,
        "{} vs {expected}",
        l.total_bits_per_s
    );
    let sum: f64 = l.rows.iter().map(|r| r.bits_per_s).sum();
    assert!((sum - l.total_bits_per_s).abs() < 1e-9);
}

#[test]
fn both_loops_at_1khz_still_fit() {
    let l = bus_load(1_000_000, 1000.0, 1000.0);
    println!("{l}");
    l.check(0.7).unwrap();
}

#[test]
fn slow_bus_is_refused() {
    let l = bus_load(250_000, 1000.0, 1000.0);
    match l.check(0.7) {
        Err(BusLoadError::TooHigh { load, max }) => {
            assert!(load > 1.0, "{load}");
            assert_eq!(max, 0.7);
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(
        bus_load(0, 200.0, 500.0).check(0.7),
        Err(BusLoadError::ZeroBitrate)
    );
    let text = l.to_string();
    assert!(
        text.contains("ARM_A_CMD") && text.contains("total"),
        "{text}"
    );
}
