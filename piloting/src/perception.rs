//! PLMRA's Sensors Processing (paper §6.3): the sonar belt and the odometry pose that
//! OLMRA publishes, and the laser scan (published by the laser's driver on `base/laser`:
//! the sim plant in simulation; OLMRA and PLMRA both subscribe to it), turned into the
//! obstacle points OLMRA sees (R_B and R_A) and a local occupancy grid in the absolute
//! frame R_A, looked up in R_A or in R_B.
//!
//! - Obstacle points: [`Perception::points_base`] applies OLMRA's rules, the same code
//!   from `rt_core::sensing` ([`sonar_points`], [`LaserMemory`]): one point per sonar echo on the sensor's axis
//!   (the front sector left to a fresh laser), every laser beam in range, the newest scan
//!   carried with the odometry pose and dropped when stale. The sonar points are taken at
//!   the pose of their ring and carried to the pose asked for.
//! - Occupancy grid ([`OccupancyGrid`]): [`OCCUPANCY_CELLS`]² cells of [`OCCUPANCY_CELL`]
//!   in R_A, scrolled to keep the base within [`OCCUPANCY_SCROLL`] of its centre. A laser
//!   beam marks its end cell occupied and the cells it crossed free (ray casting, stopped
//!   one cell short of the hit); a beam with no hit frees its whole length. A sonar echo
//!   marks the cell of its axis point occupied and frees the axis up to
//!   [`SONAR_FREE_MARGIN`] short of it (its cone held nothing nearer); a sonar without echo
//!   frees nothing (it may be a specular miss). A cell holds a saturating count: a hit adds
//!   [`HIT`], a crossing beam subtracts [`MISS`], within ±[`COUNT_MAX`]. One reading
//!   decides an unknown cell; a settled cell needs several contrary readings to change.

use rt_core::config::{BaseGeometry, KnowledgeBase, LaserConfig, SonarConfig};
use rt_core::frames::{LaserScan, SONAR_COUNT, SonarRing};
use rt_core::geometry::Obb;
use rt_core::odometry::Pose2;
use rt_core::sensing::{LaserMemory, NO_ECHO_MARGIN, ObstacleSet, outline_distance, sonar_points};

/// Cells along each side of the occupancy grid (10 m at [`OCCUPANCY_CELL`]).
pub const OCCUPANCY_CELLS: usize = 200;

/// Side of an occupancy cell (m).
pub const OCCUPANCY_CELL: f64 = 0.05;

/// The grid scrolls when the base is farther than this from its centre along x or y (m).
pub const OCCUPANCY_SCROLL: f64 = 1.0;

/// Count added to a cell by a hit (laser beam end or sonar echo).
pub const HIT: i8 = 3;

/// Count taken from a cell by a beam crossing it.
pub const MISS: i8 = 1;

/// Bound of a cell's count (±).
pub const COUNT_MAX: i8 = 8;

/// A cell at or above this count is occupied.
pub const OCCUPIED_AT: i8 = 2;

/// A cell at or below this count is free.
pub const FREE_AT: i8 = -1;

/// A sonar echo frees its axis up to this distance short of the echo (m).
pub const SONAR_FREE_MARGIN: f64 = 0.10;

/// A cast ray visits at most this many cells (a bound for rays given from outside).
const RAY_MAX_CELLS: usize = 4 * OCCUPANCY_CELLS;

/// What the grid knows about a cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cell {
    /// Never observed, or contradictory readings (and every cell outside the grid).
    Unknown,
    /// Seen free by the sensors.
    Free,
    /// Seen occupied by the sensors.
    Occupied,
}

/// A point of R_B at `pose` expressed in R_A.
fn to_absolute(pose: Pose2, x: f64, y: f64) -> (f64, f64) {
    let (s, c) = pose.theta.sin_cos();
    (pose.x + c * x - s * y, pose.y + s * x + c * y)
}

/// A point of R_A expressed in R_B at `pose`.
fn to_base(pose: Pose2, x: f64, y: f64) -> (f64, f64) {
    let (s, c) = pose.theta.sin_cos();
    let (dx, dy) = (x - pose.x, y - pose.y);
    (c * dx + s * dy, -s * dx + c * dy)
}

/// Index of the cell holding coordinate `v` (m), on the grid of R_A anchored at 0.
fn cell_index(v: f64) -> i64 {
    (v / OCCUPANCY_CELL).floor() as i64
}

/// Centre coordinate (m) of cell index `i`.
fn cell_centre(i: i64) -> f64 {
    (i as f64 + 0.5) * OCCUPANCY_CELL
}

/// Step, t per cell and t of the first boundary of one axis of a ray (Amanatides-Woo).
fn axis_step(p: f64, d: f64, i: i64) -> (i64, f64, f64) {
    if d > 0.0 {
        (
            1,
            OCCUPANCY_CELL / d,
            (cell_centre(i) + 0.5 * OCCUPANCY_CELL - p) / d,
        )
    } else if d < 0.0 {
        (
            -1,
            -OCCUPANCY_CELL / d,
            (cell_centre(i) - 0.5 * OCCUPANCY_CELL - p) / d,
        )
    } else {
        (0, f64::INFINITY, f64::INFINITY)
    }
}

/// A local occupancy grid in R_A that scrolls with the base (see the [module doc](self)).
///
/// Cells are stored on a torus: cell (i, j) of R_A lives at (i mod N, j mod N), so a
/// scroll only clears the rows and columns that enter the window.
#[derive(Debug, Clone)]
pub struct OccupancyGrid {
    counts: Box<[i8]>,
    /// Index (R_A) of the cell at the lower-left corner of the window.
    origin: (i64, i64),
}

impl OccupancyGrid {
    /// An empty grid (every cell unknown) centred on (x, y) in R_A; allocates its cells.
    pub fn new(x: f64, y: f64) -> Self {
        let mut grid = Self {
            counts: vec![0; OCCUPANCY_CELLS * OCCUPANCY_CELLS].into_boxed_slice(),
            origin: (0, 0),
        };
        grid.origin = Self::origin_for(x, y);
        grid
    }

    /// Window origin that puts (x, y) in the centre cell.
    fn origin_for(x: f64, y: f64) -> (i64, i64) {
        let half = (OCCUPANCY_CELLS / 2) as i64;
        let (x, y) = if x.is_finite() && y.is_finite() {
            (x, y)
        } else {
            (0.0, 0.0)
        };
        (cell_index(x) - half, cell_index(y) - half)
    }

    /// Centre of the window in R_A (m).
    pub fn centre(&self) -> (f64, f64) {
        let half = (OCCUPANCY_CELLS / 2) as f64 * OCCUPANCY_CELL;
        (
            self.origin.0 as f64 * OCCUPANCY_CELL + half,
            self.origin.1 as f64 * OCCUPANCY_CELL + half,
        )
    }

    /// Lower-left and upper-right corners of the window in R_A (m).
    pub fn bounds(&self) -> ([f64; 2], [f64; 2]) {
        let side = OCCUPANCY_CELLS as f64 * OCCUPANCY_CELL;
        let lo = [
            self.origin.0 as f64 * OCCUPANCY_CELL,
            self.origin.1 as f64 * OCCUPANCY_CELL,
        ];
        (lo, [lo[0] + side, lo[1] + side])
    }

    /// Forgets every cell (all unknown), keeping the window.
    pub fn clear(&mut self) {
        self.counts.fill(0);
    }

    /// Scrolls the window so that (x, y) is in its centre cell if the point is farther
    /// than [`OCCUPANCY_SCROLL`] from the centre; cells leaving the window are forgotten.
    /// Returns whether it scrolled. A non-finite point is ignored.
    pub fn recentre(&mut self, x: f64, y: f64) -> bool {
        if !(x.is_finite() && y.is_finite()) {
            return false;
        }
        let (cx, cy) = self.centre();
        if (x - cx).abs() <= OCCUPANCY_SCROLL && (y - cy).abs() <= OCCUPANCY_SCROLL {
            return false;
        }
        let (old, new) = (self.origin, Self::origin_for(x, y));
        let n = OCCUPANCY_CELLS as i64;
        if (new.0 - old.0).abs() >= n || (new.1 - old.1).abs() >= n {
            self.clear();
        } else {
            // Columns, then rows, that enter the window reuse the storage of those leaving.
            let entering = |o: i64, m: i64| if m > o { (o + n, m + n) } else { (m, o) };
            let (c0, c1) = entering(old.0, new.0);
            for i in c0..c1 {
                let col = i.rem_euclid(n) as usize;
                for row in 0..OCCUPANCY_CELLS {
                    self.counts[row * OCCUPANCY_CELLS + col] = 0;
                }
            }
            let (r0, r1) = entering(old.1, new.1);
            for j in r0..r1 {
                let row = j.rem_euclid(n) as usize * OCCUPANCY_CELLS;
                self.counts[row..row + OCCUPANCY_CELLS].fill(0);
            }
        }
        self.origin = new;
        true
    }

    /// Storage index of cell (i, j) of R_A, if it is in the window.
    fn index(&self, i: i64, j: i64) -> Option<usize> {
        let n = OCCUPANCY_CELLS as i64;
        let (di, dj) = (i - self.origin.0, j - self.origin.1);
        if (0..n).contains(&di) && (0..n).contains(&dj) {
            Some(j.rem_euclid(n) as usize * OCCUPANCY_CELLS + i.rem_euclid(n) as usize)
        } else {
            None
        }
    }

    /// Adds `delta` to the count of cell (i, j), saturating; cells outside are ignored.
    fn add(&mut self, i: i64, j: i64, delta: i8) {
        if let Some(k) = self.index(i, j) {
            self.counts[k] = self.counts[k]
                .saturating_add(delta)
                .clamp(-COUNT_MAX, COUNT_MAX);
        }
    }

    fn classify(count: i8) -> Cell {
        if count >= OCCUPIED_AT {
            Cell::Occupied
        } else if count <= FREE_AT {
            Cell::Free
        } else {
            Cell::Unknown
        }
    }

    /// The cell holding the point (x, y) of R_A; unknown outside the window.
    pub fn cell_at_absolute(&self, x: f64, y: f64) -> Cell {
        if !(x.is_finite() && y.is_finite()) {
            return Cell::Unknown;
        }
        self.index(cell_index(x), cell_index(y))
            .map_or(Cell::Unknown, |k| Self::classify(self.counts[k]))
    }

    /// The cell holding the point (x_b, y_b) of R_B when the base is at `pose` (R_A).
    pub fn cell_at_base(&self, x_b: f64, y_b: f64, pose: Pose2) -> Cell {
        let (x, y) = to_absolute(pose, x_b, y_b);
        self.cell_at_absolute(x, y)
    }

    /// Sets the cell holding (x, y) of R_A to a settled state (a known map, a test):
    /// occupied or free at ±[`COUNT_MAX`], unknown at 0. Outside the window: ignored.
    pub fn set_cell(&mut self, x: f64, y: f64, cell: Cell) {
        if !(x.is_finite() && y.is_finite()) {
            return;
        }
        if let Some(k) = self.index(cell_index(x), cell_index(y)) {
            self.counts[k] = match cell {
                Cell::Unknown => 0,
                Cell::Free => -COUNT_MAX,
                Cell::Occupied => COUNT_MAX,
            };
        }
    }

    /// One hit at (x, y) of R_A (adds [`HIT`] to its cell).
    pub fn mark_hit(&mut self, x: f64, y: f64) {
        if x.is_finite() && y.is_finite() {
            self.add(cell_index(x), cell_index(y), HIT);
        }
    }

    /// One beam from `from` to `to` (R_A): every cell it crosses, both ends included, loses
    /// [`MISS`]. At most [`OCCUPANCY_CELLS`]·4 cells are visited.
    pub fn mark_free_ray(&mut self, from: [f64; 2], to: [f64; 2]) {
        if !from.iter().chain(&to).all(|v| v.is_finite()) {
            return;
        }
        let (mut i, mut j) = (cell_index(from[0]), cell_index(from[1]));
        let (ei, ej) = (cell_index(to[0]), cell_index(to[1]));
        let (si, ti, mut next_i) = axis_step(from[0], to[0] - from[0], i);
        let (sj, tj, mut next_j) = axis_step(from[1], to[1] - from[1], j);
        let steps = ((ei - i).unsigned_abs() + (ej - j).unsigned_abs()) as usize;
        self.add(i, j, -MISS);
        for _ in 0..steps.min(RAY_MAX_CELLS) {
            if next_i < next_j {
                i += si;
                next_i += ti;
            } else {
                j += sj;
                next_j += tj;
            }
            self.add(i, j, -MISS);
        }
    }

    /// Integrates a laser scan taken with the base at `pose` (R_A): beams in
    /// [range_min, range_max) free the cells up to one cell short of their end and mark
    /// the end occupied, beams at range_max free their whole length (see the
    /// [module doc](self)). A scan whose geometry is not finite is ignored.
    pub fn integrate_scan(&mut self, cfg: &LaserConfig, scan: &LaserScan, pose: Pose2) {
        let (a0, da) = (f64::from(scan.angle_min), f64::from(scan.angle_increment));
        let r_max = f64::from(scan.range_max).min(cfg.range_max);
        let r_min = f64::from(scan.range_min).max(cfg.range_min);
        if !(a0.is_finite() && da.is_finite() && r_max.is_finite() && r_min.is_finite()) {
            return;
        }
        let n = (scan.count as usize).min(scan.ranges.len());
        let origin = to_absolute(pose, cfg.pose.x, cfg.pose.y);
        let beam = |i: usize, r: f64| {
            let a = cfg.pose.heading + a0 + i as f64 * da;
            to_absolute(pose, cfg.pose.x + r * a.cos(), cfg.pose.y + r * a.sin())
        };
        // Free space first, so that no beam of this scan erases another one's hit.
        for (i, &r) in scan.ranges[..n].iter().enumerate() {
            let r = f64::from(r);
            if !(r.is_finite() && r >= r_min) {
                continue;
            }
            let reach = if r < r_max { r - OCCUPANCY_CELL } else { r_max };
            if reach > 0.0 {
                let end = beam(i, reach);
                self.mark_free_ray([origin.0, origin.1], [end.0, end.1]);
            }
        }
        for (i, &r) in scan.ranges[..n].iter().enumerate() {
            let r = f64::from(r);
            if r.is_finite() && r >= r_min && r < r_max {
                let end = beam(i, r);
                self.mark_hit(end.0, end.1);
            }
        }
    }

    /// Integrates a sonar belt read with the base at `pose` (R_A): every echo marks the
    /// cell of its axis point occupied (as [`sonar_points`] places it) and frees the axis
    /// up to [`SONAR_FREE_MARGIN`] short of it.
    pub fn integrate_sonar(&mut self, cfg: &SonarConfig, ranges: &[f32; SONAR_COUNT], pose: Pose2) {
        let mut echoes = ObstacleSet::new();
        sonar_points(cfg, ranges, false, &mut echoes);
        for (s, &r) in cfg.sensors.iter().zip(ranges) {
            let r = f64::from(r);
            // The echo rule of `sonar_points`: no echo at the belt's maximum.
            if !r.is_finite() || r >= cfg.range_max - NO_ECHO_MARGIN {
                continue;
            }
            let free = r.max(cfg.range_min) - SONAR_FREE_MARGIN;
            if free > 0.0 {
                let from = to_absolute(pose, s.x, s.y);
                let (c, sn) = (s.heading.cos(), s.heading.sin());
                let to = to_absolute(pose, s.x + free * c, s.y + free * sn);
                self.mark_free_ray([from.0, from.1], [to.0, to.1]);
            }
        }
        for p in echoes.points() {
            let (x, y) = to_absolute(pose, f64::from(p[0]), f64::from(p[1]));
            self.mark_hit(x, y);
        }
    }

    /// Centres (R_A, m) of the occupied cells of the window.
    pub fn occupied_points(&self) -> impl Iterator<Item = [f64; 2]> + '_ {
        let n = OCCUPANCY_CELLS as i64;
        let (oi, oj) = self.origin;
        (oj..oj + n).flat_map(move |j| {
            (oi..oi + n).filter_map(move |i| {
                let k = j.rem_euclid(n) as usize * OCCUPANCY_CELLS + i.rem_euclid(n) as usize;
                (self.counts[k] >= OCCUPIED_AT).then(|| [cell_centre(i), cell_centre(j)])
            })
        })
    }

    /// Distance (m) from the outline rectangle of the base placed at `pose` (R_A) to the
    /// nearest occupied cell (its centre less half a cell), 0 if one overlaps the outline,
    /// capped at `max`. Unknown cells count as free: the operative navigation avoids what
    /// it sees on the way.
    pub fn footprint_clearance(&self, geometry: &BaseGeometry, pose: Pose2, max: f64) -> f64 {
        self.nearest_occupied(geometry, pose, max, 0.0)
    }

    /// Whether the footprint clearance at `pose` is at least `clearance` (m); stops at the
    /// first cell closer (cheaper than [`Self::footprint_clearance`] for a yes/no).
    pub fn footprint_free(&self, geometry: &BaseGeometry, pose: Pose2, clearance: f64) -> bool {
        self.nearest_occupied(geometry, pose, clearance, clearance) >= clearance
    }

    /// Distance from the outline at `pose` to the nearest occupied cell, capped at `max`;
    /// returns as soon as one closer than `stop_below` is found.
    fn nearest_occupied(
        &self,
        geometry: &BaseGeometry,
        pose: Pose2,
        max: f64,
        stop_below: f64,
    ) -> f64 {
        let max = if max.is_nan() { 0.0 } else { max.max(0.0) };
        if !(pose.x.is_finite() && pose.y.is_finite() && pose.theta.is_finite()) {
            return 0.0;
        }
        // Bounding box (R_A) of the outline grown by `max` and half a cell.
        let corners = [
            (geometry.outline_front, geometry.outline_half_width),
            (geometry.outline_front, -geometry.outline_half_width),
            (-geometry.outline_rear, geometry.outline_half_width),
            (-geometry.outline_rear, -geometry.outline_half_width),
        ]
        .map(|(x, y)| to_absolute(pose, x, y));
        let grow = max.min(OCCUPANCY_CELLS as f64 * OCCUPANCY_CELL) + OCCUPANCY_CELL;
        let (mut lo, mut hi) = (
            (f64::INFINITY, f64::INFINITY),
            (f64::NEG_INFINITY, f64::NEG_INFINITY),
        );
        for (x, y) in corners {
            lo = (lo.0.min(x), lo.1.min(y));
            hi = (hi.0.max(x), hi.1.max(y));
        }
        let n = OCCUPANCY_CELLS as i64;
        let (oi, oj) = self.origin;
        let i0 = cell_index(lo.0 - grow).clamp(oi, oi + n);
        let i1 = (cell_index(hi.0 + grow) + 1).clamp(oi, oi + n);
        let j0 = cell_index(lo.1 - grow).clamp(oj, oj + n);
        let j1 = (cell_index(hi.1 + grow) + 1).clamp(oj, oj + n);
        let mut best = max;
        for j in j0..j1 {
            let row = &self.counts[j.rem_euclid(n) as usize * OCCUPANCY_CELLS..][..OCCUPANCY_CELLS];
            let mut col = i0.rem_euclid(n) as usize;
            for i in i0..i1 {
                if row[col] >= OCCUPIED_AT {
                    let (xb, yb) = to_base(pose, cell_centre(i), cell_centre(j));
                    let d = (outline_distance(geometry, xb, yb) - 0.5 * OCCUPANCY_CELL).max(0.0);
                    if d < best {
                        best = d;
                        if best <= stop_below {
                            return best;
                        }
                    }
                }
                col += 1;
                if col == OCCUPANCY_CELLS {
                    col = 0;
                }
            }
        }
        best
    }
}

/// PLMRA's sensor processing, one per PLMRA: the newest sonar belt and laser scan with the
/// poses they were taken at, and the occupancy grid they fill.
#[derive(Debug, Clone)]
pub struct Perception {
    sonar_cfg: SonarConfig,
    laser_cfg: LaserConfig,
    sonar: [f32; SONAR_COUNT],
    sonar_pose: Pose2,
    laser: LaserMemory,
    grid: OccupancyGrid,
    /// The known map of the site (walls, furniture), kept occupied in the grid: what
    /// the sensors cannot see from here (a table's far side) still counts for placement.
    map: Vec<Obb>,
}

impl Perception {
    /// Gives PLMRA the site's known map: every rectangle is marked occupied in the grid
    /// now and each time the grid scrolls.
    pub fn set_map(&mut self, map: Vec<Obb>) {
        self.map = map;
        self.apply_map();
    }

    fn apply_map(&mut self) {
        let ([x0, y0], [x1, y1]) = self.grid.bounds();
        for o in &self.map {
            let c = o.corners();
            let (lo_x, hi_x) = c
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                    (a.min(p[0]), b.max(p[0]))
                });
            let (lo_y, hi_y) = c
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                    (a.min(p[1]), b.max(p[1]))
                });
            let (lo_x, hi_x, lo_y, hi_y) = (lo_x.max(x0), hi_x.min(x1), lo_y.max(y0), hi_y.min(y1));
            let mut y = (lo_y / OCCUPANCY_CELL).floor() * OCCUPANCY_CELL + 0.5 * OCCUPANCY_CELL;
            while y <= hi_y {
                let mut x = (lo_x / OCCUPANCY_CELL).floor() * OCCUPANCY_CELL + 0.5 * OCCUPANCY_CELL;
                while x <= hi_x {
                    if o.contains([x, y]) {
                        self.grid.set_cell(x, y, Cell::Occupied);
                    }
                    x += OCCUPANCY_CELL;
                }
                y += OCCUPANCY_CELL;
            }
        }
    }

    fn recentre(&mut self, pose: Pose2) {
        if self.grid.recentre(pose.x, pose.y) && !self.map.is_empty() {
            self.apply_map();
        }
    }
    /// Sensor processing for the sonar and laser of the knowledge base; the grid (its only
    /// large allocation) is made here, centred on the origin of R_A.
    pub fn new(kb: &KnowledgeBase) -> Self {
        Self {
            sonar_cfg: kb.sonar.clone(),
            laser_cfg: kb.laser.clone(),
            sonar: [kb.sonar.range_max as f32; SONAR_COUNT],
            sonar_pose: Pose2::default(),
            laser: LaserMemory::new(&kb.laser),
            grid: OccupancyGrid::new(0.0, 0.0),
            map: Vec::new(),
        }
    }

    /// A sonar belt from OLMRA, read with the base at `pose` (odometry, R_A).
    pub fn update_sonar(&mut self, ring: &SonarRing, pose: Pose2) {
        self.sonar = ring.ranges;
        self.sonar_pose = pose;
        self.recentre(pose);
        self.grid
            .integrate_sonar(&self.sonar_cfg, &ring.ranges, pose);
    }

    /// A laser scan from OLMRA, taken with the base at `pose` (odometry, R_A), received at
    /// `now_ns`. A scan whose geometry is not finite is ignored (returns false).
    pub fn update_laser(&mut self, scan: &LaserScan, pose: Pose2, now_ns: u64) -> bool {
        if !self.laser.update(&self.laser_cfg, scan, pose, now_ns) {
            return false;
        }
        self.recentre(pose);
        self.grid.integrate_scan(&self.laser_cfg, scan, pose);
        true
    }

    /// Whether the newest laser scan is stale at `now_ns` (or none came).
    pub fn laser_stale(&self, now_ns: u64) -> bool {
        self.laser.stale(now_ns)
    }

    /// The obstacle points in R_B with the base at `pose` at `now_ns`, as OLMRA computes
    /// them: the sonar echoes (carried from the pose of their belt) and the fresh laser.
    pub fn points_base(&self, pose: Pose2, now_ns: u64) -> ObstacleSet {
        let mut set = ObstacleSet::new();
        sonar_points(
            &self.sonar_cfg,
            &self.sonar,
            !self.laser.stale(now_ns),
            &mut set,
        );
        set.carry(self.sonar_pose, pose);
        self.laser.points_into(pose, now_ns, &mut set);
        set
    }

    /// The points of [`Self::points_base`] in R_A (m).
    pub fn points_absolute(&self, pose: Pose2, now_ns: u64) -> Vec<[f64; 2]> {
        self.points_base(pose, now_ns)
            .points()
            .iter()
            .map(|p| {
                let (x, y) = to_absolute(pose, f64::from(p[0]), f64::from(p[1]));
                [x, y]
            })
            .collect()
    }

    /// The occupancy grid.
    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }

    /// The occupancy grid, to seed it with a known map or forget it.
    pub fn grid_mut(&mut self) -> &mut OccupancyGrid {
        &mut self.grid
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rt_core::config::KnowledgeBase;
    use std::f64::consts::FRAC_PI_2;

    /// A full scan of the knowledge base's laser from `pose` against the wall x = `wall_x`
    /// of R_A, `half_length` either side of the base; beams that miss it read range_max.
    fn wall_scan(kb: &KnowledgeBase, pose: Pose2, wall_x: f64, half_length: f64) -> LaserScan {
        let cfg = &kb.laser;
        let mut scan = LaserScan {
            count: cfg.beams as u32,
            angle_min: (-0.5 * cfg.fov) as f32,
            angle_increment: (cfg.fov / (cfg.beams - 1) as f64) as f32,
            range_min: cfg.range_min as f32,
            range_max: cfg.range_max as f32,
            ..LaserScan::default()
        };
        let (sx, sy) = to_absolute(pose, cfg.pose.x, cfg.pose.y);
        for i in 0..cfg.beams {
            let a = pose.theta
                + cfg.pose.heading
                + f64::from(scan.angle_min)
                + i as f64 * f64::from(scan.angle_increment);
            let r = (wall_x - sx) / a.cos();
            let y = sy + r * a.sin();
            scan.ranges[i] =
                if a.cos() > 1e-6 && r < cfg.range_max && (y - pose.y).abs() <= half_length {
                    r as f32
                } else {
                    cfg.range_max as f32
                };
        }
        scan
    }

    #[test]
    fn a_laser_scan_marks_the_wall_occupied_and_the_way_to_it_free() {
        let kb = KnowledgeBase::embedded();
        let mut p = Perception::new(&kb);
        let pose = Pose2::default();
        let wall = 3.025; // mid-cell
        assert!(p.update_laser(&wall_scan(&kb, pose, wall, 2.0), pose, 0));
        let g = p.grid();
        for k in -16..16 {
            let y = (f64::from(k) + 0.5) * OCCUPANCY_CELL;
            assert_eq!(
                g.cell_at_absolute(wall, y),
                Cell::Occupied,
                "wall at y = {y}"
            );
        }
        for k in 0..40 {
            let x = 0.9 + f64::from(k) * 0.05;
            assert_eq!(g.cell_at_absolute(x, 0.0), Cell::Free, "x = {x}");
            assert_eq!(
                g.cell_at_absolute(x, 0.6 * x),
                Cell::Free,
                "oblique, x = {x}"
            );
        }
        assert_eq!(
            g.cell_at_absolute(3.5, 0.0),
            Cell::Unknown,
            "behind the wall"
        );
        assert_eq!(
            g.cell_at_absolute(-1.0, 0.0),
            Cell::Unknown,
            "behind the laser"
        );
        // No-hit beams free their length: the open side beyond the wall's end.
        assert_eq!(g.cell_at_absolute(0.65, 4.0), Cell::Free);

        // Settled by a few scans, one spurious hit or one missing echo flips nothing.
        for t in 1..5 {
            p.update_laser(&wall_scan(&kb, pose, wall, 2.0), pose, t);
        }
        let mut noisy = wall_scan(&kb, pose, wall, 2.0);
        noisy.ranges[90] = 1.5; // straight ahead: a hit at x = 2.15
        noisy.ranges[95] = kb.laser.range_max as f32; // the wall missing in one beam
        p.update_laser(&noisy, pose, 5);
        let g = p.grid();
        assert_eq!(g.cell_at_absolute(2.15, 0.0), Cell::Free);
        let (a, r) = (5f64.to_radians(), (wall - 0.65) / 5f64.to_radians().cos());
        assert_eq!(
            g.cell_at_absolute(0.65 + r * a.cos(), r * a.sin()),
            Cell::Occupied
        );
    }

    #[test]
    fn lookups_in_the_base_and_absolute_frames_agree() {
        let kb = KnowledgeBase::embedded();
        let mut p = Perception::new(&kb);
        let pose = Pose2 {
            x: 1.2,
            y: -0.7,
            theta: 0.6,
        };
        p.update_laser(&wall_scan(&kb, pose, 4.0, 3.0), pose, 0);
        let g = p.grid();
        let (mut known, mut occupied) = (0, 0);
        for i in -20..80 {
            for j in -40..40 {
                let (xb, yb) = (f64::from(i) * 0.037, f64::from(j) * 0.041);
                let (s, c) = pose.theta.sin_cos();
                let (xa, ya) = (pose.x + c * xb - s * yb, pose.y + s * xb + c * yb);
                let cell = g.cell_at_base(xb, yb, pose);
                assert_eq!(cell, g.cell_at_absolute(xa, ya), "({xb}, {yb})");
                known += usize::from(cell != Cell::Unknown);
                occupied += usize::from(cell == Cell::Occupied);
            }
        }
        assert!(
            known > 1000 && occupied > 10,
            "{known} known, {occupied} occupied"
        );
        // The wall, seen ahead-left in R_B, is at x = 4 in R_A.
        for [x, _] in g.occupied_points() {
            assert!((x - 4.0).abs() < OCCUPANCY_CELL, "occupied at x = {x}");
        }
    }

    #[test]
    fn the_grid_scrolls_with_the_base_and_forgets_what_it_leaves() {
        let mut g = OccupancyGrid::new(30.0, 0.0);
        assert_eq!(g.centre(), (30.0, 0.0));
        g.set_cell(26.0, 0.0, Cell::Occupied);
        g.set_cell(32.0, 2.0, Cell::Occupied);
        g.set_cell(31.0, -1.0, Cell::Free);
        assert!(!g.recentre(30.8, 0.9), "within the scroll distance");
        assert!(g.recentre(33.5, 0.0));
        let (cx, cy) = g.centre();
        assert!((cx - 33.5).abs() <= OCCUPANCY_CELL && cy.abs() <= OCCUPANCY_CELL);
        assert_eq!(g.cell_at_absolute(32.0, 2.0), Cell::Occupied, "kept");
        assert_eq!(g.cell_at_absolute(31.0, -1.0), Cell::Free, "kept");
        assert_eq!(
            g.cell_at_absolute(26.0, 0.0),
            Cell::Unknown,
            "left the window"
        );
        // Its storage now holds x = 36 (26 + 10 m): cleared when it entered.
        assert_eq!(g.cell_at_absolute(36.0, 0.0), Cell::Unknown);
        assert_eq!(g.occupied_points().count(), 1);
        // A long way: everything is forgotten.
        assert!(g.recentre(-50.0, 20.0));
        assert_eq!(g.cell_at_absolute(32.0, 2.0), Cell::Unknown);
        assert_eq!(g.occupied_points().count(), 0);
        let ([x0, y0], [x1, y1]) = g.bounds();
        assert!(x0 < -50.0 && x1 > -50.0 && y0 < 20.0 && y1 > 20.0);
        // Perception scrolls its grid with the poses it is given.
        let kb = KnowledgeBase::embedded();
        let mut p = Perception::new(&kb);
        let far = Pose2 {
            x: 12.0,
            y: -7.0,
            theta: 0.0,
        };
        p.update_laser(&wall_scan(&kb, far, 15.025, 1.0), far, 0);
        assert_eq!(p.grid().cell_at_absolute(15.025, -7.0), Cell::Occupied);
    }

    #[test]
    fn footprint_clearance_against_a_wall() {
        let kb = KnowledgeBase::embedded();
        let g0 = &kb.base;
        let mut grid = OccupancyGrid::new(0.0, 0.0);
        for k in -60..60 {
            grid.set_cell(2.025, f64::from(k) * OCCUPANCY_CELL, Cell::Occupied);
        }
        let at = |x, y, theta| Pose2 { x, y, theta };
        // Facing the wall: front edge at 0.7, wall cells from x = 2.0.
        let d = grid.footprint_clearance(g0, at(0.0, 0.0, 0.0), 5.0);
        assert!(
            (d - (2.0 - g0.outline_front)).abs() <= OCCUPANCY_CELL,
            "{d}"
        );
        assert_eq!(grid.footprint_clearance(g0, at(0.0, 0.0, 0.0), 0.5), 0.5);
        // Beside it: the side at 1.5 + half width.
        let d = grid.footprint_clearance(g0, at(1.5, 0.0, FRAC_PI_2), 5.0);
        assert!(
            (d - (2.0 - 1.5 - g0.outline_half_width)).abs() <= OCCUPANCY_CELL,
            "{d}"
        );
        // Backing into it, and across it.
        let d = grid.footprint_clearance(g0, at(2.6, 0.3, 0.0), 5.0);
        assert!(
            (d - (2.6 - g0.outline_rear - 2.05)).abs() <= OCCUPANCY_CELL,
            "{d}"
        );
        assert_eq!(grid.footprint_clearance(g0, at(2.0, 0.0, 0.3), 5.0), 0.0);
        assert!(grid.footprint_free(g0, at(0.0, 0.0, 0.0), 0.25));
        assert!(!grid.footprint_free(g0, at(1.5, 0.0, FRAC_PI_2), 0.25));
        // Unknown is free.
        let empty = OccupancyGrid::new(0.0, 0.0);
        assert_eq!(empty.footprint_clearance(g0, at(0.0, 0.0, 1.0), 3.0), 3.0);
    }

    #[test]
    fn a_sonar_echo_alone_marks_its_cell_occupied() {
        let kb = KnowledgeBase::embedded();
        let mut p = Perception::new(&kb);
        let mut ring = SonarRing {
            ranges: [kb.sonar.range_max as f32; SONAR_COUNT],
            ..SonarRing::default()
        };
        ring.ranges[8] = 1.0; // left side, heading 90°, at (0.24, 0.34): echo at (0.24, 1.34)
        let pose = Pose2 {
            x: 2.0,
            y: 1.0,
            theta: FRAC_PI_2,
        };
        p.update_sonar(&ring, pose);
        let g = p.grid();
        assert_eq!(g.cell_at_absolute(2.0 - 1.34, 1.0 + 0.24), Cell::Occupied);
        assert_eq!(g.cell_at_base(0.24, 1.34, pose), Cell::Occupied);
        assert_eq!(
            g.cell_at_base(0.24, 0.8, pose),
            Cell::Free,
            "the axis before it"
        );
        assert_eq!(
            g.cell_at_base(0.24, 1.6, pose),
            Cell::Unknown,
            "behind the echo"
        );
        assert_eq!(g.occupied_points().count(), 1, "no echo, no mark");
        assert!(p.laser_stale(0));
        // The points OLMRA would see, in R_B and R_A, after the base moved 0.5 m ahead.
        let moved = Pose2 {
            x: 2.0,
            y: 1.5,
            theta: FRAC_PI_2,
        };
        let set = p.points_base(moved, 0);
        assert_eq!(set.len(), 1);
        let q = set.points()[0];
        assert!((f64::from(q[0]) + 0.26).abs() < 1e-5 && (f64::from(q[1]) - 1.34).abs() < 1e-5);
        let abs = p.points_absolute(moved, 0);
        assert!((abs[0][0] - 0.66).abs() < 1e-5 && (abs[0][1] - 1.24).abs() < 1e-5);
    }

    #[test]
    fn a_fresh_laser_takes_over_the_front_sonars_as_in_olmra() {
        let kb = KnowledgeBase::embedded();
        let mut p = Perception::new(&kb);
        let mut ring = SonarRing {
            ranges: [kb.sonar.range_max as f32; SONAR_COUNT],
            ..SonarRing::default()
        };
        ring.ranges[2] = 1.0; // front, heading 0
        ring.ranges[9] = 1.0; // left, heading 90°
        p.update_sonar(&ring, Pose2::default());
        assert_eq!(p.points_base(Pose2::default(), 0).len(), 2);
        let scan = wall_scan(&kb, Pose2::default(), 2.0, 0.2);
        p.update_laser(&scan, Pose2::default(), 0);
        let laser_points = (0..scan.count as usize)
            .filter(|&i| scan.ranges[i] < kb.laser.range_max as f32)
            .count();
        assert_eq!(p.points_base(Pose2::default(), 1).len(), 1 + laser_points);
        let late = 10_000_000_000;
        assert!(p.laser_stale(late));
        assert_eq!(
            p.points_base(Pose2::default(), late).len(),
            2,
            "stale laser"
        );
    }
}
