//! Navigation of the differential-drive base to a target with obstacle avoidance (paper
//! §6.1 "Navigation", Fig. 6): from the pose, the target (X, Y, θ) and the obstacle points
//! around the base, compute the body velocities (v, ω) of one realtime cycle.
//!
//! # Method
//!
//! A planner of the Vector Field Histogram family (VFH, Borenstein & Koren 1991, "The vector
//! field histogram — fast obstacle avoidance for mobile robots"; VFH+, Ulrich & Borenstein
//! 1998, "VFH+: reliable obstacle avoidance for fast mobile robots"), made for a rectangular
//! base that is not a point (the front is 0.70 m ahead of O_B, the rear 0.32 m behind), and
//! guided by a navigation function so that it goes round obstacles rather than into their
//! dead ends (as the "global dynamic window" of Brock & Khatib 1999). Four layers, from
//! coarse to exact:
//!
//! 1. **Histogram grid** (VFH's certainty grid). Obstacle points are accumulated in a grid
//!    aligned with R_A ([`GRID_CELLS`]² cells of [`GRID_CELL`]), indexed modulo its size so
//!    that it scrolls with the base without copying. It keeps what left the sensors' view
//!    (beside and behind the base) for [`MEMORY_TIME`], and forgets at once a remembered
//!    point that a sensor now sees through (farther than the outline's corners).
//! 2. **Navigation function.** A wavefront (Dijkstra) from the target over that grid gives
//!    every cell its cost to the target, through obstacles grown by the half width of the
//!    outline, with an extra cost within `clearance` of that. The cells along the previous
//!    path cost less, so the side chosen round an obstacle does not flip. A target off the
//!    grid seeds its border at the straight-line distance. A round runs in phases over
//!    several steps ([`PLAN_BUDGET`] cells a step) and is then swapped in.
//! 3. **Local path.** The navigation function knows a disc, not a 1.02 m × 0.68 m outline:
//!    it would send the base askew into a 0.95 m gap. A hybrid A* (Dolgov et al. 2008) over
//!    (x, y, θ), with 0.2 m arcs and 30° turns in place as moves, the whole outline checked
//!    on the grid's distance field at every move and the navigation function as heuristic,
//!    finds the way for the outline some 3 m ahead — lining up before a narrow passage —
//!    in about 10 steps (a few hundred nodes). The base follows it (aiming 0.4 m ahead,
//!    stopping before each turn in place); the next search starts at once, favouring the
//!    previous path (hysteresis).
//! 4. **Masked polar histogram** (VFH+). Every step, and whatever is followed, the exact
//!    points near the base (seen and remembered) decide: the outline turned to a direction
//!    is swept straight ahead with a hard margin (free run, lateral clearance), and the
//!    room to turn in place is computed exactly in both directions from the swept circle
//!    of the corners. When the local path is not free by these, the base picks itself the
//!    best of VFH+'s candidates: [`SECTORS`] directions of 5° plus the target's (turn in
//!    place, then straight) and two-arc trajectories (VFH+'s trajectory mask, the outline
//!    checked along them and confirmed on the exact points), each costing the navigation
//!    function at its end plus turning, a clearance below `clearance`, an end that leaves
//!    no way on (facing a wall, entering a passage askew), and leaving the previous choice
//!    (VFH+'s hysteresis term). Backing up straight is the way out of a wedge.
//!
//! The velocities: ω follows the chosen direction (proportional, limited by ω_max, by
//! √(2·α·error) and by the rotation room; a turn in place only once the base has nearly
//! stopped) or curvature (ω = κ·v); v is limited by v_max, the wheel speed limit,
//! √(2·a·distance) for a smooth stop at the target and before each turn in place, the free
//! run ahead (slow within `proximity_slow`, stop at `proximity_stop`), and a heading factor.
//! Both then change by at most a_max·dt and α_max·dt per step.
//!
//! **Arrival.** Near the target and in sight, the base drives straight to it; within the
//! position tolerance it stops and turns in place to θ_target (the short way when the
//! swept corners allow it, else the long way), then reports [`NavState::Reached`] with
//! v = ω = 0. Within 20 cm, a target behind the base is reached backwards.
//!
//! **Blocked.** When no motion is admissible, the outline placed at the target would overlap
//! an obstacle, or the navigation function finds no way, the base stops; after
//! [`BLOCKED_DELAY`] it reports [`NavState::Blocked`], and it resumes by itself when a way
//! opens. Like any planner on a local window it can be misled by what it has not seen: the
//! piloting layer gives intermediate targets where a global plan is needed.
//!
//! # Realtime
//!
//! [`Navigator::step`] runs inside the operative cycle: no allocation (the grids, about
//! 1.5 MB, are allocated by [`Navigator::new`]), no lock, no I/O. Its work is bounded: the
//! points near the base (at most [`OBSTACLE_CAPACITY`] seen plus the remembered cells of a
//! disc), the candidates, one phase or [`PLAN_BUDGET`] cells of the navigation function and
//! a bounded number of search expansions — the two budgets scaled to the period
//! ([`BUDGET_PERIOD`]), so that a 1 kHz cycle does a fifth of the work of a 200 Hz one.
//!
//! # Obstacles
//!
//! [`ObstacleSet`] holds points in R_B (x forward, y left), in metres, at the pose passed to
//! the same [`Navigator::step`]; [`ObstacleSet::carry`] moves a scan taken at an earlier
//! pose there. It should cover the belt around the base, not only the laser (which sees
//! nothing behind x = 0.65 m): the sonar belt too.

use heapless::Vec as FixedVec;
use rt_core::config::{BaseGeometry, NavigationParams, SafetyLimits};
use rt_core::odometry::{Pose2, wrap_angle};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// Capacity of an [`ObstacleSet`] (points).
pub const OBSTACLE_CAPACITY: usize = 1024;

/// Number of sectors of the polar histogram (5° each).
pub const SECTORS: usize = 72;

/// Time without an admissible motion before [`NavState::Blocked`] is reported (s).
pub const BLOCKED_DELAY: f64 = 1.0;

/// How long the histogram grid remembers a point that is no longer seen (s).
pub const MEMORY_TIME: f64 = 8.0;

/// Cells per side of the histogram grid and of the navigation function.
pub const GRID_CELLS: usize = 128;

/// Size of a grid cell (m).
pub const GRID_CELL: f64 = 0.05;

/// Cells the wavefront settles per step of [`BUDGET_PERIOD`] (fewer at shorter periods):
/// bounds the planner's share of one cycle.
pub const PLAN_BUDGET: usize = 1024;

/// The period the per-step budgets are given for (s): at 1 kHz a step does a fifth.
pub const BUDGET_PERIOD: f64 = 0.005;

/// Hard margin around the outline, as a fraction of `proximity_stop`: the distance to
/// obstacles that a candidate motion and a turn in place keep.
const HARD_MARGIN_FRACTION: f64 = 0.5;
/// Distance over which the lateral clearance of a direction counts, as a fraction of
/// `lookahead`.
const COMMIT_FRACTION: f64 = 0.5;
/// Shortest free run that makes a direction admissible (m); more at speed.
const MIN_FREE: f64 = 0.25;
/// The profiles plan with this fraction of a_max and α_max (headroom for the limiter).
const PLAN_FRACTION: f64 = 0.8;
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
/// Within this distance a target behind the base is reached backwards (m).
const REVERSE_RADIUS: f64 = 0.2;
/// Turning stops within this fraction of the heading tolerance.
const HEADING_DEADBAND_FRACTION: f64 = 0.4;
/// Turning starts within this fraction of the position tolerance.
const ARRIVAL_FRACTION: f64 = 0.5;

/// Curvatures of the trajectory candidates (1/m).
const CURVATURES: [f64; 7] = [-1.5, -0.75, -0.3, 0.0, 0.3, 0.75, 1.5];
/// Lengths of the two arcs of a trajectory candidate (m).
const ARC_FIRST: f64 = 0.5;
const ARC_SECOND: f64 = 1.0;
/// Step along a trajectory candidate between two checks of the outline (m).
const ARC_STEP: f64 = 0.1;
/// Longest straight run of a direction candidate (m).
const RAY_LENGTH: f64 = 1.5;
/// Spacing of the check points on the outline (m). A point between two check points that
/// are both `margin` away from it is at least √(margin² − step²/4) from the outline.
const OUTLINE_STEP: f64 = 0.05;
/// Capacity of the outline's check points, and of the discs that cover it.
const OUTLINE_POINTS: usize = 128;
const DISCS: usize = 16;

/// Cost of turning in place (m of path per rad).
const W_TURN: f64 = 0.4;
/// Cost of turning along an arc (m of path per rad of heading change).
const W_CURVE: f64 = 0.15;
/// Cost of a clearance of zero (m of path), scaled linearly up to `clearance`.
const W_CLEARANCE: f64 = 2.0;
/// How far a trajectory's end must let the base go on straight (m), and the cost of an end
/// that does not (m of path, at zero).
const EXTENSION: f64 = 1.0;
const W_DEAD_END: f64 = 1.5;
/// Cost of a trajectory that is free for only part of its length (m of path, at zero).
const W_SHORT: f64 = 1.0;
/// Cost of backing up (m of path), and how far and how fast (m, m/s).
const W_BACK: f64 = 1.0;
const BACK_LENGTH: f64 = 0.5;
const BACK_SPEED: f64 = 0.1;
/// Candidates of one step: the directions, the target's, the trajectories, backing up.
const CANDIDATES: usize = SECTORS + 1 + CURVATURES.len() * CURVATURES.len() + 1;
/// Trajectories checked exactly before one is followed, at most.
const VERIFY_TRIES: usize = 8;
/// Cost of leaving the previous direction (m per rad) or curvature (m per 1/m).
const W_PREVIOUS_DIRECTION: f64 = 0.3;
const W_PREVIOUS_CURVATURE: f64 = 0.2;

/// Step of the local search between two nodes (m), and the curvatures it tries (1/m).
const SEARCH_STEP: f64 = 0.2;
const SEARCH_CURVATURES: [f64; 5] = [-2.0, -1.0, 0.0, 1.0, 2.0];
/// Turn in place of one search move (rad), checked every third of it.
const SEARCH_TURN: f64 = PI / 6.0;
/// Nodes of one local search, and nodes expanded per step of [`BUDGET_PERIOD`] (bounds the
/// work of a step).
const SEARCH_NODES: usize = 8192;
const SEARCH_BUDGET: usize = 48;
/// The search ends this far down the navigation function (m of path), or at the target.
const SEARCH_HORIZON: f64 = 3.5;
/// The search also ends this far from its start (m), on a way down the navigation function.
const SEARCH_REACH: f64 = 2.5;
/// Weight of the navigation function in the search (weighted A*: faster, nearly as good).
const SEARCH_GREED: f64 = 1.5;
/// Cost factor of the moves near the previous local path (hysteresis between searches).
const SEARCH_KEEP: f64 = 0.6;
/// Within this distance of the target the search ends, and the base drives straight (m).
const SEARCH_ARRIVAL: f64 = 0.3;
/// Cells (m) and headings of the search's closed set, and cells per side of its window.
const SEARCH_CELL: f64 = 0.1;
const SEARCH_HEADINGS: usize = 16;
const SEARCH_SIDE: usize = 64;
/// Poses of a local path, at most.
const LOCAL_PATH: usize = 96;
/// The base aims this far ahead on the local path (m), and drops the path beyond this
/// deviation from it (m).
const FOLLOW_AHEAD: f64 = 0.4;
const FOLLOW_DEVIATION: f64 = 0.2;
/// Longest lookahead used (m); a longer one in the knowledge base is capped to it.
const LOOKAHEAD_MAX: f64 = 1.6;
/// Capacity of the working set of points near the base: the points seen, plus at most one
/// remembered point per cell of the disc of reach (radius about 2.3 m: some 7 300 cells).
const NEAR_CAPACITY: usize = OBSTACLE_CAPACITY + 8192;
/// Path cost per metre through the inflated zone: crossed only when nothing else leads on.
const BLOCK_COST: f32 = 1.0e4;
/// A plan whose cost exceeds the straight distance by this many inflated cells crosses
/// obstacles: no way to the target (the base's own cell may be inflated, near a wall).
const UNREACHABLE_CELLS: f32 = 4.0;
/// Extra path cost per metre at the edge of the inflated zone, falling linearly to 0 at
/// the corner radius of the outline.
const SOFT_COST: f32 = 3.0;
/// Cost factor of the cells along the previous plan's path: hysteresis of the plan.
const PATH_BIAS: f32 = 0.5;
/// Longest path remembered for that bias (cells).
const PATH_CAPACITY: usize = 512;
/// Chamfer distance steps (in fifths of a cell).
const CHAMFER_STRAIGHT: u16 = 5;
const CHAMFER_DIAGONAL: u16 = 7;
/// The 8 neighbours of a cell: (dx, dy, length in cells).
const NEIGHBOURS: [(i32, i32, f32); 8] = [
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, std::f32::consts::SQRT_2),
    (1, -1, std::f32::consts::SQRT_2),
    (-1, 1, std::f32::consts::SQRT_2),
    (-1, -1, std::f32::consts::SQRT_2),
];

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

/// A boxed slice of `n` copies of `value`, every element written now: no lazily mapped
/// zero page is left to fault in later, inside the cycle (`vec![0; n]` would leave them).
fn filled<T: Clone>(value: T, n: usize) -> Box<[T]> {
    let mut v = Vec::with_capacity(n);
    v.resize(n, value);
    v.into_boxed_slice()
}

/// Distance from the outline rectangle of `geometry` (in R_B) to the point (x, y); 0 inside.
pub fn outline_distance(geometry: &BaseGeometry, x: f64, y: f64) -> f64 {
    let dx = (-geometry.outline_rear - x)
        .max(x - geometry.outline_front)
        .max(0.0);
    let dy = (y.abs() - geometry.outline_half_width).max(0.0);
    dx.hypot(dy)
}

/// What the navigation is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NavState {
    /// Moving towards the target position.
    #[default]
    Driving,
    /// At the target position, turning in place to the target heading.
    Turning,
    /// Within both tolerances; v = ω = 0 until a new target or a reset.
    Reached,
    /// No way (or the target is occupied) for [`BLOCKED_DELAY`]: stopped.
    Blocked,
}

/// The output of one navigation step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NavCommand {
    /// Forward speed of O_B (m/s).
    pub v: f64,
    /// Yaw rate (rad/s).
    pub omega: f64,
    /// The navigation state after this step.
    pub state: NavState,
}

/// One cell of the histogram grid: the last point that fell in it (R_A), the world cell it
/// belongs to, and when (clock and step).
#[derive(Debug, Clone, Copy)]
struct MapCell {
    point: [f32; 2],
    tag: [i32; 2],
    stamp_ms: u32,
    step: u32,
}

const EMPTY_CELL: MapCell = MapCell {
    point: [0.0, 0.0],
    tag: [i32::MIN, i32::MIN],
    stamp_ms: 0,
    step: u32::MAX,
};

/// The histogram grid: a window of [`GRID_CELLS`]² cells aligned with R_A, indexed modulo
/// its size so that it scrolls with the base without copying.
#[derive(Debug, Clone)]
struct LocalMap {
    cells: Box<[MapCell]>,
    now_ms: u32,
    step: u32,
    memory_ms: u32,
}

impl LocalMap {
    fn new() -> Self {
        Self {
            cells: filled(EMPTY_CELL, GRID_CELLS * GRID_CELLS),
            now_ms: 0,
            step: 0,
            memory_ms: (MEMORY_TIME * 1e3) as u32,
        }
    }

    /// World cell of a position in R_A.
    fn world_cell(x: f64, y: f64) -> [i64; 2] {
        [
            (x / GRID_CELL).floor() as i64,
            (y / GRID_CELL).floor() as i64,
        ]
    }

    fn slot(c: [i64; 2]) -> usize {
        let n = GRID_CELLS as i64;
        (c[1].rem_euclid(n) * n + c[0].rem_euclid(n)) as usize
    }

    /// The remembered point of world cell `c`, and whether it was seen at this step.
    fn get(&self, c: [i64; 2]) -> Option<([f64; 2], bool)> {
        let cell = &self.cells[Self::slot(c)];
        let age = self.now_ms.wrapping_sub(cell.stamp_ms);
        (i64::from(cell.tag[0]) == c[0] && i64::from(cell.tag[1]) == c[1] && age <= self.memory_ms)
            .then(|| {
                let p = [f64::from(cell.point[0]), f64::from(cell.point[1])];
                (p, cell.step == self.step)
            })
    }

    /// Records the points of `obstacles` (R_B at `pose`) within the window around the base,
    /// after forgetting the remembered points that a sensor now sees through: those on the
    /// line from the base to a point, from `clear_from` (m) on. Nearer points are only
    /// forgotten with time: the sensors do not see there from O_B.
    fn insert(&mut self, pose: Pose2, obstacles: &ObstacleSet, clear_from: f64) {
        let (c, s) = (pose.theta.cos(), pose.theta.sin());
        let centre = Self::world_cell(pose.x, pose.y);
        let half = (GRID_CELLS / 2) as i64 - 1;
        let reach = half as f64 * GRID_CELL;
        for p in obstacles.points() {
            let (x, y) = (f64::from(p[0]), f64::from(p[1]));
            let range = x.hypot(y);
            let stop = range.min(reach) - 1.5 * GRID_CELL;
            if stop <= clear_from {
                continue;
            }
            let (ux, uy) = (c * x - s * y, s * x + c * y);
            let (ux, uy) = (ux / range, uy / range);
            let mut t = clear_from;
            while t < stop {
                let w = Self::world_cell(pose.x + t * ux, pose.y + t * uy);
                let cell = &mut self.cells[Self::slot(w)];
                if cell.step != self.step {
                    cell.tag = EMPTY_CELL.tag;
                }
                t += 0.5 * GRID_CELL;
            }
        }
        for p in obstacles.points() {
            let (x, y) = (f64::from(p[0]), f64::from(p[1]));
            let (wx, wy) = (pose.x + c * x - s * y, pose.y + s * x + c * y);
            let w = Self::world_cell(wx, wy);
            if (w[0] - centre[0]).abs() < half && (w[1] - centre[1]).abs() < half {
                self.cells[Self::slot(w)] = MapCell {
                    point: [wx as f32, wy as f32],
                    tag: [w[0] as i32, w[1] as i32],
                    stamp_ms: self.now_ms,
                    step: self.step,
                };
            }
        }
    }
}

/// What a planning round is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// No round under way: the next step starts one.
    Idle,
    /// Distance transform, forward raster pass.
    Forward,
    /// Distance transform, backward raster pass.
    Backward,
    /// Seeding the wavefront at the target (or the border towards it).
    Seed,
    /// Dijkstra expansion, [`PLAN_BUDGET`] cells per step.
    Expand,
}

/// The navigation function: the wavefront cost to the target of every cell of a window
/// centred on the base, and the distance from every cell to the nearest obstacle point.
#[derive(Debug, Clone)]
struct Wavefront {
    /// Radius of the inflated zone and of the soft zone (m).
    block: f32,
    soft: f32,
    phase: Phase,
    /// World cell of grid cell (0, 0), and the target, of the round being built.
    origin: [i64; 2],
    target: [f64; 2],
    /// Chamfer distance to the nearest obstacle point (fifths of a cell), being built.
    dist: Box<[u16]>,
    /// Cells holding an obstacle point.
    occupied: Box<[bool]>,
    /// Cost to the target (m of path), being built.
    cost: Box<[f32]>,
    /// Path cost per metre through each cell, from `dist` and `bias`.
    step_cost: Box<[f32]>,
    /// Binary heap of cells keyed by `cost`, and each cell's slot in it.
    heap: Box<[u32]>,
    heap_len: usize,
    slot: Box<[u32]>,
    /// Cells on or beside the previous plan's path.
    bias: Box<[bool]>,
    /// The previous plan's path, world cells from the base on.
    path: Box<[[i64; 2]]>,
    path_len: usize,
    /// The last complete round: its costs, distances and origin.
    ready: Box<[f32]>,
    ready_dist: Box<[u16]>,
    ready_origin: [i64; 2],
    ready_valid: bool,
}

impl Wavefront {
    fn new(block: f64, soft: f64) -> Self {
        let n = GRID_CELLS * GRID_CELLS;
        Self {
            block: block as f32,
            soft: soft.max(block + GRID_CELL) as f32,
            phase: Phase::Idle,
            origin: [0, 0],
            target: [0.0, 0.0],
            dist: filled(u16::MAX, n),
            occupied: filled(false, n),
            cost: filled(f32::INFINITY, n),
            step_cost: filled(1.0, n),
            heap: filled(0, n),
            heap_len: 0,
            slot: filled(u32::MAX, n),
            bias: filled(false, n),
            path: filled([0, 0], PATH_CAPACITY),
            path_len: 0,
            ready: filled(f32::INFINITY, n),
            ready_dist: filled(u16::MAX, n),
            ready_origin: [0, 0],
            ready_valid: false,
        }
    }

    /// Drops the plan and any round under way (new target).
    fn reset(&mut self) {
        self.phase = Phase::Idle;
        self.ready_valid = false;
        self.path_len = 0;
    }

    /// One step of planning: starts a round from `pose`, `target` and the grid when idle,
    /// else advances the round by one phase or one budget of cells.
    fn advance(&mut self, pose: Pose2, target: Pose2, map: &LocalMap, budget: usize) {
        match self.phase {
            Phase::Idle => self.start(pose, target, map),
            Phase::Forward => {
                self.pass(true);
                self.phase = Phase::Backward;
            }
            Phase::Backward => {
                self.pass(false);
                self.phase = Phase::Seed;
            }
            Phase::Seed => {
                self.seed();
                self.phase = Phase::Expand;
            }
            Phase::Expand => {
                if self.expand(budget) {
                    std::mem::swap(&mut self.cost, &mut self.ready);
                    std::mem::swap(&mut self.dist, &mut self.ready_dist);
                    self.ready_origin = self.origin;
                    self.ready_valid = true;
                    self.phase = Phase::Idle;
                    self.record_path(pose);
                }
            }
        }
    }

    /// The grid cell of a world position in a grid at `origin`, if inside.
    fn cell(origin: [i64; 2], x: f64, y: f64) -> Option<usize> {
        let cx = (x / GRID_CELL).floor() as i64 - origin[0];
        let cy = (y / GRID_CELL).floor() as i64 - origin[1];
        let n = GRID_CELLS as i64;
        (cx >= 0 && cx < n && cy >= 0 && cy < n).then(|| (cy * n + cx) as usize)
    }

    /// World position of the centre of grid cell `i` in a grid at `origin`.
    fn centre(origin: [i64; 2], i: usize) -> [f64; 2] {
        let (cx, cy) = ((i % GRID_CELLS) as i64, (i / GRID_CELLS) as i64);
        [
            ((origin[0] + cx) as f64 + 0.5) * GRID_CELL,
            ((origin[1] + cy) as f64 + 0.5) * GRID_CELL,
        ]
    }

    /// Snapshot: a grid centred on the base, its obstacle cells from the histogram grid.
    fn start(&mut self, pose: Pose2, target: Pose2, map: &LocalMap) {
        let half = (GRID_CELLS / 2) as i64;
        let centre = LocalMap::world_cell(pose.x, pose.y);
        self.origin = [centre[0] - half, centre[1] - half];
        self.target = [target.x, target.y];
        for i in 0..GRID_CELLS * GRID_CELLS {
            let w = [
                self.origin[0] + (i % GRID_CELLS) as i64,
                self.origin[1] + (i / GRID_CELLS) as i64,
            ];
            let hit = map.get(w);
            self.occupied[i] = hit.is_some();
            self.dist[i] = match hit {
                // The seed is the distance from the cell's centre to the point in it.
                Some((p, _)) => {
                    let c = Self::centre(self.origin, i);
                    let e = (p[0] - c[0]).hypot(p[1] - c[1]) / GRID_CELL;
                    (e * f64::from(CHAMFER_STRAIGHT)).round() as u16
                }
                None => u16::MAX,
            };
        }
        self.phase = Phase::Forward;
    }

    /// One raster pass of the chamfer distance transform.
    fn pass(&mut self, forward: bool) {
        let n = GRID_CELLS;
        let d = &mut self.dist;
        let relax = |d: &mut [u16], i: usize, j: usize, w: u16| {
            let v = d[j].saturating_add(w);
            if v < d[i] {
                d[i] = v;
            }
        };
        for k in 0..n * n {
            let i = if forward { k } else { n * n - 1 - k };
            let (x, y) = (i % n, i / n);
            if forward {
                if x > 0 {
                    relax(d, i, i - 1, CHAMFER_STRAIGHT);
                }
                if y > 0 {
                    relax(d, i, i - n, CHAMFER_STRAIGHT);
                    if x > 0 {
                        relax(d, i, i - n - 1, CHAMFER_DIAGONAL);
                    }
                    if x + 1 < n {
                        relax(d, i, i - n + 1, CHAMFER_DIAGONAL);
                    }
                }
            } else {
                if x + 1 < n {
                    relax(d, i, i + 1, CHAMFER_STRAIGHT);
                }
                if y + 1 < n {
                    relax(d, i, i + n, CHAMFER_STRAIGHT);
                    if x + 1 < n {
                        relax(d, i, i + n + 1, CHAMFER_DIAGONAL);
                    }
                    if x > 0 {
                        relax(d, i, i + n - 1, CHAMFER_DIAGONAL);
                    }
                }
            }
        }
    }

    /// Path cost per metre through cell `i` of the round being built.
    fn cell_cost(&self, i: usize) -> f32 {
        let d = f32::from(self.dist[i]) / f32::from(CHAMFER_STRAIGHT) * GRID_CELL as f32;
        let k = if d < self.block {
            BLOCK_COST
        } else if d < self.soft {
            1.0 + SOFT_COST * (self.soft - d) / (self.soft - self.block)
        } else {
            1.0
        };
        if self.bias[i] { k * PATH_BIAS } else { k }
    }

    /// Seeds the wavefront: the target cell, or when the target is off the grid every
    /// border cell, at its straight-line distance to the target. Marks the previous path.
    fn seed(&mut self) {
        self.cost.fill(f32::INFINITY);
        self.slot.fill(u32::MAX);
        self.heap_len = 0;
        self.bias.fill(false);
        let n = GRID_CELLS as i64;
        for k in 0..self.path_len {
            let w = self.path[k];
            for (dx, dy) in [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)] {
                let (x, y) = (w[0] + dx - self.origin[0], w[1] + dy - self.origin[1]);
                if x >= 0 && y >= 0 && x < n && y < n {
                    self.bias[(y * n + x) as usize] = true;
                }
            }
        }
        for i in 0..GRID_CELLS * GRID_CELLS {
            self.step_cost[i] = self.cell_cost(i);
        }
        let [tx, ty] = self.target;
        if let Some(i) = Self::cell(self.origin, tx, ty) {
            if !self.occupied[i] {
                self.cost[i] = 0.0;
                self.push(i);
            }
            return;
        }
        let n = GRID_CELLS;
        for k in 0..4 * (n - 1) {
            let i = match k / (n - 1) {
                0 => k,
                1 => (k - (n - 1)) * n + n - 1,
                2 => n * n - 1 - (k - 2 * (n - 1)),
                _ => (n - 1 - (k - 3 * (n - 1))) * n,
            };
            if !self.occupied[i] {
                let c = Self::centre(self.origin, i);
                self.cost[i] = (c[0] - tx).hypot(c[1] - ty) as f32;
                self.push(i);
            }
        }
    }

    /// Settles up to `budget` cells; returns whether the wavefront is complete.
    fn expand(&mut self, budget: usize) -> bool {
        let n = GRID_CELLS as i32;
        for _ in 0..budget {
            let Some(u) = self.pop() else {
                return true;
            };
            let (ux, uy) = ((u % GRID_CELLS) as i32, (u / GRID_CELLS) as i32);
            let ku = self.step_cost[u];
            for (dx, dy, len) in NEIGHBOURS {
                let (vx, vy) = (ux + dx, uy + dy);
                if vx < 0 || vy < 0 || vx >= n || vy >= n {
                    continue;
                }
                let v = (vy * n + vx) as usize;
                if self.occupied[v] {
                    continue;
                }
                let c = self.cost[u] + len * GRID_CELL as f32 * 0.5 * (ku + self.step_cost[v]);
                if c < self.cost[v] {
                    self.cost[v] = c;
                    self.push(v);
                }
            }
        }
        self.heap_len == 0
    }

    /// Queues cell `i` or moves it up after its cost decreased.
    fn push(&mut self, i: usize) {
        let mut k = self.slot[i] as usize;
        if self.slot[i] == u32::MAX {
            k = self.heap_len;
            self.heap_len += 1;
        }
        while k > 0 {
            let parent = (k - 1) / 2;
            let p = self.heap[parent] as usize;
            if self.cost[p] <= self.cost[i] {
                break;
            }
            self.heap[k] = p as u32;
            self.slot[p] = k as u32;
            k = parent;
        }
        self.heap[k] = i as u32;
        self.slot[i] = k as u32;
    }

    /// Takes the cell of least cost.
    fn pop(&mut self) -> Option<usize> {
        if self.heap_len == 0 {
            return None;
        }
        let top = self.heap[0] as usize;
        self.slot[top] = u32::MAX;
        self.heap_len -= 1;
        if self.heap_len > 0 {
            let last = self.heap[self.heap_len] as usize;
            let mut k = 0;
            loop {
                let mut child = 2 * k + 1;
                if child >= self.heap_len {
                    break;
                }
                if child + 1 < self.heap_len
                    && self.cost[self.heap[child + 1] as usize]
                        < self.cost[self.heap[child] as usize]
                {
                    child += 1;
                }
                let c = self.heap[child] as usize;
                if self.cost[c] >= self.cost[last] {
                    break;
                }
                self.heap[k] = c as u32;
                self.slot[c] = k as u32;
                k = child;
            }
            self.heap[k] = last as u32;
            self.slot[last] = k as u32;
        }
        Some(top)
    }

    /// Keeps the path of the plan just completed, from the base, for the next round's bias.
    fn record_path(&mut self, pose: Pose2) {
        self.path_len = 0;
        let Some(mut i) = Self::cell(self.ready_origin, pose.x, pose.y) else {
            return;
        };
        let n = GRID_CELLS as i32;
        while self.path_len < self.path.len() && self.ready[i].is_finite() && self.ready[i] > 0.0 {
            let (x, y) = ((i % GRID_CELLS) as i32, (i / GRID_CELLS) as i32);
            self.path[self.path_len] = [
                self.ready_origin[0] + i64::from(x),
                self.ready_origin[1] + i64::from(y),
            ];
            self.path_len += 1;
            let mut best = i;
            for (dx, dy, _) in NEIGHBOURS {
                let (vx, vy) = (x + dx, y + dy);
                if vx >= 0 && vy >= 0 && vx < n && vy < n {
                    let v = (vy * n + vx) as usize;
                    if self.ready[v] < self.ready[best] {
                        best = v;
                    }
                }
            }
            if best == i {
                break;
            }
            i = best;
        }
    }

    /// Whether the last complete plan finds no way from `pose` to `target`.
    fn unreachable(&self, pose: Pose2, target: Pose2) -> bool {
        if !self.ready_valid {
            return false;
        }
        let Some(i) = Self::cell(self.ready_origin, pose.x, pose.y) else {
            return false;
        };
        let straight = (pose.x - target.x).hypot(pose.y - target.y) as f32;
        let c = self.ready[i];
        !c.is_finite() || c - straight > UNREACHABLE_CELLS * BLOCK_COST * GRID_CELL as f32
    }

    /// Bilinear interpolation of a grid field at (x, y) (R_A); `None` off the grid or next
    /// to a cell without a value.
    fn interpolate(&self, field: impl Fn(usize) -> f64, x: f64, y: f64) -> Option<f64> {
        let (gx, gy) = (x / GRID_CELL - 0.5, y / GRID_CELL - 0.5);
        let (fx, fy) = (gx.floor(), gy.floor());
        let (cx, cy) = (
            fx as i64 - self.ready_origin[0],
            fy as i64 - self.ready_origin[1],
        );
        let n = GRID_CELLS as i64;
        if cx < 0 || cy < 0 || cx + 1 >= n || cy + 1 >= n {
            return None;
        }
        let i = (cy * n + cx) as usize;
        let (a, b) = (gx - fx, gy - fy);
        let v = [
            field(i),
            field(i + 1),
            field(i + GRID_CELLS),
            field(i + GRID_CELLS + 1),
        ];
        if v.iter().any(|v| !v.is_finite()) {
            return None;
        }
        Some((v[0] * (1.0 - a) + v[1] * a) * (1.0 - b) + (v[2] * (1.0 - a) + v[3] * a) * b)
    }

    /// Cost to the target from (x, y) (R_A, m of path), if the plan covers it.
    fn cost_at(&self, x: f64, y: f64) -> Option<f64> {
        if !self.ready_valid {
            return None;
        }
        self.interpolate(|i| f64::from(self.ready[i]), x, y)
            .or_else(|| Self::cell(self.ready_origin, x, y).map(|i| f64::from(self.ready[i])))
            .filter(|c| c.is_finite())
    }

    /// Distance from (x, y) (R_A) to the nearest obstacle point of the plan's snapshot (m),
    /// interpolated bilinearly; +∞ off the grid.
    fn clearance_at(&self, x: f64, y: f64) -> f64 {
        let gx = x / GRID_CELL - 0.5 - self.ready_origin[0] as f64;
        let gy = y / GRID_CELL - 0.5 - self.ready_origin[1] as f64;
        let last = (GRID_CELLS - 1) as f64;
        if !(gx >= 0.0 && gy >= 0.0 && gx < last && gy < last) {
            return f64::INFINITY;
        }
        // Truncation is the floor here: both are positive.
        let (cx, cy) = (gx as usize, gy as usize);
        let (a, b) = (gx - cx as f64, gy - cy as f64);
        let i = cy * GRID_CELLS + cx;
        let d = &self.ready_dist;
        let v = |k: usize| f64::from(d[k]);
        let low = v(i) + a * (v(i + 1) - v(i));
        let high = v(i + GRID_CELLS) + a * (v(i + GRID_CELLS + 1) - v(i + GRID_CELLS));
        (low + b * (high - low)) * (GRID_CELL / f64::from(CHAMFER_STRAIGHT))
    }
}

/// A node of the local search: a pose (R_A), its cost from the start, its cost plus the
/// navigation function, and its parent.
#[derive(Debug, Clone, Copy, Default)]
struct Node {
    x: f32,
    y: f32,
    theta: f32,
    g: f32,
    f: f32,
    parent: u16,
}

/// The local search: a hybrid A* (Dolgov et al. 2008) over (x, y, θ) from the base, with
/// short arcs and turns in place as moves, the whole outline checked on the distance field
/// at each move, and the navigation function as its heuristic. It finds the way that a
/// long outline needs, such as lining up before a narrow passage, which the navigation
/// function (for a disc) cannot. Runs [`SEARCH_BUDGET`] expansions per step.
#[derive(Debug, Clone)]
struct LocalSearch {
    nodes: Box<[Node]>,
    count: usize,
    heap: Box<[u16]>,
    heap_len: usize,
    /// Per closed-set key: the search that last reached it, and its node.
    stamp: Box<[u32]>,
    node_of: Box<[u16]>,
    generation: u32,
    origin: [i64; 2],
    active: bool,
    goal_cost: f64,
    best: usize,
    best_h: f64,
    /// The last path found (R_A), and the index the base is at.
    path: Box<[Pose2]>,
    path_len: usize,
    follow: usize,
    /// Cells of the window near the previous path: moves there cost less (hysteresis).
    corridor: Box<[bool]>,
    start: [f64; 2],
}

impl LocalSearch {
    fn new() -> Self {
        let keys = SEARCH_SIDE * SEARCH_SIDE * SEARCH_HEADINGS;
        Self {
            nodes: filled(Node::default(), SEARCH_NODES),
            count: 0,
            heap: filled(0, SEARCH_NODES),
            heap_len: 0,
            stamp: filled(0, keys),
            node_of: filled(0, keys),
            generation: 0,
            origin: [0, 0],
            active: false,
            goal_cost: 0.0,
            best: 0,
            best_h: f64::INFINITY,
            path: filled(Pose2::default(), LOCAL_PATH),
            path_len: 0,
            follow: 0,
            corridor: filled(false, SEARCH_SIDE * SEARCH_SIDE),
            start: [0.0, 0.0],
        }
    }

    /// Marks the window's cells within two cells of the current path.
    fn mark_corridor(&mut self) {
        self.corridor.fill(false);
        let n = SEARCH_SIDE as i64;
        for k in 0..self.path_len {
            let p = self.path[k];
            let cx = (p.x / SEARCH_CELL).floor() as i64 - self.origin[0];
            let cy = (p.y / SEARCH_CELL).floor() as i64 - self.origin[1];
            for dy in -2..=2 {
                for dx in -2..=2 {
                    let (x, y) = (cx + dx, cy + dy);
                    if x >= 0 && y >= 0 && x < n && y < n {
                        self.corridor[(y * n + x) as usize] = true;
                    }
                }
            }
        }
    }

    /// Whether (x, y) (R_A) lies near the previous path.
    fn in_corridor(&self, x: f64, y: f64) -> bool {
        let cx = (x / SEARCH_CELL).floor() as i64 - self.origin[0];
        let cy = (y / SEARCH_CELL).floor() as i64 - self.origin[1];
        let n = SEARCH_SIDE as i64;
        cx >= 0 && cy >= 0 && cx < n && cy < n && self.corridor[(cy * n + cx) as usize]
    }

    fn reset(&mut self) {
        self.active = false;
        self.path_len = 0;
        self.follow = 0;
    }

    /// Closed-set key of a pose, if inside the window.
    fn key(&self, x: f64, y: f64, theta: f64) -> Option<usize> {
        let cx = (x / SEARCH_CELL).floor() as i64 - self.origin[0];
        let cy = (y / SEARCH_CELL).floor() as i64 - self.origin[1];
        let n = SEARCH_SIDE as i64;
        if cx < 0 || cy < 0 || cx >= n || cy >= n {
            return None;
        }
        let h = (theta.rem_euclid(TAU) / TAU * SEARCH_HEADINGS as f64) as usize % SEARCH_HEADINGS;
        Some(((cy * n + cx) as usize) * SEARCH_HEADINGS + h)
    }

    fn heap_push(&mut self, i: usize) {
        let mut k = self.heap_len;
        self.heap_len += 1;
        while k > 0 {
            let parent = (k - 1) / 2;
            let p = self.heap[parent] as usize;
            if self.nodes[p].f <= self.nodes[i].f {
                break;
            }
            self.heap[k] = p as u16;
            k = parent;
        }
        self.heap[k] = i as u16;
    }

    fn heap_pop(&mut self) -> Option<usize> {
        if self.heap_len == 0 {
            return None;
        }
        let top = self.heap[0] as usize;
        self.heap_len -= 1;
        if self.heap_len > 0 {
            let last = self.heap[self.heap_len] as usize;
            let mut k = 0;
            loop {
                let mut child = 2 * k + 1;
                if child >= self.heap_len {
                    break;
                }
                if child + 1 < self.heap_len
                    && self.nodes[self.heap[child + 1] as usize].f
                        < self.nodes[self.heap[child] as usize].f
                {
                    child += 1;
                }
                let c = self.heap[child] as usize;
                if self.nodes[c].f >= self.nodes[last].f {
                    break;
                }
                self.heap[k] = c as u16;
                k = child;
            }
            self.heap[k] = last as u16;
        }
        Some(top)
    }

    /// Adds a node unless its key holds a cheaper one; returns false when full.
    fn add(&mut self, node: Node) -> bool {
        let Some(key) = self.key(f64::from(node.x), f64::from(node.y), f64::from(node.theta))
        else {
            return true;
        };
        if self.stamp[key] == self.generation && self.nodes[self.node_of[key] as usize].g <= node.g
        {
            return true;
        }
        if self.count >= self.nodes.len() {
            return false;
        }
        let i = self.count;
        self.count += 1;
        self.nodes[i] = node;
        self.stamp[key] = self.generation;
        self.node_of[key] = i as u16;
        self.heap_push(i);
        true
    }

    /// Ends the search at node `goal`: its path becomes the local path.
    fn finish(&mut self, goal: usize) {
        self.active = false;
        let mut n = 1;
        let mut i = goal;
        while i != 0 && n < SEARCH_NODES {
            i = self.nodes[i].parent as usize;
            n += 1;
        }
        let skip = n.saturating_sub(LOCAL_PATH);
        let len = n - skip;
        let mut i = goal;
        for k in (0..n).rev() {
            if k < len {
                let node = self.nodes[i];
                self.path[k] = Pose2 {
                    x: f64::from(node.x),
                    y: f64::from(node.y),
                    theta: f64::from(node.theta),
                };
            }
            i = self.nodes[i].parent as usize;
        }
        self.path_len = if len >= 2 { len } else { 0 };
        self.follow = 0;
    }
}

/// The sweep of the outline along one direction.
#[derive(Debug, Clone, Copy)]
struct Sweep {
    /// Free travel (m) of the outline grown by the margin, capped at the lookahead.
    free: f64,
    /// Smallest lateral clearance along the commit distance (m), capped at `clearance`.
    clear: f64,
    /// A point lies inside the outline turned to that direction.
    overlap: bool,
}

/// The motion chosen at a step.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Choice {
    /// Turn to this heading (R_A) and go straight.
    Direction(f64),
    /// Follow the first curvature (1/m), then the second, free for that length (m).
    Curve(f64, f64, f64),
    /// Back up straight.
    Back,
}

/// The navigation of OLMRA: a VFH+-style planner for the rectangular base, guided by a
/// navigation function.
#[derive(Debug, Clone)]
pub struct Navigator {
    position_tolerance: f64,
    heading_tolerance: f64,
    v_max: f64,
    omega_max: f64,
    a_max: f64,
    alpha_max: f64,
    clearance: f64,
    lookahead: f64,
    front: f64,
    rear: f64,
    half_width: f64,
    half_track: f64,
    wheel_v_max: f64,
    proximity_stop: f64,
    proximity_slow: f64,
    margin: f64,
    commit: f64,
    /// Radius of the outline's farthest corner from O_B (m).
    corner: f64,
    near_radius_sq: f64,
    /// Sector directions in R_B: (angle, cos, sin).
    sectors: [(f64, f64, f64); SECTORS],
    /// Check points on the outline (R_B).
    outline: [[f64; 2]; OUTLINE_POINTS],
    outline_len: usize,
    /// Discs that cover the outline: centres on the x axis of R_B, and radius (m).
    discs: [f64; DISCS],
    discs_len: usize,
    disc_radius: f64,
    /// Points within reach of a sweep (R_B), seen and remembered, filled at each step.
    near: Box<[[f64; 2]]>,
    near_len: usize,
    /// Obstacles around the base, kept while out of sight.
    map: LocalMap,
    /// The navigation function the base follows.
    plan: Wavefront,
    /// The local path along it, for the outline.
    search: LocalSearch,
    /// Time since `new` (s).
    clock: f64,
    target: Option<Pose2>,
    state: NavState,
    previous: Option<Choice>,
    turn_sign: f64,
    stalled: f64,
    v: f64,
    omega: f64,
}

impl Navigator {
    /// A navigator at rest, with the knowledge base's parameters (already validated, SI).
    /// Allocates its grids (a few hundred kB); [`step`](Self::step) never allocates.
    pub fn new(params: &NavigationParams, geometry: &BaseGeometry, safety: &SafetyLimits) -> Self {
        let margin = (HARD_MARGIN_FRACTION * safety.proximity_stop).min(params.clearance);
        let corner = geometry.outline_front.hypot(geometry.outline_half_width);
        // The working set holds a disc of reach: the lookahead is capped to keep it so.
        let lookahead = params.lookahead.min(LOOKAHEAD_MAX);
        let reach_x = geometry.outline_front + lookahead.max(RAY_LENGTH) + margin;
        let reach_y = geometry.outline_half_width + params.clearance.max(margin);
        let mut sectors = [(0.0, 1.0, 0.0); SECTORS];
        for (k, s) in sectors.iter_mut().enumerate() {
            let a = wrap_angle(k as f64 * TAU / SECTORS as f64);
            *s = (a, a.cos(), a.sin());
        }
        let (f, r, w) = (
            geometry.outline_front,
            geometry.outline_rear,
            geometry.outline_half_width,
        );
        let mut outline = [[0.0; 2]; OUTLINE_POINTS];
        let mut outline_len = 0;
        for (a, b) in [
            ([f, -w], [f, w]),
            ([f, w], [-r, w]),
            ([-r, w], [-r, -w]),
            ([-r, -w], [f, -w]),
        ] {
            let length = (b[0] - a[0]).hypot(b[1] - a[1]);
            let n = ((length / OUTLINE_STEP).ceil() as usize).max(1);
            for k in 0..n {
                if outline_len < OUTLINE_POINTS {
                    let t = k as f64 / n as f64;
                    outline[outline_len] = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
                    outline_len += 1;
                }
            }
        }
        // Discs of radius w + 2 cm covering the outline: each covers 2·a of its length.
        let disc_radius = w + 0.02;
        let a = (disc_radius * disc_radius - w * w).sqrt();
        let span = (f + r - 2.0 * a).max(0.0);
        let discs_len = ((span / (2.0 * a)).ceil() as usize + 1).min(DISCS);
        let mut discs = [0.0; DISCS];
        for (k, d) in discs.iter_mut().enumerate().take(discs_len) {
            *d = -r + a + span * k as f64 / (discs_len - 1).max(1) as f64;
        }
        Self {
            position_tolerance: params.position_tolerance,
            heading_tolerance: params.heading_tolerance,
            v_max: params.v_max,
            omega_max: params.omega_max,
            a_max: params.a_max,
            alpha_max: params.alpha_max,
            clearance: params.clearance,
            lookahead,
            front: f,
            rear: r,
            half_width: w,
            half_track: geometry.half_track,
            wheel_v_max: geometry.wheel_speed_max * geometry.wheel_radius,
            proximity_stop: safety.proximity_stop,
            proximity_slow: safety.proximity_slow.max(safety.proximity_stop),
            margin,
            commit: COMMIT_FRACTION * lookahead,
            corner: corner.max(geometry.outline_rear.hypot(w)),
            near_radius_sq: (reach_x * reach_x + reach_y * reach_y).max(corner * corner),
            sectors,
            outline,
            outline_len,
            discs,
            discs_len,
            disc_radius,
            near: filled([0.0, 0.0], NEAR_CAPACITY),
            near_len: 0,
            map: LocalMap::new(),
            plan: Wavefront::new(w + 0.5 * margin, w + params.clearance),
            search: LocalSearch::new(),
            clock: 0.0,
            target: None,
            state: NavState::Driving,
            previous: None,
            turn_sign: 0.0,
            stalled: 0.0,
            v: 0.0,
            omega: 0.0,
        }
    }

    /// Forgets the current target (state, plan, hysteresis, timers) so the next step starts
    /// a new one; the obstacles are kept. The last command stays the reference of the
    /// acceleration limits. A new target passed to [`step`](Self::step) resets by itself.
    pub fn reset(&mut self) {
        self.plan.reset();
        self.search.reset();
        self.target = None;
        self.state = NavState::Driving;
        self.previous = None;
        self.turn_sign = 0.0;
        self.stalled = 0.0;
    }

    /// Sets the velocity the acceleration limits start from (m/s, rad/s): the base's
    /// velocity when navigation takes over from another mode or after a stop.
    pub fn sync_velocity(&mut self, v: f64, omega: f64) {
        self.v = if v.is_finite() { v } else { 0.0 };
        self.omega = if omega.is_finite() { omega } else { 0.0 };
    }

    /// The state after the last step.
    pub fn state(&self) -> NavState {
        self.state
    }

    /// The hard margin (m) kept between the outline and obstacles by candidate motions and
    /// turns in place.
    pub fn margin(&self) -> f64 {
        self.margin
    }

    /// One cycle: the command towards `target` (in R_A) from `pose`, avoiding `obstacles`
    /// (in R_B at `pose`), `dt` (s) after the previous step. A `dt` that is not positive and
    /// finite repeats the last command; a pose or target that is not finite stops the base.
    pub fn step(
        &mut self,
        pose: Pose2,
        target: Pose2,
        obstacles: &ObstacleSet,
        dt: f64,
    ) -> NavCommand {
        if !(dt.is_finite() && dt > 0.0) {
            return self.last();
        }
        let finite = |p: Pose2| p.x.is_finite() && p.y.is_finite() && p.theta.is_finite();
        if !(finite(pose) && finite(target)) {
            self.state = NavState::Blocked;
            return self.output(0.0, 0.0, dt);
        }
        if self.target != Some(target) {
            self.reset();
            self.target = Some(target);
        }
        self.clock += dt;
        self.map.now_ms = (self.clock * 1e3) as u64 as u32;
        self.map.step = self.map.step.wrapping_add(1);
        self.map
            .insert(pose, obstacles, self.corner + self.clearance);
        if self.state == NavState::Reached {
            return self.output(0.0, 0.0, dt);
        }
        self.collect_near(pose, obstacles);
        // The planners' work per step follows the period: the same work per second.
        let share = (dt / BUDGET_PERIOD).clamp(0.2, 1.0);
        let plan_budget = ((PLAN_BUDGET as f64 * share) as usize).max(1);
        let search_budget = ((SEARCH_BUDGET as f64 * share) as usize).max(1);
        self.plan.advance(pose, target, &self.map, plan_budget);
        self.advance_search(pose, target, search_budget);

        let (c, s) = (pose.theta.cos(), pose.theta.sin());
        let (dx, dy) = (target.x - pose.x, target.y - pose.y);
        let (tx, ty) = (c * dx + s * dy, -s * dx + c * dy);
        let distance = dx.hypot(dy);
        let heading_error = wrap_angle(target.theta - pose.theta);
        if self.target_occupied(tx, ty, heading_error) {
            return self.hold(dt);
        }
        if self.state == NavState::Turning {
            if distance > self.position_tolerance {
                self.state = NavState::Driving;
                self.turn_sign = 0.0;
            }
        } else if distance <= ARRIVAL_FRACTION * self.position_tolerance {
            self.state = NavState::Turning;
        }
        let room = self.rotation_room();
        if self.state == NavState::Turning {
            self.turn(heading_error, room, dt)
        } else if distance < REVERSE_RADIUS && tx < 0.0 {
            self.reverse(tx, ty, distance, room, dt)
        } else if self.plan.unreachable(pose, target) {
            self.hold(dt)
        } else {
            self.drive(pose, target, (tx, ty), room, dt)
        }
    }

    /// The last command, with the current state.
    fn last(&self) -> NavCommand {
        NavCommand {
            v: self.v,
            omega: self.omega,
            state: self.state,
        }
    }

    /// Rate-limits the wanted velocities, stores and returns them.
    fn output(&mut self, v_want: f64, omega_want: f64, dt: f64) -> NavCommand {
        let dv = self.a_max * dt;
        let dw = self.alpha_max * dt;
        let v_want = v_want.clamp(-self.v_max, self.v_max);
        let omega_want = omega_want.clamp(-self.omega_max, self.omega_max);
        self.v += (v_want - self.v).clamp(-dv, dv);
        self.omega += (omega_want - self.omega).clamp(-dw, dw);
        self.last()
    }

    /// Stops; reports Blocked once stopped for longer than [`BLOCKED_DELAY`].
    fn hold(&mut self, dt: f64) -> NavCommand {
        self.stalled += dt;
        self.state = if self.stalled >= BLOCKED_DELAY {
            NavState::Blocked
        } else {
            NavState::Driving
        };
        self.turn_sign = 0.0;
        self.output(0.0, 0.0, dt)
    }

    /// Gathers the points that can matter to a sweep or a turn, in R_B: those seen now,
    /// exactly, and those the histogram grid remembers from earlier steps.
    fn collect_near(&mut self, pose: Pose2, obstacles: &ObstacleSet) {
        self.near_len = 0;
        for p in obstacles.points() {
            let (x, y) = (f64::from(p[0]), f64::from(p[1]));
            if x * x + y * y <= self.near_radius_sq {
                self.keep([x, y]);
            }
        }
        let (c, s) = (pose.theta.cos(), pose.theta.sin());
        let centre = LocalMap::world_cell(pose.x, pose.y);
        let reach = (self.near_radius_sq.sqrt() / GRID_CELL).ceil() as i64 + 1;
        for dy in -reach..=reach {
            for dx in -reach..=reach {
                let Some((w, seen)) = self.map.get([centre[0] + dx, centre[1] + dy]) else {
                    continue;
                };
                if seen {
                    continue; // seen now: already kept, exactly
                }
                let (x, y) = (w[0] - pose.x, w[1] - pose.y);
                let (bx, by) = (c * x + s * y, -s * x + c * y);
                if bx * bx + by * by <= self.near_radius_sq {
                    self.keep([bx, by]);
                }
            }
        }
    }

    /// Adds a point to the working set (its capacity holds a full disc of reach; a point
    /// beyond it would be dropped).
    fn keep(&mut self, p: [f64; 2]) {
        if self.near_len < self.near.len() {
            self.near[self.near_len] = p;
            self.near_len += 1;
        }
    }

    /// The points near the base.
    fn near(&self) -> &[[f64; 2]] {
        &self.near[..self.near_len]
    }

    /// Whether a point lies in the outline (grown by the margin) placed at the target,
    /// given in R_B by its position (tx, ty) and heading `dtheta`.
    fn target_occupied(&self, tx: f64, ty: f64, dtheta: f64) -> bool {
        let (c, s) = (dtheta.cos(), dtheta.sin());
        let m = self.margin;
        self.near().iter().any(|p| {
            let (px, py) = (p[0] - tx, p[1] - ty);
            let (a, b) = (c * px + s * py, -s * px + c * py);
            a >= -self.rear - m && a <= self.front + m && b.abs() <= self.half_width + m
        })
    }

    /// Sweeps the outline, turned to the direction (cos, sin) in R_B, straight ahead.
    /// `commit` is the distance over which the lateral clearance is measured.
    fn sweep(&self, c: f64, s: f64, commit: f64) -> Sweep {
        let mut out = Sweep {
            free: self.lookahead.max(RAY_LENGTH),
            clear: self.clearance,
            overlap: false,
        };
        for p in self.near() {
            let a = c * p[0] + s * p[1];
            if a < -self.rear {
                continue;
            }
            let e = (-s * p[0] + c * p[1]).abs() - self.half_width;
            if e >= self.clearance {
                continue;
            }
            if a <= self.front {
                if e < 0.0 {
                    out.overlap = true;
                } else {
                    out.clear = out.clear.min(e);
                }
                continue;
            }
            let ahead = a - self.front - self.margin;
            if e < self.margin {
                out.free = out.free.min(ahead.max(0.0));
            } else if ahead <= commit {
                out.clear = out.clear.min(e);
            }
        }
        out
    }

    /// Free travel backwards of the outline (m), capped at the lookahead.
    fn free_behind(&self) -> f64 {
        let mut free = self.lookahead;
        for p in self.near() {
            let behind = -p[0] - self.rear;
            if behind >= 0.0 && p[1].abs() < self.half_width + self.margin {
                free = free.min((behind - self.margin).max(0.0));
            }
        }
        free
    }

    /// How far the base can turn in place, counter-clockwise and clockwise (rad, up to 2π),
    /// before the outline grown by the margin touches a point.
    ///
    /// For a point at radius r and bearing β, the outline covers the bearings α (in R_B)
    /// where its boundary lies beyond r: the four arcs of the circle of radius r around the
    /// corners. Turning by t counter-clockwise moves the point to bearing β − t.
    fn rotation_room(&self) -> (f64, f64) {
        let m = self.margin;
        let (f, r, w) = (self.front + m, self.rear + m, self.half_width + m);
        let corner_sq = f.max(r).powi(2) + w * w;
        let (mut ccw, mut cw) = (TAU, TAU);
        for p in self.near() {
            let rho_sq = p[0] * p[0] + p[1] * p[1];
            if rho_sq >= corner_sq {
                continue;
            }
            let rho = rho_sq.sqrt();
            let beta = p[1].atan2(p[0]);
            let side = if rho <= w {
                FRAC_PI_2
            } else {
                (w / rho).asin()
            };
            let fore = if rho <= f { 0.0 } else { (f / rho).acos() };
            let aft = if rho <= r { 0.0 } else { (r / rho).acos() };
            let arcs = [
                (fore, side),
                (-side, -fore),
                (PI - side, PI - aft),
                (-PI + aft, -PI + side),
            ];
            for (lo, hi) in arcs {
                if lo > hi {
                    continue;
                }
                if beta >= lo && beta <= hi {
                    return (0.0, 0.0);
                }
                ccw = ccw.min((beta - hi).rem_euclid(TAU));
                cw = cw.min((lo - beta).rem_euclid(TAU));
            }
        }
        (ccw, cw)
    }

    /// The smallest distance from the outline at pose (x, y, θ) (R_A) to the obstacles of
    /// the plan's distance field (m), measured at the outline's check points.
    fn outline_clearance(&self, x: f64, y: f64, theta: f64) -> f64 {
        let centre = self.plan.clearance_at(x, y);
        if centre >= self.corner + self.clearance {
            return centre - self.corner; // the whole outline is that far at least
        }
        let (c, s) = (theta.cos(), theta.sin());
        // The discs that cover the outline give a lower bound (2 cm short beside the
        // outline, more ahead of and behind it): enough unless an obstacle is that close.
        let mut bound = f64::INFINITY;
        for d in &self.discs[..self.discs_len] {
            bound = bound.min(self.plan.clearance_at(x + c * d, y + s * d) - self.disc_radius);
        }
        if bound >= self.margin {
            return bound;
        }
        let mut d = f64::INFINITY;
        for p in &self.outline[..self.outline_len] {
            let (wx, wy) = (x + c * p[0] - s * p[1], y + s * p[0] + c * p[1]);
            d = d.min(self.plan.clearance_at(wx, wy));
        }
        d
    }

    /// Rolls out two arcs of curvature `k1` then `k2` from `pose`, `length` (m) in all.
    /// Returns the free length (m), the end pose of the free part, the smallest clearance
    /// along it, and how far the base could go on straight from that end (up to
    /// [`EXTENSION`]); `None` when the first arc is not free.
    fn rollout(
        &self,
        pose: Pose2,
        k1: f64,
        k2: f64,
        length: f64,
    ) -> Option<(f64, Pose2, f64, f64)> {
        let first = ARC_FIRST.min(0.5 * length);
        let steps = (length / ARC_STEP).ceil() as usize;
        let ds = length / steps as f64;
        let (mut p, mut clear, mut free) = (pose, f64::INFINITY, 0.0);
        for k in 1..=steps {
            let s = k as f64 * ds;
            let kappa = if s <= first + 1e-9 { k1 } else { k2 };
            let dth = kappa * ds;
            let mid = p.theta + 0.5 * dth;
            let next = Pose2 {
                x: p.x + ds * mid.cos(),
                y: p.y + ds * mid.sin(),
                theta: p.theta + dth,
            };
            let d = self.outline_clearance(next.x, next.y, next.theta);
            if d < self.margin {
                if s <= first + 1e-9 {
                    return None;
                }
                break;
            }
            clear = clear.min(d);
            free = s;
            p = next;
        }
        let on = if free >= length - 1e-9 {
            self.way_on(p)
        } else {
            0.0
        };
        Some((free, p, clear, on))
    }

    /// How far the base could go on straight from `end` (R_A), up to [`EXTENSION`] (m), on
    /// the distance field. A motion that ends facing a wall, or entering a narrow passage
    /// askew, is a dead end for a long outline.
    fn way_on(&self, end: Pose2) -> f64 {
        let (c, s) = (end.theta.cos(), end.theta.sin());
        let mut on = 0.0;
        while on < EXTENSION {
            let next = on + ARC_STEP;
            if self.outline_clearance(end.x + next * c, end.y + next * s, end.theta) < self.margin {
                break;
            }
            on = next;
        }
        on
    }

    /// Whether the outline, grown by the margin, stays clear of the points near the base
    /// along the first `free` (m) of the rollout of [`rollout`](Self::rollout) (arcs `k1`
    /// then `k2`, `length` in all), from the origin of R_B.
    fn rollout_exact(&self, k1: f64, k2: f64, length: f64, free: f64) -> bool {
        let first = ARC_FIRST.min(0.5 * length);
        let steps = (length / ARC_STEP).ceil() as usize;
        let ds = length / steps as f64;
        let m = self.margin;
        let (mut x, mut y, mut th) = (0.0f64, 0.0f64, 0.0f64);
        for k in 1..=steps {
            let s = k as f64 * ds;
            if s > free + 1e-9 {
                break;
            }
            let kappa = if s <= first + 1e-9 { k1 } else { k2 };
            let mid = th + 0.5 * kappa * ds;
            x += ds * mid.cos();
            y += ds * mid.sin();
            th += kappa * ds;
            let (c, s) = (th.cos(), th.sin());
            let hit = self.near().iter().any(|p| {
                let (px, py) = (p[0] - x, p[1] - y);
                let (a, b) = (c * px + s * py, -s * px + c * py);
                a >= -self.rear - m && a <= self.front + m && b.abs() <= self.half_width + m
            });
            if hit {
                return false;
            }
        }
        true
    }

    /// One step of the local search: starts one from `pose` when none is under way (and a
    /// navigation function is ready), else expands [`SEARCH_BUDGET`] nodes.
    fn advance_search(&mut self, pose: Pose2, target: Pose2, budget: usize) {
        if !self.plan.ready_valid {
            return;
        }
        if !self.search.active {
            let h = self.cost_to_go(pose.x, pose.y, target);
            if !h.is_finite() {
                return;
            }
            let sr = &mut self.search;
            sr.generation = sr.generation.wrapping_add(1).max(1);
            let half = (SEARCH_SIDE / 2) as i64;
            sr.origin = [
                (pose.x / SEARCH_CELL).floor() as i64 - half,
                (pose.y / SEARCH_CELL).floor() as i64 - half,
            ];
            sr.mark_corridor();
            sr.start = [pose.x, pose.y];
            sr.count = 0;
            sr.heap_len = 0;
            sr.goal_cost = h - SEARCH_HORIZON;
            sr.best = 0;
            sr.best_h = h;
            sr.active = true;
            sr.add(Node {
                x: pose.x as f32,
                y: pose.y as f32,
                theta: pose.theta as f32,
                g: 0.0,
                f: (SEARCH_GREED * h) as f32,
                parent: 0,
            });
            return;
        }
        let m = self.margin;
        for _ in 0..budget {
            let Some(i) = self.search.heap_pop() else {
                let best = self.search.best;
                self.search.finish(best);
                return;
            };
            let n = self.search.nodes[i];
            let (x, y, th) = (f64::from(n.x), f64::from(n.y), f64::from(n.theta));
            let h = f64::from(n.f - n.g) / SEARCH_GREED;
            let away = (x - self.search.start[0]).hypot(y - self.search.start[1]);
            if h <= self.search.goal_cost
                || (away >= SEARCH_REACH && h <= self.search.goal_cost + 0.5 * SEARCH_HORIZON)
                || (x - target.x).hypot(y - target.y) <= SEARCH_ARRIVAL
            {
                self.search.finish(i);
                return;
            }
            if h < self.search.best_h {
                self.search.best = i;
                self.search.best_h = h;
            }
            let mut next: FixedVec<(Pose2, f64), 8> = FixedVec::new();
            for kappa in SEARCH_CURVATURES {
                let mut p = Pose2 { x, y, theta: th };
                let mut clear = f64::INFINITY;
                for _ in 0..2 {
                    let ds = 0.5 * SEARCH_STEP;
                    let mid = p.theta + 0.5 * kappa * ds;
                    p = Pose2 {
                        x: p.x + ds * mid.cos(),
                        y: p.y + ds * mid.sin(),
                        theta: p.theta + kappa * ds,
                    };
                    clear = clear.min(self.outline_clearance(p.x, p.y, p.theta));
                }
                if clear >= m {
                    let pen = (1.0 - clear / self.clearance).max(0.0);
                    let g = SEARCH_STEP * (1.0 + W_CLEARANCE * pen)
                        + W_CURVE * kappa.abs() * SEARCH_STEP;
                    let _ = next.push((p, g));
                }
            }
            for sign in [1.0, -1.0] {
                let free = (1..=3).all(|k| {
                    let t = th + sign * SEARCH_TURN * f64::from(k) / 3.0;
                    self.outline_clearance(x, y, t) >= m
                });
                if free {
                    let p = Pose2 {
                        x,
                        y,
                        theta: th + sign * SEARCH_TURN,
                    };
                    let _ = next.push((p, W_TURN * SEARCH_TURN));
                }
            }
            for (p, step) in next {
                let h = self.cost_to_go(p.x, p.y, target);
                if !h.is_finite() {
                    continue;
                }
                let keep = if self.search.in_corridor(p.x, p.y) {
                    SEARCH_KEEP
                } else {
                    1.0
                };
                let g = n.g + (step * keep) as f32;
                let node = Node {
                    x: p.x as f32,
                    y: p.y as f32,
                    theta: wrap_angle(p.theta) as f32,
                    g,
                    f: g + (SEARCH_GREED * h) as f32,
                    parent: i as u16,
                };
                if !self.search.add(node) {
                    let best = self.search.best;
                    self.search.finish(best);
                    return;
                }
            }
        }
    }

    /// Where the local path leads the base: a heading to turn to in place (R_B, `true`), or
    /// a direction to drive towards (R_B, `false`), and the distance along the path to its
    /// next turn in place (m; +∞ if none); `None` without a path to follow.
    fn follow_path(&mut self, pose: Pose2) -> Option<(f64, bool, f64)> {
        let sr = &mut self.search;
        if sr.path_len < 2 {
            return None;
        }
        let dist = |p: &Pose2| (p.x - pose.x).hypot(p.y - pose.y);
        let same = |a: &Pose2, b: &Pose2| (a.x - b.x).hypot(a.y - b.y) < 0.01;
        let end = sr.path_len.min(sr.follow + 20);
        let (mut bi, mut bd) = (sr.follow, f64::INFINITY);
        for k in sr.follow..end {
            let d = dist(&sr.path[k]);
            if d < bd {
                (bi, bd) = (k, d);
            }
        }
        if bd > FOLLOW_DEVIATION {
            sr.path_len = 0;
            return None;
        }
        sr.follow = bi;
        // A turn in place on the path: the poses that follow at the same place.
        let mut j = bi;
        while j + 1 < sr.path_len && same(&sr.path[j + 1], &sr.path[bi]) {
            j += 1;
        }
        if j > bi {
            let e = wrap_angle(sr.path[j].theta - pose.theta);
            if e.abs() > 0.05 {
                return Some((e, true, 0.0));
            }
            sr.follow = j;
        }
        // The next turn in place, along the path.
        let mut to_turn = bd;
        let mut turn_found = false;
        for k in sr.follow..sr.path_len - 1 {
            if same(&sr.path[k], &sr.path[k + 1]) {
                turn_found = true;
                break;
            }
            let (a, b) = (&sr.path[k], &sr.path[k + 1]);
            to_turn += (a.x - b.x).hypot(a.y - b.y);
        }
        let to_turn = if turn_found { to_turn } else { f64::INFINITY };
        let mut k = sr.follow + 1;
        while k + 1 < sr.path_len && dist(&sr.path[k]) < FOLLOW_AHEAD {
            if same(&sr.path[k], &sr.path[k + 1]) {
                break; // aim at the place of the next turn in place
            }
            k += 1;
        }
        let p = sr.path[k.min(sr.path_len - 1)];
        let (c, s) = (pose.theta.cos(), pose.theta.sin());
        let (dx, dy) = (p.x - pose.x, p.y - pose.y);
        let (bx, by) = (c * dx + s * dy, -s * dx + c * dy);
        if bx.hypot(by) < 1e-3 {
            return None;
        }
        Some((by.atan2(bx), false, to_turn))
    }

    /// Cost to the target from (x, y) (R_A): the navigation function, or the straight
    /// distance before the first plan (and off its grid).
    fn cost_to_go(&self, x: f64, y: f64, target: Pose2) -> f64 {
        if self.plan.ready_valid {
            match self.plan.cost_at(x, y) {
                Some(c) => c,
                None if Wavefront::cell(self.plan.ready_origin, x, y).is_some() => f64::INFINITY,
                None => (x - target.x).hypot(y - target.y),
            }
        } else {
            (x - target.x).hypot(y - target.y)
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
    fn turn_in_place(&self, e: f64, room: (f64, f64)) -> f64 {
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

    /// Driving: evaluate the candidate motions, follow the best one. `local` is the target
    /// in R_B.
    fn drive(
        &mut self,
        pose: Pose2,
        target: Pose2,
        local: (f64, f64),
        room: (f64, f64),
        dt: f64,
    ) -> NavCommand {
        let distance = local.0.hypot(local.1);
        let phi_target = local.1.atan2(local.0);
        let commit = self.commit.min(distance);
        // Free run a direction needs: the stop from the current speed, or the target.
        let stop = self.v * self.v / (2.0 * PLAN_FRACTION * self.a_max) + self.proximity_stop;
        let needed = distance.min(stop.max(MIN_FREE));
        let ahead = self.sweep(1.0, 0.0, commit);
        if ahead.overlap {
            return self.hold(dt);
        }
        // Near the target, in sight: straight to it.
        if distance <= 2.0 * SEARCH_ARRIVAL {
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
                return self.output(v, omega, dt);
            }
        }
        let follow = if distance > SEARCH_ARRIVAL {
            self.follow_path(pose)
        } else {
            None
        };
        if let Some((phi, turn, to_turn)) = follow {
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
                return self.output(v, omega, dt);
            }
            self.search.path_len = 0;
        }
        let clearance_cost = |clear: f64| W_CLEARANCE * (1.0 - clear / self.clearance).max(0.0);
        let mut table: FixedVec<(f64, Choice), CANDIDATES> = FixedVec::new();
        let mut pending: FixedVec<(usize, Pose2), { SECTORS + 1 }> = FixedVec::new();

        // Directions: turn in place, then straight.
        for j in 0..=SECTORS {
            let (phi, c, s) = if j < SECTORS {
                self.sectors[j]
            } else {
                (phi_target, phi_target.cos(), phi_target.sin())
            };
            if (phi > 0.0 && room.0 < phi) || (phi < 0.0 && room.1 < -phi) {
                continue;
            }
            let sw = if j == 0 {
                ahead
            } else {
                self.sweep(c, s, commit)
            };
            if sw.overlap || sw.free < needed {
                continue;
            }
            let run = if j == SECTORS {
                sw.free.min(distance)
            } else {
                sw.free.min(RAY_LENGTH)
            };
            let heading = pose.theta + phi;
            let (ex, ey) = (pose.x + run * heading.cos(), pose.y + run * heading.sin());
            let at_target = j == SECTORS && run >= distance;
            // The dead-end term is first counted in full; the way on is looked at later,
            // only for the directions that could still win.
            let mut cost = if at_target {
                0.0
            } else {
                self.cost_to_go(ex, ey, target) + W_DEAD_END
            };
            cost += W_TURN * phi.abs() + clearance_cost(sw.clear);
            if let Some(Choice::Direction(h)) = self.previous {
                cost += W_PREVIOUS_DIRECTION * wrap_angle(heading - h).abs();
            }
            if !at_target && self.plan.ready_valid && run >= RAY_LENGTH - 1e-9 {
                let end = Pose2 {
                    x: ex,
                    y: ey,
                    theta: heading,
                };
                let _ = pending.push((table.len(), end));
            }
            let _ = table.push((cost, Choice::Direction(heading)));
        }

        // Trajectories: two arcs, the whole outline checked against the distance field.
        let length = (ARC_FIRST + ARC_SECOND)
            .min(distance + self.margin)
            .max(2.0 * ARC_STEP);
        if self.plan.ready_valid {
            for k1 in CURVATURES {
                for k2 in CURVATURES {
                    let Some((free, end, clear, on)) = self.rollout(pose, k1, k2, length) else {
                        continue;
                    };
                    let dead_end = if length < ARC_FIRST + ARC_SECOND {
                        0.0 // the target is near: it ends there
                    } else {
                        W_DEAD_END * (1.0 - on / EXTENSION)
                    };
                    let mut cost = self.cost_to_go(end.x, end.y, target)
                        + W_CURVE * (k1.abs() + k2.abs()) * 0.5 * free
                        + clearance_cost(clear)
                        + W_SHORT * (1.0 - free / length)
                        + dead_end;
                    if let Some(Choice::Curve(k, _, _)) = self.previous {
                        cost += W_PREVIOUS_CURVATURE * (k1 - k).abs();
                    }
                    let _ = table.push((cost, Choice::Curve(k1, k2, free)));
                }
            }
        }

        // Backing up, straight: the way out when the base has wedged itself.
        let behind = self.free_behind();
        if behind >= MIN_FREE {
            let run = behind.min(BACK_LENGTH);
            let (ex, ey) = (
                pose.x - run * pose.theta.cos(),
                pose.y - run * pose.theta.sin(),
            );
            let mut cost = self.cost_to_go(ex, ey, target) + W_BACK;
            if self.previous == Some(Choice::Back) {
                cost -= W_PREVIOUS_DIRECTION;
            }
            let _ = table.push((cost, Choice::Back));
        }

        // The way on of the directions that can still win, best first.
        let mut best = table.iter().map(|c| c.0).fold(f64::INFINITY, f64::min);
        pending.sort_unstable_by(|a, b| table[a.0].0.total_cmp(&table[b.0].0));
        for &(k, end) in &pending {
            if table[k].0 - W_DEAD_END >= best {
                break;
            }
            table[k].0 -= W_DEAD_END * self.way_on(end) / EXTENSION;
            best = best.min(table[k].0);
        }

        // The best candidate whose motion the exact points confirm (directions were swept
        // exactly; trajectories were checked on the distance field).
        let mut choice = None;
        for _ in 0..VERIFY_TRIES {
            let Some(k) = (0..table.len())
                .filter(|&k| table[k].0.is_finite())
                .min_by(|&a, &b| table[a].0.total_cmp(&table[b].0))
            else {
                break;
            };
            let c = table[k].1;
            let refuted = match c {
                Choice::Curve(k1, k2, free) => !self.rollout_exact(k1, k2, length, free),
                _ => false,
            };
            if refuted {
                table[k].0 = f64::INFINITY;
                continue;
            }
            choice = Some(c);
            break;
        }
        let Some(choice) = choice else {
            return self.hold(dt);
        };
        self.stalled = 0.0;
        self.state = NavState::Driving;
        self.previous = Some(choice);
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

    /// Close to a target behind the base: back up to it.
    fn reverse(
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
    fn turn(&mut self, e: f64, room: (f64, f64), dt: f64) -> NavCommand {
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

#[cfg(test)]
mod tests {
    use super::*;
    use rt_core::config::KnowledgeBase;

    /// Simulation step (s): the default 200 Hz cycle.
    const DT: f64 = 0.005;

    /// An axis-aligned box of the world (m).
    #[derive(Debug, Clone, Copy)]
    struct Aabb {
        x0: f64,
        y0: f64,
        x1: f64,
        y1: f64,
    }

    /// A box of size (sx, sy) centred at (cx, cy).
    fn cbox(cx: f64, cy: f64, sx: f64, sy: f64) -> Aabb {
        Aabb {
            x0: cx - sx / 2.0,
            y0: cy - sy / 2.0,
            x1: cx + sx / 2.0,
            y1: cy + sy / 2.0,
        }
    }

    /// A wall from (x0, y0) to (x1, y1), axis-aligned, 0.1 m thick outside the given line.
    fn wall(x0: f64, y0: f64, x1: f64, y1: f64) -> Aabb {
        Aabb {
            x0: x0.min(x1),
            y0: y0.min(y1),
            x1: x0.max(x1),
            y1: y0.max(y1),
        }
    }

    /// The world of a test: boxes, and how it is sensed.
    struct World {
        boxes: Vec<Aabb>,
    }

    impl World {
        /// Distance along the ray from `o` in the unit direction `d` to the first box, or
        /// `max`.
        fn ray(&self, o: [f64; 2], d: [f64; 2], max: f64) -> f64 {
            let mut best = max;
            for b in &self.boxes {
                let (mut t0, mut t1) = (0.0f64, best);
                let mut hit = true;
                for (o, d, lo, hi) in [(o[0], d[0], b.x0, b.x1), (o[1], d[1], b.y0, b.y1)] {
                    if d.abs() < 1e-12 {
                        if o < lo || o > hi {
                            hit = false;
                        }
                    } else {
                        let (a, c) = ((lo - o) / d, (hi - o) / d);
                        t0 = t0.max(a.min(c));
                        t1 = t1.min(a.max(c));
                    }
                }
                if hit && t0 <= t1 {
                    best = best.min(t0);
                }
            }
            best
        }

        /// Fills `set` with what the laser and the sonar belt see from `pose`, in R_B.
        fn sense(&self, kb: &KnowledgeBase, pose: Pose2, set: &mut ObstacleSet) {
            set.clear();
            let (c, s) = (pose.theta.cos(), pose.theta.sin());
            let to_world = |x: f64, y: f64| [pose.x + c * x - s * y, pose.y + s * x + c * y];
            let lz = &kb.laser;
            for i in 0..lz.beams {
                let a = lz.pose.heading - lz.fov / 2.0 + lz.fov * i as f64 / (lz.beams - 1) as f64;
                let o = to_world(lz.pose.x, lz.pose.y);
                let d = [(pose.theta + a).cos(), (pose.theta + a).sin()];
                let r = self.ray(o, d, lz.range_max);
                if r < lz.range_max && r >= lz.range_min {
                    set.push(lz.pose.x + r * a.cos(), lz.pose.y + r * a.sin());
                }
            }
            // Sonar: the nearest echo along the sensor's axis (a narrow-beam model: the
            // nearest echo of the whole cone, put on the axis, would invent points inside
            // a corridor).
            let so = &kb.sonar;
            for sensor in &so.sensors {
                let o = to_world(sensor.x, sensor.y);
                let a = pose.theta + sensor.heading;
                let r = self.ray(o, [a.cos(), a.sin()], so.range_max);
                if r < so.range_max {
                    let r = r.max(so.range_min);
                    set.push(
                        sensor.x + r * sensor.heading.cos(),
                        sensor.y + r * sensor.heading.sin(),
                    );
                }
            }
        }

        /// Smallest distance between the outline at `pose` and any box (0 on contact).
        fn clearance(&self, g: &BaseGeometry, pose: Pose2) -> f64 {
            let (c, s) = (pose.theta.cos(), pose.theta.sin());
            let corners = [
                (g.outline_front, g.outline_half_width),
                (-g.outline_rear, g.outline_half_width),
                (-g.outline_rear, -g.outline_half_width),
                (g.outline_front, -g.outline_half_width),
            ]
            .map(|(x, y)| [pose.x + c * x - s * y, pose.y + s * x + c * y]);
            let mut best = f64::INFINITY;
            for b in &self.boxes {
                // Separating axes: the box's and the outline's.
                let box_corners = [[b.x0, b.y0], [b.x1, b.y0], [b.x1, b.y1], [b.x0, b.y1]];
                let axes = [[1.0, 0.0], [0.0, 1.0], [c, s], [-s, c]];
                let separated = axes.iter().any(|ax| {
                    let proj = |p: &[f64; 2]| p[0] * ax[0] + p[1] * ax[1];
                    let (a0, a1) = corners
                        .iter()
                        .map(proj)
                        .fold((f64::MAX, f64::MIN), |m, v| (m.0.min(v), m.1.max(v)));
                    let (b0, b1) = box_corners
                        .iter()
                        .map(proj)
                        .fold((f64::MAX, f64::MIN), |m, v| (m.0.min(v), m.1.max(v)));
                    a1 < b0 || b1 < a0
                });
                if !separated {
                    return 0.0;
                }
                for p in corners {
                    let dx = (b.x0 - p[0]).max(p[0] - b.x1).max(0.0);
                    let dy = (b.y0 - p[1]).max(p[1] - b.y1).max(0.0);
                    best = best.min(dx.hypot(dy));
                }
                for p in box_corners {
                    let (x, y) = (p[0] - pose.x, p[1] - pose.y);
                    best = best.min(outline_distance(g, c * x + s * y, -s * x + c * y));
                }
            }
            best
        }
    }

    /// What a simulated run showed.
    #[derive(Debug)]
    struct Run {
        /// Time of the first Reached (s).
        reached: Option<f64>,
        /// Final pose and state.
        pose: Pose2,
        state: NavState,
        /// Smallest outline-to-box distance over the run (m).
        min_clearance: f64,
        /// Largest |Δv|/dt and |Δω|/dt (m/s², rad/s²), largest |v| and |ω|.
        max_accel: f64,
        max_alpha: f64,
        max_v: f64,
        max_omega: f64,
        /// Time spent Blocked (s).
        blocked: f64,
        /// When and where the closest approach happened.
        closest_at: (f64, Pose2),
        /// The trajectory (one pose per step).
        trace: Vec<Pose2>,
    }

    fn kb() -> KnowledgeBase {
        KnowledgeBase::embedded()
    }

    fn navigator(kb: &KnowledgeBase) -> Navigator {
        Navigator::new(&kb.navigation, &kb.base, &kb.safety)
    }

    fn deg(d: f64) -> f64 {
        d.to_radians()
    }

    /// Drives the unicycle from `start` to `target` for at most `t_max` seconds, sensing
    /// every `sense_every` steps (1 = every cycle). Stops 0.5 s after Reached.
    fn run(world: &World, start: Pose2, target: Pose2, t_max: f64, sense_every: usize) -> Run {
        run_in(&|_| world, start, target, t_max, sense_every)
    }

    /// [`run`] in a world that may change with time.
    fn run_in<'w>(
        world_at: &dyn Fn(f64) -> &'w World,
        start: Pose2,
        target: Pose2,
        t_max: f64,
        sense_every: usize,
    ) -> Run {
        let kb = kb();
        let world = world_at(0.0);
        let mut nav = navigator(&kb);
        let (mut scan, mut set) = (ObstacleSet::new(), ObstacleSet::new());
        let mut pose = start;
        let mut scan_pose = start;
        let mut out = Run {
            reached: None,
            pose,
            state: NavState::Driving,
            min_clearance: world.clearance(&kb.base, pose),
            max_accel: 0.0,
            max_alpha: 0.0,
            max_v: 0.0,
            max_omega: 0.0,
            blocked: 0.0,
            closest_at: (0.0, pose),
            trace: Vec::new(),
        };
        let (mut v, mut w) = (0.0, 0.0);
        let steps = (t_max / DT) as usize;
        for k in 0..steps {
            let world = world_at(k as f64 * DT);
            if k % sense_every == 0 {
                world.sense(&kb, pose, &mut scan);
                scan_pose = pose;
            }
            // Between scans, the last scan carried by odometry to the current pose.
            set.clone_from(&scan);
            set.carry(scan_pose, pose);
            let cmd = nav.step(pose, target, &set, DT);
            out.max_accel = out.max_accel.max((cmd.v - v).abs() / DT);
            out.max_alpha = out.max_alpha.max((cmd.omega - w).abs() / DT);
            out.max_v = out.max_v.max(cmd.v.abs());
            out.max_omega = out.max_omega.max(cmd.omega.abs());
            (v, w) = (cmd.v, cmd.omega);
            let mid = pose.theta + w * DT / 2.0;
            pose = Pose2 {
                x: pose.x + v * DT * mid.cos(),
                y: pose.y + v * DT * mid.sin(),
                theta: wrap_angle(pose.theta + w * DT),
            };
            out.trace.push(pose);
            let clear = world.clearance(&kb.base, pose);
            if clear < out.min_clearance {
                out.min_clearance = clear;
                out.closest_at = (k as f64 * DT, pose);
            }
            out.state = cmd.state;
            if cmd.state == NavState::Blocked {
                out.blocked += DT;
            }
            if cmd.state == NavState::Reached && out.reached.is_none() {
                out.reached = Some(k as f64 * DT);
            }
            if out.reached.is_some_and(|t| k as f64 * DT > t + 0.5) {
                break;
            }
        }
        out.pose = pose;
        out
    }

    /// Asserts that the run reached `target` within the configured tolerances, kept the
    /// limits, and stayed at least `clear` away from every box.
    fn assert_reached(run: &Run, target: Pose2, clear: f64) {
        let kb = kb();
        let n = &kb.navigation;
        let reached = run
            .reached
            .unwrap_or_else(|| panic!("not reached: {run:?}", run = Summary(run)));
        let d = (run.pose.x - target.x).hypot(run.pose.y - target.y);
        let e = wrap_angle(run.pose.theta - target.theta).abs();
        assert!(
            d <= n.position_tolerance,
            "position error {d} m after {reached} s"
        );
        assert!(
            e <= n.heading_tolerance,
            "heading error {} deg",
            e.to_degrees()
        );
        assert_eq!(run.state, NavState::Reached);
        assert!(
            run.min_clearance >= clear,
            "closest approach {} m",
            run.min_clearance
        );
        assert_limits(run);
    }

    fn assert_limits(run: &Run) {
        let n = &kb().navigation;
        assert!(
            run.max_accel <= n.a_max * (1.0 + 1e-9),
            "a {}",
            run.max_accel
        );
        assert!(
            run.max_alpha <= n.alpha_max * (1.0 + 1e-9),
            "alpha {}",
            run.max_alpha
        );
        assert!(run.max_v <= n.v_max * (1.0 + 1e-12), "v {}", run.max_v);
        assert!(
            run.max_omega <= n.omega_max * (1.0 + 1e-12),
            "omega {}",
            run.max_omega
        );
    }

    /// A short printable summary of a run (the trace is long).
    struct Summary<'a>(&'a Run);

    impl std::fmt::Debug for Summary<'_> {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            let r = self.0;
            write!(
                f,
                "reached {:?}, pose ({:.3}, {:.3}, {:.1}°), {:?}, closest {:.3} m at {:.2} s ({:.3}, {:.3}, {:.1}°), blocked {:.2} s",
                r.reached,
                r.pose.x,
                r.pose.y,
                r.pose.theta.to_degrees(),
                r.state,
                r.min_clearance,
                r.closest_at.0,
                r.closest_at.1.x,
                r.closest_at.1.y,
                r.closest_at.1.theta.to_degrees(),
                r.blocked
            )
        }
    }

    fn pose(x: f64, y: f64, theta_deg: f64) -> Pose2 {
        Pose2 {
            x,
            y,
            theta: deg(theta_deg),
        }
    }

    #[test]
    fn open_floor_reaches_target() {
        let world = World { boxes: vec![] };
        let target = pose(3.0, 1.0, 90.0);
        let r = run(&world, pose(0.0, 0.0, 0.0), target, 60.0, 1);
        eprintln!("open floor: {:?}", Summary(&r));
        assert_reached(&r, target, f64::INFINITY);
    }

    #[test]
    fn box_on_the_straight_line_is_bypassed() {
        let world = World {
            boxes: vec![cbox(2.5, 0.0, 0.5, 0.5)],
        };
        let target = pose(5.0, 0.0, 0.0);
        let r = run(&world, pose(0.0, 0.0, 0.0), target, 60.0, 1);
        eprintln!("box on the line: {:?}", Summary(&r));
        assert_reached(&r, target, 0.15);
        // Hysteresis: the base goes round on one side only.
        let beside: Vec<f64> = r
            .trace
            .iter()
            .filter(|p| (p.x - 2.5).abs() < 0.6)
            .map(|p| p.y)
            .collect();
        assert!(
            beside.iter().all(|y| *y > 0.05) || beside.iter().all(|y| *y < -0.05),
            "{beside:?}"
        );
    }

    #[test]
    fn corridor_with_a_box() {
        let world = World {
            boxes: vec![
                wall(-1.5, 1.2, 9.5, 1.3),
                wall(-1.5, -1.3, 9.5, -1.2),
                cbox(4.0, 0.0, 0.5, 0.5),
            ],
        };
        let target = pose(8.0, 0.0, 0.0);
        let r = run(&world, pose(0.0, 0.0, 0.0), target, 90.0, 1);
        eprintln!("corridor: {:?}", Summary(&r));
        assert_reached(&r, target, 0.05);
    }

    #[test]
    fn gap_between_two_boxes() {
        let world = World {
            boxes: vec![wall(2.3, 0.6, 2.7, 6.0), wall(2.3, -6.0, 2.7, -0.6)],
        };
        let target = pose(5.0, -1.0, 0.0);
        let r = run(&world, pose(0.0, 1.5, 0.0), target, 90.0, 1);
        eprintln!("gap: {:?}", Summary(&r));
        assert_reached(&r, target, 0.1);
    }

    #[test]
    fn cluttered_room() {
        let boxes = vec![
            cbox(2.2, 1.2, 0.6, 0.6),
            cbox(1.3, 3.4, 0.5, 0.8),
            cbox(3.6, 2.9, 0.7, 0.5),
            cbox(5.4, 1.6, 0.5, 0.5),
            cbox(2.9, 5.2, 0.6, 0.6),
            cbox(5.1, 4.5, 0.6, 0.7),
        ];
        for (i, a) in boxes.iter().enumerate() {
            for b in &boxes[i + 1..] {
                let gap = (a.x0 - b.x1)
                    .max(b.x0 - a.x1)
                    .max(0.0)
                    .hypot((a.y0 - b.y1).max(b.y0 - a.y1).max(0.0));
                assert!(gap >= 1.2, "{a:?} {b:?}: {gap}");
            }
        }
        let mut all = boxes.clone();
        all.extend([
            wall(-0.1, -0.1, 7.1, 0.0),
            wall(-0.1, 7.0, 7.1, 7.1),
            wall(-0.1, -0.1, 0.0, 7.1),
            wall(7.0, -0.1, 7.1, 7.1),
        ]);
        let world = World { boxes: all };
        for (start, target) in [
            (pose(0.8, 0.8, 0.0), pose(6.0, 6.0, 90.0)),
            (pose(6.2, 0.8, 180.0), pose(1.0, 6.0, -90.0)),
            (pose(0.8, 5.5, -45.0), pose(6.0, 3.0, 0.0)),
        ] {
            let r = run(&world, start, target, 120.0, 1);
            eprintln!("room {start:?} -> {target:?}: {:?}", Summary(&r));
            assert_reached(&r, target, 0.1);
        }
    }

    #[test]
    fn target_inside_an_obstacle_is_blocked() {
        let world = World {
            boxes: vec![cbox(3.0, 0.0, 0.8, 0.8)],
        };
        let target = pose(3.0, 0.0, 0.0);
        let r = run(&world, pose(0.0, 0.0, 0.0), target, 30.0, 1);
        eprintln!("target in a box: {:?}", Summary(&r));
        assert_eq!(r.state, NavState::Blocked);
        assert!(
            r.min_clearance > 0.1,
            "closest approach {}",
            r.min_clearance
        );
        assert_limits(&r);
    }

    #[test]
    fn scans_at_the_sensor_rate_carried_by_odometry() {
        // 25 Hz scans (every 8 cycles of 5 ms), carried to the current pose in between.
        let world = World {
            boxes: vec![
                wall(-1.5, 1.2, 9.5, 1.3),
                wall(-1.5, -1.3, 9.5, -1.2),
                cbox(4.0, 0.0, 0.5, 0.5),
            ],
        };
        let target = pose(8.0, 0.0, 0.0);
        let r = run(&world, pose(0.0, 0.0, 0.0), target, 90.0, 8);
        eprintln!("corridor, 25 Hz scans: {:?}", Summary(&r));
        assert_reached(&r, target, 0.03);
    }

    #[test]
    fn blocked_until_the_way_opens() {
        // A dead-end corridor closed by a door that opens after 8 s.
        let walls = vec![
            wall(-1.6, 1.2, 9.5, 1.3),
            wall(-1.6, -1.3, 9.5, -1.2),
            wall(-1.6, -1.3, -1.5, 1.3),
        ];
        let mut closed = walls.clone();
        closed.push(wall(3.0, -1.2, 3.2, 1.2));
        let (open, closed) = (World { boxes: walls }, World { boxes: closed });
        let target = pose(6.0, 0.0, 0.0);
        let world_at = |t: f64| if t < 8.0 { &closed } else { &open };
        let r = run_in(&world_at, pose(0.0, 0.0, 0.0), target, 60.0, 1);
        eprintln!("door: {:?}", Summary(&r));
        assert!(r.blocked > 1.0, "never reported Blocked: {:?}", Summary(&r));
        // The closed door was never touched, and the base went on once it opened.
        let before: f64 = r.trace[..(8.0 / DT) as usize]
            .iter()
            .map(|p| closed.clearance(&kb().base, *p))
            .fold(f64::INFINITY, f64::min);
        assert!(before > 0.06, "closest to the door {before}");
        assert_reached(&r, target, 0.1);
    }

    #[test]
    fn turns_in_place_the_long_way_round_an_obstacle() {
        // At the target position, a box by the front-left corner: turning +90° the short
        // way would hit it, −270° is free.
        let world = World {
            boxes: vec![wall(0.45, 0.45, 0.8, 0.8)],
        };
        let target = pose(0.0, 0.0, 90.0);
        let r = run(&world, pose(0.0, 0.0, 0.0), target, 30.0, 1);
        eprintln!("long way round: {:?}", Summary(&r));
        assert_reached(&r, target, 0.06);
        assert!(
            r.trace.iter().any(|p| p.theta < -1.0),
            "turned the short way"
        );
    }

    #[test]
    fn rotation_room_matches_a_brute_force_sweep() {
        let kb = kb();
        let mut nav = navigator(&kb);
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let (f, r, w, m) = (
            kb.base.outline_front,
            kb.base.outline_rear,
            kb.base.outline_half_width,
            nav.margin,
        );
        let inside = |x: f64, y: f64| x >= -r - m && x <= f + m && y.abs() <= w + m;
        for _ in 0..300 {
            let (x, y) = (2.0 * rnd() - 1.0, 2.0 * rnd() - 1.0);
            if inside(x, y) {
                continue;
            }
            nav.near[0] = [x, y];
            nav.near_len = 1;
            let (ccw, cw) = nav.rotation_room();
            // Brute force: the first angle, in 0.1 mrad steps, at which the point enters.
            let first = |sign: f64| {
                (1..=62_832)
                    .map(|k| f64::from(k) * 1e-4)
                    .find(|t| {
                        let a = -sign * t; // the point turns the other way in R_B
                        inside(a.cos() * x - a.sin() * y, a.sin() * x + a.cos() * y)
                    })
                    .unwrap_or(TAU)
            };
            assert!(
                (ccw - first(1.0)).abs() < 2e-4,
                "({x}, {y}): ccw {ccw} vs {}",
                first(1.0)
            );
            assert!(
                (cw - first(-1.0)).abs() < 2e-4,
                "({x}, {y}): cw {cw} vs {}",
                first(-1.0)
            );
        }
    }

    #[test]
    fn obstacle_set_capacity_and_distance() {
        let g = kb().base;
        let mut set = ObstacleSet::new();
        assert_eq!(set.nearest_to_outline(&g), f64::INFINITY);
        for k in 0..OBSTACLE_CAPACITY + 5 {
            set.push(2.0 + k as f64 * 1e-3, 0.0);
        }
        assert_eq!(set.len(), OBSTACLE_CAPACITY);
        assert_eq!(set.dropped(), 5);
        assert!(!set.push(f64::NAN, 0.0));
        assert_eq!(set.dropped(), 6);
        set.clear();
        assert!(set.is_empty() && set.dropped() == 0);
        set.push(g.outline_front + 0.3, 0.0);
        assert!((set.nearest_to_outline(&g) - 0.3).abs() < 1e-6);
        set.push(0.0, -g.outline_half_width - 0.1);
        assert!((set.nearest_to_outline(&g) - 0.1).abs() < 1e-6);
        set.push(-g.outline_rear - 0.3, g.outline_half_width + 0.4);
        assert!((set.nearest_to_outline(&g) - 0.1).abs() < 1e-6);
        set.push(0.1, 0.1);
        assert_eq!(set.nearest_to_outline(&g), 0.0);
        // Carrying: the base moved 1 m forward and turned 90° left; a point 2 m ahead of
        // the old pose is 1 m ahead of the new one and now on its right.
        let mut set = ObstacleSet::new();
        set.push(2.0, 0.0);
        set.carry(pose(0.0, 0.0, 0.0), pose(1.0, 0.0, 90.0));
        let p = set.points()[0];
        assert!(
            (f64::from(p[0])).abs() < 1e-6 && (f64::from(p[1]) + 1.0).abs() < 1e-6,
            "{p:?}"
        );
    }

    #[test]
    fn inputs_that_are_not_finite_stop_the_base() {
        let kb = kb();
        let mut nav = navigator(&kb);
        let set = ObstacleSet::new();
        let target = pose(3.0, 0.0, 0.0);
        let mut cmd = NavCommand::default();
        for _ in 0..200 {
            cmd = nav.step(pose(0.0, 0.0, 0.0), target, &set, DT);
        }
        assert!(cmd.v > 0.2, "{cmd:?}");
        // A dt that is not positive repeats the last command.
        assert_eq!(nav.step(pose(0.0, 0.0, 0.0), target, &set, 0.0), cmd);
        assert_eq!(nav.step(pose(0.0, 0.0, 0.0), target, &set, f64::NAN), cmd);
        // A NaN pose: Blocked, decelerating within a_max.
        let bad = Pose2 {
            x: f64::NAN,
            ..Pose2::default()
        };
        let next = nav.step(bad, target, &set, DT);
        assert_eq!(next.state, NavState::Blocked);
        assert!(next.v < cmd.v && cmd.v - next.v <= kb.navigation.a_max * DT * (1.0 + 1e-9));
    }

    #[test]
    fn a_new_target_restarts_and_sync_sets_the_reference() {
        let kb = kb();
        let mut nav = navigator(&kb);
        let world = World { boxes: vec![] };
        let first = run(&world, pose(0.0, 0.0, 0.0), pose(1.0, 0.0, 0.0), 30.0, 1);
        assert_reached(&first, pose(1.0, 0.0, 0.0), f64::INFINITY);
        // Reached is latched for a target; another target starts again.
        let set = ObstacleSet::new();
        let mut state = NavState::Driving;
        for _ in 0..4000 {
            state = nav
                .step(pose(0.0, 0.0, 0.0), pose(0.0, 0.0, 0.0), &set, DT)
                .state;
        }
        assert_eq!(state, NavState::Reached);
        let cmd = nav.step(pose(0.0, 0.0, 0.0), pose(2.0, 0.0, 0.0), &set, DT);
        assert_eq!(cmd.state, NavState::Driving);
        // Taking over a moving base: the limits start from its velocity.
        nav.sync_velocity(0.4, 0.0);
        let cmd = nav.step(pose(0.0, 0.0, 0.0), pose(2.0, 0.0, 0.0), &set, DT);
        assert!(
            (cmd.v - 0.4).abs() <= kb.navigation.a_max * DT * (1.0 + 1e-9),
            "{cmd:?}"
        );
    }
}
