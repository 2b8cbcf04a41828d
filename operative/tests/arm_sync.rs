//! OLARA's joint profiles in lockstep with the fake arm cards (`common::ArmRig`): a
//! synchronised move brings every joint onto its target in the same period, however far
//! each one travels; every profile step holds the velocity, acceleration and jerk limits
//! of the knowledge base; the checks cover the motion (counted), and a card that falls
//! silent holds the arm for as long as it is silent and no longer.

#![allow(clippy::needless_range_loop)] // joints index several parallel arrays

mod common;

use common::ArmRig;
use operative::OperativeLayer as _;
use rt_core::config::ArmConfig;
use rt_core::frames::{ARM_JOINTS, ArmState, status};
use rt_core::requests::Mode;

/// Flags of a safety hold: the setpoint stops at once by design, so the steps into and out
/// of one are not profile steps.
const HOLD: u32 = status::CARD_SILENT | status::CARD_FAULT | status::LEASE_EXPIRED;

/// A joint counts as moving while its setpoint is farther than this from its target (rad)
/// or faster than [`MOVING_V`] (rad/s). Far below what a profile moves in one period near
/// its end (jerk · period² is ~1e-5 rad/s here), far above rounding (~1e-15).
const MOVING_Q: f64 = 1e-9;
/// See [`MOVING_Q`].
const MOVING_V: f64 = 1e-9;

/// Relative slack on a limit (rounding of the sampled profile).
const SLACK: f64 = 1e-6;

/// The states OLARA published while following one target, from the cycle before the
/// command to the one that reported it reached.
struct Motion {
    states: Vec<ArmState>,
    request_id: u64,
}

/// Sends `target` (all joints at their velocity limits) and steps until TARGET_REACHED,
/// calling `each(cycle, rig)` before every step (to inject faults); panics after `max_s`.
fn run_to(
    rig: &mut ArmRig,
    target: [f64; ARM_JOINTS],
    request_id: u64,
    max_s: f64,
    mut each: impl FnMut(usize, &mut ArmRig),
) -> Motion {
    let mut states = vec![*rig.io.state()];
    let mut cmd = rig.target(target, [0.0; ARM_JOINTS]);
    cmd.request_id = request_id;
    rig.send(cmd);
    let n = (max_s / (rig.period as f64 * 1e-9)) as usize;
    for i in 0..n {
        each(i, rig);
        rig.step();
        let s = *rig.io.state();
        states.push(s);
        if s.request_id == request_id && s.flags & status::TARGET_REACHED != 0 {
            assert_eq!(s.q_target, target);
            return Motion { states, request_id };
        }
    }
    panic!(
        "target {target:?} not reached within {max_s} s: {:?}",
        rig.io.state()
    );
}

/// What [`check_profile`] checked.
#[derive(Debug, Default)]
struct Tally {
    /// Published states of the motion (mode TARGET with its request id, up to reached).
    motion_cycles: usize,
    /// Consecutive pairs whose velocity and acceleration were checked.
    pairs: usize,
    /// Consecutive triples whose jerk was checked.
    triples: usize,
    /// States of the motion in a safety hold.
    holds: usize,
    /// Largest |velocity| / v_max, |acceleration| / a_max and |jerk| / j_max seen, over
    /// all joints: the profile does run at its limits, so the checks are not vacuous.
    peak: [f64; 3],
}

/// Checks every profile step of `m` against the limits: positions inside Table 1, setpoint
/// velocities (published and differenced) within `v_max`, accelerations (differenced
/// velocities) within `a_max`, jerks (second differences) within `j_max`. Ruckig samples a
/// continuous profile every period, so the mean-value theorem bounds each difference by
/// the limit itself; only rounding needs slack.
fn check_profile(arm: &ArmConfig, dt: f64, m: &Motion) -> Tally {
    let in_motion = |s: &ArmState| s.mode == Mode::Target.code() && s.request_id == m.request_id;
    let step = |p: &ArmState, s: &ArmState| {
        s.header.seq == p.header.seq + 1
            && (s.flags | p.flags) & HOLD == 0
            && p.flags & status::TARGET_REACHED == 0
    };
    let mut t = Tally::default();
    for (i, s) in m.states.iter().enumerate() {
        for k in 0..ARM_JOINTS {
            assert!(
                s.q_cmd[k] >= arm.q_min[k] && s.q_cmd[k] <= arm.q_max[k],
                "joint {k} beyond Table 1: {s:?}"
            );
            assert!(
                s.qd_cmd[k].abs() <= arm.v_max[k] * (1.0 + SLACK),
                "joint {k} too fast: {} > {}",
                s.qd_cmd[k],
                arm.v_max[k]
            );
        }
        if !in_motion(s) {
            continue;
        }
        t.motion_cycles += 1;
        if s.flags & HOLD != 0 {
            t.holds += 1;
        }
        let Some(p) = i.checked_sub(1).map(|j| &m.states[j]) else {
            continue;
        };
        if !step(p, s) {
            continue;
        }
        t.pairs += 1;
        for k in 0..ARM_JOINTS {
            let vel = (s.q_cmd[k] - p.q_cmd[k]) / dt;
            assert!(
                vel.abs() <= arm.v_max[k] * (1.0 + SLACK) + 1e-9,
                "joint {k} setpoint moves at {vel} > {} (cycle {i})",
                arm.v_max[k]
            );
            let acc = (s.qd_cmd[k] - p.qd_cmd[k]) / dt;
            t.peak[0] = t.peak[0].max(s.qd_cmd[k].abs() / arm.v_max[k]);
            t.peak[1] = t.peak[1].max(acc.abs() / arm.a_max[k]);
            assert!(
                acc.abs() <= arm.a_max[k] * (1.0 + SLACK) + 1e-6,
                "joint {k} accelerates at {acc} > {} (cycle {i})",
                arm.a_max[k]
            );
        }
        let Some(pp) = i.checked_sub(2).map(|j| &m.states[j]) else {
            continue;
        };
        if !step(pp, p) {
            continue;
        }
        t.triples += 1;
        for k in 0..ARM_JOINTS {
            let jerk = (s.qd_cmd[k] - 2.0 * p.qd_cmd[k] + pp.qd_cmd[k]) / (dt * dt);
            t.peak[2] = t.peak[2].max(jerk.abs() / arm.j_max[k]);
            assert!(
                jerk.abs() <= arm.j_max[k] * (1.0 + SLACK) + 1e-6,
                "joint {k} jerk {jerk} > {} (cycle {i})",
                arm.j_max[k]
            );
        }
    }
    t
}

/// The index in `m.states` from which joint `k` stays on its target at rest (its arrival).
fn arrival(m: &Motion, target: &[f64; ARM_JOINTS], k: usize) -> usize {
    let moving =
        |s: &ArmState| (s.q_cmd[k] - target[k]).abs() > MOVING_Q || s.qd_cmd[k].abs() > MOVING_V;
    m.states.iter().rposition(moving).map_or(0, |i| i + 1)
}

#[test]
fn all_joints_of_a_synchronised_move_arrive_within_one_period() {
    let mut rig = ArmRig::new();
    rig.warm_up();
    let arm = rig.kb.arm.clone();
    let dt = rig.period as f64 * 1e-9;
    // Travels from ~0.01 rad to ~2.7 rad in one move, then back along other distances: on
    // its own the shortest joint would be there in a tenth of the time the longest needs.
    let targets = [
        [1.6, 0.03, 2.7, -0.01, -1.2, 0.4],
        [-1.5, 1.4, 2.69, 1.7, -1.19, -1.5],
        [0.0, 1.39, 0.2, 1.72, 0.6, 1.5],
    ];
    let mut from = rig.io.state().q_cmd;
    for (n, target) in targets.into_iter().enumerate() {
        let travel: Vec<f64> = (0..ARM_JOINTS)
            .map(|k| (target[k] - from[k]).abs())
            .collect();
        let (short, long) = travel
            .iter()
            .fold((f64::MAX, 0.0f64), |(a, b), &d| (a.min(d), b.max(d)));
        assert!(
            long > 30.0 * short,
            "target {n}: travels {travel:?} too alike"
        );
        // Alone, each joint would need about d/v + v/a (trapezoid): far apart.
        let alone: Vec<f64> = (0..ARM_JOINTS)
            .map(|k| travel[k] / arm.v_max[k] + arm.v_max[k] / arm.a_max[k])
            .collect();

        let m = run_to(&mut rig, target, 10 + n as u64, 60.0, |_, _| {});
        let tally = check_profile(&arm, dt, &m);
        assert_eq!(tally.holds, 0, "target {n}: {tally:?}");
        let arrivals: Vec<usize> = (0..ARM_JOINTS).map(|k| arrival(&m, &target, k)).collect();
        let (first, last) = (
            *arrivals.iter().min().unwrap(),
            *arrivals.iter().max().unwrap(),
        );
        let reached = m.states.len() - 1;
        eprintln!(
            "target {n}: travels {travel:.3?} rad, arrivals (cycle) {arrivals:?}, reached at \
             cycle {reached}, {tally:?}"
        );
        assert!(
            last - first <= 1,
            "target {n}: the joints arrive at cycles {arrivals:?} (travels {travel:.3?} rad): \
             more than one period apart"
        );
        // They arrive at the end of the motion, which the slowest joint sets.
        assert!(
            reached - last <= 1 && last > 0,
            "target {n}: arrivals {arrivals:?}, reached at {reached}"
        );
        let slowest = alone.iter().cloned().fold(0.0, f64::max);
        let took = reached as f64 * dt;
        assert!(
            took >= slowest * 0.9,
            "target {n}: took {took} s, the slowest joint alone needs ~{slowest} s"
        );
        from = m.states[reached].q_cmd;
        assert_eq!(from, target, "the setpoint ends on the target");
    }
}

#[test]
fn profile_steps_are_checked_over_the_motion_within_velocity_acceleration_and_jerk() {
    let mut rig = ArmRig::new();
    rig.warm_up();
    let arm = rig.kb.arm.clone();
    assert!(
        arm.j_max.iter().all(|j| *j > 0.0 && j.is_finite()),
        "the knowledge base gives a jerk limit for every joint: {:?}",
        arm.j_max
    );
    let dt = rig.period as f64 * 1e-9;
    let targets = [
        [0.5, 0.3, 1.0, -0.5, 0.2, 1.2],
        arm.q_max,
        arm.q_min,
        [0.0; ARM_JOINTS],
    ];
    for (n, target) in targets.into_iter().enumerate() {
        let m = run_to(&mut rig, target, 100 + n as u64, 60.0, |_, _| {});
        let t = check_profile(&arm, dt, &m);
        eprintln!("target {n}: {t:?}");
        assert!(t.motion_cycles > 100, "target {n}: a real motion: {t:?}");
        assert!(
            t.pairs * 10 >= t.motion_cycles * 9,
            "target {n}: only {} of {} cycles' steps checked",
            t.pairs,
            t.motion_cycles
        );
        assert!(
            t.triples * 10 >= t.motion_cycles * 9,
            "target {n}: jerk checked on only {} of {} cycles",
            t.triples,
            t.motion_cycles
        );
        assert_eq!(t.holds, 0, "target {n}: no hold without a fault: {t:?}");
        assert!(
            t.peak.iter().all(|r| *r > 0.9),
            "target {n}: the profile never came near its limits: {t:?}"
        );
    }
}

#[test]
fn a_silent_card_holds_the_profile_for_as_long_as_it_is_silent() {
    let mut rig = ArmRig::new();
    rig.warm_up();
    let arm = rig.kb.arm.clone();
    let dt = rig.period as f64 * 1e-9;
    let divider = rig.olara.divider() as usize;
    // Both cards stop answering for `silent` cycles, a second into the motion.
    let (start, silent) = (500usize, 120usize);
    let target = [1.2, 0.8, 2.0, -0.6, 0.5, -1.0];
    let m = run_to(&mut rig, target, 7, 60.0, |i, rig| {
        rig.cards.silent = (start..start + silent).contains(&i);
    });
    let t = check_profile(&arm, dt, &m);
    eprintln!("{t:?}, silent for {silent} cycles, card period {divider} cycles");
    // The layer notices a card silent for 3 of its periods (`supervision`), which this test
    // holds it to (a literal, not the crate's constant, so that a slower detection fails
    // here), and lets go once a card has answered again: the hold lasts the silence, less
    // at most 3 card periods and the cycle to see the last frame, plus the cycles until a
    // card answers again.
    let noticed = (3 + 1) * divider;
    assert!(
        t.holds + noticed >= silent && t.holds <= silent + 2 * divider,
        "{} cycles in a hold for {silent} silent ones",
        t.holds
    );
    assert!(
        t.pairs * 10 >= t.motion_cycles * 9,
        "only {} of {} cycles' steps checked",
        t.pairs,
        t.motion_cycles
    );
    assert!(
        t.triples * 10 >= t.motion_cycles * 9,
        "jerk checked on only {} of {} cycles",
        t.triples,
        t.motion_cycles
    );
}
