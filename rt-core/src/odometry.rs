//! Odometry of the differential-drive base, exactly as the paper's equations (3)-(7).
//!
//! The input is the elementary advance of each driven wheel (ΔD_L, ΔD_R), taken from the
//! encoder increments. Equation (3) expresses those advances through the steering radius
//! R_k and the yaw increment φ_k; as printed it gives Δθ = −φ (a sign slip in the paper),
//! so the controller never goes through R and φ: it starts from the measured advances.

use crate::config::BaseGeometry;

/// Pose of the base in the absolute frame R_A: (X_B, Y_B, θ_B).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Pose2 {
    /// X_B (m).
    pub x: f64,
    /// Y_B (m).
    pub y: f64,
    /// θ_B (rad), wrapped to (−π, π].
    pub theta: f64,
}

/// Wraps an angle to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    let mut r = a % (2.0 * PI);
    if r <= -PI {
        r += 2.0 * PI;
    } else if r > PI {
        r -= 2.0 * PI;
    }
    r
}

/// A value per driven wheel, named (the one wheel order of the project: the CAN map's
/// `BASE_ENC` and `BASE_CMD`, the state frames and the odometry all name right and left).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Wheels<T> {
    /// The right wheel.
    pub right: T,
    /// The left wheel.
    pub left: T,
}

/// An encoder increment too large to be motion (a card that restarted its counters, a
/// corrupted frame): it was not integrated, only taken as the new reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EncoderJump;

/// Integrates wheel encoder counts into a pose (equations 4 to 7).
#[derive(Debug, Clone)]
pub struct Odometry {
    pose: Pose2,
    half_track: f64,
    metres_per_tick: f64,
    last_ticks: Option<(i32, i32)>,
}

impl Odometry {
    /// Starts at `pose`, with the wheel geometry of the knowledge base.
    pub fn new(geometry: &BaseGeometry, pose: Pose2) -> Self {
        Self {
            pose,
            half_track: geometry.half_track,
            metres_per_tick: geometry.metres_per_tick(),
            last_ticks: None,
        }
    }

    /// The current pose estimate.
    pub fn pose(&self) -> Pose2 {
        self.pose
    }

    /// Resets the pose (for example after a relocalisation); keeps the encoder reference.
    pub fn set_pose(&mut self, pose: Pose2) {
        self.pose = pose;
    }

    /// One step from absolute encoder counts (wrap-around handled). The first call only
    /// sets the reference. Returns the elementary advances of the wheels in metres.
    pub fn update_ticks(&mut self, ticks: Wheels<i32>) -> Wheels<f64> {
        self.update_ticks_checked(ticks, f64::INFINITY)
            .unwrap_or_default()
    }

    /// [`update_ticks`](Self::update_ticks), refusing an advance of more than
    /// `max_advance` (m) on either wheel: such an increment is not integrated, the counts
    /// only become the new reference ([`EncoderJump`]).
    pub fn update_ticks_checked(
        &mut self,
        ticks: Wheels<i32>,
        max_advance: f64,
    ) -> Result<Wheels<f64>, EncoderJump> {
        let (dl, dr) = match self.last_ticks {
            None => (0, 0),
            Some((l, r)) => (ticks.left.wrapping_sub(l), ticks.right.wrapping_sub(r)),
        };
        self.last_ticks = Some((ticks.left, ticks.right));
        let advances = Wheels {
            right: f64::from(dr) * self.metres_per_tick,
            left: f64::from(dl) * self.metres_per_tick,
        };
        if advances.right.abs() > max_advance || advances.left.abs() > max_advance {
            return Err(EncoderJump);
        }
        self.step(advances.left, advances.right);
        Ok(advances)
    }

    /// One step from the elementary advances of the left and right wheels (m).
    pub fn step(&mut self, d_left: f64, d_right: f64) {
        self.pose = step(self.pose, d_left, d_right, self.half_track);
    }
}

/// Equations (4)-(7): the next pose from the elementary advances (m) and L (m).
pub fn step(pose: Pose2, d_left: f64, d_right: f64, half_track: f64) -> Pose2 {
    let d_theta = (d_right - d_left) / (2.0 * half_track); // (4)
    let d_d = (d_right + d_left) / 2.0; // (5)
    let theta = pose.theta + d_theta; // (6)
    Pose2 {
        x: pose.x + d_d * theta.cos(), // (7)
        y: pose.y + d_d * theta.sin(),
        theta: wrap_angle(theta),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::KnowledgeBase;
    use std::f64::consts::PI;

    fn odo() -> (Odometry, BaseGeometry) {
        let g = KnowledgeBase::embedded().base;
        (Odometry::new(&g, Pose2::default()), g)
    }

    fn ticks_for(g: &BaseGeometry, metres: f64) -> i32 {
        (metres / g.metres_per_tick()).round() as i32
    }

    #[test]
    fn straight_line_from_ticks() {
        let (mut o, g) = odo();
        o.update_ticks(Wheels {
            left: 1000,
            right: -5000,
        });
        let n = ticks_for(&g, 0.01);
        let (mut l, mut r) = (1000i32, -5000i32);
        for _ in 0..100 {
            l += n;
            r += n;
            o.update_ticks(Wheels { left: l, right: r });
        }
        let p = o.pose();
        let expect = 100.0 * f64::from(n) * g.metres_per_tick();
        assert!(
            (p.x - expect).abs() < 1e-12 && p.y.abs() < 1e-12 && p.theta.abs() < 1e-12,
            "{p:?}"
        );
    }

    #[test]
    fn rotation_in_place_from_ticks() {
        let (mut o, g) = odo();
        o.update_ticks(Wheels::default());
        // Each step: right wheel forward, left backward by the same count.
        let n = 50;
        let steps = 200;
        for k in 1..=steps {
            o.update_ticks(Wheels {
                left: -n * k,
                right: n * k,
            });
        }
        let p = o.pose();
        let d = f64::from(n) * g.metres_per_tick();
        let expect = wrap_angle(f64::from(steps) * (2.0 * d) / (2.0 * g.half_track));
        assert!(p.x.abs() < 1e-12 && p.y.abs() < 1e-12, "{p:?}");
        assert!(
            (p.theta - expect).abs() < 1e-12,
            "{} vs {}",
            p.theta,
            expect
        );
    }

    #[test]
    fn arc_matches_hand_computed_sequence() {
        // Hand-made sequence: constant advances, equations applied by hand at every step.
        let l = 0.27;
        let (dl, dr) = (0.004, 0.006);
        let mut p = Pose2::default();
        let (mut x, mut y, mut th) = (0.0f64, 0.0f64, 0.0f64);
        for _ in 0..500 {
            p = step(p, dl, dr, l);
            th += (dr - dl) / (2.0 * l);
            x += (dr + dl) / 2.0 * th.cos();
            y += (dr + dl) / 2.0 * th.sin();
        }
        assert!(
            (p.x - x).abs() < 1e-9 && (p.y - y).abs() < 1e-9,
            "{p:?} vs {x} {y}"
        );
        assert!((p.theta - wrap_angle(th)).abs() < 1e-9);
        // The arc's radius: R = L (dr + dl) / (dr - dl); the pose stays near that circle.
        let r = l * (dr + dl) / (dr - dl);
        let dist_from_centre = (p.x.powi(2) + (p.y - r).powi(2)).sqrt();
        assert!(
            (dist_from_centre - r).abs() < 0.01,
            "{dist_from_centre} vs {r}"
        );
    }

    #[test]
    fn paper_equation_3_sign() {
        // With eq. (3) as printed, ΔD_L = (R+L)φ, ΔD_R = (R−L)φ, eq. (4) gives Δθ = −φ.
        let (r, l, phi) = (2.0, 0.27, 0.01);
        let p = step(Pose2::default(), (r + l) * phi, (r - l) * phi, l);
        assert!((p.theta + phi).abs() < 1e-15);
    }

    #[test]
    fn encoder_wraparound() {
        let (mut o, _) = odo();
        o.update_ticks(Wheels {
            left: i32::MAX - 5,
            right: i32::MAX - 5,
        });
        let d = o.update_ticks(Wheels {
            left: i32::MIN + 4,
            right: i32::MIN + 4,
        });
        assert!(d.left > 0.0 && (d.left - d.right).abs() < 1e-15);
    }

    #[test]
    fn a_jump_is_not_integrated_and_becomes_the_reference() {
        let (mut o, g) = odo();
        o.update_ticks(Wheels::default());
        let big = ticks_for(&g, 1.0);
        assert_eq!(
            o.update_ticks_checked(
                Wheels {
                    left: big,
                    right: 0
                },
                0.5
            ),
            Err(EncoderJump)
        );
        assert_eq!(o.pose(), Pose2::default(), "nothing integrated");
        let d = o
            .update_ticks_checked(
                Wheels {
                    left: big + 10,
                    right: 10,
                },
                0.5,
            )
            .expect("a small step from the new reference");
        assert!((d.left - d.right).abs() < 1e-12 && d.left > 0.0);
    }

    #[test]
    fn wrap() {
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(0.5) - 0.5).abs() < 1e-15);
    }
}
