//! Behaviour of the simulated cards and physics, driven over an in-memory CAN bus.

mod common;

use common::{MS, Rig};
use rt_core::can::CanFrame;
use rt_core::can::map::{self, ArmCard, Message, ids};
use rt_core::config::KnowledgeBase;
use rt_core::frames::{ARM_JOINTS, gripper};
use rt_core::odometry::Pose2;
use sim_plant::geometry::Obb;
use sim_plant::world::Wall;
use sim_plant::{PlantOptions, World};
use std::f64::consts::TAU;

fn kb() -> KnowledgeBase {
    KnowledgeBase::embedded()
}

fn encoders(rig: &Rig) -> Vec<(u64, [i32; 2])> {
    rig.messages()
        .into_iter()
        .filter_map(|(t, m)| match m {
            Message::BaseEnc(e) => Some((t, [e.ticks_right, e.ticks_left])),
            _ => None,
        })
        .collect()
}

#[test]
fn commanded_wheel_speed_gives_the_expected_ticks() {
    let kb = kb();
    let mut rig = Rig::open_floor();
    let (wr, wl) = (2.0, 1.0);
    rig.run_ms(3000, |r, t| {
        if t % (5 * MS) == 0 {
            r.base(wr, wl, true);
        }
    });
    let enc = encoders(&rig);
    assert_eq!(enc.len(), 600, "one BASE_ENC per BASE_CMD");
    // Steady state from 1 s on: ticks per second = ω · ticks_per_rev / 2π.
    let at = |ms: u64| enc.iter().find(|(t, _)| *t >= ms * MS).unwrap().1;
    let (a, b) = (at(1000), at(2900));
    let per_rad = f64::from(kb.base.encoder_ticks_per_rev) / TAU;
    for (k, w) in [wr, wl].into_iter().enumerate() {
        let got = f64::from(b[k] - a[k]);
        let expect = w * 1.9 * per_rad;
        assert!(
            (got - expect).abs() < 2.0,
            "wheel {k}: {got} ticks, expected {expect}"
        );
    }
    // The true pose follows the wheels: the heading is the advance difference over 2L.
    let angles = rig.plant.base().wheel_angles();
    let r = kb.base.wheel_radius;
    let dtheta = r * (angles[0] - angles[1]) / (2.0 * kb.base.half_track);
    let th = rig.plant.truth().base_pose[2];
    assert!(
        (rt_core::odometry::wrap_angle(dtheta - th)).abs() < 1e-9,
        "{dtheta} vs {th}"
    );
}

#[test]
fn base_watchdog_stops_the_wheels_after_50_ms() {
    let mut rig = Rig::open_floor();
    rig.run_ms(500, |r, t| {
        if t % (5 * MS) == 0 {
            r.base(3.0, 3.0, true);
        }
    });
    // Last command at t = 495 ms. Run on without commands.
    rig.run_ms(500, |_, _| {});
    let status: Vec<(u64, map::BaseStatus)> = rig
        .messages()
        .into_iter()
        .filter_map(|(t, m)| match m {
            Message::BaseStatus(s) => Some((t, s)),
            _ => None,
        })
        .collect();
    assert_eq!(status.len(), 50, "BASE_STATUS every 20 ms");
    for (t, s) in &status {
        let age = t.saturating_sub(495 * MS);
        if *t <= 540 * MS {
            assert!(s.motors_enabled && !s.watchdog_tripped, "at {t}: {s:?}");
        } else if *t >= 560 * MS {
            assert!(
                !s.motors_enabled && s.watchdog_tripped,
                "at {t} (age {age}): {s:?}"
            );
        }
    }
    assert_eq!(rig.plant.base().wheel_speeds(), [0.0, 0.0]);
    assert!(rig.plant.base_watchdog().tripped());
    assert_eq!(rig.plant.stats().watchdog_trips, 1);
    // A command with Enable = 0 leaves it tripped; Enable = 1 clears it.
    rig.base(1.0, 1.0, false);
    rig.step(MS);
    assert!(rig.plant.base_watchdog().tripped());
    rig.base(1.0, 1.0, true);
    rig.step(MS);
    assert!(!rig.plant.base_watchdog().tripped() && rig.plant.base_watchdog().motors_on());
}

#[test]
fn enable_zero_switches_the_motors_off() {
    let mut rig = Rig::open_floor();
    rig.run_ms(1000, |r, t| {
        if t % (5 * MS) == 0 {
            r.base(3.0, 3.0, t < 500 * MS);
        }
    });
    assert_eq!(rig.plant.base().wheel_speeds(), [0.0, 0.0]);
    assert!(!rig.plant.base_watchdog().tripped());
}

#[test]
fn arm_watchdog_holds_the_joints() {
    let mut rig = Rig::open_floor();
    rig.run_ms(300, |r, t| {
        if t % (2 * MS) == 0 {
            r.arm(ArmCard::A, [1.2, 0.0, 0.0], true, 0);
            r.arm(ArmCard::B, [0.0, 0.0, 0.0], true, 0);
        }
    });
    let moving = rig.plant.arm().qd()[0];
    assert!(moving > 0.1, "joint 1 moves: {moving}");
    rig.run_ms(100, |_, _| {});
    let q = rig.plant.truth().q[0];
    assert!(rig.plant.arm_watchdog(ArmCard::A).tripped());
    rig.run_ms(200, |_, _| {});
    assert_eq!(rig.plant.truth().q[0], q, "held");
    assert!(q < 1.2);
    // The answer to the next command still shows the trip.
    rig.rx.clear();
    rig.arm(ArmCard::A, [q, 0.0, 0.0], true, 0);
    rig.step(MS);
    match rig.messages().as_slice() {
        [(_, Message::ArmState(s))] => assert!(s.watchdog_tripped && !s.motors_enabled, "{s:?}"),
        m => panic!("expected one ARM_A_STATE, got {m:?}"),
    }
}

#[test]
fn hard_stops_are_never_crossed_and_reported() {
    let kb = kb();
    let mut rig = Rig::open_floor();
    let mut worst = [0.0f64; ARM_JOINTS];
    rig.run_ms(8000, |r, t| {
        if t % (2 * MS) == 0 {
            r.arm(ArmCard::A, [3.2, -3.2, 3.2], true, 0);
            r.arm(ArmCard::B, [-3.2, 3.2, -3.2], true, 0);
        }
        let q = r.plant.truth().q;
        for k in 0..ARM_JOINTS {
            let over = (q[k] - kb.arm.q_max[k]).max(kb.arm.q_min[k] - q[k]);
            worst[k] = worst[k].max(over);
        }
    });
    assert!(worst.iter().all(|&w| w <= 0.0), "{worst:?}");
    assert_eq!(rig.plant.truth().hard_stops, 0b11_1111);
    let last_a = rig.messages().into_iter().rev().find_map(|(_, m)| match m {
        Message::ArmState(s) if s.card == ArmCard::A => Some(s),
        _ => None,
    });
    let s = last_a.unwrap();
    assert_eq!(s.hard_stop, 0b111);
    assert!((s.q[0] - kb.arm.q_max[0]).abs() <= 0.5e-4 + 1e-12, "{s:?}");
}

#[test]
fn gripper_takes_its_stroke_time() {
    let kb = kb();
    let mut rig = Rig::open_floor();
    let stroke_ms = (kb.arm.gripper_stroke_time * 1000.0).round() as u64;
    let mut states = Vec::new();
    rig.run_ms(stroke_ms + 100, |r, t| {
        if t % (2 * MS) == 0 {
            r.arm(ArmCard::A, [0.0; 3], true, 0);
            r.arm(ArmCard::B, [0.0; 3], true, if t == 0 { 2 } else { 0 });
        }
        states.push((t, r.plant.truth().gripper));
    });
    let first_closed = states
        .iter()
        .find(|(_, g)| *g == gripper::CLOSED)
        .unwrap()
        .0;
    assert!(
        first_closed.abs_diff(stroke_ms * MS) <= 2 * MS,
        "closed at {first_closed} ns"
    );
    assert!(
        states
            .iter()
            .filter(|(t, _)| *t > 0 && *t < first_closed)
            .all(|(_, g)| *g == gripper::MOVING)
    );
    let b_states: Vec<u8> = rig
        .messages()
        .into_iter()
        .filter_map(|(_, m)| match m {
            Message::ArmState(s) if s.card == ArmCard::B => Some(s.gripper_state),
            _ => None,
        })
        .collect();
    assert_eq!(b_states.first(), Some(&(gripper::OPEN as u8)));
    assert_eq!(b_states.last(), Some(&(gripper::CLOSED as u8)));
}

fn wall_ahead_world(face_x: f64) -> World {
    let wall = Wall {
        from: [face_x + 0.05, -10.0],
        to: [face_x + 0.05, 10.0],
        thickness: 0.1,
        height: 2.0,
    };
    World::from_parts("wall", Pose2::default(), vec![wall], vec![])
}

#[test]
fn sonar_and_laser_read_a_wall_two_metres_ahead() {
    let kb = kb();
    let mut rig = Rig::new(&wall_ahead_world(2.0), 3, PlantOptions::noiseless());
    rig.run_ms(1000, |_, _| {});
    let sonar: Vec<(u64, map::Sonar)> = rig
        .messages()
        .into_iter()
        .filter_map(|(t, m)| match m {
            Message::Sonar(s) => Some((t, s)),
            _ => None,
        })
        .collect();
    assert_eq!(sonar.len(), 6 * 25, "six SONAR frames every 40 ms");
    assert!(sonar.iter().all(|(t, _)| t % (40 * MS) == 0));
    let block0 = sonar.iter().rev().find(|(_, s)| s.block == 0).unwrap().1;
    // Sensors 2 and 3 look straight ahead from the front edge (x = 0.70 m).
    let expect = 2.0 - kb.sonar.sensors[2].x;
    assert!(
        (block0.ranges[2] - expect).abs() < 1e-3 && (block0.ranges[3] - expect).abs() < 1e-3,
        "{block0:?}"
    );
    let block3 = sonar.iter().rev().find(|(_, s)| s.block == 3).unwrap().1;
    assert_eq!(
        block3.ranges[2], kb.sonar.range_max,
        "rear sensor 14 sees nothing"
    );

    let scan = rig.plant.scan();
    assert_eq!(scan.header.seq, 25, "25 Hz");
    let mid = (scan.count / 2) as usize;
    let expect = 2.0 - kb.laser.pose.x;
    assert!(
        (f64::from(scan.ranges[mid]) - expect).abs() < 1e-5,
        "{}",
        scan.ranges[mid]
    );
}

#[test]
fn the_box_in_the_corridor_stops_the_base() {
    let kb = kb();
    let world = World::embedded("corridor_box").unwrap();
    let mut rig = Rig::new(&world, 4, PlantOptions::default());
    rig.run_ms(20_000, |r, t| {
        if t % (5 * MS) == 0 {
            r.base(4.0, 4.0, true);
        }
    });
    let truth = rig.plant.truth();
    let [x, y, th] = truth.base_pose;
    let outline = Obb::outline(
        x,
        y,
        th,
        kb.base.outline_front,
        kb.base.outline_rear,
        kb.base.outline_half_width,
    );
    let the_box = world.obstacles()[world.walls.len()];
    assert!(
        !outline.overlaps(&the_box),
        "the base went into the box: {truth:?}"
    );
    assert!(
        outline.distance(&the_box) < 0.01,
        "stopped at the box: {truth:?}"
    );
    assert!(x > 3.9, "{truth:?}");
    assert!(truth.contacts > 1000, "{truth:?}");
    assert!(
        truth.clearance >= 0.0 && truth.clearance < 0.01,
        "{truth:?}"
    );
    assert!(rig.plant.base().in_contact());
    // Backing away: the clearance now grows, the smallest since start stays.
    rig.run_ms(1_000, |r, t| {
        if t % (5 * MS) == 0 {
            r.base(-4.0, -4.0, true);
        }
    });
    let back = rig.plant.truth();
    assert!(back.clearance > 0.1, "{back:?}");
    assert!(back.min_clearance <= truth.clearance, "{back:?}");
    assert!(back.min_clearance < 0.01, "{back:?}");
}

#[test]
fn malformed_and_unknown_frames_are_counted_and_ignored() {
    let mut rig = Rig::open_floor();
    let good = map::BaseCmd {
        omega_right: 1.0,
        omega_left: 1.0,
        enable: true,
        counter: 0,
    }
    .encode()
    .unwrap();
    let short = CanFrame { len: 3, ..good };
    let remote = CanFrame::new_remote(ids::BASE_CMD, false, 6).unwrap();
    let extended = CanFrame::new_extended(0x110, good.payload()).unwrap();
    let unknown = CanFrame::new(0x7FF, &[1, 2, 3]).unwrap();
    let answer = map::BaseEnc {
        ticks_right: 1,
        ticks_left: 2,
    }
    .encode()
    .unwrap();
    let bad_gripper = {
        let mut f = map::ArmCmd {
            card: ArmCard::B,
            q: [0.0; 3],
            enable: true,
            gripper_cmd: 0,
            counter: 0,
        }
        .encode()
        .unwrap();
        f.data[6] |= 0b110; // GripperCmd = 3 (bits 49-50)
        f
    };
    for f in [short, remote, extended, unknown, answer, bad_gripper] {
        rig.send(&f);
    }
    rig.step(0);
    let s = rig.plant.stats();
    assert_eq!(
        (s.rx, s.malformed, s.unknown, s.ignored, s.commands),
        (6, 3, 2, 1, 0),
        "{s:?}"
    );
    assert!(rig.rx.is_empty(), "no answer to a bad frame");
    assert!(!rig.plant.base_watchdog().motors_on());
    // A flood of garbage does not stall or crash the plant.
    for i in 0..400u32 {
        rig.send(&CanFrame::new(i % 0x800, &i.to_le_bytes()).unwrap());
    }
    rig.step(MS);
    assert_eq!(rig.plant.stats().rx, 406);
}

#[test]
fn effort_card_sends_the_weight_every_4_ms() {
    let kb = kb();
    let mut rig = Rig::new(&World::open_floor(), 9, PlantOptions::default());
    rig.run_ms(1000, |_, _| {});
    let forces: Vec<[f64; 3]> = rig
        .messages()
        .into_iter()
        .filter_map(|(_, m)| match m {
            Message::EffortForce(f) => Some(f.f),
            _ => None,
        })
        .collect();
    assert_eq!(forces.len(), 250);
    let mean: f64 = forces
        .iter()
        .map(|f| (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt())
        .sum::<f64>()
        / 250.0;
    let weight = kb.arm.gripper_mass * sim_plant::arm::GRAVITY;
    assert!((mean - weight).abs() < 0.05, "{mean} vs {weight}");
}

/// A scripted session: both loops' commands, including a turn into a wall.
fn scripted_frames(seed: u64) -> (Vec<u8>, Vec<u8>) {
    let world = World::embedded("cluttered_room").unwrap();
    let mut rig = Rig::new(&world, seed, PlantOptions::default());
    let mut truth_bytes = Vec::new();
    rig.run_ms(3000, |r, t| {
        if t % (5 * MS) == 0 {
            let turn = if t < 1000 * MS { 0.5 } else { -0.5 };
            r.base(3.0 + turn, 3.0 - turn, t < 2500 * MS);
        }
        if t % (2 * MS) == 0 {
            r.arm(ArmCard::A, [0.5, 0.4, 1.0], true, 0);
            r.arm(
                ArmCard::B,
                [0.3, -0.2, 0.1],
                true,
                if t == 100 * MS { 2 } else { 0 },
            );
        }
        if t % (20 * MS) == 0 {
            let tr = r.plant.truth();
            for x in tr
                .base_pose
                .iter()
                .chain(tr.q.iter())
                .chain([tr.clearance].iter())
            {
                truth_bytes.extend_from_slice(&x.to_le_bytes());
            }
            truth_bytes.extend_from_slice(&tr.contacts.to_le_bytes());
            for r in r.plant.scan().ranges {
                truth_bytes.extend_from_slice(&r.to_le_bytes());
            }
        }
    });
    let mut frames = Vec::new();
    for (t, f) in &rig.rx {
        frames.extend_from_slice(&t.to_le_bytes());
        frames.extend_from_slice(&f.id.to_le_bytes());
        frames.push(f.len);
        frames.extend_from_slice(&f.data);
    }
    (frames, truth_bytes)
}

#[test]
fn same_seed_same_bytes() {
    let a = scripted_frames(42);
    let b = scripted_frames(42);
    assert!(a.0.len() > 10_000);
    assert!(
        a.0 == b.0,
        "CAN output differs between two runs with the same seed"
    );
    assert!(
        a.1 == b.1,
        "truth differs between two runs with the same seed"
    );
    let c = scripted_frames(43);
    assert!(a.0 != c.0, "another seed, other noise");
}
