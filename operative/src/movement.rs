//! Movement of the manipulator (paper §6.2, "Movement", Fig. 7): the joint setpoints OLARA
//! sends to the cards, as a time-synchronised, jerk-limited profile to a target
//! Q1..Q6 with velocities V1..V6 (Ruckig), or as direct-mode joint velocities integrated
//! under the acceleration limit.
//!
//! The setpoint (position, velocity, acceleration of each joint) is the only state; both
//! modes start from it, so switching between them is continuous. Every setpoint stays
//! within the joint limits of Table 1: the profile carries them as position limits, the
//! direct mode brakes in time to stop on a limit, and a final clamp guards both.
//!
//! Allocation: `Ruckig::<6, _>` with stack-stored data; a target is first planned into a
//! scratch trajectory allocated in [`Movement::new`], so a target Ruckig cannot plan is
//! refused without disturbing the motion. Ruckig formats a message (and so allocates) only
//! on an error, and the inputs are checked beforehand so that no error is expected.

use rsruckig::prelude::*;
use rt_core::config::ArmConfig;
use rt_core::frames::ARM_JOINTS;
use thiserror::Error;

/// A joint this close to a limit (rad) with a velocity into it counts as on the limit.
pub const LIMIT_TOLERANCE: f64 = 1e-6;

/// One joint vector (rad, rad/s or rad/s²).
pub type Joints = [f64; ARM_JOINTS];

/// Why the profile could not be planned or stepped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum MovementError {
    /// Ruckig refused the input or found no profile (its message is not kept: it is
    /// formatted on the heap).
    #[error("the trajectory generator found no profile")]
    Profile,
    /// A target or velocity is not finite or outside the limits.
    #[error("target or velocity outside the joint limits")]
    OutOfLimits,
}

/// Kinematic limits of the six joints (SI), from the knowledge base.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lower position limits (rad).
    pub q_min: Joints,
    /// Upper position limits (rad).
    pub q_max: Joints,
    /// Velocity limits (rad/s).
    pub v_max: Joints,
    /// Acceleration limits (rad/s²).
    pub a_max: Joints,
    /// Jerk limits (rad/s³).
    pub j_max: Joints,
}

impl JointLimits {
    /// The limits of the knowledge base's arm.
    pub fn from_config(arm: &ArmConfig) -> Self {
        Self {
            q_min: arm.q_min,
            q_max: arm.q_max,
            v_max: arm.v_max,
            a_max: arm.a_max,
            j_max: arm.j_max,
        }
    }

    /// True when every `q[k]` lies in `[q_min[k], q_max[k]]`.
    pub fn contains(&self, q: &Joints) -> bool {
        q.iter()
            .enumerate()
            .all(|(k, &x)| x >= self.q_min[k] && x <= self.q_max[k])
    }
}

/// The joint setpoint of one cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Setpoint {
    /// Positions (rad).
    pub q: Joints,
    /// Velocities (rad/s).
    pub qd: Joints,
    /// Accelerations (rad/s²).
    pub qdd: Joints,
}

/// Progress of a target profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// Still moving.
    Working,
    /// The profile has ended on the target.
    Finished,
}

/// Braking envelope: the largest speed towards a limit `d` away (m or rad) from which a
/// discrete-time stop at deceleration `a` with step `dt` does not pass it:
/// `v·dt + v²/(2a) ≤ d`.
pub fn braking_speed(d: f64, a: f64, dt: f64) -> f64 {
    if d <= 0.0 {
        return 0.0;
    }
    a * (-dt + (dt * dt + 2.0 * d / a).sqrt())
}

/// Joint motion generation of OLARA.
pub struct Movement {
    limits: JointLimits,
    dt: f64,
    otg: Ruckig<ARM_JOINTS, ThrowErrorHandler>,
    input: InputParameter<ARM_JOINTS>,
    candidate: InputParameter<ARM_JOINTS>,
    output: OutputParameter<ARM_JOINTS>,
    scratch: Trajectory<ARM_JOINTS>,
    sp: Setpoint,
    target: Joints,
    profiling: bool,
}

impl Movement {
    /// Motion generation with the knowledge base's limits and the cycle period `dt` (s);
    /// the setpoint starts at rest at `q0`.
    pub fn new(limits: JointLimits, dt: f64, q0: Joints) -> Self {
        let mut input = InputParameter::new(None);
        input.min_position = Some(daov_stack![0.0; ARM_JOINTS]);
        input.max_position = Some(daov_stack![0.0; ARM_JOINTS]);
        let candidate = input.clone();
        let mut m = Self {
            limits,
            dt,
            otg: Ruckig::new(None, dt),
            input,
            candidate,
            output: OutputParameter::new(None),
            scratch: Trajectory::new(None),
            sp: Setpoint::default(),
            target: q0,
            profiling: false,
        };
        m.reset_to(q0);
        m
    }

    /// The limits in use.
    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    /// The current setpoint.
    pub fn setpoint(&self) -> &Setpoint {
        &self.sp
    }

    /// The current (or last) target (rad).
    pub fn target(&self) -> &Joints {
        &self.target
    }

    /// True while a target profile is being followed.
    pub fn is_profiling(&self) -> bool {
        self.profiling
    }

    /// Puts the setpoint at rest at `q` (clamped into the limits); cancels a profile.
    pub fn reset_to(&mut self, q: Joints) {
        let mut q = q;
        for (k, x) in q.iter_mut().enumerate() {
            *x = if x.is_finite() {
                x.clamp(self.limits.q_min[k], self.limits.q_max[k])
            } else {
                self.limits.q_min[k].max(0.0).min(self.limits.q_max[k])
            };
        }
        self.sp = Setpoint {
            q,
            ..Setpoint::default()
        };
        self.target = q;
        self.profiling = false;
    }

    /// Freezes the setpoint where it is with zero velocity and acceleration (the
    /// immediate stop); cancels a profile.
    pub fn hold(&mut self) {
        self.sp.qd = [0.0; ARM_JOINTS];
        self.sp.qdd = [0.0; ARM_JOINTS];
        self.profiling = false;
    }

    /// Plans a profile from the current setpoint to `target` with per-joint velocity
    /// limits `v_max` (each in `(0, limit]`; the caller maps 0 to the limit). The motion
    /// is only changed when planning succeeds.
    pub fn start_target(&mut self, target: &Joints, v_max: &Joints) -> Result<(), MovementError> {
        let l = &self.limits;
        for k in 0..ARM_JOINTS {
            let ok = target[k].is_finite()
                && target[k] >= l.q_min[k]
                && target[k] <= l.q_max[k]
                && v_max[k].is_finite()
                && v_max[k] > 0.0
                && v_max[k] <= l.v_max[k];
            if !ok {
                return Err(MovementError::OutOfLimits);
            }
        }
        let c = &mut self.candidate;
        for k in 0..ARM_JOINTS {
            c.current_position[k] = self.sp.q[k];
            c.current_velocity[k] = self.sp.qd[k];
            c.current_acceleration[k] = self.sp.qdd[k].clamp(-l.a_max[k], l.a_max[k]);
            c.target_position[k] = target[k];
            c.target_velocity[k] = 0.0;
            c.target_acceleration[k] = 0.0;
            c.max_velocity[k] = v_max[k];
            c.max_acceleration[k] = l.a_max[k];
            c.max_jerk[k] = l.j_max[k];
        }
        if let (Some(lo), Some(hi)) = (c.min_position.as_mut(), c.max_position.as_mut()) {
            for k in 0..ARM_JOINTS {
                lo[k] = l.q_min[k];
                hi[k] = l.q_max[k];
            }
        }
        match self.otg.calculate(&self.candidate, &mut self.scratch) {
            Ok(RuckigResult::Working) | Ok(RuckigResult::Finished) => {}
            _ => return Err(MovementError::Profile),
        }
        self.input.copy_from(&self.candidate);
        self.target = *target;
        self.profiling = true;
        Ok(())
    }

    /// One cycle along the profile. On an error the setpoint is held (see [`hold`](Self::hold)).
    pub fn step_target(&mut self) -> Result<Progress, MovementError> {
        if !self.profiling {
            return Ok(Progress::Finished);
        }
        let result = self.otg.update(&self.input, &mut self.output);
        let progress = match result {
            Ok(RuckigResult::Working) => Progress::Working,
            Ok(RuckigResult::Finished) => Progress::Finished,
            _ => {
                self.hold();
                return Err(MovementError::Profile);
            }
        };
        self.output.pass_to_input(&mut self.input);
        for k in 0..ARM_JOINTS {
            self.sp.q[k] = self.output.new_position[k];
            self.sp.qd[k] = self.output.new_velocity[k];
            self.sp.qdd[k] = self.output.new_acceleration[k];
        }
        if progress == Progress::Finished {
            self.sp = Setpoint {
                q: self.target,
                ..Setpoint::default()
            };
            self.profiling = false;
        }
        self.clamp_to_limits();
        Ok(progress)
    }

    /// One direct-mode cycle: each joint's velocity moves towards `qd_ref` (clamped to its
    /// velocity limit) by at most `a_max·dt`, and is held inside the braking envelope of
    /// both position limits. Returns a bit mask of the joints held on a limit (bit k for
    /// joint k+1), where the command pushes into it.
    #[allow(clippy::needless_range_loop)] // `k` indexes seven parallel joint arrays
    pub fn step_direct(&mut self, qd_ref: &Joints) -> u8 {
        self.profiling = false;
        let l = &self.limits;
        let dt = self.dt;
        let mut at_limit = 0u8;
        for k in 0..ARM_JOINTS {
            let want = if qd_ref[k].is_finite() {
                qd_ref[k].clamp(-l.v_max[k], l.v_max[k])
            } else {
                0.0
            };
            let dv = l.a_max[k] * dt;
            let qd0 = self.sp.qd[k];
            let mut v = qd0 + (want - qd0).clamp(-dv, dv);
            let q = self.sp.q[k];
            let up = braking_speed(l.q_max[k] - q, l.a_max[k], dt);
            let down = braking_speed(q - l.q_min[k], l.a_max[k], dt);
            v = v.clamp(-down, up);
            let mut q1 = q + v * dt;
            if q1 >= l.q_max[k] - LIMIT_TOLERANCE && want > 0.0 {
                q1 = l.q_max[k];
                v = 0.0;
                at_limit |= 1 << k;
            } else if q1 <= l.q_min[k] + LIMIT_TOLERANCE && want < 0.0 {
                q1 = l.q_min[k];
                v = 0.0;
                at_limit |= 1 << k;
            }
            self.sp.qdd[k] = (v - qd0) / dt;
            self.sp.qd[k] = v;
            self.sp.q[k] = q1;
        }
        self.clamp_to_limits();
        at_limit
    }

    /// The last guard: every setpoint inside `[q_min, q_max]`, whatever computed it.
    fn clamp_to_limits(&mut self) {
        for k in 0..ARM_JOINTS {
            let (lo, hi) = (self.limits.q_min[k], self.limits.q_max[k]);
            if !self.sp.q[k].is_finite() {
                self.sp.q[k] = lo.max(0.0).min(hi);
                self.sp.qd[k] = 0.0;
                self.sp.qdd[k] = 0.0;
            } else if self.sp.q[k] < lo || self.sp.q[k] > hi {
                self.sp.q[k] = self.sp.q[k].clamp(lo, hi);
                self.sp.qd[k] = 0.0;
                self.sp.qdd[k] = 0.0;
                self.profiling = false;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rt_core::config::KnowledgeBase;

    fn movement() -> Movement {
        let kb = KnowledgeBase::embedded();
        Movement::new(JointLimits::from_config(&kb.arm), 0.002, [0.0; ARM_JOINTS])
    }

    #[test]
    fn braking_envelope_stops_on_the_limit() {
        let (a, dt) = (2.0, 0.002);
        let (mut q, mut v) = (0.0f64, 0.0f64);
        for _ in 0..5000 {
            let v1 = (v + a * dt).min(1.0).min(braking_speed(1.0 - q, a, dt));
            assert!(
                v - v1 <= a * dt * (1.0 + 1e-9),
                "decelerates harder than a: {v} -> {v1}"
            );
            v = v1;
            q += v * dt;
            assert!(q <= 1.0 + 1e-12, "{q}");
        }
        assert!(q > 0.999_999, "{q}");
    }

    #[test]
    fn profile_reaches_the_target_inside_the_limits() {
        let mut m = movement();
        let l = *m.limits();
        let target = [0.5, 0.3, 1.0, -0.5, 0.2, 1.2];
        m.start_target(&target, &l.v_max).unwrap();
        let mut prev = *m.setpoint();
        let mut finished = false;
        for _ in 0..20_000 {
            let p = m.step_target().unwrap();
            let sp = *m.setpoint();
            for k in 0..ARM_JOINTS {
                assert!(sp.qd[k].abs() <= l.v_max[k] * (1.0 + 1e-6) + 1e-9);
                assert!(
                    ((sp.qd[k] - prev.qd[k]) / 0.002).abs() <= l.a_max[k] * (1.0 + 1e-6) + 1e-6
                );
            }
            assert!(l.contains(&sp.q));
            prev = sp;
            if p == Progress::Finished {
                finished = true;
                break;
            }
        }
        assert!(finished);
        assert_eq!(m.setpoint().q, target);
    }

    #[test]
    fn refused_target_leaves_the_motion_alone() {
        let mut m = movement();
        let l = *m.limits();
        let mut bad = [0.0; ARM_JOINTS];
        bad[2] = l.q_max[2] + 0.01;
        assert_eq!(
            m.start_target(&bad, &l.v_max),
            Err(MovementError::OutOfLimits)
        );
        assert!(!m.is_profiling());
    }

    #[test]
    fn direct_mode_stops_on_the_limit() {
        let mut m = movement();
        let l = *m.limits();
        let mut qd = [0.0; ARM_JOINTS];
        qd[0] = l.v_max[0];
        let mut mask = 0;
        for _ in 0..5000 {
            mask = m.step_direct(&qd);
            assert!(m.setpoint().q[0] <= l.q_max[0]);
        }
        assert_eq!(mask, 1);
        assert_eq!(m.setpoint().q[0], l.q_max[0]);
        assert_eq!(m.setpoint().qd[0], 0.0);
    }
}
