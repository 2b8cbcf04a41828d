//! Targets as requests, in both layers: a lease renewed by the requester, a deadline, and
//! exactly one report per request id (DONE, TIMEOUT, REJECTED, ABORTED). A requester that
//! stops renewing (a piloting process that died) leaves the layer stopped.

mod common;

use common::{ArmRig, BaseRig};
use rt_core::frames::{ARM_JOINTS, ArmCommand, BaseCommand, Report, agent, status};
use rt_core::requests::{ArmCmdKind, BaseCmdKind, Detail, Mode, Outcome};

const MS: u64 = 1_000_000;

fn base_target(rig: &mut BaseRig, target: [f64; 3], id: u64) -> BaseCommand {
    BaseCommand {
        target,
        request_id: id,
        ..rig.command(BaseCmdKind::Target.code())
    }
}

fn one_report(reports: Vec<Report>, id: u64) -> Report {
    let ours: Vec<Report> = reports.into_iter().filter(|r| r.request_id == id).collect();
    assert_eq!(ours.len(), 1, "exactly one report for {id}: {ours:?}");
    ours[0]
}

#[test]
fn a_renewed_base_target_ends_with_one_done_report() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    let t = base_target(&mut rig, [1.0, 0.3, 0.2], 11);
    rig.send(t);
    let steps = (30e9 / rig.period as f64) as usize;
    for _ in 0..steps {
        rig.step();
        if rig.io.state().flags & status::TARGET_REACHED != 0 {
            break;
        }
    }
    rig.steps(40); // renewals still arrive after the end: ignored
    let r = one_report(rig.io.reports().take(), 11);
    assert_eq!(
        (r.outcome, r.detail),
        (Outcome::Done.code(), Detail::None.code()),
        "{r:?}"
    );
    assert_eq!(
        (r.requester, r.kind),
        (agent::PLMRA, BaseCmdKind::Target.code())
    );
    assert_eq!(r.header.sender, agent::OLMRA);
    let s = *rig.io.state();
    assert_eq!([r.result[0], r.result[1], r.result[2]], [s.x, s.y, s.theta]);
    assert!(r.error <= rig.kb.navigation.position_tolerance, "{r:?}");
    assert!(r.elapsed > 0.5, "{r:?}");
    assert_eq!(s.mode, Mode::Target.code(), "holds the reached target");
}

#[test]
fn a_base_target_whose_requester_dies_stops_within_the_lease() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    let t = base_target(&mut rig, [5.0, 0.0, 0.0], 12);
    rig.send(t);
    rig.steps((1e9 / rig.period as f64) as usize);
    assert!(
        rig.io.state().cmd_right > 0.0,
        "driving: {:?}",
        rig.io.state()
    );
    // The requester dies: no more renewals.
    let last_renewal = rig.now - rig.period;
    rig.renew = None;
    let lease = (rig.kb.safety.target_lease * 1e9) as u64;
    let mut stopped_at = None;
    for _ in 0..(2e9 / rig.period as f64) as usize {
        rig.step();
        let s = rig.io.state();
        if s.mode == Mode::Stopped.code() {
            stopped_at = Some(s.header.stamp_ns);
            assert_eq!(
                (s.cmd_right, s.cmd_left),
                (0.0, 0.0),
                "wheels stopped at once"
            );
            assert_ne!(s.flags & status::LEASE_EXPIRED, 0);
            break;
        }
    }
    let at = stopped_at.expect("the base stops when the lease runs out");
    assert!(
        at <= last_renewal + lease + 2 * rig.period + 50 * MS,
        "stopped {} ms after the last renewal",
        (at - last_renewal) / MS
    );
    let r = one_report(rig.io.reports().take(), 12);
    assert_eq!(
        (r.outcome, r.detail),
        (Outcome::Aborted.code(), Detail::LeaseExpired.code())
    );
    // A late renewal of the ended request does not start it again.
    rig.send(t);
    rig.renew = None;
    rig.steps(20);
    assert_eq!(rig.io.state().mode, Mode::Stopped.code());
    assert_eq!(rig.io.state().cmd_right, 0.0);
    // A new request moves again and clears the flag.
    let t2 = base_target(&mut rig, [5.0, 0.0, 0.0], 13);
    rig.send(t2);
    rig.steps(40);
    let s = rig.io.state();
    assert_eq!(s.mode, Mode::Target.code());
    assert_eq!(s.flags & status::LEASE_EXPIRED, 0);
}

#[test]
fn base_deadline_rejection_and_supersession_each_report_once() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    // Deadline: 500 ms for a 5 m drive.
    let mut t = base_target(&mut rig, [5.0, 0.0, 0.0], 21);
    t.deadline_ns = rig.now + 500 * MS;
    rig.send(t);
    rig.steps((1e9 / rig.period as f64) as usize);
    let s = *rig.io.state();
    assert_eq!(s.mode, Mode::Stopped.code());
    assert_eq!((s.cmd_right, s.cmd_left), (0.0, 0.0));
    let r = one_report(rig.io.reports().take(), 21);
    assert_eq!(
        (r.outcome, r.detail),
        (Outcome::Timeout.code(), Detail::Deadline.code())
    );
    // A refused request reports REJECTED once, however often it is sent.
    for _ in 0..3 {
        let bad = base_target(&mut rig, [f64::NAN, 0.0, 0.0], 22);
        rig.send(bad);
        rig.steps(2);
    }
    let r = one_report(rig.io.reports().take(), 22);
    assert_eq!(
        (r.outcome, r.detail),
        (Outcome::Rejected.code(), Detail::NotFinite.code())
    );
    // A new request supersedes the running one; STOP aborts the new one.
    let a = base_target(&mut rig, [3.0, 0.0, 0.0], 23);
    rig.send(a);
    rig.steps(20);
    let b = base_target(&mut rig, [0.0, 3.0, 0.0], 24);
    rig.send(b);
    rig.steps(20);
    let stop = rig.command(BaseCmdKind::Stop.code());
    rig.send(stop);
    rig.steps(5);
    let reports = rig.io.reports().take();
    let r = one_report(reports.clone(), 23);
    assert_eq!(
        (r.outcome, r.detail),
        (Outcome::Aborted.code(), Detail::Superseded.code())
    );
    let r = one_report(reports, 24);
    assert_eq!(
        (r.outcome, r.detail),
        (Outcome::Aborted.code(), Detail::Stopped.code())
    );
}

fn arm_target(rig: &mut ArmRig, q: [f64; ARM_JOINTS], id: u64) -> ArmCommand {
    ArmCommand {
        request_id: id,
        ..rig.target(q, [0.0; ARM_JOINTS])
    }
}

#[test]
fn an_arm_target_reports_done_with_the_joints_and_holds_when_its_lease_expires() {
    let mut rig = ArmRig::new();
    rig.warm_up();
    let q = [0.3, 0.2, 0.5, -0.2, 0.3, 0.1];
    let t = arm_target(&mut rig, q, 31);
    rig.send(t);
    for _ in 0..(20e9 / rig.period as f64) as usize {
        rig.step();
        if rig.io.state().flags & status::TARGET_REACHED != 0 {
            break;
        }
    }
    rig.steps(50);
    let r = one_report(rig.io.reports().take(), 31);
    assert_eq!(r.outcome, Outcome::Done.code(), "{r:?}");
    assert_eq!(r.result, rig.io.state().q);
    assert!(r.error < rt_core::requests::ARM_REACHED_TOLERANCE);

    // A long move whose requester dies half-way: the arm decelerates and holds.
    let t = arm_target(&mut rig, [-0.8, 0.6, 1.5, 0.8, -0.5, -1.0], 32);
    rig.send(t);
    rig.steps((0.5e9 / rig.period as f64) as usize);
    assert!(rig.io.state().qd_cmd.iter().any(|v| v.abs() > 0.05));
    rig.renew = None;
    rig.steps((1.5e9 / rig.period as f64) as usize);
    let s = *rig.io.state();
    assert_eq!(s.mode, Mode::Stopped.code(), "{s:?}");
    assert_ne!(s.flags & status::LEASE_EXPIRED, 0);
    assert!(s.qd_cmd.iter().all(|v| *v == 0.0), "held: {s:?}");
    assert!(
        (0..ARM_JOINTS).any(|k| (s.q[k] - s.q_target[k]).abs() > 0.1),
        "stopped short of the stale target: {s:?}"
    );
    let r = one_report(rig.io.reports().take(), 32);
    assert_eq!(
        (r.outcome, r.detail),
        (Outcome::Aborted.code(), Detail::LeaseExpired.code())
    );
}

#[test]
fn an_arm_target_outside_the_limits_is_rejected_with_a_report() {
    let mut rig = ArmRig::new();
    rig.warm_up();
    let mut q = [0.0; ARM_JOINTS];
    q[2] = 3.0;
    let t = arm_target(&mut rig, q, 41);
    rig.send(t);
    rig.steps(10);
    let r = one_report(rig.io.reports().take(), 41);
    assert_eq!(
        (r.outcome, r.detail),
        (Outcome::Rejected.code(), Detail::OutOfRange.code())
    );
    assert_ne!(rig.io.state().mode, Mode::Target.code());
    let g = rig.command(ArmCmdKind::GripperClose.code());
    rig.send(g);
    rig.steps(5);
    assert!(
        rig.io.reports().take().is_empty(),
        "commands without an id report nothing"
    );
}
