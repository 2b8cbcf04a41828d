//! The range sensors: the 24-sensor sonar belt and the front laser, ray-cast against the
//! world's obstacles from their poses in R_B.
//!
//! A sonar reads the nearest hit of a few rays spread across its cone, clamped to
//! [range_min, range_max]; no echo reads range_max. A laser beam reads its own ray, also
//! clamped; no hit reads range_max. Both add a small seeded Gaussian noise to real echoes.

use crate::geometry::{Obb, cast};
use crate::rng::Rng;
use rt_core::config::{LaserConfig, SensorPose, SonarConfig};
use rt_core::frames::{LASER_MAX_BEAMS, LaserScan, SONAR_COUNT};
use rt_core::odometry::Pose2;

/// World origin and heading of a sensor mounted at `s` on a base at `pose`.
fn place(pose: Pose2, s: &SensorPose) -> ([f64; 2], f64) {
    let (sn, cs) = pose.theta.sin_cos();
    let origin = [pose.x + s.x * cs - s.y * sn, pose.y + s.x * sn + s.y * cs];
    (origin, pose.theta + s.heading)
}

/// The sonar belt.
#[derive(Debug, Clone)]
pub struct SonarBelt {
    config: SonarConfig,
    rays: usize,
    noise_std: f64,
    rng: Rng,
}

impl SonarBelt {
    /// A belt of `config`'s sensors, `rays` rays per cone (≥ 1), noise `noise_std` (m).
    pub fn new(config: &SonarConfig, rays: usize, noise_std: f64, rng: Rng) -> Self {
        Self {
            config: config.clone(),
            rays: rays.max(1),
            noise_std,
            rng,
        }
    }

    /// Range of one sensor without noise (m).
    pub fn ideal(&self, pose: Pose2, sensor: usize, obstacles: &[Obb]) -> f64 {
        let c = &self.config;
        let (origin, heading) = place(pose, &c.sensors[sensor]);
        let mut best: Option<f64> = None;
        for k in 0..self.rays {
            let a = if self.rays == 1 {
                heading
            } else {
                heading - c.cone / 2.0 + c.cone * k as f64 / (self.rays - 1) as f64
            };
            let (s, co) = a.sin_cos();
            if let Some(t) = cast(obstacles, origin, [co, s], c.range_max)
                && best.is_none_or(|b| t < b)
            {
                best = Some(t);
            }
        }
        best.map_or(c.range_max, |t| t.clamp(c.range_min, c.range_max))
    }

    /// One sweep of the 24 sensors, with noise (m).
    pub fn sweep(&mut self, pose: Pose2, obstacles: &[Obb]) -> [f64; SONAR_COUNT] {
        let mut out = [0.0; SONAR_COUNT];
        let (lo, hi) = (self.config.range_min, self.config.range_max);
        for (k, r) in out.iter_mut().enumerate() {
            let ideal = self.ideal(pose, k, obstacles);
            *r = if ideal < hi {
                (ideal + self.rng.normal(self.noise_std)).clamp(lo, hi)
            } else {
                ideal
            };
        }
        out
    }
}

/// The front laser.
#[derive(Debug, Clone)]
pub struct Laser {
    config: LaserConfig,
    noise_std: f64,
    rng: Rng,
}

impl Laser {
    /// A laser of `config` with range noise `noise_std` (m).
    pub fn new(config: &LaserConfig, noise_std: f64, rng: Rng) -> Self {
        Self {
            config: config.clone(),
            noise_std,
            rng,
        }
    }

    /// Angle of the first beam in the laser frame, and the angle between beams (rad).
    pub fn angles(&self) -> (f64, f64) {
        let c = &self.config;
        let n = c.beams.clamp(2, LASER_MAX_BEAMS);
        (-c.fov / 2.0, c.fov / (n - 1) as f64)
    }

    /// A scan without its header: fills angles, limits, count and ranges of `scan`.
    pub fn scan_into(&mut self, pose: Pose2, obstacles: &[Obb], scan: &mut LaserScan) {
        let c = &self.config;
        let n = c.beams.clamp(2, LASER_MAX_BEAMS);
        let (a0, da) = self.angles();
        let (origin, heading) = place(pose, &c.pose);
        scan.angle_min = a0 as f32;
        scan.angle_increment = da as f32;
        scan.range_min = c.range_min as f32;
        scan.range_max = c.range_max as f32;
        scan.count = n as u32;
        for k in 0..n {
            let (s, co) = (heading + a0 + da * k as f64).sin_cos();
            let r = match cast(obstacles, origin, [co, s], c.range_max) {
                Some(t) => (t + self.rng.normal(self.noise_std)).clamp(c.range_min, c.range_max),
                None => c.range_max,
            };
            scan.ranges[k] = r as f32;
        }
        scan.ranges[n..].fill(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rt_core::config::KnowledgeBase;

    fn wall_ahead(x: f64) -> Vec<Obb> {
        // A wall whose near face is at `x`, across the whole view.
        vec![Obb::wall([x + 0.05, -20.0], [x + 0.05, 20.0], 0.1)]
    }

    #[test]
    fn sonar_reads_a_wall_ahead() {
        let kb = KnowledgeBase::embedded();
        let belt = SonarBelt::new(&kb.sonar, 5, 0.0, Rng::stream(0, 0));
        let obs = wall_ahead(2.0);
        // Sensors 2 and 3 look straight ahead from x = 0.70 m.
        for k in [2, 3] {
            let r = belt.ideal(Pose2::default(), k, &obs);
            assert!((r - (2.0 - 0.70)).abs() < 1e-9, "sensor {k}: {r}");
        }
        // Sensor 1 is turned by −10°; its nearest ray is 2.5° off its axis.
        let s = kb.sonar.sensors[1];
        let expect = (2.0 - s.x) / (s.heading.abs() - kb.sonar.cone / 2.0).cos();
        assert!((belt.ideal(Pose2::default(), 1, &obs) - expect).abs() < 1e-9);
        // Rear sensors see nothing: max range.
        assert_eq!(belt.ideal(Pose2::default(), 14, &obs), kb.sonar.range_max);
        // Too close: clamped to the minimum.
        assert_eq!(
            belt.ideal(Pose2::default(), 2, &wall_ahead(0.72)),
            kb.sonar.range_min
        );
    }

    #[test]
    fn laser_reads_a_wall_ahead() {
        let kb = KnowledgeBase::embedded();
        let mut laser = Laser::new(&kb.laser, 0.0, Rng::stream(0, 0));
        let mut scan = LaserScan::default();
        laser.scan_into(Pose2::default(), &wall_ahead(2.0), &mut scan);
        assert_eq!(scan.count, 181);
        let mid = scan.ranges[90];
        assert!((f64::from(mid) - (2.0 - 0.65)).abs() < 1e-6, "{mid}");
        // The beam at +45° reads 1.35 / cos 45°.
        let b45 = f64::from(scan.ranges[135]);
        assert!((b45 - 1.35 * 2f64.sqrt()).abs() < 1e-5, "{b45}");
        // The ±90° beams run parallel to the wall: nothing.
        assert_eq!(scan.ranges[0], kb.laser.range_max as f32);
        assert_eq!(scan.ranges[180], kb.laser.range_max as f32);
        // Turned by 90°, the robot sees the wall on its right side at −90°.
        let p = Pose2 {
            x: 0.0,
            y: 0.0,
            theta: std::f64::consts::FRAC_PI_2,
        };
        laser.scan_into(p, &wall_ahead(2.0), &mut scan);
        assert!(
            (f64::from(scan.ranges[0]) - 2.0).abs() < 1e-5,
            "{}",
            scan.ranges[0]
        );
    }
}
