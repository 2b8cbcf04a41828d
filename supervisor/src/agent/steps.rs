//! Running an accepted mission, step by step: the acceptance checks of its targets, each
//! step's requests to PLARA and PLMRA, the feasibility decision of Fig. 9 (the arm alone,
//! or a base move to a New Position first), and how a step ends.

use super::health::needs;
use super::{CHECK_TIMEOUT_NS, Phase, Supervisor, To};
use crate::mission::Step;
use rt_core::frames::{ARM_JOINTS, agent, request_option};
use rt_core::odometry::{Pose2, wrap_angle};
use rt_core::requests::{
    ControlMode, Detail, FrameRef, MissionAction, MissionState, Outcome, RequestKind, relayed,
    secs_to_ns,
};

impl Supervisor {
    pub(super) fn follow(&mut self, now: u64) {
        let Some(run) = self.run.as_ref() else { return };
        if now > run.frame.deadline_ns {
            return self.abort(
                now,
                MissionState::Failed,
                Outcome::Timeout,
                Detail::Deadline,
                0,
            );
        }
        if run.checking < run.steps.len() {
            return self.follow_checks(now);
        }
        let step = run.steps[run.index];
        let phase = run.phase;
        if phase != Phase::Paused
            && let Some((who, why)) = self.unhealthy(now, needs(&step))
        {
            let state = if why == Detail::PeerMissing {
                MissionState::Aborted
            } else {
                MissionState::Failed
            };
            return self.abort(now, state, Outcome::Aborted, why, who);
        }
        let step_deadline = self.step_deadline(now);
        match phase {
            // Acceptance checks end before the steps run.
            Phase::Paused | Phase::CheckBase { .. } => {}
            Phase::Start => self.start_step(now, step, step_deadline),
            Phase::Wait { until_ns } => {
                if now >= until_ns {
                    self.next_step(now);
                }
            }
            Phase::Check { id, point } => {
                let me = self.sender();
                let Some(r) = self.plara.report_for(me, id) else {
                    return self.check_overdue(now, To::Plara, id);
                };
                self.decided(now, step, &r, point, step_deadline);
            }
            Phase::BaseFirst { id, point } => {
                let me = self.sender();
                let Some(r) = self.plmra.report_for(me, id) else {
                    return;
                };
                if r.outcome == Outcome::Done {
                    tracing::info!(
                        "SA: base at the New Position ({:.3}, {:.3}, {:.1}°); the arm reaches ({:.3}, {:.3}, {:.3})",
                        r.result[0],
                        r.result[1],
                        r.result[2].to_degrees(),
                        point[0],
                        point[1],
                        point[2]
                    );
                    // A base that stopped within its tolerances may still leave the point
                    // just outside reach: PLARA may then place it again.
                    self.move_gripper(now, point, request_option::ALLOW_BASE_MOVE, step_deadline);
                } else {
                    self.step_failed(now, &r);
                }
            }
            Phase::Request { to, id } => {
                let client = match to {
                    To::Plara => &mut self.plara,
                    To::Plmra => &mut self.plmra,
                };
                let Some(r) = client.report_for(self.kb.agents.sa.id, id) else {
                    return;
                };
                if r.outcome != Outcome::Done {
                    return self.step_failed(now, &r);
                }
                if step.action == MissionAction::Locate {
                    let k = step.object as usize;
                    let p = [r.result[0], r.result[1], r.result[2]];
                    tracing::info!(
                        "SA: object {k} located at ({:.4}, {:.4}, {:.4}) m in R_A, ±{:.1} mm",
                        p[0],
                        p[1],
                        p[2],
                        r.result[3] * 1e3
                    );
                    if let Some(run) = &mut self.run {
                        run.located[k] = Some(p);
                        run.point = Some(p);
                    }
                }
                self.next_step(now);
            }
        }
    }

    pub(super) fn check_overdue(&mut self, now: u64, to: To, id: u64) {
        let started = self.run.as_ref().map_or(now, |r| r.step_started_ns);
        if now.saturating_sub(started) > CHECK_TIMEOUT_NS {
            self.cancel(now, to, id);
            let who = match to {
                To::Plara => agent::PLARA,
                To::Plmra => agent::PLMRA,
            };
            self.abort(
                now,
                MissionState::Failed,
                Outcome::Timeout,
                Detail::Deadline,
                who,
            );
        }
    }

    pub(super) fn step_deadline(&self, now: u64) -> u64 {
        let Some(r) = &self.run else { return now };
        let s = &r.steps[r.index.min(r.steps.len() - 1)];
        (r.step_started_ns + secs_to_ns(s.timeout_s)).min(r.frame.deadline_ns)
    }

    pub(super) fn set_phase(&mut self, phase: Phase) {
        if let Some(r) = &mut self.run {
            r.phase = phase;
        }
    }

    /// The acceptance checks: each move-gripper target, in order, for feasibility, and
    /// each go-to pose against PLMRA's map.
    pub(super) fn follow_checks(&mut self, now: u64) {
        let Some(run) = self.run.as_ref() else { return };
        let i = run.checking;
        let step = run.steps[i];
        match run.phase {
            Phase::Check { id, .. } => {
                let me = self.sender();
                let Some(r) = self.plara.report_for(me, id) else {
                    return self.check_overdue(now, To::Plara, id);
                };
                if r.outcome != Outcome::Done {
                    let (o, why) = relayed(&r);
                    if let Some(run) = &mut self.run {
                        run.index = i;
                    }
                    return self.abort(now, MissionState::Impossible, o, why, agent::PLARA);
                }
                self.next_check(now);
            }
            Phase::CheckBase { id } => {
                let me = self.sender();
                let Some(r) = self.plmra.report_for(me, id) else {
                    return self.check_overdue(now, To::Plmra, id);
                };
                if r.outcome != Outcome::Done {
                    let (o, why) = relayed(&r);
                    if let Some(run) = &mut self.run {
                        run.index = i;
                    }
                    return self.abort(now, MissionState::Impossible, o, why, agent::PLMRA);
                }
                self.next_check(now);
            }
            _ if step.action == MissionAction::GoTo => {
                let p = step.pose();
                let id = self.request(
                    now,
                    To::Plmra,
                    RequestKind::MoveBase,
                    &[p.x, p.y, p.theta],
                    request_option::CHECK_ONLY,
                    now + CHECK_TIMEOUT_NS,
                );
                if let Some(run) = &mut self.run {
                    run.phase = Phase::CheckBase { id };
                    run.step_started_ns = now;
                }
            }
            _ if step.action == MissionAction::MoveGripper && step.frame == FrameRef::Absolute => {
                let p = step.point();
                let id = self.check(now, p, step.no_base_move);
                if let Some(run) = &mut self.run {
                    run.phase = Phase::Check { id, point: p };
                    run.step_started_ns = now;
                }
            }
            _ => self.next_check(now),
        }
    }

    pub(super) fn next_check(&mut self, now: u64) {
        let Some(run) = &mut self.run else { return };
        run.checking += 1;
        run.phase = Phase::Start;
        run.step_started_ns = now;
        if run.checking == run.steps.len() {
            tracing::info!(
                "SA: mission `{}` feasible so far: running",
                run.frame.name()
            );
            self.publish_progress(now, MissionState::Running);
        }
    }

    pub(super) fn next_step(&mut self, now: u64) {
        let Some(run) = &mut self.run else { return };
        run.index += 1;
        run.phase = Phase::Start;
        run.step_started_ns = now;
        if run.index >= run.steps.len() {
            return self.finish(now, MissionState::Done, Outcome::Done, Detail::None, 0);
        }
        self.publish_progress(now, MissionState::Running);
    }

    pub(super) fn start_step(&mut self, now: u64, s: Step, deadline: u64) {
        let (run_index, total) = self
            .run
            .as_ref()
            .map_or((0, 0), |r| (r.index, r.steps.len()));
        tracing::info!("SA: step {}/{total}: {}", run_index + 1, s.describe());
        if let Some(r) = &mut self.run {
            r.step_started_ns = now;
            // The progress keeps the last target and New Position until the next step.
            r.new_position = None;
            r.point = None;
        }
        let deadline = self.step_deadline(now).min(deadline);
        let phase = match s.action {
            MissionAction::Locate => {
                let id = self.request(
                    now,
                    To::Plara,
                    RequestKind::Locate,
                    &[f64::from(s.object)],
                    0,
                    deadline,
                );
                Phase::Request { to: To::Plara, id }
            }
            MissionAction::Reach | MissionAction::MoveGripper => {
                let point = if s.action == MissionAction::Reach {
                    let Some(p) = self.run.as_ref().and_then(|r| r.located[s.object as usize])
                    else {
                        return self.abort(
                            now,
                            MissionState::Failed,
                            Outcome::Rejected,
                            Detail::NotLocated,
                            0,
                        );
                    };
                    let o = s.point();
                    [p[0] + o[0], p[1] + o[1], p[2] + o[2]]
                } else {
                    self.absolute_point(&s)
                };
                if let Some(r) = &mut self.run {
                    r.point = Some(point);
                }
                let id = self.check(now, point, s.no_base_move);
                Phase::Check { id, point }
            }
            MissionAction::GoTo => {
                let p = s.pose();
                let id = self.request(
                    now,
                    To::Plmra,
                    RequestKind::MoveBase,
                    &[p.x, p.y, p.theta],
                    0,
                    deadline,
                );
                Phase::Request { to: To::Plmra, id }
            }
            MissionAction::GripperOpen | MissionAction::GripperClose => {
                let kind = if s.action == MissionAction::GripperOpen {
                    RequestKind::GripperOpen
                } else {
                    RequestKind::GripperClose
                };
                let id = self.request(now, To::Plara, kind, &[], 0, deadline);
                Phase::Request { to: To::Plara, id }
            }
            MissionAction::Capture => {
                let id = self.request(
                    now,
                    To::Plara,
                    RequestKind::Capture,
                    &[s.values[0]],
                    0,
                    deadline,
                );
                Phase::Request { to: To::Plara, id }
            }
            MissionAction::Joints => {
                let q: [f64; ARM_JOINTS] = [
                    s.values[0],
                    s.values[1],
                    s.values[2],
                    s.values[3],
                    s.values[4],
                    s.values[5],
                ];
                let id = self.request(now, To::Plara, RequestKind::MoveJoints, &q, 0, deadline);
                Phase::Request { to: To::Plara, id }
            }
            MissionAction::Wait => Phase::Wait {
                until_ns: now + secs_to_ns(s.values[0]),
            },
            MissionAction::None => return self.next_step(now),
        };
        self.set_phase(phase);
        self.publish_progress(now, MissionState::Running);
    }

    /// A move-gripper point in R_A (points in R_B and R_M at the base pose of now).
    pub(super) fn absolute_point(&self, s: &Step) -> [f64; 3] {
        let pose = self.pose().unwrap_or_default();
        let t = rt_core::kinematics::frame_in_absolute(&self.kb.base, &self.kb.arm, s.frame, pose);
        let p = t * nalgebra::Vector4::new(s.values[0], s.values[1], s.values[2], 1.0);
        [p.x, p.y, p.z]
    }

    /// The feasibility decision of a reach or move-gripper step (paper Fig. 9).
    pub(super) fn decided(
        &mut self,
        now: u64,
        s: Step,
        r: &rt_core::frames::Report,
        point: [f64; 3],
        deadline: u64,
    ) {
        let (o, why) = relayed(r);
        if o != Outcome::Done {
            // Nothing moved for this step: the SA decides "Mission impossible".
            return self.abort(now, MissionState::Impossible, o, why, agent::PLARA);
        }
        if why == Detail::NeedsBaseMove && !s.no_base_move {
            let np = Pose2 {
                x: r.result[0],
                y: r.result[1],
                theta: wrap_angle(r.result[2]),
            };
            tracing::info!(
                "SA: feasible after a base move: New Position ({:.3}, {:.3}, {:.1}°)",
                np.x,
                np.y,
                np.theta.to_degrees()
            );
            let id = self.request(
                now,
                To::Plmra,
                RequestKind::MoveBase,
                &[np.x, np.y, np.theta],
                0,
                deadline,
            );
            if let Some(run) = &mut self.run {
                run.new_position = Some(np);
                run.phase = Phase::BaseFirst { id, point };
            }
        } else {
            tracing::info!(
                "SA: feasible from where the base stands: the arm alone reaches ({:.3}, {:.3}, {:.3})",
                point[0],
                point[1],
                point[2]
            );
            self.move_gripper(now, point, 0, deadline);
        }
        self.publish_progress(now, MissionState::Running);
    }

    /// The arm's part of a reach: PLARA's Move Gripper to `point` (R_A); its report ends
    /// the step.
    fn move_gripper(&mut self, now: u64, point: [f64; 3], options: u32, deadline: u64) {
        let id = self.request(
            now,
            To::Plara,
            RequestKind::MoveGripperPoint,
            &point,
            options,
            deadline,
        );
        self.set_phase(Phase::Request { to: To::Plara, id });
    }

    /// A step's request ended without DONE: in traded mode an operator's command that
    /// superseded or stopped it is a take-over; otherwise the mission fails.
    pub(super) fn step_failed(&mut self, now: u64, r: &rt_core::frames::Report) {
        let (o, why) = relayed(r);
        let operator = matches!(why, Detail::Superseded | Detail::Stopped);
        if self.mode == ControlMode::Traded && operator {
            if let Some(run) = &mut self.run {
                run.phase = Phase::Paused;
                run.detail = Detail::OperatorTookOver;
                tracing::info!(
                    "SA: step {} ended by an operator's command ({why}): the operator has control; the mission waits for the hand-back",
                    run.index + 1
                );
            }
            return self.publish_progress(now, MissionState::Paused);
        }
        let state = if why == Detail::PeerMissing {
            MissionState::Aborted
        } else if o == Outcome::Rejected {
            // Refused without motion (a silent camera, a target out of range): the step
            // cannot be done from here, which is "Mission impossible".
            MissionState::Impossible
        } else {
            MissionState::Failed
        };
        let who = r.header.sender;
        self.abort(now, state, o, why, who);
    }
}
