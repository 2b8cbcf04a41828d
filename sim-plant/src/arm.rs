//! Physics of the ULM manipulator: six position servos with hard stops, the two-finger
//! gripper, and the effort sensor on the gripper.
//!
//! A joint servo drives towards its position setpoint with a speed of at most
//! min(k·e, √(2·a·|e|)) (so it brakes in time), within a physical velocity and
//! acceleration capability somewhat above the knowledge base's limits. The hard stops sit
//! at the Table 1 limits: a joint never passes them, and stops dead on one. Unpowered
//! (motors off or watchdog), the brakes bring each joint to rest (at `brake_factor` times
//! the knowledge base's acceleration limit) and hold it. The encoders read the position quantised to 1e-4 rad.
//!
//! The effort sensor sees the gripper's weight (mass × g) in the sensor frame R_E, whose
//! orientation comes from the DKM ([`rt_core::kinematics::dkm`]); the base is level, so
//! gravity is −z in R_M. The torque is that of the weight at the gripper's centre of mass.

use crate::rng::Rng;
use rt_core::config::ArmConfig;
use rt_core::frames::{ARM_JOINTS, gripper};
use rt_core::kinematics::dkm;

/// Resolution of the joint encoders as read on CAN (rad).
pub const ENCODER_RESOLUTION: f64 = 1e-4;
/// Standard gravity (m/s²).
pub const GRAVITY: f64 = 9.806_65;

/// Tuning of the joint servos.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoParams {
    /// Position gain k (1/s).
    pub gain: f64,
    /// Physical velocity capability as a multiple of the knowledge base's v_max.
    pub speed_factor: f64,
    /// Physical acceleration capability as a multiple of the knowledge base's a_max.
    pub accel_factor: f64,
    /// Deceleration of the brakes (motors off) as a multiple of the knowledge base's a_max.
    pub brake_factor: f64,
}

impl Default for ServoParams {
    fn default() -> Self {
        Self {
            gain: 150.0,
            speed_factor: 1.25,
            accel_factor: 1.5,
            brake_factor: 10.0,
        }
    }
}

/// The six joints.
#[derive(Debug, Clone)]
pub struct ArmModel {
    q: [f64; ARM_JOINTS],
    qd: [f64; ARM_JOINTS],
    setpoint: [f64; ARM_JOINTS],
    q_min: [f64; ARM_JOINTS],
    q_max: [f64; ARM_JOINTS],
    v_cap: [f64; ARM_JOINTS],
    a_cap: [f64; ARM_JOINTS],
    brake: [f64; ARM_JOINTS],
    gain: f64,
}

impl ArmModel {
    /// The arm at rest at `q0` (clamped to the hard stops).
    pub fn new(arm: &ArmConfig, q0: [f64; ARM_JOINTS], servo: ServoParams) -> Self {
        let mut q = q0;
        for (k, qk) in q.iter_mut().enumerate() {
            *qk = if qk.is_finite() {
                qk.clamp(arm.q_min[k], arm.q_max[k])
            } else {
                0.0
            };
        }
        Self {
            q,
            qd: [0.0; ARM_JOINTS],
            setpoint: q,
            q_min: arm.q_min,
            q_max: arm.q_max,
            v_cap: arm.v_max.map(|v| v * servo.speed_factor),
            a_cap: arm.a_max.map(|a| a * servo.accel_factor),
            brake: arm.a_max.map(|a| a * servo.brake_factor),
            gain: servo.gain,
        }
    }

    /// Sets the setpoints of joints `first .. first + 3` (rad).
    pub fn command(&mut self, first: usize, q: [f64; 3]) {
        for (j, &v) in q.iter().enumerate() {
            if let Some(sp) = self.setpoint.get_mut(first + j)
                && v.is_finite()
            {
                *sp = v;
            }
        }
    }

    /// Advances by `dt` (s); `powered[j]` false brakes joint `j` to rest.
    #[allow(clippy::needless_range_loop)] // k indexes eight parallel per-joint arrays
    pub fn step(&mut self, dt: f64, powered: [bool; ARM_JOINTS]) {
        for k in 0..ARM_JOINTS {
            let (v_des, dv_max) = if powered[k] {
                let e = self.setpoint[k].clamp(self.q_min[k], self.q_max[k]) - self.q[k];
                let speed = (self.gain * e.abs()).min((2.0 * self.a_cap[k] * e.abs()).sqrt());
                (
                    (speed * e.signum()).clamp(-self.v_cap[k], self.v_cap[k]),
                    self.a_cap[k] * dt,
                )
            } else {
                (0.0, self.brake[k] * dt)
            };
            let v = self.qd[k] + (v_des - self.qd[k]).clamp(-dv_max, dv_max);
            let q = self.q[k] + v * dt;
            if q <= self.q_min[k] {
                self.q[k] = self.q_min[k];
                self.qd[k] = 0.0;
            } else if q >= self.q_max[k] {
                self.q[k] = self.q_max[k];
                self.qd[k] = 0.0;
            } else {
                self.q[k] = q;
                self.qd[k] = v;
            }
        }
    }

    /// True joint positions (rad).
    pub fn q(&self) -> [f64; ARM_JOINTS] {
        self.q
    }

    /// True joint velocities (rad/s).
    pub fn qd(&self) -> [f64; ARM_JOINTS] {
        self.qd
    }

    /// Current setpoints (rad).
    pub fn setpoints(&self) -> [f64; ARM_JOINTS] {
        self.setpoint
    }

    /// Encoder readings: positions quantised to [`ENCODER_RESOLUTION`].
    pub fn measured(&self) -> [f64; ARM_JOINTS] {
        self.q
            .map(|q| (q / ENCODER_RESOLUTION).round() * ENCODER_RESOLUTION)
    }

    /// Bit k set when joint k+1 sits on a hard stop.
    pub fn hard_stops(&self) -> u32 {
        (0..ARM_JOINTS)
            .filter(|&k| self.q[k] <= self.q_min[k] || self.q[k] >= self.q_max[k])
            .fold(0, |bits, k| bits | 1 << k)
    }

    /// Makes the setpoints equal to the current positions (hold where it is).
    pub fn hold(&mut self, first: usize, count: usize) {
        for k in first..(first + count).min(ARM_JOINTS) {
            self.setpoint[k] = self.q[k];
        }
    }
}

/// The two-finger gripper: an opening 0 (closed) .. 1 (open) moving at 1 / stroke time.
#[derive(Debug, Clone)]
pub struct Gripper {
    opening: f64,
    target: Option<f64>,
    rate: f64,
}

impl Gripper {
    /// An open gripper at rest; a full stroke takes `stroke_time` (s).
    pub fn new(stroke_time: f64) -> Self {
        Self {
            opening: 1.0,
            target: None,
            rate: 1.0 / stroke_time.max(1e-6),
        }
    }

    /// Applies a `GripperCmd` code: 0 keeps the current motion, 1 opens, 2 closes.
    pub fn command(&mut self, code: u8) {
        match code {
            1 => self.target = Some(1.0),
            2 => self.target = Some(0.0),
            _ => {}
        }
    }

    /// Stops where it is (motors off).
    pub fn stop(&mut self) {
        self.target = None;
    }

    /// Advances by `dt` (s).
    pub fn step(&mut self, dt: f64) {
        if let Some(t) = self.target {
            let d = (t - self.opening).clamp(-self.rate * dt, self.rate * dt);
            self.opening += d;
            if (t - self.opening).abs() < 1e-12 {
                self.opening = t;
                self.target = None;
            }
        }
    }

    /// Opening, 0 closed .. 1 open.
    pub fn opening(&self) -> f64 {
        self.opening
    }

    /// State code of [`rt_core::frames::gripper`]: open, closed or moving.
    pub fn state(&self) -> u32 {
        if self.opening >= 1.0 {
            gripper::OPEN
        } else if self.opening <= 0.0 {
            gripper::CLOSED
        } else {
            gripper::MOVING
        }
    }
}

/// The effort sensor model.
#[derive(Debug, Clone)]
pub struct EffortSensor {
    weight: f64,
    com: [f64; 3],
    force_std: f64,
    torque_std: f64,
    rng: Rng,
}

impl EffortSensor {
    /// A sensor carrying `mass` (kg) with its centre of mass at `com` in R_E (m), and noise
    /// of `force_std` (N) and `torque_std` (N·m) per axis drawn from `rng`.
    pub fn new(mass: f64, com: [f64; 3], force_std: f64, torque_std: f64, rng: Rng) -> Self {
        Self {
            weight: mass * GRAVITY,
            com,
            force_std,
            torque_std,
            rng,
        }
    }

    /// The noiseless wrench [Fx, Fy, Fz, Tx, Ty, Tz] in R_E at joint positions `q`.
    pub fn ideal(&self, arm: &ArmConfig, q: &[f64; ARM_JOINTS]) -> [f64; 6] {
        let t = dkm(arm, q);
        // Gravity in R_M is (0, 0, −m g); in R_E it is Rᵀ·g, i.e. −m g times row 2 of R.
        let f = [
            -self.weight * t[(2, 0)],
            -self.weight * t[(2, 1)],
            -self.weight * t[(2, 2)],
        ];
        let c = self.com;
        let tq = [
            c[1] * f[2] - c[2] * f[1],
            c[2] * f[0] - c[0] * f[2],
            c[0] * f[1] - c[1] * f[0],
        ];
        [f[0], f[1], f[2], tq[0], tq[1], tq[2]]
    }

    /// One measurement: the ideal wrench plus noise.
    pub fn measure(&mut self, arm: &ArmConfig, q: &[f64; ARM_JOINTS]) -> [f64; 6] {
        let mut w = self.ideal(arm, q);
        for (k, x) in w.iter_mut().enumerate() {
            *x += self.rng.normal(if k < 3 {
                self.force_std
            } else {
                self.torque_std
            });
        }
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rt_core::config::KnowledgeBase;

    #[test]
    fn servo_reaches_setpoint_within_limits() {
        let kb = KnowledgeBase::embedded();
        let mut a = ArmModel::new(&kb.arm, [0.0; ARM_JOINTS], ServoParams::default());
        a.command(0, [0.5, 0.3, 1.0]);
        let mut vmax = 0.0f64;
        for _ in 0..10_000 {
            a.step(0.001, [true; ARM_JOINTS]);
            vmax = vmax.max(a.qd()[0].abs());
        }
        let q = a.q();
        assert!(
            (q[0] - 0.5).abs() < 1e-6 && (q[1] - 0.3).abs() < 1e-6 && (q[2] - 1.0).abs() < 1e-6,
            "{q:?}"
        );
        assert!(
            vmax <= kb.arm.v_max[0] * 1.25 + 1e-12 && vmax > kb.arm.v_max[0],
            "{vmax}"
        );
        assert_eq!(a.measured()[0], 0.5);
    }

    #[test]
    fn hard_stops_are_never_crossed() {
        let kb = KnowledgeBase::embedded();
        let mut a = ArmModel::new(&kb.arm, [0.0; ARM_JOINTS], ServoParams::default());
        a.command(0, [3.0, -3.0, 3.0]);
        a.command(3, [-3.0, 3.0, -3.0]);
        for _ in 0..20_000 {
            a.step(0.001, [true; ARM_JOINTS]);
            let q = a.q();
            for (k, qk) in q.iter().enumerate() {
                assert!(
                    *qk >= kb.arm.q_min[k] && *qk <= kb.arm.q_max[k],
                    "joint {k}: {qk}"
                );
            }
        }
        assert_eq!(a.hard_stops(), 0b11_1111);
        assert_eq!(a.q()[0], kb.arm.q_max[0]);
        assert_eq!(a.q()[1], kb.arm.q_min[1]);
    }

    #[test]
    fn unpowered_joints_brake_and_hold() {
        let kb = KnowledgeBase::embedded();
        let mut a = ArmModel::new(&kb.arm, [0.0; ARM_JOINTS], ServoParams::default());
        a.command(0, [1.5, 0.0, 0.0]);
        for _ in 0..500 {
            a.step(0.001, [true; ARM_JOINTS]);
        }
        assert!(a.qd()[0] > 0.1);
        for _ in 0..2000 {
            a.step(0.001, [false; ARM_JOINTS]);
        }
        let q = a.q()[0];
        assert_eq!(a.qd()[0], 0.0);
        a.step(0.001, [false; ARM_JOINTS]);
        assert_eq!(a.q()[0], q);
        assert!(q < 1.5);
    }

    #[test]
    fn gripper_stroke_time() {
        let mut g = Gripper::new(0.8);
        assert_eq!(g.state(), gripper::OPEN);
        g.command(2);
        for _ in 0..799 {
            g.step(0.001);
            assert_eq!(g.state(), gripper::MOVING);
        }
        g.step(0.001);
        g.step(0.001);
        assert_eq!(g.state(), gripper::CLOSED);
        g.command(1);
        g.step(0.4);
        g.command(0);
        assert_eq!(g.state(), gripper::MOVING);
        g.step(0.4);
        assert_eq!(g.state(), gripper::OPEN);
    }

    #[test]
    fn effort_sees_the_gripper_weight() {
        let kb = KnowledgeBase::embedded();
        let s = EffortSensor::new(
            kb.arm.gripper_mass,
            [0.0, 0.0, 0.05],
            0.0,
            0.0,
            Rng::stream(0, 0),
        );
        for q in [[0.0; ARM_JOINTS], [0.3, 0.5, 1.0, -0.4, 0.2, 0.7]] {
            let w = s.ideal(&kb.arm, &q);
            let norm = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
            assert!((norm - kb.arm.gripper_mass * GRAVITY).abs() < 1e-9, "{w:?}");
            // Torque is perpendicular to the force and to the lever arm along z_E.
            assert!((w[0] * w[3] + w[1] * w[4] + w[2] * w[5]).abs() < 1e-9);
            assert!(w[5].abs() < 1e-12);
        }
        // Check against the DKM directly at one pose: F_E = Rᵀ (0, 0, −m g).
        let q = [0.2, -0.1, 0.6, 0.3, -0.5, 0.1];
        let r = dkm(&kb.arm, &q).fixed_view::<3, 3>(0, 0).into_owned();
        let f = r.transpose() * nalgebra::Vector3::new(0.0, 0.0, -kb.arm.gripper_mass * GRAVITY);
        let w = s.ideal(&kb.arm, &q);
        assert!(
            (f[0] - w[0]).abs() < 1e-12
                && (f[1] - w[1]).abs() < 1e-12
                && (f[2] - w[2]).abs() < 1e-12
        );
    }
}
