//! OLARA in lockstep with fake arm cards: command gate, target profiles (reached within
//! 0.1°, limits held at every step), direct mode on a limit, watchdog, emergency stop,
//! gripper, effort sensor, card supervision, malformed CAN frames.

#![allow(clippy::needless_range_loop)] // joints index several parallel arrays

mod common;

use common::{ArmRig, malformed_frames};
use operative::OperativeLayer as _;
use operative::supervision::Rejection;
use rt_core::can::CanBus;
use rt_core::can::map::{self, Message};
use rt_core::config::KnowledgeBase;
use rt_core::frames::{ARM_JOINTS, ArmCommand, ArmState, gripper, status};
use rt_core::requests::ARM_REACHED_TOLERANCE as REACHED_TOLERANCE;
use rt_core::requests::{ArmCmdKind, Mode};

const MS: u64 = 1_000_000;

fn assert_still(before: &ArmState, now: &ArmState) {
    assert_eq!(
        now.qd_cmd, [0.0; ARM_JOINTS],
        "setpoint velocities must stay 0: {now:?}"
    );
    assert_eq!(now.q_cmd, before.q_cmd, "setpoints must not move");
}

#[test]
fn waits_for_both_cards_before_enabling_or_moving() {
    let q0 = [0.1, 0.2, 0.3, -0.1, -0.2, 0.05];
    let mut rig = ArmRig::with_start(KnowledgeBase::embedded(), q0);
    let c = rig.velocity([0.1; ARM_JOINTS]);
    rig.send(c);
    rig.step();
    assert_eq!(rig.olara.last_rejection(), Some(Rejection::CardNotReady));
    assert_eq!(
        rig.cards.enabled,
        [false, false],
        "motors off until the positions are known"
    );
    rig.steps(5);
    let s = *rig.io.state();
    assert_eq!(rig.cards.enabled, [true, true]);
    for k in 0..ARM_JOINTS {
        assert!(
            (s.q_cmd[k] - q0[k]).abs() < 1e-4,
            "setpoint starts at the measured position: {s:?}"
        );
    }
    assert_eq!(
        s.flags & (status::CARD_SILENT | status::CARD_FAULT),
        0,
        "{s:?}"
    );
}

#[test]
fn gate_rejects_counts_and_never_moves() {
    let mut rig = ArmRig::new();
    rig.warm_up();
    let l = rig.kb.arm.clone();
    let age = (rig.kb.safety.command_max_age * 1e9) as u64;
    let before = *rig.io.state();
    let mut bad: Vec<(ArmCommand, Rejection)> = Vec::new();
    for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut qd = [0.0; ARM_JOINTS];
        qd[3] = x;
        bad.push((rig.velocity(qd), Rejection::NotFinite));
        let mut q = [0.0; ARM_JOINTS];
        q[1] = x;
        bad.push((rig.target(q, [0.0; ARM_JOINTS]), Rejection::NotFinite));
        let mut v = [0.0; ARM_JOINTS];
        v[5] = x;
        bad.push((rig.target([0.0; ARM_JOINTS], v), Rejection::NotFinite));
    }
    for k in 0..ARM_JOINTS {
        let mut qd = [0.0; ARM_JOINTS];
        qd[k] = l.v_max[k] * 1.01;
        bad.push((rig.velocity(qd), Rejection::OutOfRange));
        let mut q = [0.0; ARM_JOINTS];
        q[k] = l.q_max[k] + 1e-6;
        bad.push((rig.target(q, [0.0; ARM_JOINTS]), Rejection::OutOfRange));
        q[k] = l.q_min[k] - 1e-6;
        bad.push((rig.target(q, [0.0; ARM_JOINTS]), Rejection::OutOfRange));
        let mut v = [0.0; ARM_JOINTS];
        v[k] = -0.1;
        bad.push((rig.target([0.0; ARM_JOINTS], v), Rejection::OutOfRange));
    }
    let mut stale = rig.velocity([0.1; ARM_JOINTS]);
    stale.header.stamp_ns = rig.now - age - MS;
    bad.push((stale, Rejection::Stale));
    let mut future = rig.velocity([0.1; ARM_JOINTS]);
    future.header.stamp_ns = rig.now + age + MS;
    bad.push((future, Rejection::FromTheFuture));
    bad.push((rig.command(77), Rejection::UnknownKind(77)));
    let stamped = rig.now;
    for (i, (mut cmd, why)) in bad.into_iter().enumerate() {
        let offset = cmd.header.stamp_ns as i64 - stamped as i64;
        cmd.header.stamp_ns = (rig.now as i64 + offset) as u64;
        rig.send(cmd);
        rig.steps(2);
        let s = *rig.io.state();
        assert_eq!(
            s.rejected,
            i as u64 + 1,
            "command {i} ({why:?}) not counted"
        );
        assert_eq!(rig.olara.last_rejection(), Some(why), "command {i}");
        assert!(s.mode != Mode::Direct.code() && s.mode != Mode::Target.code());
        assert_still(&before, &s);
    }
    // Repeated seq.
    let stop = rig.command(ArmCmdKind::Stop.code());
    rig.send(stop);
    rig.step();
    let n = rig.io.state().rejected;
    let mut again = rig.velocity([0.1; ARM_JOINTS]);
    again.header.seq = stop.header.seq;
    rig.send(again);
    rig.steps(5);
    assert_eq!(rig.io.state().rejected, n + 1);
    assert_eq!(rig.olara.last_rejection(), Some(Rejection::Repeated));
    assert_still(&before, rig.io.state());
}

/// Follows a target to the end; checks the limits at every published state.
fn follow(rig: &mut ArmRig, v_eff: [f64; ARM_JOINTS], max_s: f64) -> usize {
    let l = rig.kb.arm.clone();
    let dt = rig.period as f64 * 1e-9;
    let mut prev = *rig.io.state();
    let n = (max_s / dt) as usize;
    for i in 0..n {
        rig.step();
        let s = *rig.io.state();
        for k in 0..ARM_JOINTS {
            assert!(
                s.q_cmd[k] >= l.q_min[k] && s.q_cmd[k] <= l.q_max[k],
                "joint {k} beyond Table 1: {s:?}"
            );
            assert!(
                s.qd_cmd[k].abs() <= v_eff[k] * (1.0 + 1e-6) + 1e-9,
                "joint {k} too fast: {}",
                s.qd_cmd[k]
            );
            let acc = (s.qd_cmd[k] - prev.qd_cmd[k]) / dt;
            assert!(
                acc.abs() <= l.a_max[k] * (1.0 + 1e-6) + 1e-6,
                "joint {k} accelerates at {acc}"
            );
            let vel = (s.q_cmd[k] - prev.q_cmd[k]) / dt;
            assert!(
                vel.abs() <= v_eff[k] * (1.0 + 1e-6) + 1e-9,
                "joint {k} setpoint moves at {vel}"
            );
        }
        prev = s;
        if s.flags & status::TARGET_REACHED != 0 {
            return i;
        }
    }
    panic!("target not reached within {max_s} s: {prev:?}");
}

#[test]
fn targets_are_reached_within_a_tenth_of_a_degree_inside_the_limits() {
    let mut rig = ArmRig::new();
    rig.warm_up();
    let l = rig.kb.arm.clone();
    let targets = [
        ([0.5, 0.3, 1.0, -0.5, 0.2, 1.2], [0.0; ARM_JOINTS]),
        (l.q_max, [0.0; ARM_JOINTS]),
        (l.q_min, [0.2, 0.0, 1e9, 0.1, 0.0, 0.3]),
        ([0.0; ARM_JOINTS], [0.0; ARM_JOINTS]),
    ];
    for (id, (q, v)) in targets.into_iter().enumerate() {
        let mut cmd = rig.target(q, v);
        cmd.request_id = 100 + id as u64;
        rig.send(cmd);
        let mut v_eff = l.v_max;
        for k in 0..ARM_JOINTS {
            if v[k] > 0.0 {
                v_eff[k] = v[k].min(l.v_max[k]);
            }
        }
        follow(&mut rig, v_eff, 60.0);
        let s = *rig.io.state();
        assert_eq!(s.mode, Mode::Target.code());
        assert_eq!(s.request_id, 100 + id as u64);
        assert_eq!(s.q_target, q);
        for k in 0..ARM_JOINTS {
            assert!(
                (s.q[k] - q[k]).abs() < REACHED_TOLERANCE,
                "joint {k}: {} vs {}",
                s.q[k],
                q[k]
            );
        }
        assert_eq!(s.qd_cmd, [0.0; ARM_JOINTS]);
    }
}

#[test]
fn retarget_mid_motion_keeps_the_limits() {
    let mut rig = ArmRig::new();
    rig.warm_up();
    let l = rig.kb.arm.clone();
    let c = rig.target(l.q_max, [0.0; ARM_JOINTS]);
    rig.send(c);
    rig.steps(400);
    assert!(rig.io.state().qd_cmd.iter().any(|v| v.abs() > 0.1));
    let c = rig.target(l.q_min, [0.0; ARM_JOINTS]);
    rig.send(c);
    follow(&mut rig, l.v_max, 60.0);
}

#[test]
fn direct_mode_stops_on_a_limit_and_the_watchdog_freezes_the_setpoints() {
    let mut rig = ArmRig::new();
    rig.warm_up();
    let l = rig.kb.arm.clone();
    let mut qd = [0.0; ARM_JOINTS];
    qd[0] = l.v_max[0];
    qd[4] = -l.v_max[4];
    let dt = rig.period as f64 * 1e-9;
    let mut prev = *rig.io.state();
    for _ in 0..(4.0 / dt) as usize {
        let c = rig.velocity(qd);
        rig.send(c);
        rig.step();
        let s = *rig.io.state();
        assert!(
            s.q_cmd[0] <= l.q_max[0] && s.q_cmd[4] >= l.q_min[4],
            "{s:?}"
        );
        for k in 0..ARM_JOINTS {
            assert!(s.qd_cmd[k].abs() <= l.v_max[k] + 1e-12);
        }
        prev = s;
    }
    let s = prev;
    assert_eq!(s.mode, Mode::Direct.code());
    assert_eq!(s.q_cmd[0], l.q_max[0]);
    assert_eq!(s.q_cmd[4], l.q_min[4]);
    assert_ne!(s.flags & status::AT_LIMIT, 0);

    // Move joint 2 only, then stop sending.
    let mut qd = [0.0; ARM_JOINTS];
    qd[1] = 0.3;
    for _ in 0..100 {
        let c = rig.velocity(qd);
        rig.send(c);
        rig.step();
    }
    assert!(rig.io.state().qd_cmd[1] > 0.25);
    let last_stamp = rig.now - rig.period;
    let wd = (rig.kb.safety.command_watchdog * 1e9) as u64;
    let zero_at = loop {
        let t = rig.now;
        rig.step();
        if rig.io.state().qd_cmd == [0.0; ARM_JOINTS] {
            break t;
        }
        assert!(t - last_stamp < 2 * wd, "watchdog never fired");
    };
    assert!(zero_at - last_stamp <= wd + 2 * rig.period && zero_at - last_stamp >= wd);
    let frozen = *rig.io.state();
    assert_eq!(frozen.mode, Mode::Stopped.code());
    assert_ne!(frozen.flags & status::WATCHDOG, 0);
    rig.steps(100);
    assert_still(&frozen, rig.io.state());
}

#[test]
fn estop_is_latched_until_reset_and_reset_leaves_the_arm_stopped() {
    let mut rig = ArmRig::new();
    rig.warm_up();
    let c = rig.target([0.5; ARM_JOINTS], [0.0; ARM_JOINTS]);
    rig.send(c);
    rig.steps(200);
    let c = rig.command(ArmCmdKind::Estop.code());
    rig.send(c);
    rig.step();
    let frozen = *rig.io.state();
    assert_eq!(frozen.mode, Mode::Estop.code());
    assert_ne!(frozen.flags & status::ESTOP_LATCHED, 0);
    assert_eq!(frozen.qd_cmd, [0.0; ARM_JOINTS]);
    assert_eq!(rig.cards.enabled, [false, false]);
    let before = frozen.rejected;
    for kind in [
        ArmCmdKind::Velocity.code(),
        ArmCmdKind::Target.code(),
        ArmCmdKind::GripperClose.code(),
    ] {
        let c = rig.command(kind);
        rig.send(c);
        rig.step();
    }
    assert_eq!(rig.io.state().rejected, before + 3);
    assert_eq!(rig.olara.last_rejection(), Some(Rejection::EstopLatched));
    assert_still(&frozen, rig.io.state());
    let c = rig.command(ArmCmdKind::Reset.code());
    rig.send(c);
    rig.steps(50);
    let s = *rig.io.state();
    assert_eq!(s.mode, Mode::Stopped.code());
    assert_eq!(s.flags & status::ESTOP_LATCHED, 0);
    assert_eq!(s.qd_cmd, [0.0; ARM_JOINTS]);
    assert_eq!(rig.cards.enabled, [true, true]);
    for k in 0..ARM_JOINTS {
        // The setpoint restarts from the measured position (encoder resolution 1e-4 rad).
        assert!(
            (s.q_cmd[k] - frozen.q_cmd[k]).abs() <= 1e-4,
            "stays where it stopped: {s:?}"
        );
    }
}

#[test]
fn gripper_opens_and_closes_and_effort_is_read() {
    let mut rig = ArmRig::new();
    rig.warm_up();
    let c = rig.command(ArmCmdKind::GripperClose.code());
    rig.send(c);
    rig.steps(3);
    assert_eq!(rig.io.state().gripper, gripper::CLOSED);
    let c = rig.command(ArmCmdKind::GripperOpen.code());
    rig.send(c);
    rig.steps(3);
    let s = *rig.io.state();
    assert_eq!(s.gripper, gripper::OPEN);
    assert_eq!(
        s.mode,
        Mode::Idle.code(),
        "gripper commands leave the joints alone"
    );
    assert!(
        (s.wrench[2] + 7.85).abs() < 0.01 && (s.wrench[3] - 0.1).abs() < 0.001,
        "{:?}",
        s.wrench
    );
}

#[test]
fn silent_or_faulted_card_holds_the_arm_and_a_target_resumes() {
    let mut rig = ArmRig::new();
    rig.warm_up();
    let c = rig.target([0.5; ARM_JOINTS], [0.0; ARM_JOINTS]);
    rig.send(c);
    rig.steps(300);
    rig.cards.silent = true;
    rig.steps(5);
    let s = *rig.io.state();
    assert_ne!(s.flags & status::CARD_SILENT, 0);
    assert_eq!(
        s.mode,
        Mode::Target.code(),
        "a target is paused, not abandoned"
    );
    assert_eq!(s.qd_cmd, [0.0; ARM_JOINTS]);
    let held = s.q_cmd;
    rig.steps(50);
    assert_eq!(
        rig.io.state().q_cmd,
        held,
        "the joints hold while a card is silent"
    );
    rig.cards.silent = false;
    rig.steps(5);
    assert_eq!(rig.io.state().flags & status::CARD_SILENT, 0);
    let mut reached = false;
    for _ in 0..10_000 {
        rig.step();
        if rig.io.state().flags & status::TARGET_REACHED != 0 {
            reached = true;
            break;
        }
    }
    assert!(reached, "the target resumes once the card answers again");
    for k in 0..ARM_JOINTS {
        assert!((rig.io.state().q[k] - 0.5).abs() < 0.1f64.to_radians());
    }
    rig.cards.fault = true;
    rig.steps(2);
    let c = rig.target([0.2; ARM_JOINTS], [0.0; ARM_JOINTS]);
    rig.send(c);
    rig.steps(5);
    let s = *rig.io.state();
    assert_ne!(s.flags & status::CARD_FAULT, 0);
    assert_eq!(rig.olara.last_rejection(), Some(Rejection::CardNotReady));
    assert_eq!(
        s.qd_cmd, [0.0; ARM_JOINTS],
        "nothing moves while a card is faulted"
    );
    assert!(
        (s.q_target[0] - 0.5).abs() < 1e-12,
        "the refused target was not taken"
    );
}

#[test]
fn malformed_can_frames_are_counted_without_panic() {
    let mut rig = ArmRig::new();
    rig.warm_up();
    let before = rig.olara.counter_values().can_errors;
    for f in malformed_frames() {
        rig.cards.bus.send(&f).unwrap();
    }
    rig.step();
    assert_eq!(rig.olara.counter_values().can_errors, before + 3);
    for id in 0..0x800u32 {
        for len in [0usize, 2, 8] {
            let f = rt_core::can::CanFrame::new(id, &[0x5A; 8][..len]).unwrap();
            rig.cards.bus.send(&f).unwrap();
            rig.olara.step(rig.now, &mut rig.bus, &mut rig.io);
        }
    }
    rig.steps(5);
    let l = rig.kb.arm.clone();
    let s = rig.io.state();
    assert!(
        s.q_cmd
            .iter()
            .enumerate()
            .all(|(k, q)| *q >= l.q_min[k] && *q <= l.q_max[k])
    );
}

#[test]
fn shutdown_disables_both_cards() {
    let mut rig = ArmRig::new();
    rig.warm_up();
    let c = rig.command(ArmCmdKind::GripperClose.code());
    rig.send(c);
    rig.step();
    rig.olara.shutdown(&mut rig.bus);
    let mut last = Vec::new();
    while let Ok(Some(f)) = rig.cards.bus.try_recv() {
        if let Ok(Message::ArmCmd(c)) = map::decode(&f) {
            last.push(c);
        }
    }
    assert_eq!(last.len(), 2, "one final command per card");
    assert!(
        last.iter().all(|c| !c.enable && c.gripper_cmd == 0),
        "{last:?}"
    );
}
