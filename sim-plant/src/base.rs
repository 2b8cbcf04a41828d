//! Physics of the differential-drive base: two wheel motors, their encoders, the true pose,
//! and contact with the world.
//!
//! Each driven wheel is a first-order motor (time constant τ) tracking its commanded speed
//! within the wheel speed and acceleration limits of the knowledge base. The encoder
//! counts the integrated wheel angle (`encoder_ticks_per_rev` per turn, wrapping `i32`).
//! The ground advance of a wheel is its rolling advance times (1 + slip), with a small
//! seeded random slip; the pose integrates the two advances at the mid-point heading. A
//! step that would make the outline overlap an obstacle is refused: the base stays where
//! it is, the wheels stall (speed 0, encoders unchanged), and the step counts as a contact.

use crate::geometry::Obb;
use crate::rng::Rng;
use rt_core::config::BaseGeometry;
use rt_core::odometry::{Pose2, wrap_angle};
use std::f64::consts::TAU;

/// Index of the right wheel in the `[right, left]` arrays (the CAN order).
pub const RIGHT: usize = 0;
/// Index of the left wheel.
pub const LEFT: usize = 1;

/// The base: wheels, encoders, true pose, contacts.
#[derive(Debug, Clone)]
pub struct BaseModel {
    geometry: BaseGeometry,
    tau: f64,
    slip_std: f64,
    rng: Rng,
    pose: Pose2,
    /// Commanded wheel speeds, clamped (rad/s), `[right, left]`.
    target: [f64; 2],
    /// Actual wheel speeds (rad/s).
    omega: [f64; 2],
    /// Integrated wheel angles (rad).
    angle: [f64; 2],
    contacts: u64,
    in_contact: bool,
    clearance: f64,
    min_clearance: f64,
}

impl BaseModel {
    /// A base at `pose`, at rest, with motor time constant `tau` (s) and relative slip
    /// noise `slip_std` drawn from `rng`.
    pub fn new(geometry: &BaseGeometry, pose: Pose2, tau: f64, slip_std: f64, rng: Rng) -> Self {
        Self {
            geometry: geometry.clone(),
            tau: tau.max(1e-6),
            slip_std,
            rng,
            pose,
            target: [0.0; 2],
            omega: [0.0; 2],
            angle: [0.0; 2],
            contacts: 0,
            in_contact: false,
            clearance: f64::INFINITY,
            min_clearance: f64::INFINITY,
        }
    }

    /// Sets the commanded wheel speeds `[right, left]` (rad/s); clamped to the speed limit.
    pub fn command(&mut self, omega: [f64; 2]) {
        let m = self.geometry.wheel_speed_max;
        self.target = omega.map(|w| if w.is_finite() { w.clamp(-m, m) } else { 0.0 });
    }

    /// The outline at a pose.
    fn outline(&self, p: Pose2) -> Obb {
        let g = &self.geometry;
        Obb::outline(
            p.x,
            p.y,
            p.theta,
            g.outline_front,
            g.outline_rear,
            g.outline_half_width,
        )
    }

    /// Advances by `dt` (s). With `powered` false the motors brake to zero speed at the
    /// acceleration limit whatever the command. A speed within 1e-9 rad/s of its target
    /// snaps to it (the first order would only approach it).
    pub fn step(&mut self, dt: f64, powered: bool, obstacles: &[Obb]) {
        let g = &self.geometry;
        let gain = 1.0 - (-dt / self.tau).exp();
        let dv_max = g.wheel_accel_max * dt;
        let mut advance = [0.0; 2];
        let mut new_omega = [0.0; 2];
        for k in 0..2 {
            let w = self.omega[k];
            // Powered: first order towards the command; unpowered: the brakes, at the limit.
            let (target, dv) = if powered {
                let t = self.target[k];
                (t, ((t - w) * gain).clamp(-dv_max, dv_max))
            } else {
                (0.0, (-w).clamp(-dv_max, dv_max))
            };
            let mut w1 = (w + dv).clamp(-g.wheel_speed_max, g.wheel_speed_max);
            if (w1 - target).abs() < 1e-9 {
                w1 = target;
            }
            new_omega[k] = w1;
            advance[k] = 0.5 * (w + w1) * dt;
        }
        let r = g.wheel_radius;
        let mut ground = [0.0; 2];
        for k in 0..2 {
            let slip = 1.0 + self.rng.normal(self.slip_std);
            ground[k] = r * advance[k] * slip;
        }
        let d_theta = (ground[RIGHT] - ground[LEFT]) / (2.0 * g.half_track);
        let d_d = 0.5 * (ground[RIGHT] + ground[LEFT]);
        let mid = self.pose.theta + 0.5 * d_theta;
        let next = Pose2 {
            x: self.pose.x + d_d * mid.cos(),
            y: self.pose.y + d_d * mid.sin(),
            theta: wrap_angle(self.pose.theta + d_theta),
        };
        let moved = advance[0] != 0.0 || advance[1] != 0.0;
        let outline = self.outline(next);
        self.in_contact = moved && obstacles.iter().any(|o| o.overlaps(&outline));
        if self.in_contact {
            self.contacts += 1;
            self.omega = [0.0; 2];
        } else {
            self.pose = next;
            self.omega = new_omega;
            self.angle[0] += advance[0];
            self.angle[1] += advance[1];
        }
        self.update_clearance(obstacles);
    }

    fn update_clearance(&mut self, obstacles: &[Obb]) {
        let outline = self.outline(self.pose);
        let mut best = f64::INFINITY;
        for o in obstacles {
            if outline.distance_lower_bound(o) < best {
                best = best.min(outline.distance(o));
            }
        }
        self.clearance = best;
        self.min_clearance = self.min_clearance.min(best);
    }

    /// Recomputes the clearance at the current pose (after construction).
    pub fn init_clearance(&mut self, obstacles: &[Obb]) {
        self.update_clearance(obstacles);
    }

    /// The true pose of O_B.
    pub fn pose(&self) -> Pose2 {
        self.pose
    }

    /// Actual wheel speeds `[right, left]` (rad/s).
    pub fn wheel_speeds(&self) -> [f64; 2] {
        self.omega
    }

    /// Integrated wheel angles `[right, left]` (rad).
    pub fn wheel_angles(&self) -> [f64; 2] {
        self.angle
    }

    /// Encoder counts `[right, left]`: whole ticks of the wheel angle, wrapping like `i32`.
    pub fn encoder_ticks(&self) -> [i32; 2] {
        let per_rad = f64::from(self.geometry.encoder_ticks_per_rev) / TAU;
        // `as i64` saturates; the cast to i32 keeps the low 32 bits, like a hardware counter.
        self.angle.map(|a| (a * per_rad).floor() as i64 as i32)
    }

    /// Steps in which a motion was refused because of contact, since start.
    pub fn contacts(&self) -> u64 {
        self.contacts
    }

    /// Whether the last step was refused by a contact.
    pub fn in_contact(&self) -> bool {
        self.in_contact
    }

    /// Distance from the outline to the nearest obstacle now (m); +inf without obstacles.
    pub fn clearance(&self) -> f64 {
        self.clearance
    }

    /// Smallest clearance since start (m).
    pub fn min_clearance(&self) -> f64 {
        self.min_clearance
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rt_core::config::KnowledgeBase;

    fn base(pose: Pose2) -> BaseModel {
        BaseModel::new(
            &KnowledgeBase::embedded().base,
            pose,
            0.05,
            0.0,
            Rng::stream(0, 0),
        )
    }

    #[test]
    fn first_order_response_and_limits() {
        let g = KnowledgeBase::embedded().base;
        let mut b = base(Pose2::default());
        b.command([0.3, 0.3]);
        // Small step: first order, τ = 50 ms → 63 % after 50 ms (accel limit not reached).
        for _ in 0..50 {
            b.step(0.001, true, &[]);
        }
        let w = b.wheel_speeds()[RIGHT];
        assert!((w - 0.3 * (1.0 - (-1.0f64).exp())).abs() < 0.003, "{w}");
        // A large command is clamped to the speed limit and ramps at most at the accel limit.
        b.command([100.0, -100.0]);
        let before = b.wheel_speeds();
        b.step(0.001, true, &[]);
        let after = b.wheel_speeds();
        assert!((after[RIGHT] - before[RIGHT]) <= g.wheel_accel_max * 0.001 + 1e-12);
        for _ in 0..5000 {
            b.step(0.001, true, &[]);
        }
        assert!((b.wheel_speeds()[RIGHT] - g.wheel_speed_max).abs() < 1e-9);
        assert!((b.wheel_speeds()[LEFT] + g.wheel_speed_max).abs() < 1e-9);
        // Unpowered: brakes to zero.
        for _ in 0..5000 {
            b.step(0.001, false, &[]);
        }
        assert_eq!(b.wheel_speeds(), [0.0, 0.0]);
    }

    #[test]
    fn straight_drive_matches_encoders() {
        let g = KnowledgeBase::embedded().base;
        let mut b = base(Pose2::default());
        b.command([2.0, 2.0]);
        for _ in 0..3000 {
            b.step(0.001, true, &[]);
        }
        let p = b.pose();
        let ticks = b.encoder_ticks();
        let dist = f64::from(ticks[RIGHT]) * g.metres_per_tick();
        assert!(
            (p.x - dist).abs() < 2.0 * g.metres_per_tick(),
            "{p:?} vs {dist}"
        );
        assert!(p.y.abs() < 1e-12 && p.theta.abs() < 1e-12);
        assert_eq!(ticks[RIGHT], ticks[LEFT]);
    }

    #[test]
    fn contact_stops_the_base() {
        let wall = [Obb::wall([1.5, -2.0], [1.5, 2.0], 0.1)];
        let mut b = base(Pose2::default());
        b.init_clearance(&wall);
        assert!((b.clearance() - (1.45 - 0.7)).abs() < 1e-12);
        b.command([3.0, 3.0]);
        for _ in 0..5000 {
            b.step(0.001, true, &wall);
        }
        let p = b.pose();
        assert!(p.x + 0.7 <= 1.45 && p.x + 0.7 > 1.44, "{p:?}");
        assert!(b.contacts() > 1000 && b.in_contact());
        assert!(b.min_clearance() >= 0.0 && b.min_clearance() < 0.01);
        // Backing off is allowed.
        b.command([-3.0, -3.0]);
        for _ in 0..500 {
            b.step(0.001, true, &wall);
        }
        assert!(!b.in_contact() && b.pose().x < p.x);
    }
}
