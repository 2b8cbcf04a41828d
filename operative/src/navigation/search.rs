//! The local search: a hybrid A* over (x, y, θ) that finds the way for the whole outline
//! some metres ahead on the navigation function, and the following of the path it finds.

use super::wavefront::Wavefront;
use super::{
    FOLLOW_AHEAD, FOLLOW_DEVIATION, NavCore, SEARCH_ARRIVAL, W_CLEARANCE, W_CURVE, W_TURN, filled,
};
use heapless::Vec as FixedVec;
use rt_core::odometry::{Pose2, wrap_angle};
use std::f64::consts::{PI, TAU};

/// Step of the local search between two nodes (m), and the curvatures it tries (1/m).
const SEARCH_STEP: f64 = 0.2;
const SEARCH_CURVATURES: [f64; 5] = [-2.0, -1.0, 0.0, 1.0, 2.0];
/// Turn in place of one search move (rad), checked every third of it.
const SEARCH_TURN: f64 = PI / 6.0;
/// Nodes of one local search.
const SEARCH_NODES: usize = 8192;
/// The search ends this far down the navigation function (m of path), or at the target.
const SEARCH_HORIZON: f64 = 3.5;
/// The search also ends this far from its start (m), on a way down the navigation function.
const SEARCH_REACH: f64 = 2.5;
/// Weight of the navigation function in the search (weighted A*: faster, nearly as good).
const SEARCH_GREED: f64 = 1.5;
/// Cost factor of the moves near the previous local path (hysteresis between searches).
const SEARCH_KEEP: f64 = 0.6;
/// Cells (m) and headings of the search's closed set, and cells per side of its window.
const SEARCH_CELL: f64 = 0.1;
const SEARCH_HEADINGS: usize = 16;
const SEARCH_SIDE: usize = 64;
/// Poses of a local path, at most.
pub(super) const LOCAL_PATH: usize = 96;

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
/// function (for a disc) cannot. Runs a budget of expansions per planning round.
#[derive(Debug, Clone)]
pub(super) struct LocalSearch {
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
    pub(super) path_len: usize,
    follow: usize,
    /// Cells of the window near the previous path: moves there cost less (hysteresis).
    corridor: Box<[bool]>,
    start: [f64; 2],
}

impl LocalSearch {
    /// No search under way, no path.
    pub(super) fn new() -> Self {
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

    /// Takes `path` (a planner's) as the path to follow, from its start.
    pub(super) fn adopt(&mut self, path: &[Pose2]) {
        let n = path.len().min(self.path.len());
        self.path[..n].copy_from_slice(&path[..n]);
        self.path_len = if n >= 2 { n } else { 0 };
        self.follow = 0;
    }

    /// The last path found (R_A).
    pub(super) fn path(&self) -> &[Pose2] {
        &self.path[..self.path_len]
    }

    /// Whether a search is under way.
    pub(super) fn active(&self) -> bool {
        self.active
    }

    /// Marks the window's cells within two cells of the current path.
    fn mark_corridor(&mut self) {
        self.corridor.fill(false);
        let n = SEARCH_SIDE as i64;
        for k in 0..self.path_len {
            let p = self.path[k];
            let cx = ((p.x / SEARCH_CELL).floor() as i64).saturating_sub(self.origin[0]);
            let cy = ((p.y / SEARCH_CELL).floor() as i64).saturating_sub(self.origin[1]);
            for dy in -2..=2 {
                for dx in -2..=2 {
                    let (x, y) = (cx.saturating_add(dx), cy.saturating_add(dy));
                    if x >= 0 && y >= 0 && x < n && y < n {
                        self.corridor[(y * n + x) as usize] = true;
                    }
                }
            }
        }
    }

    /// Whether (x, y) (R_A) lies near the previous path.
    fn in_corridor(&self, x: f64, y: f64) -> bool {
        let cx = ((x / SEARCH_CELL).floor() as i64).saturating_sub(self.origin[0]);
        let cy = ((y / SEARCH_CELL).floor() as i64).saturating_sub(self.origin[1]);
        let n = SEARCH_SIDE as i64;
        cx >= 0 && cy >= 0 && cx < n && cy < n && self.corridor[(cy * n + cx) as usize]
    }

    /// Drops the search under way and the path (new target).
    pub(super) fn reset(&mut self) {
        self.active = false;
        self.path_len = 0;
        self.follow = 0;
    }

    /// Closed-set key of a pose, if inside the window.
    fn key(&self, x: f64, y: f64, theta: f64) -> Option<usize> {
        let cx = ((x / SEARCH_CELL).floor() as i64).saturating_sub(self.origin[0]);
        let cy = ((y / SEARCH_CELL).floor() as i64).saturating_sub(self.origin[1]);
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

impl NavCore {
    /// One step of the local search: starts one from `pose` when none is under way (and a
    /// navigation function is ready), else expands `budget` nodes.
    pub(super) fn advance_search(&mut self, pose: Pose2, target: Pose2, budget: usize) {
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
                ((pose.x / SEARCH_CELL).floor() as i64).saturating_sub(half),
                ((pose.y / SEARCH_CELL).floor() as i64).saturating_sub(half),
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
    pub(super) fn follow_path(&mut self, pose: Pose2) -> Option<(f64, bool, f64)> {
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
    pub(super) fn cost_to_go(&self, x: f64, y: f64, target: Pose2) -> f64 {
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
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Poses however far are outside the search window, never an overflow.
    #[test]
    fn a_far_pose_is_outside_the_window() {
        let mut s = LocalSearch::new();
        s.origin = [-32, -32];
        assert_eq!(s.key(1e300, -1e300, 0.0), None);
        assert!(!s.in_corridor(-4.4e280, 1e58));
        s.path[0] = Pose2 {
            x: 1e300,
            y: -1e300,
            theta: 0.0,
        };
        s.path_len = 1;
        s.mark_corridor();
        assert!(!s.corridor.iter().any(|&c| c));
        assert!(s.key(0.0, 0.0, 0.0).is_some());
    }
}
