//! The velocities (v, ω) of a step: driving towards the target (straight to it when near,
//! along the local path, or by the chosen candidate motion), backing up to a target just
//! behind, turning in place at the target; and the limits they keep.

use super::avoidance::Sweep;
use super::candidates::Choice;
use super::plan::PlanOutput;
use super::{BACK_SPEED, FOLLOW_AHEAD, MIN_FREE, NavCommand, NavCore, NavState, SEARCH_ARRIVAL};
use rt_core::odometry::{Pose2, wrap_angle};
use std::f64::consts::TAU;

/// The profiles plan with this fraction of a_max and α_max (headroom for the limiter).
pub(super) const PLAN_FRACTION: f64 = 0.8;
/// Steering gain: ω per radian of heading error while driving (1/s).
const STEER_GAIN: f64 = 2.0;
/// Heading errors below this do not reduce v (rad).
const HEADING_FULL_SPEED: f64 = 0.15;
/// Heading errors above this stop v: the base turns in place (rad).
const HEADING_ZERO_SPEED: f64 = 0.6;
/// A turn in place gets its full yaw rate only below this forward speed (m/s).
const TURN_SPEED: f64 = 0.1;
/// Slowest forward speed while an obstacle is within `proximity_slow` (m/s).
const CREEP_SPEED: f64 = 0.05;
/// Turning stops within this fraction of the heading tolerance.
const HEADING_DEADBAND_FRACTION: f64 = 0.4;

/// A driving step as seen from the base: the target, the free run a direction needs, and
/// the sweep straight ahead.
#[derive(Debug, Clone, Copy)]
pub(super) struct Course {
    /// Distance to the target (m), and its bearing in R_B (rad).
    pub(super) distance: f64,
    pub(super) phi_target: f64,
    /// Distance over which the lateral clearance of a direction counts (m).
    pub(super) commit: f64,
    /// Free run a direction needs (m): the stop from the current speed, or the target.
    pub(super) needed: f64,
    /// The outline swept straight ahead.
    pub(super) ahead: Sweep,
}

impl NavCore {
    /// Driving: straight to a near target in sight, else along the local path when it is
    /// free, else the best of the candidate motions. `local` is the target in R_B.
    pub(super) fn drive(
        &mut self,
        pose: Pose2,
        local: (f64, f64),
        room: (f64, f64),
        plan: &PlanOutput,
        dt: f64,
    ) -> NavCommand {
        let course = self.course(local);
        if course.ahead.overlap {
            return self.hold(dt);
        }
        // Near the target, in sight: straight to it.
        if course.distance <= 2.0 * SEARCH_ARRIVAL
            && let Some(cmd) = self.straight_to_target(pose, &course, room, dt)
        {
            return cmd;
        }
        let follow = if course.distance > SEARCH_ARRIVAL {
            self.follow_path(pose)
        } else {
            None
        };
        if let Some(lead) = follow {
            if let Some(cmd) = self.along_path(pose, &course, lead, room, dt) {
                return cmd;
            }
            self.search.path_len = 0;
        }
        let Some((choice, behind)) = self.planned_choice(pose, &course, room, plan) else {
            return self.hold(dt);
        };
        self.stalled = 0.0;
        self.state = NavState::Driving;
        self.previous = Some(choice);
        self.execute(pose, &course, choice, behind, room, dt)
    }

    /// The planner's candidate motion, still admissible from here: a direction the base
    /// can turn to and whose sweep is free for the run it needs, a curve while straight
    /// ahead is not overlapped, backing up while the way behind is free. With the free
    /// travel behind the base (m).
    fn planned_choice(
        &self,
        pose: Pose2,
        course: &Course,
        room: (f64, f64),
        plan: &PlanOutput,
    ) -> Option<(Choice, f64)> {
        let behind = self.free_behind();
        let choice = match plan.choice? {
            Choice::Direction(heading) => {
                let phi = wrap_angle(heading - pose.theta);
                let turnable = (phi >= 0.0 && room.0 >= phi) || (phi < 0.0 && room.1 >= -phi);
                let sw = self.sweep(phi.cos(), phi.sin(), course.commit);
                (turnable && !sw.overlap && sw.free >= course.needed)
                    .then_some(Choice::Direction(heading))?
            }
            Choice::Curve(k1, k2, free) => {
                // The free length was found at the planner's pose: less what was driven since.
                let driven = (pose.x - plan.pose.x).hypot(pose.y - plan.pose.y);
                let free = free - driven;
                (free > 0.0).then_some(Choice::Curve(k1, k2, free))?
            }
            Choice::Back => (behind >= MIN_FREE).then_some(Choice::Back)?,
        };
        Some((choice, behind))
    }

    /// The course of a driving step towards `local`, the target in R_B.
    pub(super) fn course(&self, local: (f64, f64)) -> Course {
        let distance = local.0.hypot(local.1);
        let phi_target = local.1.atan2(local.0);
        let commit = self.commit.min(distance);
        // Free run a direction needs: the stop from the current speed, or the target.
        let stop = self.v * self.v / (2.0 * PLAN_FRACTION * self.a_max) + self.proximity_stop;
        let needed = distance.min(stop.max(MIN_FREE));
        let ahead = self.sweep(1.0, 0.0, commit);
        Course {
            distance,
            phi_target,
            commit,
            needed,
            ahead,
        }
    }

    /// Straight to the target when it can be turned to and the sweep towards it reaches
    /// it; `None` otherwise.
    fn straight_to_target(
        &mut self,
        pose: Pose2,
        course: &Course,
        room: (f64, f64),
        dt: f64,
    ) -> Option<NavCommand> {
        let Course {
            distance,
            phi_target,
            commit,
            ahead,
            ..
        } = *course;
        let (c, s) = (phi_target.cos(), phi_target.sin());
        let turnable = (phi_target >= 0.0 && room.0 >= phi_target)
            || (phi_target < 0.0 && room.1 >= -phi_target);
        let sw = self.sweep(c, s, commit);
        if turnable && !sw.overlap && sw.free >= distance {
            self.stalled = 0.0;
            self.state = NavState::Driving;
            self.previous = Some(Choice::Direction(pose.theta + phi_target));
            let omega = self.steer(phi_target, STEER_GAIN, room);
            let v = self
                .speed_limit(phi_target, omega, distance)
                .min(self.obstacle_limit(ahead.free, Some(distance)));
            return Some(self.output(v, omega, dt));
        }
        None
    }

    /// Along the local path, where [`follow_path`](Self::follow_path) leads (`lead`: the
    /// direction, whether to turn in place to it, the distance to the next turn in place),
    /// when the base can turn to it and the sweep that way is free; `None` otherwise.
    fn along_path(
        &mut self,
        pose: Pose2,
        course: &Course,
        lead: (f64, bool, f64),
        room: (f64, f64),
        dt: f64,
    ) -> Option<NavCommand> {
        let Course {
            distance,
            commit,
            needed,
            ahead,
            ..
        } = *course;
        let (phi, turn, to_turn) = lead;
        let (c, s) = (phi.cos(), phi.sin());
        let turnable = (phi >= 0.0 && room.0 >= phi) || (phi < 0.0 && room.1 >= -phi);
        let sw = self.sweep(c, s, commit);
        if turnable && !sw.overlap && (turn || sw.free >= needed.min(FOLLOW_AHEAD)) {
            self.stalled = 0.0;
            self.state = NavState::Driving;
            self.previous = Some(Choice::Direction(pose.theta + phi));
            let (v, omega) = if turn {
                (0.0, self.turn_in_place(phi, room))
            } else {
                let omega = self.steer(phi, STEER_GAIN, room);
                let v = self
                    .speed_limit(phi, omega, distance.min(to_turn))
                    .min(self.obstacle_limit(ahead.free, None));
                (v, omega)
            };
            return Some(self.output(v, omega, dt));
        }
        None
    }

    /// The velocities of the chosen candidate motion; `behind` is the free travel behind
    /// the base (m).
    fn execute(
        &mut self,
        pose: Pose2,
        course: &Course,
        choice: Choice,
        behind: f64,
        room: (f64, f64),
        dt: f64,
    ) -> NavCommand {
        let Course {
            distance,
            phi_target,
            ahead,
            ..
        } = *course;
        match choice {
            Choice::Direction(heading) => {
                let phi = wrap_angle(heading - pose.theta);
                let omega = if phi.abs() >= HEADING_ZERO_SPEED {
                    self.turn_in_place(phi, room)
                } else {
                    self.steer(phi, STEER_GAIN, room)
                };
                let to_target = (phi == phi_target).then_some(distance);
                let v = self
                    .speed_limit(phi, omega, distance)
                    .min(self.obstacle_limit(ahead.free, to_target));
                self.output(v, omega, dt)
            }
            Choice::Curve(kappa, _, free) => {
                let wheel = self.wheel_v_max / (1.0 + kappa.abs() * self.half_track);
                let v = self
                    .speed_limit(0.0, 0.0, distance)
                    .min(wheel)
                    .min(self.obstacle_limit(free.max(ahead.free), None));
                let room = if kappa >= 0.0 { room.0 } else { room.1 };
                let limit = self
                    .omega_max
                    .min((2.0 * PLAN_FRACTION * self.alpha_max * room).sqrt());
                self.output(v, (kappa * v).clamp(-limit, limit), dt)
            }
            Choice::Back => {
                let v = BACK_SPEED.min(self.obstacle_limit(behind, None));
                self.output(-v, 0.0, dt)
            }
        }
    }

    /// The yaw rate towards a heading error `e` (rad), within the limits and the room.
    fn steer(&self, e: f64, gain: f64, room: (f64, f64)) -> f64 {
        let alpha = PLAN_FRACTION * self.alpha_max;
        let room = if e >= 0.0 { room.0 } else { room.1 };
        let w = (gain * e.abs())
            .min(self.omega_max)
            .min((2.0 * alpha * e.abs()).sqrt())
            .min((2.0 * alpha * room).sqrt())
            .min(self.wheel_v_max / self.half_track);
        w.copysign(e)
    }

    /// The yaw rate of a turn in place towards `e` (rad): none until the base has nearly
    /// stopped, since turning while it still rolls sweeps the corners along an arc that
    /// the rotation room does not cover.
    pub(super) fn turn_in_place(&self, e: f64, room: (f64, f64)) -> f64 {
        let rolling = (1.0 - self.v.abs() / TURN_SPEED).clamp(0.0, 1.0);
        self.steer(e, STEER_GAIN, room) * rolling
    }

    /// v limited by the wheels (after ω), the heading error and the stop at `distance`.
    fn speed_limit(&self, e: f64, omega: f64, distance: f64) -> f64 {
        let heading = ((HEADING_ZERO_SPEED - e.abs()) / (HEADING_ZERO_SPEED - HEADING_FULL_SPEED))
            .clamp(0.0, 1.0);
        (self.wheel_v_max - omega.abs() * self.half_track)
            .min(self.v_max * heading)
            .min((2.0 * PLAN_FRACTION * self.a_max * distance).sqrt())
            .max(0.0)
    }

    /// v limited by the free distance `free` ahead of the outline (grown by the margin);
    /// `target` is the distance to the target along the path when it lies before the
    /// obstacle.
    fn obstacle_limit(&self, free: f64, target: Option<f64>) -> f64 {
        let stop = (self.proximity_stop - self.margin).max(0.0);
        let gap = free + self.margin; // distance from the outline to the obstacle
        let mut reach = free - stop;
        let mut slow = if gap >= self.proximity_slow {
            self.v_max
        } else if reach > 0.0 {
            let k = (gap - self.proximity_stop) / (self.proximity_slow - self.proximity_stop);
            CREEP_SPEED + (self.v_max - CREEP_SPEED) * k.clamp(0.0, 1.0)
        } else {
            0.0
        };
        if let Some(d) = target.filter(|&d| d <= free) {
            reach = reach.max(d);
            slow = self.v_max;
        }
        slow.min((2.0 * PLAN_FRACTION * self.a_max * reach.max(0.0)).sqrt())
    }

    /// Close to a target behind the base: back up to it.
    pub(super) fn reverse(
        &mut self,
        tx: f64,
        ty: f64,
        distance: f64,
        room: (f64, f64),
        dt: f64,
    ) -> NavCommand {
        if self.free_behind() < distance {
            return self.hold(dt);
        }
        self.stalled = 0.0;
        self.state = NavState::Driving;
        let e = (-ty).atan2(-tx); // heading error of the rear towards the target
        let omega = self.steer(e, STEER_GAIN, room);
        let v = self.speed_limit(e, omega, distance);
        self.output(-v, omega, dt)
    }

    /// At the target position: turn in place to the target heading, then Reached.
    pub(super) fn turn(&mut self, e: f64, room: (f64, f64), dt: f64) -> NavCommand {
        let settled = self.omega.abs() <= self.alpha_max * dt && self.v.abs() <= self.a_max * dt;
        if e.abs() <= self.heading_tolerance && settled {
            self.state = NavState::Reached;
            self.stalled = 0.0;
            return self.output(0.0, 0.0, dt);
        }
        if e.abs() <= HEADING_DEADBAND_FRACTION * self.heading_tolerance {
            self.turn_sign = 0.0;
            return self.output(0.0, 0.0, dt);
        }
        // Remaining turn each way, and whether the swept corners allow it.
        let short = e.signum();
        let angle = |sign: f64| {
            if sign == short {
                e.abs()
            } else {
                TAU - e.abs()
            }
        };
        let fits = |sign: f64| {
            let r = if sign > 0.0 { room.0 } else { room.1 };
            r >= angle(sign)
        };
        if self.turn_sign == 0.0 || !fits(self.turn_sign) {
            self.turn_sign = if fits(short) {
                short
            } else if fits(-short) {
                -short
            } else {
                0.0
            };
        }
        if self.turn_sign == 0.0 {
            let cmd = self.hold(dt);
            if self.state != NavState::Blocked {
                self.state = NavState::Turning;
            }
            return NavCommand {
                state: self.state,
                ..cmd
            };
        }
        self.stalled = 0.0;
        self.state = NavState::Turning;
        let omega = self.steer(self.turn_sign * angle(self.turn_sign), f64::MAX, room);
        self.output(0.0, omega, dt)
    }
}
