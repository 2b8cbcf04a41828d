//! Reactive avoidance on the exact points near the base (VFH+'s masked polar histogram):
//! the working set of points seen and remembered, the outline swept straight along a
//! direction, the room to turn in place, and the outline's clearance on the distance field.

use super::grid::LocalMap;
use super::plan::PlanOutput;
use super::{GRID_CELL, NavCore, RAY_LENGTH};
use rt_core::odometry::Pose2;
use rt_core::sensing::ObstacleSet;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// The sweep of the outline along one direction.
#[derive(Debug, Clone, Copy)]
pub(super) struct Sweep {
    /// Free travel (m) of the outline grown by the margin, capped at the lookahead.
    pub(super) free: f64,
    /// Smallest lateral clearance along the commit distance (m), capped at `clearance`.
    pub(super) clear: f64,
    /// A point lies inside the outline turned to that direction.
    pub(super) overlap: bool,
}

impl NavCore {
    /// Gathers the points that can matter to a sweep or a turn, in R_B: those seen now,
    /// exactly, and those the histogram grid remembers from earlier steps.
    pub(super) fn collect_near(&mut self, pose: Pose2, obstacles: &ObstacleSet) {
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

    /// The tracker's working set: the points seen now, exactly, and those of the planner's
    /// histogram grid (`plan`, R_A: remembered, and seen when it planned).
    pub(super) fn collect_near_tracked(
        &mut self,
        pose: Pose2,
        obstacles: &ObstacleSet,
        plan: Option<&PlanOutput>,
    ) {
        self.collect_seen(obstacles, self.near_radius_sq);
        let Some(plan) = plan else {
            return;
        };
        let (c, s) = (pose.theta.cos(), pose.theta.sin());
        for w in plan.points() {
            let (x, y) = (f64::from(w[0]) - pose.x, f64::from(w[1]) - pose.y);
            let (bx, by) = (c * x + s * y, -s * x + c * y);
            if bx * bx + by * by <= self.near_radius_sq {
                self.keep([bx, by]);
            }
        }
    }

    /// Starts the working set with the points seen now (R_B) within √`radius_sq` of O_B.
    pub(super) fn collect_seen(&mut self, obstacles: &ObstacleSet, radius_sq: f64) {
        self.near_len = 0;
        for p in obstacles.points() {
            let (x, y) = (f64::from(p[0]), f64::from(p[1]));
            if x * x + y * y <= radius_sq {
                self.keep([x, y]);
            }
        }
    }

    /// The points of the histogram grid within the working set's reach of `pose` (R_A),
    /// seen and remembered, into `out`; returns how many (at most its length).
    pub(super) fn grid_points(&self, pose: Pose2, out: &mut [[f32; 2]]) -> usize {
        let centre = LocalMap::world_cell(pose.x, pose.y);
        // The tracker may have moved by a plan's age: a margin of a few cells.
        let radius = self.near_radius_sq.sqrt() + 4.0 * GRID_CELL;
        let reach = (radius / GRID_CELL).ceil() as i64 + 1;
        let mut n = 0;
        for dy in -reach..=reach {
            for dx in -reach..=reach {
                let Some((w, _)) = self.map.get([centre[0] + dx, centre[1] + dy]) else {
                    continue;
                };
                let (x, y) = (w[0] - pose.x, w[1] - pose.y);
                if x * x + y * y <= radius * radius && n < out.len() {
                    out[n] = [w[0] as f32, w[1] as f32];
                    n += 1;
                }
            }
        }
        n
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
    pub(super) fn near(&self) -> &[[f64; 2]] {
        &self.near[..self.near_len]
    }

    /// Whether a point lies in the outline (grown by the margin) placed at the target,
    /// given in R_B by its position (tx, ty) and heading `dtheta`.
    pub(super) fn target_occupied(&self, tx: f64, ty: f64, dtheta: f64) -> bool {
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
    pub(super) fn sweep(&self, c: f64, s: f64, commit: f64) -> Sweep {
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
    pub(super) fn free_behind(&self) -> f64 {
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
    pub(super) fn rotation_room(&self) -> (f64, f64) {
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
    pub(super) fn outline_clearance(&self, x: f64, y: f64, theta: f64) -> f64 {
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
}
