//! The navigation function: a wavefront (Dijkstra) from the target over the histogram
//! grid, through obstacles grown by the outline's half width, built in phases over several
//! steps and swapped in when complete; and the distance field of its snapshot.

use super::grid::LocalMap;
use super::{GRID_CELL, GRID_CELLS, filled};
use rt_core::odometry::Pose2;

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
    /// Dijkstra expansion, a budget of cells per call.
    Expand,
}

/// The navigation function: the wavefront cost to the target of every cell of a window
/// centred on the base, and the distance from every cell to the nearest obstacle point.
#[derive(Debug, Clone)]
pub(super) struct Wavefront {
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
    pub(super) ready_origin: [i64; 2],
    /// Whether a round has completed since the last reset.
    pub(super) ready_valid: bool,
}

impl Wavefront {
    /// No plan yet; `block` and `soft` are the radii of the inflated and soft zones (m).
    pub(super) fn new(block: f64, soft: f64) -> Self {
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
    pub(super) fn reset(&mut self) {
        self.phase = Phase::Idle;
        self.ready_valid = false;
        self.path_len = 0;
    }

    /// One step of planning: starts a round from `pose`, `target` and the grid when idle,
    /// else advances the round by one phase or one budget of cells.
    pub(super) fn advance(&mut self, pose: Pose2, target: Pose2, map: &LocalMap, budget: usize) {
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

    /// A whole round at once, from `pose`, `target` and the grid: the planner's.
    pub(super) fn round(&mut self, pose: Pose2, target: Pose2, map: &LocalMap) {
        self.phase = Phase::Idle;
        self.advance(pose, target, map, 0);
        while self.phase != Phase::Idle {
            self.advance(pose, target, map, usize::MAX);
        }
    }

    /// The grid cell of a world position in a grid at `origin`, if inside; a position
    /// however far (a target 1e280 m away) is outside, never an overflow.
    pub(super) fn cell(origin: [i64; 2], x: f64, y: f64) -> Option<usize> {
        let cx = ((x / GRID_CELL).floor() as i64).saturating_sub(origin[0]);
        let cy = ((y / GRID_CELL).floor() as i64).saturating_sub(origin[1]);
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
        self.origin = [
            centre[0].saturating_sub(half),
            centre[1].saturating_sub(half),
        ];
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
    pub(super) fn unreachable(&self, pose: Pose2, target: Pose2) -> bool {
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
            (fx as i64).saturating_sub(self.ready_origin[0]),
            (fy as i64).saturating_sub(self.ready_origin[1]),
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
    pub(super) fn cost_at(&self, x: f64, y: f64) -> Option<f64> {
        if !self.ready_valid {
            return None;
        }
        self.interpolate(|i| f64::from(self.ready[i]), x, y)
            .or_else(|| Self::cell(self.ready_origin, x, y).map(|i| f64::from(self.ready[i])))
            .filter(|c| c.is_finite())
    }

    /// Distance from (x, y) (R_A) to the nearest obstacle point of the plan's snapshot (m),
    /// interpolated bilinearly; +∞ off the grid.
    pub(super) fn clearance_at(&self, x: f64, y: f64) -> f64 {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A position however far (a fuzzed TARGET of 1e280 m reached the planner) is off the
    /// grid, never an arithmetic overflow in the RT cycle.
    #[test]
    fn a_far_position_is_off_the_grid() {
        for origin in [[-64, -64], [i64::MIN, i64::MAX], [i64::MAX, i64::MIN]] {
            for (x, y) in [
                (4.356e280, 1.255e58),
                (-1e300, 1e300),
                (f64::MAX, f64::MIN),
                (f64::NAN, 0.0),
            ] {
                let _ = Wavefront::cell(origin, x, y);
            }
        }
        assert_eq!(Wavefront::cell([-64, -64], 4.356e280, 0.0), None);
        assert_eq!(Wavefront::cell([-64, -64], -1e300, 0.0), None);
        assert_eq!(Wavefront::cell([-64, -64], 0.0, 0.0), Some(64 * 128 + 64));
        let mut w = Wavefront::new(0.1, 0.3);
        w.ready_origin = [i64::MIN + 1, i64::MAX - 1];
        assert_eq!(w.interpolate(|_| 0.0, 1e300, -1e300), None);
    }
}
