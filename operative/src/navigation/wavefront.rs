//! The navigation function: the path cost to the target of every cell of a window anchored
//! in world cells, through obstacles grown by the outline's half width, repaired each round
//! where its inputs changed (incremental Dijkstra) instead of recomputed; and the distance
//! field of the round's snapshot.
//!
//! # Repair
//!
//! The field is the shortest path cost from a fixed set of roots (the target cell, or the
//! window's border seeded at the straight-line distance to a target off the window) over
//! the 8-connected cells, an edge costing its length times the mean of its two cells' costs
//! per metre. Between rounds the cell costs change where the occupancy or the path bias
//! changed; the field is repaired there with the fixed-root dynamic shortest-path algorithm
//! of Ramalingam & Reps (1996, "An incremental algorithm for a generalization of the
//! shortest-path problem", DynamicSWSF-FP), which is LPA* (Koenig, Likhachev & Furcy 2004,
//! "Lifelong Planning A*") without a heuristic and run until its queue is empty, as D* Lite
//! (Koenig & Likhachev 2002) does with the start fixed: each cell keeps its value `g` and a
//! one-step lookahead `rhs = min(seed, min over neighbours of g + edge)`; a changed edge
//! updates `rhs` at its ends, and only the inconsistent cells (`g ≠ rhs`) are expanded, in
//! order of `min(g, rhs)`: lowered ones settle as in Dijkstra, raised ones are reset and
//! re-derived from their neighbours. A round's work grows with the cells whose value
//! changes, not with the window. The fixed point is unique and is what Dijkstra computes:
//! the least over paths of the cost summed in f32 from the root (every edge is at least
//! 0.025 m, far above the rounding of any cost below ~10⁵ m), so a repaired field is bit
//! for bit the one a recomputation gives; the tests check it over long random sequences and
//! over lockstep runs ([`FieldMode::Verify`]).
//!
//! A whole recomputation (first round, new target, re-anchor, or a repair that spreads
//! over 1/8 of the window) is Dijkstra with a bucket queue (Dial 1969, "Algorithm 360:
//! shortest-path forest with topological ordering"): the buckets are half the shortest edge
//! wide, so any cell of the lowest bucket is final and the field is the heap's, bit for
//! bit; it costs about a third of a repair's expansion per cell (no decrease-key, no
//! comparisons). The repair's queue stays a heap (its keys rise as well as fall), 4-ary,
//! with each entry's key packed beside its cell. When changes lie upstream of most of the
//! window (a wall newly seen across the only way ahead: every cell behind it is raised and
//! lowered again), a repair gives up; after one that did, the next rounds recompute
//! directly (1, 2, 4, then 8 rounds, until a repair succeeds again): the same field, at the
//! recomputation's cost instead of a repair's cap plus it.
//!
//! Three parts of the former cost model (a window re-centred on the base every round, the
//! obstacle distance measured to the exact points, the bias along the path recomputed from
//! the base every round) changed something everywhere every round, and would have made a
//! repair a recomputation. They are replaced by equivalents that change only with the
//! scene:
//!
//! - **Anchored window.** The window ([`FIELD_CELLS`]², [`ANCHOR_SLACK`] cells wider on
//!   each side than the histogram grid) is fixed in world cells, and re-anchored (then
//!   recomputed whole) only when the base has moved more than [`ANCHOR_SLACK`] cells from
//!   its centre, or for a new target: the base always has at least the histogram grid's
//!   half width of field on every side, as with a window centred on it. The border seeds
//!   (a target off the window) only change when the window does.
//! - **Costs from cells.** The inflated and soft zones are measured (chamfer) from the
//!   centres of the occupied cells, not from the points in them: a point that moves inside
//!   its cell from one scan to the next (every wall point as the base drives) changes no
//!   cost. That moves the zones' edges by at most 0.7 of a cell; the navigation function is
//!   the guide of a disc, and the outline is still checked on the exact distance field
//!   ([`Wavefront::clearance_at`], from the points) by the local search and the tracker.
//! - **Path bias kept while followed.** The cells along the path cost [`PATH_BIAS`] of their
//!   cost (hysteresis round obstacles). The path is traced down the field from the base
//!   every round as before, but the marked cells change only when the new path leaves them
//!   (the route changed): while the base follows its path, the new path is a part of the
//!   old one and nothing changes; the cells the base has passed stay marked until the route
//!   changes or the window re-anchors.

use super::grid::LocalMap;
use super::{GRID_CELL, GRID_CELLS, filled};
use rt_core::odometry::Pose2;

/// The window re-anchors when the base is more than this many cells from its centre.
pub const ANCHOR_SLACK: usize = 16;
/// Cells per side of the navigation function's window.
pub const FIELD_CELLS: usize = GRID_CELLS + 2 * ANCHOR_SLACK;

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
/// The recomputation's buckets (m of path each): half the shortest edge (0.025 m: a cell's
/// length at the least cost per metre, [`PATH_BIAS`]), so that a key's rounding never
/// moves it past a whole edge; and how many (128 m of keys beyond the least root).
const BUCKET_WIDTH: f32 = 0.0125;
const BUCKETS: usize = 10_240;
/// Keys are bucketed only below this (m): there f32 rounds a key by under 0.001 m.
const BUCKET_BASE_MAX: f32 = 8_000.0;
/// A repair gives up and recomputes after expanding 1/this of the window's cells.
const REPAIR_CAP: usize = 4;
/// The back-off recomputes directly for at most this many rounds after repairs gave up.
const MAX_SKIPPED: u32 = 8;
/// Children per node of the queue's heap: 4 halves its depth, and a node's children share
/// a cache line.
const HEAP_ARITY: usize = 4;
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
/// The cells marked around each cell of the path: itself and its 4 neighbours.
const PATH_MARKS: [(i64, i64); 5] = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)];

/// How the planner computes the navigation function each round.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FieldMode {
    /// Repaired where its inputs changed (the default).
    #[default]
    Repair,
    /// Recomputed whole every round (the reference, for benches).
    Recompute,
    /// Repaired, then checked against a whole recomputation beside it (tests: slow).
    Verify,
}

/// What the last round of the navigation function did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FieldRound {
    /// Cells of the window.
    pub cells: usize,
    /// Cells whose cost or occupancy changed since the previous round.
    pub changed: usize,
    /// Cells taken from the queue (expanded) by the repair or the recomputation.
    pub expanded: usize,
    /// Whether the round recomputed the whole window (first round, new target, re-anchor,
    /// or [`FieldMode::Recompute`]).
    pub whole: bool,
    /// Whether the repair gave up (it had expanded 1/[`REPAIR_CAP`] of the window) and the
    /// round recomputed instead.
    pub gave_up: bool,
    /// Whether the round recomputed without trying a repair, the repairs before it having
    /// given up ([`FieldMode::Repair`]'s back-off).
    pub skipped: bool,
    /// [`FieldMode::Verify`]: cells whose repaired value differs from the recomputed one
    /// (bit for bit), this round.
    pub mismatches: usize,
    /// Wall time of the round (ns; the check of [`FieldMode::Verify`] not included).
    pub ns: u64,
}

/// What the rounds of the navigation function did since start (sums).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FieldTotals {
    /// Rounds computed.
    pub rounds: u64,
    /// Rounds that recomputed the whole window.
    pub whole: u64,
    /// Repairs that gave up and recomputed.
    pub gave_up: u64,
    /// Rounds that recomputed without trying a repair (the back-off).
    pub skipped: u64,
    /// Cells whose inputs changed, summed over the rounds.
    pub changed: u64,
    /// Cells expanded, summed over the rounds.
    pub expanded: u64,
    /// [`FieldMode::Verify`]: cells that differed from the recomputation, summed.
    pub mismatches: u64,
}

/// The navigation function: the path cost to the target of every cell of a window anchored
/// in world cells around the base, repaired each round, and the distance from every cell to
/// the nearest obstacle point.
#[derive(Debug, Clone)]
pub(super) struct Wavefront {
    /// Radius of the inflated zone and of the soft zone (m).
    block: f32,
    soft: f32,
    mode: FieldMode,
    /// World cell of window cell (0, 0), and the target the field leads to.
    origin: [i64; 2],
    target: [f64; 2],
    /// Chamfer distance to the nearest obstacle point (fifths of a cell): the clearance.
    dist: Box<[u16]>,
    /// Chamfer distance between cell centres to the nearest occupied cell (fifths).
    near: Box<[u16]>,
    /// Cells holding an obstacle point, as the field has them.
    occupied: Box<[bool]>,
    /// Cells holding an obstacle point in the snapshot of this round.
    seen: Box<[bool]>,
    /// Path cost per metre through each cell, from `near` and `bias`.
    step_cost: Box<[f32]>,
    /// The roots: cost of the cells the target seeds (m), +∞ elsewhere.
    seed: Box<[f32]>,
    /// Cost to the target (m of path): the field; and its one-step lookahead.
    g: Box<[f32]>,
    rhs: Box<[f32]>,
    /// The queue: a [`HEAP_ARITY`]-ary heap of the inconsistent cells' entries (key and
    /// cell, see [`Wavefront::entry`]), and each cell's slot in it.
    heap: Box<[u64]>,
    heap_len: usize,
    /// The recomputation's lazy queue (entries as in `heap`): room for every cell queued
    /// once per neighbour that lowers it, and once as a root.
    open: Box<[u64]>,
    /// The recomputation's bucket queue: each bucket's first entry, and the entries' cells
    /// and links (as many entries as the lazy queue has room for).
    bucket_head: Box<[u32]>,
    pool_cell: Box<[u32]>,
    pool_next: Box<[u32]>,
    slot: Box<[u32]>,
    /// Cells on or beside the path that is followed.
    bias: Box<[bool]>,
    /// That path, world cells from the base on (the marks' source).
    path: Box<[[i64; 2]]>,
    path_len: usize,
    /// The path traced this round.
    trace: Box<[[i64; 2]]>,
    /// Cells whose inputs changed this round.
    changed: Box<[u32]>,
    /// What the last round did.
    pub(super) last: FieldRound,
    /// What the rounds did since start.
    totals: FieldTotals,
    /// [`FieldMode::Verify`]: the recomputation beside the repair.
    shadow: Option<Box<Wavefront>>,
    /// Whether this round's repair gave up; the rounds the back-off still recomputes
    /// directly, and how many it will after the next repair that gives up.
    gave_up: bool,
    skip: u32,
    backoff: u32,
    /// World cell of window cell (0, 0) of the field.
    pub(super) ready_origin: [i64; 2],
    /// Whether a field exists for the current target (a round has run since the reset).
    pub(super) ready_valid: bool,
}

impl Wavefront {
    /// No plan yet; `block` and `soft` are the radii of the inflated and soft zones (m).
    pub(super) fn new(block: f64, soft: f64) -> Self {
        let n = FIELD_CELLS * FIELD_CELLS;
        Self {
            block: block as f32,
            soft: soft.max(block + GRID_CELL) as f32,
            mode: FieldMode::Repair,
            origin: [0, 0],
            target: [0.0, 0.0],
            dist: filled(u16::MAX, n),
            near: filled(u16::MAX, n),
            occupied: filled(false, n),
            seen: filled(false, n),
            step_cost: filled(1.0, n),
            seed: filled(f32::INFINITY, n),
            g: filled(f32::INFINITY, n),
            rhs: filled(f32::INFINITY, n),
            heap: filled(0, n),
            heap_len: 0,
            open: filled(0, 9 * n),
            bucket_head: filled(u32::MAX, BUCKETS),
            pool_cell: filled(0, 9 * n),
            pool_next: filled(0, 9 * n),
            slot: filled(u32::MAX, n),
            bias: filled(false, n),
            path: filled([0, 0], PATH_CAPACITY),
            path_len: 0,
            trace: filled([0, 0], PATH_CAPACITY),
            changed: filled(0, n),
            last: FieldRound::default(),
            totals: FieldTotals::default(),
            shadow: None,
            gave_up: false,
            skip: 0,
            backoff: 0,
            ready_origin: [0, 0],
            ready_valid: false,
        }
    }

    /// Sets how the rounds compute the field (allocates the recomputation beside it for
    /// [`FieldMode::Verify`]); the next round recomputes the whole window.
    pub(super) fn set_mode(&mut self, mode: FieldMode) {
        self.mode = mode;
        self.shadow = None;
        if mode == FieldMode::Verify {
            let mut shadow = Box::new(Self::new(f64::from(self.block), f64::from(self.soft)));
            shadow.mode = FieldMode::Recompute;
            self.shadow = Some(shadow);
        }
        self.reset();
    }

    /// Drops the plan (new target): the next round recomputes the whole window.
    pub(super) fn reset(&mut self) {
        self.ready_valid = false;
        self.path_len = 0;
        self.skip = 0;
        self.backoff = 0;
        if let Some(s) = self.shadow.as_mut() {
            s.reset();
        }
    }

    /// A round from `pose`, `target` and the grid: the snapshot of the grid, the field
    /// repaired where its inputs changed (or recomputed whole when the window re-anchors),
    /// the path traced down it for the next round's bias.
    pub(super) fn round(&mut self, pose: Pose2, target: Pose2, map: &LocalMap) {
        let started = std::time::Instant::now();
        let centre = LocalMap::world_cell(pose.x, pose.y);
        let half = (FIELD_CELLS / 2) as i64;
        let slack = ANCHOR_SLACK as i64;
        let off = |k: usize| centre[k].saturating_sub(self.origin[k].saturating_add(half));
        let reanchor = !self.ready_valid
            || self.target != [target.x, target.y]
            || off(0).abs() > slack
            || off(1).abs() > slack;
        if reanchor {
            self.anchor(centre, target);
        }
        let whole = reanchor || self.mode == FieldMode::Recompute;
        // The back-off: after repairs that gave up (changes upstream of most of the window,
        // as a wall newly seen ahead across the only way), recompute directly for 1, 2, 4,
        // then 8 rounds before trying again. Not when verifying: every round repairs there.
        let skipped = !whole && self.mode == FieldMode::Repair && self.skip > 0;
        self.skip = self.skip.saturating_sub(u32::from(skipped));
        self.snapshot(map);
        let changed = self.inputs(whole);
        self.gave_up = false;
        let expanded = if whole || skipped {
            self.recompute()
        } else {
            let expanded = self.repair(changed);
            if self.gave_up {
                self.backoff = (self.backoff * 2).clamp(1, MAX_SKIPPED);
                self.skip = self.backoff;
            } else {
                self.backoff = 0;
            }
            expanded
        };
        self.ready_origin = self.origin;
        self.ready_valid = true;
        self.last = FieldRound {
            cells: FIELD_CELLS * FIELD_CELLS,
            changed,
            expanded,
            whole,
            gave_up: self.gave_up,
            skipped,
            mismatches: 0,
            ns: 0,
        };
        self.record_path(pose);
        self.last.ns = started.elapsed().as_nanos() as u64;
        if let Some(mut shadow) = self.shadow.take() {
            shadow.round(pose, target, map);
            self.last.mismatches = self
                .g
                .iter()
                .zip(shadow.g.iter())
                .fold(0, |n, (a, b)| n + usize::from(a.to_bits() != b.to_bits()));
            self.shadow = Some(shadow);
        }
        let t = &mut self.totals;
        t.rounds += 1;
        t.whole += u64::from(whole);
        t.gave_up += u64::from(self.gave_up);
        t.skipped += u64::from(skipped);
        t.changed += changed as u64;
        t.expanded += expanded as u64;
        t.mismatches += self.last.mismatches as u64;
    }

    /// What the rounds did since start.
    pub(super) fn totals(&self) -> FieldTotals {
        self.totals
    }

    /// What the last round did.
    pub(super) fn last_round(&self) -> FieldRound {
        self.last
    }

    /// The grid cell of a world position in a window at `origin`, if inside; a position
    /// however far (a target 1e280 m away) is outside, never an overflow.
    pub(super) fn cell(origin: [i64; 2], x: f64, y: f64) -> Option<usize> {
        let cx = ((x / GRID_CELL).floor() as i64).saturating_sub(origin[0]);
        let cy = ((y / GRID_CELL).floor() as i64).saturating_sub(origin[1]);
        let n = FIELD_CELLS as i64;
        (cx >= 0 && cx < n && cy >= 0 && cy < n).then(|| (cy * n + cx) as usize)
    }

    /// World position of the centre of window cell `i` in a window at `origin`.
    fn centre(origin: [i64; 2], i: usize) -> [f64; 2] {
        let (cx, cy) = ((i % FIELD_CELLS) as i64, (i / FIELD_CELLS) as i64);
        [
            ((origin[0] + cx) as f64 + 0.5) * GRID_CELL,
            ((origin[1] + cy) as f64 + 0.5) * GRID_CELL,
        ]
    }

    /// Window cell of world cell `w`, if inside.
    fn index(&self, w: [i64; 2]) -> Option<usize> {
        let n = FIELD_CELLS as i64;
        let (x, y) = (w[0] - self.origin[0], w[1] - self.origin[1]);
        (x >= 0 && y >= 0 && x < n && y < n).then(|| (y * n + x) as usize)
    }

    /// Anchors the window on world cell `centre` for `target`: its roots, and the marks of
    /// the path kept from before (a re-anchor keeps the route's hysteresis).
    fn anchor(&mut self, centre: [i64; 2], target: Pose2) {
        let half = (FIELD_CELLS / 2) as i64;
        self.origin = [
            centre[0].saturating_sub(half),
            centre[1].saturating_sub(half),
        ];
        self.target = [target.x, target.y];
        self.seed.fill(f32::INFINITY);
        let (tx, ty) = (target.x, target.y);
        if let Some(i) = Self::cell(self.origin, tx, ty) {
            self.seed[i] = 0.0;
        } else {
            let n = FIELD_CELLS;
            for k in 0..4 * (n - 1) {
                let i = match k / (n - 1) {
                    0 => k,
                    1 => (k - (n - 1)) * n + n - 1,
                    2 => n * n - 1 - (k - 2 * (n - 1)),
                    _ => (n - 1 - (k - 3 * (n - 1))) * n,
                };
                let c = Self::centre(self.origin, i);
                self.seed[i] = (c[0] - tx).hypot(c[1] - ty) as f32;
            }
        }
        self.bias.fill(false);
        for k in 0..self.path_len {
            self.mark(self.path[k], true);
        }
    }

    /// Sets the marks of the bias around path cell `w`.
    fn mark(&mut self, w: [i64; 2], on: bool) {
        for (dx, dy) in PATH_MARKS {
            if let Some(i) = self.index([w[0] + dx, w[1] + dy]) {
                self.bias[i] = on;
            }
        }
    }

    /// The snapshot of the grid: the occupied cells, and the two distance fields.
    fn snapshot(&mut self, map: &LocalMap) {
        let mut columns = [0usize; FIELD_CELLS];
        for (x, c) in columns.iter_mut().enumerate() {
            *c = LocalMap::slot_column(self.origin[0] + x as i64);
        }
        for y in 0..FIELD_CELLS {
            let wy = self.origin[1] + y as i64;
            let row = LocalMap::slot_row(wy);
            for (x, &column) in columns.iter().enumerate() {
                let i = y * FIELD_CELLS + x;
                let hit = map.get_in(row + column, [self.origin[0] + x as i64, wy]);
                self.seen[i] = hit.is_some();
                self.near[i] = if hit.is_some() { 0 } else { u16::MAX };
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
        }
        for forward in [true, false] {
            chamfer_pass(&mut self.dist, forward);
            chamfer_pass(&mut self.near, forward);
        }
    }

    /// Path cost per metre through cell `i` of the snapshot.
    fn cell_cost(&self, i: usize) -> f32 {
        let d = f32::from(self.near[i]) / f32::from(CHAMFER_STRAIGHT) * GRID_CELL as f32;
        let k = if d < self.block {
            BLOCK_COST
        } else if d < self.soft {
            1.0 + SOFT_COST * (self.soft - d) / (self.soft - self.block)
        } else {
            1.0
        };
        if self.bias[i] { k * PATH_BIAS } else { k }
    }

    /// Takes the snapshot's costs and occupancy as the field's inputs; lists the cells
    /// that changed (all of them when `whole`) and returns how many.
    fn inputs(&mut self, whole: bool) -> usize {
        let mut changed = 0;
        for i in 0..FIELD_CELLS * FIELD_CELLS {
            let k = self.cell_cost(i);
            if whole
                || k.to_bits() != self.step_cost[i].to_bits()
                || self.seen[i] != self.occupied[i]
            {
                self.step_cost[i] = k;
                self.occupied[i] = self.seen[i];
                self.changed[changed] = i as u32;
                changed += 1;
            }
        }
        changed
    }

    /// Edge cost between two cells of costs per metre `a` and `b`, `len` cells apart (m).
    fn edge(len: f32, a: f32, b: f32) -> f32 {
        len * GRID_CELL as f32 * 0.5 * (a + b)
    }

    /// The neighbours of cell `i` inside the window: (cell, length in cells), and how many
    /// (8 inside the window; the offsets without a bounds check there, the common case).
    #[inline(always)]
    fn neighbours(i: usize) -> ([(usize, f32); 8], usize) {
        let n = FIELD_CELLS;
        let (x, y) = (i % n, i / n);
        let mut out = [(0, 0.0); 8];
        if x > 0 && y > 0 && x + 1 < n && y + 1 < n {
            for (o, &(dx, dy, len)) in out.iter_mut().zip(NEIGHBOURS.iter()) {
                let step = dy as isize * n as isize + dx as isize;
                *o = (i.wrapping_add_signed(step), len);
            }
            return (out, 8);
        }
        let mut count = 0;
        for &(dx, dy, len) in &NEIGHBOURS {
            let (vx, vy) = (x as i64 + i64::from(dx), y as i64 + i64::from(dy));
            if vx >= 0 && vy >= 0 && vx < n as i64 && vy < n as i64 {
                out[count] = ((vy as usize) * n + vx as usize, len);
                count += 1;
            }
        }
        (out, count)
    }

    /// The whole field from its inputs: every cell unknown, the roots queued, expanded in
    /// order (Dijkstra). The queue is a bucket queue (Dial's) for keys within
    /// [`BUCKETS`] × [`BUCKET_WIDTH`] of the least root, a lazy heap beyond (the inflated
    /// zones, a far target): a bucket is narrower than the shortest edge, so every cell of
    /// the lowest bucket is final whatever the order it is taken in, and the field is the
    /// one a heap gives, bit for bit (each cell's value is the least over its neighbours,
    /// all of them settled first when they lead to it). A cell lowered again is queued
    /// again; its older entries are skipped. Every cell ends consistent (`g = rhs`,
    /// nothing queued), as the repair expects. Returns the cells expanded.
    fn recompute(&mut self) -> usize {
        self.g.fill(f32::INFINITY);
        self.slot.fill(u32::MAX);
        self.heap_len = 0;
        self.bucket_head.fill(u32::MAX);
        let mut base = f32::INFINITY;
        for i in 0..FIELD_CELLS * FIELD_CELLS {
            self.rhs[i] = if self.occupied[i] {
                f32::INFINITY
            } else {
                self.seed[i]
            };
            base = base.min(self.rhs[i]);
        }
        // Buckets only where a key's rounding is far below a bucket (f32 keeps 2⁻²⁴ of it).
        let bucketed = base.is_finite() && base < BUCKET_BASE_MAX;
        let mut queue = Open {
            base: if bucketed { base } else { f32::INFINITY },
            next_free: 0,
            current: 0,
            heap_len: 0,
        };
        for i in 0..FIELD_CELLS * FIELD_CELLS {
            if self.rhs[i].is_finite() {
                self.open_push(&mut queue, self.rhs[i], i);
            }
        }
        let mut expanded = 0;
        while let Some((key, u)) = self.open_pop(&mut queue) {
            if self.g[u].is_finite() || key.to_bits() != self.rhs[u].to_bits() {
                continue; // settled already, or queued again at a lower key since
            }
            expanded += 1;
            self.g[u] = key;
            let ku = self.step_cost[u];
            let (near, count) = Self::neighbours(u);
            for &(v, len) in &near[..count] {
                if self.occupied[v] || self.g[v].is_finite() {
                    continue;
                }
                let c = key + Self::edge(len, ku, self.step_cost[v]);
                if c < self.rhs[v] {
                    self.rhs[v] = c;
                    self.open_push(&mut queue, c, v);
                }
            }
        }
        expanded
    }

    /// Queues cell `i` at `key` in the recomputation's queue.
    #[inline(always)]
    fn open_push(&mut self, q: &mut Open, key: f32, i: usize) {
        let offset = (key - q.base) * (1.0 / BUCKET_WIDTH);
        if offset >= 0.0 && offset < BUCKETS as f32 {
            let b = offset as usize;
            let p = q.next_free;
            q.next_free += 1;
            self.pool_cell[p] = i as u32;
            self.pool_next[p] = self.bucket_head[b];
            self.bucket_head[b] = p as u32;
        } else {
            heap_push(&mut self.open, &mut q.heap_len, entry(key, i));
        }
    }

    /// Takes a cell of the lowest bucket, or the least of the heap once the buckets are
    /// empty: (key, cell).
    #[inline(always)]
    fn open_pop(&mut self, q: &mut Open) -> Option<(f32, usize)> {
        while q.current < BUCKETS {
            let p = self.bucket_head[q.current];
            if p != u32::MAX {
                self.bucket_head[q.current] = self.pool_next[p as usize];
                let u = self.pool_cell[p as usize] as usize;
                // Its key is its lookahead, unless that was lowered to another bucket since
                // (then this entry is stale: NaN, skipped).
                let k = self.rhs[u];
                let b = ((k - q.base) * (1.0 / BUCKET_WIDTH)) as usize;
                return Some((if b == q.current { k } else { f32::NAN }, u));
            }
            q.current += 1;
        }
        heap_pop(&mut self.open, &mut q.heap_len).map(|e| (entry_key(e), entry_cell(e)))
    }

    /// Repairs the field after the `changed` cells' inputs changed: the lookahead of those
    /// cells and of their neighbours (the edges that changed) recomputed, then the
    /// inconsistent cells expanded. Returns the cells expanded.
    fn repair(&mut self, changed: usize) -> usize {
        for k in 0..changed {
            let c = self.changed[k] as usize;
            self.update(c);
            let (near, count) = Self::neighbours(c);
            for &(v, _) in &near[..count] {
                self.update(v);
            }
        }
        self.settle()
    }

    /// Recomputes the lookahead of cell `u` from its neighbours and its seed, and queues or
    /// unqueues it as it is inconsistent or not.
    fn update(&mut self, u: usize) {
        self.rhs[u] = if self.occupied[u] {
            f32::INFINITY
        } else {
            let ku = self.step_cost[u];
            let mut r = self.seed[u];
            let (near, count) = Self::neighbours(u);
            for &(v, len) in &near[..count] {
                if !self.occupied[v] {
                    r = r.min(self.g[v] + Self::edge(len, self.step_cost[v], ku));
                }
            }
            r
        };
        self.queue(u);
    }

    /// Puts cell `u` in the queue at key min(g, rhs) when inconsistent, else out of it.
    fn queue(&mut self, u: usize) {
        let consistent = self.g[u].to_bits() == self.rhs[u].to_bits();
        let queued = self.slot[u] != u32::MAX;
        match (consistent, queued) {
            (true, true) => self.remove(u),
            (false, true) => {
                let k = self.slot[u] as usize;
                self.heap[k] = self.entry(u);
                self.sift_up(k);
                self.sift_down(self.slot[u] as usize);
            }
            (false, false) => {
                let k = self.heap_len;
                self.heap[k] = self.entry(u);
                self.heap_len += 1;
                self.sift_up(k);
            }
            (true, false) => {}
        }
    }

    /// Expands the inconsistent cells in order of their key until none is left: a lowered
    /// cell takes its lookahead and lowers its neighbours'; a raised one is reset and its
    /// neighbours that it supported are re-derived. Each cell is expanded at most twice
    /// (once raised, once lowered), at about three times the cost of a recomputation's
    /// expansion (the bucket queue); a repair that has expanded 1/[`REPAIR_CAP`] of the
    /// window's cells (a raise spreading far, each of its cells expanded twice) is on its
    /// way to costing more than a recomputation, and recomputes instead (the same field): a
    /// round costs at most about 1.4 recomputations.
    fn settle(&mut self) -> usize {
        let cap = FIELD_CELLS * FIELD_CELLS / REPAIR_CAP;
        let mut expanded = 0;
        while let Some(u) = self.pop() {
            expanded += 1;
            if expanded > cap {
                self.gave_up = true;
                return expanded + self.recompute();
            }
            let ku = self.step_cost[u];
            if self.g[u] > self.rhs[u] {
                self.g[u] = self.rhs[u];
                let gu = self.g[u];
                let (near, count) = Self::neighbours(u);
                for &(v, len) in &near[..count] {
                    if self.occupied[v] {
                        continue;
                    }
                    let c = gu + Self::edge(len, ku, self.step_cost[v]);
                    if c < self.rhs[v] {
                        self.rhs[v] = c;
                        self.queue(v);
                    }
                }
            } else {
                let old = self.g[u];
                self.g[u] = f32::INFINITY;
                self.update(u);
                let (near, count) = Self::neighbours(u);
                for &(v, len) in &near[..count] {
                    if !self.occupied[v]
                        && self.rhs[v].to_bits()
                            == (old + Self::edge(len, ku, self.step_cost[v])).to_bits()
                    {
                        self.update(v);
                    }
                }
            }
        }
        expanded
    }

    /// The queue's entry of cell `i`: its key min(g, rhs) in the high half (a non-negative
    /// f32's bits order as its value), the cell in the low half (ties by cell).
    fn entry(&self, i: usize) -> u64 {
        entry(self.g[i].min(self.rhs[i]), i)
    }

    /// Writes entry `e` at position `k` of the heap.
    fn put(&mut self, k: usize, e: u64) {
        self.heap[k] = e;
        self.slot[entry_cell(e)] = k as u32;
    }

    fn sift_up(&mut self, mut k: usize) {
        let e = self.heap[k];
        while k > 0 {
            let parent = (k - 1) / HEAP_ARITY;
            let p = self.heap[parent];
            if p <= e {
                break;
            }
            self.put(k, p);
            k = parent;
        }
        self.put(k, e);
    }

    fn sift_down(&mut self, mut k: usize) {
        let e = self.heap[k];
        loop {
            let first = HEAP_ARITY * k + 1;
            if first >= self.heap_len {
                break;
            }
            let end = (first + HEAP_ARITY).min(self.heap_len);
            let (mut child, mut least) = (first, self.heap[first]);
            for c in first + 1..end {
                if self.heap[c] < least {
                    (child, least) = (c, self.heap[c]);
                }
            }
            if least >= e {
                break;
            }
            self.put(k, least);
            k = child;
        }
        self.put(k, e);
    }

    /// Takes queued cell `u` out of the queue.
    fn remove(&mut self, u: usize) {
        let k = self.slot[u] as usize;
        self.slot[u] = u32::MAX;
        self.heap_len -= 1;
        if k < self.heap_len {
            let last = self.heap[self.heap_len];
            self.put(k, last);
            self.sift_up(k);
            let at = self.slot[entry_cell(last)] as usize;
            self.sift_down(at);
        }
    }

    /// Takes the cell of least key.
    fn pop(&mut self) -> Option<usize> {
        if self.heap_len == 0 {
            return None;
        }
        let top = entry_cell(self.heap[0]);
        self.remove(top);
        Some(top)
    }

    /// Traces the path down the field from the base; when it leaves the marked cells (the
    /// route changed), it becomes the path the bias marks from the next round on.
    fn record_path(&mut self, pose: Pose2) {
        let mut len = 0;
        let mut inside = true;
        if let Some(mut i) = Self::cell(self.origin, pose.x, pose.y) {
            while len < self.trace.len() && self.g[i].is_finite() && self.g[i] > 0.0 {
                let w = [
                    self.origin[0] + (i % FIELD_CELLS) as i64,
                    self.origin[1] + (i / FIELD_CELLS) as i64,
                ];
                self.trace[len] = w;
                len += 1;
                inside &= self.bias[i];
                let mut best = i;
                let (near, count) = Self::neighbours(i);
                for &(v, _) in &near[..count] {
                    if self.g[v] < self.g[best] {
                        best = v;
                    }
                }
                if best == i {
                    break;
                }
                i = best;
            }
        }
        if inside && self.path_len > 0 {
            return;
        }
        for k in 0..self.path_len {
            self.mark(self.path[k], false);
        }
        self.path[..len].copy_from_slice(&self.trace[..len]);
        self.path_len = len;
        for k in 0..len {
            self.mark(self.path[k], true);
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
        let c = self.g[i];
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
        let n = FIELD_CELLS as i64;
        if cx < 0 || cy < 0 || cx + 1 >= n || cy + 1 >= n {
            return None;
        }
        let i = (cy * n + cx) as usize;
        let (a, b) = (gx - fx, gy - fy);
        let v = [
            field(i),
            field(i + 1),
            field(i + FIELD_CELLS),
            field(i + FIELD_CELLS + 1),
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
        self.interpolate(|i| f64::from(self.g[i]), x, y)
            .or_else(|| Self::cell(self.ready_origin, x, y).map(|i| f64::from(self.g[i])))
            .filter(|c| c.is_finite())
    }

    /// Distance from (x, y) (R_A) to the nearest obstacle point of the plan's snapshot (m),
    /// interpolated bilinearly; +∞ off the grid.
    pub(super) fn clearance_at(&self, x: f64, y: f64) -> f64 {
        let gx = x / GRID_CELL - 0.5 - self.ready_origin[0] as f64;
        let gy = y / GRID_CELL - 0.5 - self.ready_origin[1] as f64;
        let last = (FIELD_CELLS - 1) as f64;
        if !(gx >= 0.0 && gy >= 0.0 && gx < last && gy < last) {
            return f64::INFINITY;
        }
        // Truncation is the floor here: both are positive.
        let (cx, cy) = (gx as usize, gy as usize);
        let (a, b) = (gx - cx as f64, gy - cy as f64);
        let i = cy * FIELD_CELLS + cx;
        let d = &self.dist;
        let v = |k: usize| f64::from(d[k]);
        let low = v(i) + a * (v(i + 1) - v(i));
        let high = v(i + FIELD_CELLS) + a * (v(i + FIELD_CELLS + 1) - v(i + FIELD_CELLS));
        (low + b * (high - low)) * (GRID_CELL / f64::from(CHAMFER_STRAIGHT))
    }
}

/// The recomputation's queue position: the key of bucket 0, the next free entry, the
/// lowest bucket that may hold entries, and the heap's length.
struct Open {
    base: f32,
    next_free: usize,
    current: usize,
    heap_len: usize,
}

/// A queue entry: key `key` (non-negative: its bits order as its value) in the high half,
/// cell `i` in the low half (ties by cell).
fn entry(key: f32, i: usize) -> u64 {
    (u64::from(key.to_bits()) << 32) | i as u64
}

/// The key of a queue entry.
fn entry_key(e: u64) -> f32 {
    f32::from_bits((e >> 32) as u32)
}

/// The cell of a queue entry.
fn entry_cell(e: u64) -> usize {
    (e & u64::from(u32::MAX)) as usize
}

/// Pushes `e` on the [`HEAP_ARITY`]-ary min-heap `heap[..len]` (the recomputation's lazy
/// queue: no slots, a cell may be in it more than once).
fn heap_push(heap: &mut [u64], len: &mut usize, e: u64) {
    let mut k = *len;
    *len += 1;
    while k > 0 {
        let parent = (k - 1) / HEAP_ARITY;
        if heap[parent] <= e {
            break;
        }
        heap[k] = heap[parent];
        k = parent;
    }
    heap[k] = e;
}

/// Takes the least entry of the min-heap `heap[..len]`.
fn heap_pop(heap: &mut [u64], len: &mut usize) -> Option<u64> {
    if *len == 0 {
        return None;
    }
    let top = heap[0];
    *len -= 1;
    let e = heap[*len];
    let mut k = 0;
    loop {
        let first = HEAP_ARITY * k + 1;
        if first >= *len {
            break;
        }
        let end = (first + HEAP_ARITY).min(*len);
        let (mut child, mut least) = (first, heap[first]);
        for (c, &v) in heap.iter().enumerate().take(end).skip(first + 1) {
            if v < least {
                (child, least) = (c, v);
            }
        }
        if least >= e {
            break;
        }
        heap[k] = least;
        k = child;
    }
    heap[k] = e;
    Some(top)
}

/// One raster pass of the chamfer distance transform over a window's field: forward from
/// the top left (each cell from its left and upper neighbours), or backward from the
/// bottom right (from its right and lower ones), row by row.
fn chamfer_pass(d: &mut [u16], forward: bool) {
    let n = FIELD_CELLS;
    // Each row: first from the row before it (independent cells, vectorised), then along
    // the row (each cell from the one just done).
    let rows: &mut dyn Iterator<Item = usize> = if forward {
        &mut (0..n)
    } else {
        &mut (0..n).rev()
    };
    for y in rows {
        let row = if forward {
            if y > 0 {
                let (above, row) = d[(y - 1) * n..(y + 1) * n].split_at_mut(n);
                chamfer_from_row(row, above);
            }
            &mut d[y * n..(y + 1) * n]
        } else {
            if y + 1 < n {
                let (row, below) = d[y * n..(y + 2) * n].split_at_mut(n);
                chamfer_from_row(row, below);
            }
            &mut d[y * n..(y + 1) * n]
        };
        if forward {
            for x in 1..n {
                row[x] = chamfer_relax(row[x], row[x - 1], CHAMFER_STRAIGHT);
            }
        } else {
            for x in (0..n - 1).rev() {
                row[x] = chamfer_relax(row[x], row[x + 1], CHAMFER_STRAIGHT);
            }
        }
    }
}

/// A chamfer step: `a`, or `b` one step of weight `w` away if that is nearer.
fn chamfer_relax(a: u16, b: u16, w: u16) -> u16 {
    a.min(b.saturating_add(w))
}

/// Each cell of `row` from the three cells of the adjacent row `other` (straight and both
/// diagonals) that a raster pass has already done.
fn chamfer_from_row(row: &mut [u16], other: &[u16]) {
    let n = row.len();
    let (s, g) = (CHAMFER_STRAIGHT, CHAMFER_DIAGONAL);
    row[0] = chamfer_relax(chamfer_relax(row[0], other[0], s), other[1], g);
    row[n - 1] = chamfer_relax(chamfer_relax(row[n - 1], other[n - 1], s), other[n - 2], g);
    for x in 1..n - 1 {
        let v = chamfer_relax(row[x], other[x], s);
        let v = chamfer_relax(v, other[x - 1], g);
        row[x] = chamfer_relax(v, other[x + 1], g);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rt_core::sensing::ObstacleSet;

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
        let n = FIELD_CELLS;
        assert_eq!(Wavefront::cell([-64, -64], 4.356e280, 0.0), None);
        assert_eq!(Wavefront::cell([-64, -64], -1e300, 0.0), None);
        assert_eq!(Wavefront::cell([-64, -64], 0.0, 0.0), Some(64 * n + 64));
        let mut w = Wavefront::new(0.1, 0.3);
        w.ready_origin = [i64::MIN + 1, i64::MAX - 1];
        assert_eq!(w.interpolate(|_| 0.0, 1e300, -1e300), None);
    }

    /// The reference: Dijkstra from the roots over the field's inputs, written as the
    /// planner computed every round before the repair.
    fn dijkstra(w: &Wavefront) -> Vec<f32> {
        use std::cmp::Reverse;
        use std::collections::BinaryHeap;
        let cells = FIELD_CELLS * FIELD_CELLS;
        let mut cost = vec![f32::INFINITY; cells];
        let mut heap = BinaryHeap::new();
        for (i, c) in cost.iter_mut().enumerate() {
            if !w.occupied[i] && w.seed[i].is_finite() {
                *c = w.seed[i];
                heap.push((Reverse(w.seed[i].to_bits()), i));
            }
        }
        let n = FIELD_CELLS as i32;
        while let Some((Reverse(bits), u)) = heap.pop() {
            if bits != cost[u].to_bits() {
                continue; // a stale entry (non-negative f32 order is their bits' order)
            }
            let (ux, uy) = ((u % FIELD_CELLS) as i32, (u / FIELD_CELLS) as i32);
            let ku = w.step_cost[u];
            for (dx, dy, len) in NEIGHBOURS {
                let (vx, vy) = (ux + dx, uy + dy);
                if vx < 0 || vy < 0 || vx >= n || vy >= n {
                    continue;
                }
                let v = (vy * n + vx) as usize;
                if w.occupied[v] {
                    continue;
                }
                let c = cost[u] + len * GRID_CELL as f32 * 0.5 * (ku + w.step_cost[v]);
                if c < cost[v] {
                    cost[v] = c;
                    heap.push((Reverse(c.to_bits()), v));
                }
            }
        }
        cost
    }

    /// The reference chamfer pass, cell by cell with its bounds checked, as it was written
    /// before the row-wise one.
    fn chamfer_reference(d: &mut [u16], forward: bool) {
        let n = FIELD_CELLS as i64;
        let relax = |d: &mut [u16], i: usize, x: i64, y: i64, w: u16| {
            if x >= 0 && y >= 0 && x < n && y < n {
                let v = d[(y * n + x) as usize].saturating_add(w);
                if v < d[i] {
                    d[i] = v;
                }
            }
        };
        let (s, dd) = (CHAMFER_STRAIGHT, CHAMFER_DIAGONAL);
        for k in 0..(n * n) as usize {
            let i = if forward { k } else { (n * n) as usize - 1 - k };
            let (x, y) = (i as i64 % n, i as i64 / n);
            let f = if forward { -1 } else { 1 };
            relax(d, i, x + f, y, s);
            relax(d, i, x, y + f, s);
            relax(d, i, x - 1, y + f, dd);
            relax(d, i, x + 1, y + f, dd);
        }
    }

    /// The row-wise chamfer passes give the reference's distances, cell for cell, from
    /// seeds anywhere (borders and corners included).
    #[test]
    fn the_chamfer_passes_match_the_reference() {
        let mut rng = Rng(0x5eed);
        for round in 0..20 {
            let cells = FIELD_CELLS * FIELD_CELLS;
            let mut a = vec![u16::MAX; cells];
            let seeds = 1 + (rng.next() * 60.0) as usize;
            for k in 0..seeds {
                let i = match (round, k) {
                    (0, 0) => 0,
                    (0, 1) => cells - 1,
                    (1, 0) => FIELD_CELLS - 1,
                    (1, 1) => cells - FIELD_CELLS,
                    _ => (rng.next() * cells as f64) as usize % cells,
                };
                a[i] = (rng.next() * 4.0) as u16;
            }
            let mut b = a.clone();
            for forward in [true, false] {
                chamfer_pass(&mut a, forward);
                chamfer_reference(&mut b, forward);
            }
            assert_eq!(a, b, "round {round}");
        }
    }

    /// A small seeded generator (xorshift64*): the sequences are the same every run.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
        }
        fn range(&mut self, a: f64, b: f64) -> f64 {
            a + (b - a) * self.next()
        }
    }

    /// The back-off: a wall that comes and goes across the way between the base and the
    /// target changes the value of every cell behind it, so each repair gives up; after
    /// one, the next 1, 2, 4, then 8 rounds recompute directly, a repair that succeeds ends
    /// the back-off, and the field is a recomputation's after every round.
    #[test]
    fn repairs_that_give_up_back_off_to_recomputations() {
        let pose = Pose2::default();
        let target = Pose2 {
            x: 3.0,
            y: 0.0,
            theta: 0.0,
        };
        let mut wall = ObstacleSet::new();
        for k in 0..120 {
            wall.push(1.5, -3.0 + 0.05 * f64::from(k));
        }
        let mut map = LocalMap::new();
        let mut repaired = Wavefront::new(0.37, 0.59);
        let mut recomputed = Wavefront::new(0.37, 0.59);
        recomputed.set_mode(FieldMode::Recompute);
        let mut flags = Vec::new();
        for round in 0..52u32 {
            map.now_ms = map.now_ms.wrapping_add(50);
            map.step = map.step.wrapping_add(1);
            // Rounds 0-29: the wall in one round of two (forgotten in the other); 30-44:
            // none; from 45 on: the wall, to stay.
            if (round < 30 && round % 2 == 0) || round >= 45 {
                map.insert(pose, &wall, 0.6);
            } else if round < 45 {
                map.now_ms = map.now_ms.wrapping_add(9_000);
            }
            repaired.round(pose, target, &map);
            recomputed.round(pose, target, &map);
            let differ = repaired
                .g
                .iter()
                .zip(recomputed.g.iter())
                .filter(|(a, b)| a.to_bits() != b.to_bits())
                .count();
            assert_eq!(differ, 0, "round {round}: not the recomputed field");
            let last = repaired.last_round();
            flags.push((last.gave_up, last.skipped));
        }
        // The rounds skipped after each repair that gave up, in order.
        let mut runs = Vec::new();
        let mut k = 1;
        while k < flags.len() {
            if flags[k].0 {
                let skipped = flags[k + 1..].iter().take_while(|f| f.1).count();
                runs.push(skipped);
                k += skipped;
            }
            k += 1;
        }
        assert!(
            runs.len() >= 4,
            "repairs gave up {} times: {flags:?}",
            runs.len()
        );
        assert_eq!(&runs[..4], &[1, 2, 4, 8], "{flags:?}");
        // The back-off stays at 8 while the repairs give up.
        assert!(runs[4..runs.len() - 1].iter().all(|&r| r == 8), "{flags:?}");
        // With the wall gone, the repairs succeed (nothing changes) and end the back-off:
        // the wall coming back makes one repair give up, then one round recomputes.
        assert!(
            flags[38..45]
                .iter()
                .all(|&(gave_up, skipped)| !gave_up && !skipped),
            "{flags:?}"
        );
        assert_eq!(
            &flags[45..48],
            &[(true, false), (false, true), (false, false)]
        );
        assert_eq!(*runs.last().expect("runs"), 1);
        let totals = repaired.totals();
        assert_eq!(totals.skipped, runs.iter().sum::<usize>() as u64);
    }

    /// Over long random sequences of changes (boxes appearing, moving and vanishing, points
    /// forgotten with time or seen through, the base driving and jumping, targets in and
    /// off the window), the repaired field is, after every round, bit for bit the field a
    /// whole recomputation gives on the same inputs, and that recomputation is Dijkstra's.
    #[test]
    fn the_repaired_field_equals_a_recomputation_after_every_round() {
        let (mut repaired, mut rounds, mut changed_total) = (0, 0, 0);
        for seed in 1..=4u64 {
            let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ seed);
            let mut map = LocalMap::new();
            let mut w = Wavefront::new(0.37, 0.59);
            w.set_mode(FieldMode::Verify);
            let mut pose = Pose2::default();
            let mut target = Pose2 {
                x: 2.0,
                y: 1.0,
                theta: 0.0,
            };
            let mut boxes: Vec<[f64; 4]> = Vec::new();
            for round in 0..100u32 {
                map.now_ms = map.now_ms.wrapping_add(50);
                map.step = map.step.wrapping_add(1);
                let r = rng.next();
                if r < 0.03 {
                    // A new target, in or far off the window.
                    let far = if rng.next() < 0.5 { 2.5 } else { 30.0 };
                    target.x = pose.x + rng.range(-far, far);
                    target.y = pose.y + rng.range(-far, far);
                } else if r < 0.06 {
                    pose.x += rng.range(-1.5, 1.5); // a jump: the window re-anchors
                } else if r < 0.09 {
                    map.now_ms = map.now_ms.wrapping_add(9_000); // all forgotten
                }
                pose.x += rng.range(-0.02, 0.06);
                pose.y += rng.range(-0.03, 0.03);
                pose.theta = rng.range(-3.1, 3.1);
                if boxes.len() < 6 && rng.next() < 0.3 {
                    let (cx, cy) = (pose.x + rng.range(-2.8, 2.8), pose.y + rng.range(-2.8, 2.8));
                    boxes.push([cx, cy, rng.range(0.05, 0.8), rng.range(0.05, 0.8)]);
                }
                if !boxes.is_empty() && rng.next() < 0.15 {
                    let k = (rng.next() * boxes.len() as f64) as usize % boxes.len();
                    boxes.swap_remove(k);
                }
                for b in &mut boxes {
                    if rng.next() < 0.1 {
                        b[0] += rng.range(-0.1, 0.1);
                    }
                }
                let mut obstacles = ObstacleSet::new();
                let (c, s) = (pose.theta.cos(), pose.theta.sin());
                for b in &boxes {
                    let steps = ((b[2] + b[3]) / 0.03) as usize + 1;
                    for k in 0..steps {
                        let t = k as f64 / steps as f64;
                        for [x, y] in [
                            [b[0] - b[2] / 2.0 + t * b[2], b[1] - b[3] / 2.0],
                            [b[0] - b[2] / 2.0 + t * b[2], b[1] + b[3] / 2.0],
                            [b[0] - b[2] / 2.0, b[1] - b[3] / 2.0 + t * b[3]],
                            [b[0] + b[2] / 2.0, b[1] - b[3] / 2.0 + t * b[3]],
                        ] {
                            let jitter = 0.01 * (rng.next() - 0.5);
                            let (dx, dy) = (x - pose.x + jitter, y - pose.y);
                            obstacles.push(c * dx + s * dy, -s * dx + c * dy);
                        }
                    }
                }
                map.insert(pose, &obstacles, 0.6);
                w.round(pose, target, &map);
                let last = w.last_round();
                assert_eq!(
                    last.mismatches, 0,
                    "seed {seed} round {round}: the repaired field differs from a \
                     recomputation in {} cells ({last:?})",
                    last.mismatches
                );
                let reference = dijkstra(&w);
                let differ =
                    w.g.iter()
                        .zip(&reference)
                        .filter(|(a, b)| a.to_bits() != b.to_bits())
                        .count();
                assert_eq!(differ, 0, "seed {seed} round {round}: not Dijkstra's field");
                rounds += 1;
                if !last.whole {
                    repaired += 1;
                    changed_total += last.changed;
                }
            }
        }
        // The sequences exercised the repair, with changes.
        assert!(
            repaired > rounds / 2,
            "{repaired} of {rounds} rounds repaired"
        );
        assert!(changed_total > 1000, "{changed_total} cells changed");
    }
}
