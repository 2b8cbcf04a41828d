//! The base's sensor and outline models, shared by OLMRA (its obstacle avoidance and
//! safety filter) and PLMRA (its occupancy grid and base placement) (paper §6.1, "Reading
//! US Sensors" and "Reading LMS Sensor"): the sonar belt assembled from its six CAN frames,
//! the laser scan, both turned into obstacle points in R_B with the sensor poses of the
//! knowledge base, the outline distance, and the proximity rule of the safety filter.
//!
//! - Sonar: a range at the belt's maximum (no echo, within [`NO_ECHO_MARGIN`]) gives no
//!   point; a shorter one gives one point on the sensor's axis at the measured range (a
//!   range below the minimum is taken as the minimum: an object too close to measure).
//!   While the laser is fresh, the sonars of the front sector leave their echoes to it
//!   (see [`sonar_points`]).
//! - Laser: every beam in `[range_min, range_max)` gives a point. The points of the newest
//!   scan are kept in R_A (with the odometry pose at receipt) and brought back into R_B with
//!   the current pose at each cycle, so they stay where the obstacles are while the base
//!   moves between scans. A scan older than [`LASER_STALE_PERIODS`] laser periods is
//!   dropped ([`status::LASER_STALE`](crate::frames::status::LASER_STALE)).
//! - Proximity: an obstacle counts when it lies in the direction of motion of the point of
//!   the outline nearest to it, within ±60° ([`DIRECTION_COS`]), or inside the outline. An
//!   obstacle the outline only grazes (beside the base while it drives on with a slight
//!   turn, as the navigation passes a narrow gap) does not count; one ahead of the moving
//!   edge or of a turning corner does. Within `proximity_slow` of the outline both v and ω
//!   are scaled down (the curvature is kept), linearly to zero at `proximity_stop`; within
//!   `proximity_stop` the base stops.

use crate::config::{BaseGeometry, LaserConfig, SafetyLimits, SonarConfig};
use crate::frames::{LASER_MAX_BEAMS, SONAR_COUNT};
use crate::odometry::{Pose2, wrap_angle};
use heapless::Vec as FixedVec;

/// A laser scan is stale after this many laser periods without a newer one.
pub const LASER_STALE_PERIODS: f64 = 3.0;

/// Cosine of the half-angle of the cone around the outline point's velocity in which an
/// obstacle counts as "in the direction of motion" (60°).
pub const DIRECTION_COS: f64 = 0.5;

/// A sonar range within this distance of the belt's maximum reads as "no echo" (m).
pub const NO_ECHO_MARGIN: f64 = 1e-3;

/// Obstacle points a set holds at most: enough for a full laser scan and the sonar belt.
pub const OBSTACLE_CAPACITY: usize = 1024;

/// A fixed-capacity set of obstacle points in the base frame R_B (x forward, y left, m).
#[derive(Debug, Clone, Default)]
pub struct ObstacleSet {
    points: FixedVec<[f32; 2], OBSTACLE_CAPACITY>,
    dropped: u32,
}

impl ObstacleSet {
    /// An empty set.
    pub const fn new() -> Self {
        Self {
            points: FixedVec::new(),
            dropped: 0,
        }
    }

    /// Removes every point and zeroes the dropped count.
    pub fn clear(&mut self) {
        self.points.clear();
        self.dropped = 0;
    }

    /// Adds a point (m, in R_B). A point that is not finite, or that finds the set full, is
    /// dropped and counted; returns whether it was kept.
    pub fn push(&mut self, x: f64, y: f64) -> bool {
        if !(x.is_finite() && y.is_finite()) || self.points.push([x as f32, y as f32]).is_err() {
            self.dropped = self.dropped.saturating_add(1);
            return false;
        }
        true
    }

    /// Number of points held.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the set holds no point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Points dropped since the last [`clear`](Self::clear) (set full or not finite).
    pub fn dropped(&self) -> u32 {
        self.dropped
    }

    /// The points, `[x, y]` in R_B (m).
    pub fn points(&self) -> &[[f32; 2]] {
        &self.points
    }

    /// Re-expresses the points, taken in R_B at pose `from`, in R_B at pose `to` (both in
    /// R_A, from odometry): a scan slower than the cycle stays valid between scans.
    pub fn carry(&mut self, from: Pose2, to: Pose2) {
        let d = wrap_angle(from.theta - to.theta);
        let (c, s) = (d.cos(), d.sin());
        let (ct, st) = (to.theta.cos(), to.theta.sin());
        let (dx, dy) = (from.x - to.x, from.y - to.y);
        let (ox, oy) = (ct * dx + st * dy, -st * dx + ct * dy);
        for p in self.points.iter_mut() {
            let (x, y) = (f64::from(p[0]), f64::from(p[1]));
            *p = [(ox + c * x - s * y) as f32, (oy + s * x + c * y) as f32];
        }
    }

    /// Distance from the rectangular outline of the base to the nearest point (m); 0 when
    /// a point is inside the outline, +∞ when the set is empty.
    pub fn nearest_to_outline(&self, geometry: &BaseGeometry) -> f64 {
        self.points
            .iter()
            .map(|p| outline_distance(geometry, f64::from(p[0]), f64::from(p[1])))
            .fold(f64::INFINITY, f64::min)
    }
}

/// Distance from the outline rectangle of `geometry` (in R_B) to the point (x, y); 0 inside.
pub fn outline_distance(geometry: &BaseGeometry, x: f64, y: f64) -> f64 {
    let dx = (-geometry.outline_rear - x)
        .max(x - geometry.outline_front)
        .max(0.0);
    let dy = (y.abs() - geometry.outline_half_width).max(0.0);
    dx.hypot(dy)
}

/// The sonar belt as it arrives from CAN, block by block.
#[derive(Debug, Clone)]
pub struct SonarBelt {
    ranges: [f32; SONAR_COUNT],
    received: u8,
    complete: bool,
}

impl SonarBelt {
    /// A belt with every sensor at `range_max` (no echo) and no block received.
    pub fn new(range_max: f64) -> Self {
        Self {
            ranges: [range_max as f32; SONAR_COUNT],
            received: 0,
            complete: false,
        }
    }

    /// Stores block `block` (sensors 4·block .. 4·block+4). Returns true when this block
    /// completes a belt (all six blocks received since the last complete one). Non-finite
    /// or negative ranges are stored as 0 (an object too close to measure).
    pub fn block(&mut self, block: u8, ranges: &[f64; 4]) -> bool {
        let b = usize::from(block);
        if b * 4 + 4 > SONAR_COUNT {
            return false;
        }
        for (j, r) in ranges.iter().enumerate() {
            self.ranges[b * 4 + j] = if r.is_finite() && *r >= 0.0 {
                *r as f32
            } else {
                0.0
            };
        }
        self.received |= 1 << b;
        if self.received == 0x3F {
            self.received = 0;
            self.complete = true;
            true
        } else {
            false
        }
    }

    /// The newest range of each sensor (m).
    pub fn ranges(&self) -> &[f32; SONAR_COUNT] {
        &self.ranges
    }

    /// True once a complete belt has been received.
    pub fn has_complete(&self) -> bool {
        self.complete
    }
}

/// Sonar sensors whose axis is within this angle of the base's heading look where the
/// front laser looks; while the laser is fresh their echoes are left to it.
pub const SONAR_FRONT_SECTOR: f64 = std::f64::consts::FRAC_PI_4;

/// Adds the sonar obstacle points (R_B) of `ranges` to `out`: one point per echo, on the
/// sensor's axis at the measured range.
///
/// A sonar only tells that something lies somewhere in its cone at that range. Points
/// spread over the whole cone at the nearest range invent obstacles: in a 2.4 m corridor
/// the oblique sensors' cone edges put points up to 25 cm inside the walls and close the
/// gaps the navigation needs. The axis point errs less (8 cm for a sensor 30° off the wall
/// normal) and the obstacle memory of the navigation fills in. Where the laser sees (the
/// front sector) and its scan is fresh, its exact points are used instead.
pub fn sonar_points(
    cfg: &SonarConfig,
    ranges: &[f32; SONAR_COUNT],
    laser_fresh: bool,
    out: &mut ObstacleSet,
) {
    for (s, &r) in cfg.sensors.iter().zip(ranges) {
        let r = f64::from(r);
        if r >= cfg.range_max - NO_ECHO_MARGIN || !r.is_finite() {
            continue;
        }
        if laser_fresh && wrap_angle(s.heading).abs() <= SONAR_FRONT_SECTOR {
            continue;
        }
        let r = r.max(cfg.range_min);
        out.push(s.x + r * s.heading.cos(), s.y + r * s.heading.sin());
    }
}

/// The points of the newest laser scan, kept in R_A.
#[derive(Debug, Clone)]
pub struct LaserMemory {
    points: heapless::Vec<[f64; 2], LASER_MAX_BEAMS>,
    received_ns: Option<u64>,
    stale_ns: u64,
}

impl LaserMemory {
    /// An empty memory for the laser of the knowledge base.
    pub fn new(cfg: &LaserConfig) -> Self {
        let stale_ns = (LASER_STALE_PERIODS / cfg.rate_hz * 1e9).round() as u64;
        Self {
            points: heapless::Vec::new(),
            received_ns: None,
            stale_ns,
        }
    }

    /// Replaces the points with those of `scan`, taken at `pose`, received at `now_ns`.
    /// A scan whose geometry is not finite is ignored (returns false).
    pub fn update(
        &mut self,
        cfg: &LaserConfig,
        scan: &crate::frames::LaserScan,
        pose: Pose2,
        now_ns: u64,
    ) -> bool {
        let (a0, da) = (f64::from(scan.angle_min), f64::from(scan.angle_increment));
        let r_max = f64::from(scan.range_max).min(cfg.range_max);
        let r_min = f64::from(scan.range_min).max(cfg.range_min);
        if !(a0.is_finite() && da.is_finite() && r_max.is_finite() && r_min.is_finite()) {
            return false;
        }
        self.points.clear();
        let (c, s) = (pose.theta.cos(), pose.theta.sin());
        let n = (scan.count as usize).min(LASER_MAX_BEAMS);
        for (i, &r) in scan.ranges[..n].iter().enumerate() {
            let r = f64::from(r);
            if !(r.is_finite() && r >= r_min && r < r_max) {
                continue;
            }
            let a = cfg.pose.heading + a0 + i as f64 * da;
            let (bx, by) = (cfg.pose.x + r * a.cos(), cfg.pose.y + r * a.sin());
            let _ = self
                .points
                .push([pose.x + c * bx - s * by, pose.y + s * bx + c * by]);
        }
        self.received_ns = Some(now_ns);
        true
    }

    /// True when no scan was received within the stale time before `now_ns`.
    pub fn stale(&self, now_ns: u64) -> bool {
        self.received_ns
            .is_none_or(|t| now_ns.saturating_sub(t) > self.stale_ns)
    }

    /// Adds the points (brought into R_B with the current `pose`) to `out`, unless stale.
    pub fn points_into(&self, pose: Pose2, now_ns: u64, out: &mut ObstacleSet) {
        if self.stale(now_ns) {
            return;
        }
        let (c, s) = (pose.theta.cos(), pose.theta.sin());
        for p in &self.points {
            let (dx, dy) = (p[0] - pose.x, p[1] - pose.y);
            out.push(c * dx + s * dy, -s * dx + c * dy);
        }
    }

    /// Points of the newest scan.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when the newest scan gave no point (or none came).
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// The proximity rule's verdict for one requested body velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Proximity {
    /// Factor (0..=1) to apply to v and ω.
    pub scale: f64,
    /// Distance from the outline to the nearest obstacle in the direction of motion (m);
    /// +∞ when none.
    pub distance: f64,
    /// True when that obstacle is within `proximity_stop` (the base must stop).
    pub stop: bool,
}

/// The proximity rule for the body velocity (v, ω) among `obstacles` (R_B).
pub fn proximity(
    geometry: &BaseGeometry,
    safety: &SafetyLimits,
    obstacles: &ObstacleSet,
    v: f64,
    omega: f64,
) -> Proximity {
    let mut distance = f64::INFINITY;
    if v != 0.0 || omega != 0.0 {
        let reach = safety.proximity_slow.max(safety.proximity_stop);
        for p in obstacles.points() {
            let (x, y) = (f64::from(p[0]), f64::from(p[1]));
            let cx = x.clamp(-geometry.outline_rear, geometry.outline_front);
            let cy = y.clamp(-geometry.outline_half_width, geometry.outline_half_width);
            let (ex, ey) = (x - cx, y - cy);
            let d = ex.hypot(ey);
            if d > reach || d >= distance {
                continue;
            }
            // Velocity of the outline point nearest to the obstacle.
            let (vx, vy) = (v - omega * cy, omega * cx);
            let approach = ex * vx + ey * vy;
            if d == 0.0 || approach >= DIRECTION_COS * d * vx.hypot(vy) {
                distance = d;
            }
        }
    }
    let (stop_d, slow_d) = (safety.proximity_stop, safety.proximity_slow);
    let stop = distance <= stop_d;
    let scale = if stop {
        0.0
    } else if distance >= slow_d || slow_d <= stop_d {
        1.0
    } else {
        (distance - stop_d) / (slow_d - stop_d)
    };
    Proximity {
        scale,
        distance,
        stop,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::KnowledgeBase;
    use crate::frames::LaserScan;

    #[test]
    fn belt_completes_after_six_blocks() {
        let kb = KnowledgeBase::embedded();
        let mut belt = SonarBelt::new(kb.sonar.range_max);
        for b in 0..5 {
            assert!(!belt.block(b, &[1.0, 2.0, 3.0, f64::NAN]));
        }
        assert!(!belt.block(7, &[1.0; 4]), "no such block");
        assert!(belt.block(5, &[3.0; 4]));
        assert_eq!(belt.ranges()[3], 0.0);
        assert!(!belt.block(0, &[3.0; 4]), "a new belt starts");
    }

    #[test]
    fn sonar_echo_gives_one_axis_point_and_the_front_is_left_to_a_fresh_laser() {
        let kb = KnowledgeBase::embedded();
        let mut ranges = [kb.sonar.range_max as f32; SONAR_COUNT];
        ranges[2] = 1.0; // front, heading 0, at x = 0.7
        ranges[8] = 0.5; // left side, heading 90°, at (0.24, 0.34)
        let mut set = ObstacleSet::new();
        sonar_points(&kb.sonar, &ranges, false, &mut set);
        assert_eq!(set.len(), 2);
        let p = set.points()[0];
        assert!((f64::from(p[0]) - 1.7).abs() < 1e-6 && (f64::from(p[1]) + 0.06).abs() < 1e-6);
        let p = set.points()[1];
        assert!((f64::from(p[0]) - 0.24).abs() < 1e-6 && (f64::from(p[1]) - 0.84).abs() < 1e-6);
        set.clear();
        sonar_points(&kb.sonar, &ranges, true, &mut set);
        assert_eq!(set.len(), 1, "the front echo is the laser's");
        set.clear();
        sonar_points(
            &kb.sonar,
            &[kb.sonar.range_max as f32; SONAR_COUNT],
            false,
            &mut set,
        );
        assert!(set.is_empty(), "no echo, no point");
    }

    #[test]
    fn laser_points_follow_the_base() {
        let kb = KnowledgeBase::embedded();
        let mut mem = LaserMemory::new(&kb.laser);
        let mut scan = LaserScan {
            count: 3,
            angle_min: -0.1,
            angle_increment: 0.1,
            range_min: 0.05,
            range_max: 8.0,
            ..LaserScan::default()
        };
        scan.ranges[..3].copy_from_slice(&[8.0, 2.0, f32::NAN]);
        assert!(mem.update(&kb.laser, &scan, Pose2::default(), 0));
        assert_eq!(mem.len(), 1);
        let mut set = ObstacleSet::new();
        mem.points_into(
            Pose2 {
                x: 1.0,
                y: 0.0,
                theta: 0.0,
            },
            1,
            &mut set,
        );
        let p = set.points()[0];
        assert!((f64::from(p[0]) - (0.65 + 2.0 - 1.0)).abs() < 1e-5, "{p:?}");
        let mut set = ObstacleSet::new();
        mem.points_into(Pose2::default(), 1_000_000_000, &mut set);
        assert!(set.is_empty() && mem.stale(1_000_000_000));
    }

    #[test]
    fn proximity_looks_in_the_direction_of_motion() {
        let kb = KnowledgeBase::embedded();
        let (g, s) = (&kb.base, &kb.safety);
        let mut set = ObstacleSet::new();
        set.push(g.outline_front + 0.3, 0.0); // ahead, between stop and slow
        let fwd = proximity(g, s, &set, 0.3, 0.0);
        assert!(fwd.scale > 0.0 && fwd.scale < 1.0 && !fwd.stop, "{fwd:?}");
        let back = proximity(g, s, &set, -0.3, 0.0);
        assert_eq!(back.scale, 1.0, "moving away");
        set.push(g.outline_front + 0.05, 0.0);
        assert!(proximity(g, s, &set, 0.3, 0.0).stop);
        assert!(!proximity(g, s, &set, 0.0, 0.0).stop, "not moving");
        // Turning in place: the front-left corner moves to +y, the front-right to −y.
        let mut side = ObstacleSet::new();
        side.push(g.outline_front - 0.01, g.outline_half_width + 0.05);
        assert!(
            proximity(g, s, &side, 0.0, 0.5).stop,
            "ccw turn sweeps the front-left corner into it"
        );
        assert!(!proximity(g, s, &side, 0.0, -0.5).stop);
        // Driving on past it with a slight turn towards it: grazing, not in the way.
        let mut beside = ObstacleSet::new();
        beside.push(0.2, g.outline_half_width + 0.08);
        assert_eq!(proximity(g, s, &beside, 0.3, 0.1).scale, 1.0);
    }
}
