//! VFH+'s candidate motions, for when the local path is not free: the directions of the
//! masked polar histogram (turn in place, then straight), two-arc trajectories with the
//! outline checked along them, and backing up; each is costed on the navigation function,
//! and the best is confirmed on the exact points.

use super::drive::Course;
use super::{
    BACK_LENGTH, MIN_FREE, NavCore, RAY_LENGTH, SECTORS, W_BACK, W_CLEARANCE, W_CURVE, W_TURN,
};
use heapless::Vec as FixedVec;
use rt_core::odometry::{Pose2, wrap_angle};

/// Curvatures of the trajectory candidates (1/m).
const CURVATURES: [f64; 7] = [-1.5, -0.75, -0.3, 0.0, 0.3, 0.75, 1.5];
/// Lengths of the two arcs of a trajectory candidate (m).
const ARC_FIRST: f64 = 0.5;
const ARC_SECOND: f64 = 1.0;
/// Step along a trajectory candidate between two checks of the outline (m).
pub(super) const ARC_STEP: f64 = 0.1;
/// How far a trajectory's end must let the base go on straight (m), and the cost of an end
/// that does not (m of path, at zero).
const EXTENSION: f64 = 1.0;
const W_DEAD_END: f64 = 1.5;
/// Cost of a trajectory that is free for only part of its length (m of path, at zero).
const W_SHORT: f64 = 1.0;
/// Candidates of one step: the directions, the target's, the trajectories, backing up.
const CANDIDATES: usize = SECTORS + 1 + CURVATURES.len() * CURVATURES.len() + 1;
/// Trajectories checked exactly before one is followed, at most.
const VERIFY_TRIES: usize = 8;
/// Cost of leaving the previous direction (m per rad) or curvature (m per 1/m).
const W_PREVIOUS_DIRECTION: f64 = 0.3;
const W_PREVIOUS_CURVATURE: f64 = 0.2;

/// The motion chosen at a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Choice {
    /// Turn to this heading (R_A) and go straight.
    Direction(f64),
    /// Follow the first curvature (1/m), then the second, free for that length (m).
    Curve(f64, f64, f64),
    /// Back up straight.
    Back,
}

/// The candidates of one step: their cost (m of path) and motion.
type Table = FixedVec<(f64, Choice), CANDIDATES>;
/// The directions whose way on is looked at once all are costed: index in the table, and
/// the end of their straight run.
type Pending = FixedVec<(usize, Pose2), { SECTORS + 1 }>;

impl NavCore {
    /// The best candidate motion of a driving step whose local path is not free, and the
    /// free travel behind the base (m); `None` when no motion is admissible.
    pub(super) fn choose(
        &self,
        pose: Pose2,
        target: Pose2,
        course: &Course,
        room: (f64, f64),
    ) -> Option<(Choice, f64)> {
        let mut table = Table::new();
        let mut pending = Pending::new();
        self.direction_candidates(pose, target, course, room, &mut table, &mut pending);
        // Trajectories: two arcs, the whole outline checked against the distance field.
        let length = (ARC_FIRST + ARC_SECOND)
            .min(course.distance + self.margin)
            .max(2.0 * ARC_STEP);
        if self.plan.ready_valid {
            self.trajectory_candidates(pose, target, length, &mut table);
        }
        let behind = self.back_candidate(pose, target, &mut table);
        self.weigh_ways_on(&mut table, &mut pending);
        self.confirm(&mut table, length)
            .map(|choice| (choice, behind))
    }

    /// The cost of a clearance `clear` (m) below `clearance`.
    fn clearance_cost(&self, clear: f64) -> f64 {
        W_CLEARANCE * (1.0 - clear / self.clearance).max(0.0)
    }

    /// Directions: turn in place, then straight, along each sector and towards the target.
    /// Those that run their full length and could lead on are also put in `pending`.
    fn direction_candidates(
        &self,
        pose: Pose2,
        target: Pose2,
        course: &Course,
        room: (f64, f64),
        table: &mut Table,
        pending: &mut Pending,
    ) {
        let Course {
            distance,
            phi_target,
            commit,
            needed,
            ahead,
        } = *course;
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
            cost += W_TURN * phi.abs() + self.clearance_cost(sw.clear);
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
    }

    /// Trajectories: every pair of [`CURVATURES`], `length` (m) in all, checked on the
    /// distance field.
    fn trajectory_candidates(&self, pose: Pose2, target: Pose2, length: f64, table: &mut Table) {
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
                    + self.clearance_cost(clear)
                    + W_SHORT * (1.0 - free / length)
                    + dead_end;
                if let Some(Choice::Curve(k, _, _)) = self.previous {
                    cost += W_PREVIOUS_CURVATURE * (k1 - k).abs();
                }
                let _ = table.push((cost, Choice::Curve(k1, k2, free)));
            }
        }
    }

    /// Backing up, straight: the way out when the base has wedged itself. Returns the free
    /// travel behind the base (m).
    fn back_candidate(&self, pose: Pose2, target: Pose2, table: &mut Table) -> f64 {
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
        behind
    }

    /// The way on of the directions that can still win, best first: their dead-end term
    /// shrinks with how far the base could go on straight from their end.
    fn weigh_ways_on(&self, table: &mut Table, pending: &mut Pending) {
        let mut best = table.iter().map(|c| c.0).fold(f64::INFINITY, f64::min);
        pending.sort_unstable_by(|a, b| table[a.0].0.total_cmp(&table[b.0].0));
        for &(k, end) in pending.iter() {
            if table[k].0 - W_DEAD_END >= best {
                break;
            }
            table[k].0 -= W_DEAD_END * self.way_on(end) / EXTENSION;
            best = best.min(table[k].0);
        }
    }

    /// The best candidate whose motion the exact points confirm (directions were swept
    /// exactly; trajectories were checked on the distance field), trying at most
    /// [`VERIFY_TRIES`]; `length` (m) is that of the trajectories.
    fn confirm(&self, table: &mut Table, length: f64) -> Option<Choice> {
        for _ in 0..VERIFY_TRIES {
            let k = (0..table.len())
                .filter(|&k| table[k].0.is_finite())
                .min_by(|&a, &b| table[a].0.total_cmp(&table[b].0))?;
            let c = table[k].1;
            let refuted = match c {
                Choice::Curve(k1, k2, free) => !self.rollout_exact(k1, k2, length, free),
                _ => false,
            };
            if refuted {
                table[k].0 = f64::INFINITY;
                continue;
            }
            return Some(c);
        }
        None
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
}
