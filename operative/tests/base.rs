//! OLMRA in lockstep with a fake base card: command gate, watchdog, stops, emergency stop,
//! card supervision, proximity, odometry, navigation to a target, malformed CAN frames.

mod common;

use common::{BaseRig, malformed_frames};
use operative::OperativeLayer as _;
use operative::supervision::Rejection;
use rt_core::can::CanBus;
use rt_core::can::map::{self, Message};
use rt_core::frames::{BaseCommand, LaserScan, status};
use rt_core::requests::{BaseCmdKind, Mode};

const MS: u64 = 1_000_000;

fn assert_still(rig: &BaseRig) {
    let s = rig.io.state();
    assert_eq!(
        (s.cmd_right, s.cmd_left),
        (0.0, 0.0),
        "commanded wheel speeds must stay 0: {s:?}"
    );
}

#[test]
fn idle_base_publishes_every_cycle_and_stays_still() {
    let mut rig = BaseRig::new();
    rig.steps(50);
    assert_eq!(rig.io.states_published(), 50);
    let s = rig.io.state();
    assert_eq!(s.mode, Mode::Idle.code());
    assert_eq!(s.header.seq, 50);
    assert_eq!(
        s.flags & (status::CARD_SILENT | status::CARD_FAULT),
        0,
        "{s:?}"
    );
    assert_still(&rig);
    assert!(rig.card.commands >= 49, "BASE_CMD every cycle at 200 Hz");
}

#[test]
fn gate_rejects_counts_and_never_moves() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    let vmax = rig.kb.navigation.v_max;
    let wmax = rig.kb.navigation.omega_max;
    let age = (rig.kb.safety.command_max_age * 1e9) as u64;
    let mut bad: Vec<(BaseCommand, Rejection)> = Vec::new();
    for (v, w) in [
        (f64::NAN, 0.0),
        (0.1, f64::NAN),
        (f64::INFINITY, 0.0),
        (0.0, f64::NEG_INFINITY),
    ] {
        bad.push((rig.velocity(v, w), Rejection::NotFinite));
    }
    bad.push((rig.velocity(vmax * 1.01, 0.0), Rejection::OutOfRange));
    bad.push((rig.velocity(-vmax * 1.01, 0.0), Rejection::OutOfRange));
    bad.push((rig.velocity(0.0, wmax * 1.01), Rejection::OutOfRange));
    let mut stale = rig.velocity(0.1, 0.0);
    stale.header.stamp_ns = rig.now - age - MS;
    bad.push((stale, Rejection::Stale));
    let mut future = rig.velocity(0.1, 0.0);
    future.header.stamp_ns = rig.now + age + MS;
    bad.push((future, Rejection::FromTheFuture));
    bad.push((rig.command(99), Rejection::UnknownKind(99)));
    let mut t = rig.command(BaseCmdKind::Target.code());
    t.target = [1.0, f64::NAN, 0.0];
    bad.push((t, Rejection::NotFinite));
    let mut t = rig.command(BaseCmdKind::Target.code());
    t.target = [1.0, 0.0, 0.0];
    t.max_speed = -0.1;
    bad.push((t, Rejection::OutOfRange));
    // Beyond the knowledge base's site.max_target_distance (150 m), and absurd.
    let far = rig.kb.site.max_target_distance;
    for target in [[far + 0.01, 0.0, 0.0], [1e6, 1e6, 0.0], [0.0, -1e300, 0.0]] {
        let mut t = rig.command(BaseCmdKind::Target.code());
        t.target = target;
        bad.push((t, Rejection::TooFar));
    }

    let stamped = rig.now;
    for (i, (cmd, why)) in bad.into_iter().enumerate() {
        let mut cmd = cmd;
        // Stamp each one at the moment it is sent (keeping the deliberate offsets).
        let offset = cmd.header.stamp_ns as i64 - stamped as i64;
        cmd.header.stamp_ns = (rig.now as i64 + offset) as u64;
        rig.send(cmd);
        rig.steps(3);
        let s = *rig.io.state();
        assert_eq!(
            s.rejected,
            i as u64 + 1,
            "command {i} ({why:?}) not counted"
        );
        assert_eq!(rig.olmra.last_rejection(), Some(why), "command {i}");
        assert_ne!(s.mode, Mode::Direct.code());
        assert_ne!(s.mode, Mode::Target.code());
        assert_still(&rig);
    }
    assert_eq!(rig.olmra.counter_values().rejected, rig.io.state().rejected);

    // A repeated seq from the same sender is not re-applied.
    let stop = rig.command(BaseCmdKind::Stop.code());
    rig.send(stop);
    rig.step();
    let n = rig.io.state().rejected;
    let mut again = rig.velocity(0.2, 0.0);
    again.header.seq = stop.header.seq;
    rig.send(again);
    rig.steps(5);
    assert_eq!(rig.io.state().rejected, n + 1);
    assert_eq!(rig.olmra.last_rejection(), Some(Rejection::Repeated));
    assert_eq!(rig.io.state().mode, Mode::Stopped.code());
    assert_still(&rig);
    assert_eq!(rig.card.angle_moved(), 0.0);
}

/// Streams velocity commands for `secs`, one per cycle.
fn drive(rig: &mut BaseRig, v: f64, w: f64, secs: f64) {
    let n = (secs * 1e9 / rig.period as f64) as usize;
    for _ in 0..n {
        let c = rig.velocity(v, w);
        rig.send(c);
        rig.step();
    }
}

#[test]
fn watchdog_zeroes_the_command_within_watchdog_plus_two_periods() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    drive(&mut rig, 0.2, 0.1, 1.0);
    let s = *rig.io.state();
    assert_eq!(s.mode, Mode::Direct.code());
    assert!(s.cmd_right > 0.0 && s.cmd_left > 0.0, "{s:?}");
    assert!(s.x > 0.05, "the base moved: {s:?}");
    let last_stamp = rig.now - rig.period; // the last command was stamped in the last step
    let wd = (rig.kb.safety.command_watchdog * 1e9) as u64;
    let mut zero_at = None;
    for _ in 0..200 {
        let t = rig.now;
        rig.step();
        let s = rig.io.state();
        if s.cmd_right == 0.0 && s.cmd_left == 0.0 {
            zero_at = Some(t);
            break;
        }
        assert!(
            s.cmd_right > 0.0,
            "no deceleration ramp before the watchdog: {s:?}"
        );
    }
    let zero_at = zero_at.expect("watchdog never fired");
    assert!(
        zero_at - last_stamp <= wd + 2 * rig.period,
        "zero after {} ms",
        (zero_at - last_stamp) / MS
    );
    assert!(zero_at - last_stamp >= wd, "fired early");
    eprintln!(
        "watchdog: zero {} ms after the last command",
        (zero_at - last_stamp) / MS
    );
    let s = rig.io.state();
    assert_eq!(s.mode, Mode::Stopped.code());
    assert_ne!(s.flags & status::WATCHDOG, 0);
    // A new command clears the flag and drives again.
    drive(&mut rig, 0.1, 0.0, 0.1);
    assert_eq!(rig.io.state().flags & status::WATCHDOG, 0);
    assert_eq!(rig.io.state().mode, Mode::Direct.code());
}

#[test]
fn stop_is_immediate() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    drive(&mut rig, 0.3, 0.0, 0.5);
    assert!(rig.io.state().cmd_right > 0.0);
    let c = rig.command(BaseCmdKind::Stop.code());
    rig.send(c);
    rig.step();
    assert_eq!(rig.io.state().mode, Mode::Stopped.code());
    assert_still(&rig);
    assert_eq!(
        rig.card.last_omega,
        (0.0, 0.0),
        "sent to the card in the same cycle"
    );
}

#[test]
fn estop_is_latched_until_reset_and_reset_leaves_the_base_stopped() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    drive(&mut rig, 0.3, 0.0, 0.5);
    let c = rig.command(BaseCmdKind::Estop.code());
    rig.send(c);
    rig.step();
    let s = *rig.io.state();
    assert_eq!(s.mode, Mode::Estop.code());
    assert_ne!(s.flags & status::ESTOP_LATCHED, 0);
    assert_still(&rig);
    assert!(!rig.card.enabled, "motors disabled in ESTOP");
    let before = s.rejected;
    drive(&mut rig, 0.3, 0.0, 0.2);
    let mut t = rig.command(BaseCmdKind::Target.code());
    t.target = [1.0, 0.0, 0.0];
    rig.send(t);
    rig.step();
    let s = *rig.io.state();
    assert_eq!(
        s.rejected,
        before + 41,
        "every motion command refused and counted"
    );
    assert_eq!(rig.olmra.last_rejection(), Some(Rejection::EstopLatched));
    assert_eq!(s.mode, Mode::Estop.code());
    assert_still(&rig);
    let c = rig.command(BaseCmdKind::Stop.code());
    rig.send(c);
    rig.step();
    assert_eq!(
        rig.io.state().mode,
        Mode::Estop.code(),
        "STOP does not release it"
    );
    let c = rig.command(BaseCmdKind::Reset.code());
    rig.send(c);
    rig.steps(20);
    let s = *rig.io.state();
    assert_eq!(s.mode, Mode::Stopped.code());
    assert_eq!(s.flags & status::ESTOP_LATCHED, 0);
    assert_still(&rig);
    assert!(rig.card.enabled, "re-enabled (at zero speed) after reset");
    drive(&mut rig, 0.2, 0.0, 0.2);
    assert!(rig.io.state().cmd_right > 0.0, "drives again after reset");
}

#[test]
fn estop_and_velocity_in_the_same_cycle_keeps_the_estop() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    let e = rig.command(BaseCmdKind::Estop.code());
    let v = rig.velocity(0.2, 0.0);
    rig.send(e);
    rig.send(v);
    rig.steps(3);
    assert_eq!(rig.io.state().mode, Mode::Estop.code());
    assert_eq!(rig.io.state().rejected, 1);
    assert_still(&rig);
}

#[test]
fn wheel_commands_are_clamped_and_rate_limited() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    let (vmax, wmax) = (rig.kb.navigation.v_max, rig.kb.navigation.omega_max);
    let g = rig.kb.base.clone();
    let step = g.wheel_accel_max * rig.period as f64 * 1e-9;
    let mut prev = (0.0, 0.0);
    for _ in 0..200 {
        let c = rig.velocity(vmax, wmax);
        rig.send(c);
        rig.step();
        let s = rig.io.state();
        assert!(
            s.cmd_right.abs() <= g.wheel_speed_max + 1e-12
                && s.cmd_left.abs() <= g.wheel_speed_max + 1e-12
        );
        assert!(
            (s.cmd_right - prev.0).abs() <= step + 1e-9
                && (s.cmd_left - prev.1).abs() <= step + 1e-9
        );
        prev = (s.cmd_right, s.cmd_left);
    }
    // Saturated: the faster wheel at the limit, and the curvature kept.
    let s = rig.io.state();
    assert!((s.cmd_right - g.wheel_speed_max).abs() < 1e-9, "{s:?}");
    let (r, l) = (g.wheel_radius, g.half_track);
    let (v, w) = (
        r * (s.cmd_right + s.cmd_left) / 2.0,
        r * (s.cmd_right - s.cmd_left) / (2.0 * l),
    );
    assert!(
        (w / v - wmax / vmax).abs() < 1e-9,
        "curvature {} vs {}",
        w / v,
        wmax / vmax
    );
}

#[test]
fn odometry_follows_the_encoders() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    drive(&mut rig, 0.25, 0.2, 2.0);
    rig.steps(100); // the watchdog stops it
    let s = *rig.io.state();
    let g = &rig.kb.base;
    let (ar, al) = rig.card.angles();
    let theta = g.wheel_radius * (ar - al) / (2.0 * g.half_track);
    assert!((s.theta - theta).abs() < 1e-3, "{} vs {theta}", s.theta);
    assert!(s.x > 0.3 && s.y > 0.01, "{s:?}");
    assert_eq!((s.wheel_right, s.wheel_left), (0.0, 0.0));
}

#[test]
fn proximity_slows_then_stops_in_the_direction_of_motion_only() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    drive(&mut rig, 0.3, 0.0, 1.0);
    let free = rig.io.state().cmd_right;
    // Sonar 2 and 3 look straight ahead from the front edge.
    rig.card.sonar[2] = 0.35;
    rig.card.sonar[3] = 0.35;
    drive(&mut rig, 0.3, 0.0, 1.0);
    let s = *rig.io.state();
    assert!(
        s.nearest_obstacle < 0.36 && s.nearest_obstacle > 0.3,
        "{s:?}"
    );
    assert!(
        s.cmd_right < 0.7 * free && s.cmd_right > 0.0,
        "slowed: {} vs {free}",
        s.cmd_right
    );
    assert_eq!(s.flags & status::PROXIMITY_STOP, 0);
    rig.card.sonar[2] = 0.08;
    rig.card.sonar[3] = 0.08;
    drive(&mut rig, 0.3, 0.0, 0.1);
    let s = *rig.io.state();
    assert_ne!(s.flags & status::PROXIMITY_STOP, 0, "{s:?}");
    assert_still(&rig);
    // Backing away is allowed.
    drive(&mut rig, -0.2, 0.0, 0.3);
    let s = *rig.io.state();
    assert!(s.cmd_right < 0.0 && s.cmd_left < 0.0, "{s:?}");
    assert_eq!(s.flags & status::PROXIMITY_STOP, 0);
}

#[test]
fn laser_wall_ahead_stops_direct_driving() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    let kb = rig.kb.clone();
    let mut scan = LaserScan {
        angle_min: -kb.laser.fov as f32 / 2.0,
        angle_increment: (kb.laser.fov / (kb.laser.beams - 1) as f64) as f32,
        range_min: kb.laser.range_min as f32,
        range_max: kb.laser.range_max as f32,
        count: kb.laser.beams as u32,
        ..LaserScan::default()
    };
    // A wall 0.1 m in front of the outline, perpendicular to x.
    let wall_x = kb.base.outline_front + 0.1 - kb.laser.pose.x;
    for i in 0..kb.laser.beams {
        let a = f64::from(scan.angle_min) + i as f64 * f64::from(scan.angle_increment);
        let r = if a.cos() > 1e-3 {
            (wall_x / a.cos()).min(kb.laser.range_max)
        } else {
            kb.laser.range_max
        };
        scan.ranges[i] = r as f32;
    }
    for _ in 0..50 {
        scan.header.stamp_ns = rig.now;
        rig.io.set_laser(&scan);
        let c = rig.velocity(0.3, 0.0);
        rig.send(c);
        rig.step();
    }
    let s = *rig.io.state();
    assert!((s.nearest_obstacle - 0.1).abs() < 0.01, "{s:?}");
    assert_ne!(s.flags & status::PROXIMITY_STOP, 0);
    assert_eq!(s.flags & status::LASER_STALE, 0);
    assert_still(&rig);
    // Without new scans the laser goes stale.
    drive(&mut rig, 0.0, 0.0, 0.5);
    assert_ne!(rig.io.state().flags & status::LASER_STALE, 0);
}

#[test]
fn silent_card_stops_the_base_and_refuses_motion() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    drive(&mut rig, 0.3, 0.0, 0.5);
    rig.card.silent = true;
    drive(&mut rig, 0.3, 0.0, 0.05);
    let s = *rig.io.state();
    assert_ne!(s.flags & status::CARD_SILENT, 0, "{s:?}");
    assert_eq!(s.mode, Mode::Stopped.code());
    assert_still(&rig);
    assert_eq!(rig.olmra.last_rejection(), Some(Rejection::CardNotReady));
    rig.card.silent = false;
    rig.steps(3);
    assert_eq!(rig.io.state().flags & status::CARD_SILENT, 0);
    drive(&mut rig, 0.3, 0.0, 0.2);
    assert!(rig.io.state().cmd_right > 0.0);
}

#[test]
fn card_fault_stops_the_base() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    drive(&mut rig, 0.3, 0.0, 0.5);
    rig.card.watchdog_tripped = true;
    drive(&mut rig, 0.3, 0.0, 0.05);
    let s = *rig.io.state();
    assert_ne!(s.flags & status::CARD_FAULT, 0, "{s:?}");
    assert_eq!(s.mode, Mode::Stopped.code());
    assert_still(&rig);
    assert!(
        rig.card.enabled,
        "Enable stays 1 so a tripped card can re-arm"
    );
    rig.card.watchdog_tripped = false;
    drive(&mut rig, 0.3, 0.0, 0.2);
    assert_eq!(rig.io.state().flags & status::CARD_FAULT, 0);
    assert!(rig.io.state().cmd_right > 0.0);
}

#[test]
fn sonar_belt_is_published_when_complete() {
    let mut rig = BaseRig::new();
    rig.card.sonar[7] = 1.234;
    rig.steps(20);
    let ring = rig.io.sonar().expect("a complete belt");
    assert!((ring.ranges[7] - 1.234).abs() < 1e-6);
    assert!(rig.io.sonars_published() >= 2);
}

#[test]
fn malformed_can_frames_are_counted_without_panic() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    let before = rig.olmra.counter_values().can_errors;
    for f in malformed_frames() {
        rig.card.bus.send(&f).unwrap();
    }
    rig.step();
    assert_eq!(rig.olmra.counter_values().can_errors, before + 3);
    // Every id with every length: no panic, every frame accounted for.
    let rx0 = rig.olmra.counter_values().can_rx;
    let mut sent = 0;
    for id in 0..0x800u32 {
        for len in [0usize, 3, 8] {
            let f = rt_core::can::CanFrame::new(id, &[0xA5; 8][..len]).unwrap();
            rig.card.bus.send(&f).unwrap();
            sent += 1;
            rig.olmra.step(rig.now, &mut rig.bus, &mut rig.io);
        }
    }
    rig.steps(5);
    assert!(rig.olmra.counter_values().can_rx >= rx0 + sent);
    assert_eq!(rig.io.state().mode, Mode::Idle.code());
}

#[test]
fn target_is_reached_and_reported() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    let mut t = rig.command(BaseCmdKind::Target.code());
    t.target = [1.2, 0.4, 0.5];
    t.request_id = 42;
    rig.send(t);
    let mut reached = false;
    for _ in 0..(60.0e9 / rig.period as f64) as usize {
        rig.step();
        let s = rig.io.state();
        let (r, l) = (rig.kb.base.wheel_radius, rig.kb.base.half_track);
        let v = r * (s.cmd_right + s.cmd_left) / 2.0;
        let w = r * (s.cmd_right - s.cmd_left) / (2.0 * l);
        assert!(
            v.abs() <= rig.kb.navigation.v_max + 1e-9
                && w.abs() <= rig.kb.navigation.omega_max + 1e-9
        );
        if s.flags & status::TARGET_REACHED != 0 {
            reached = true;
            break;
        }
    }
    let s = *rig.io.state();
    assert!(reached, "target not reached: {s:?}");
    assert_eq!(s.mode, Mode::Target.code());
    assert_eq!(s.request_id, 42);
    assert_eq!(s.target, [1.2, 0.4, 0.5]);
    let tol = rig.kb.navigation.position_tolerance;
    assert!((s.x - 1.2).hypot(s.y - 0.4) <= tol, "{s:?}");
    assert!(
        (s.theta - 0.5).abs() <= rig.kb.navigation.heading_tolerance,
        "{s:?}"
    );
    assert_still(&rig);
    rig.steps(50);
    assert_still(&rig);
    assert_ne!(rig.io.state().flags & status::TARGET_REACHED, 0);
}

#[test]
fn shutdown_disables_the_motors() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    drive(&mut rig, 0.2, 0.0, 0.2);
    rig.olmra.shutdown(&mut rig.bus);
    let mut got = None;
    while let Ok(Some(f)) = rig.card.bus.try_recv() {
        if let Ok(Message::BaseCmd(c)) = map::decode(&f) {
            got = Some(c);
        }
    }
    let c = got.expect("a final BASE_CMD");
    assert!(!c.enable);
    assert_eq!((c.omega_right, c.omega_left), (0.0, 0.0));
}

#[test]
fn an_encoder_counter_jump_does_not_move_the_pose() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    let errors = rig.olmra.counter_values().can_errors;
    let jump = map::BaseEnc {
        ticks_right: 1_000_000_000,
        ticks_left: -5,
    }
    .encode()
    .unwrap();
    rig.card.bus.send(&jump).unwrap();
    rig.steps(5);
    let s = *rig.io.state();
    assert_eq!((s.x, s.y, s.theta), (0.0, 0.0, 0.0), "{s:?}");
    assert_eq!(
        rig.olmra.counter_values().can_errors,
        errors + 2,
        "the jump there and back"
    );
    drive(&mut rig, 0.2, 0.0, 0.5);
    assert!(rig.io.state().x > 0.02, "odometry resumes");
}
