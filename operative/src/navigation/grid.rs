//! The histogram grid (VFH's certainty grid): the obstacle points around the base, kept
//! in a window of cells aligned with R_A that scrolls with the base, remembered for a while
//! after they leave the sensors' view.

use super::{GRID_CELL, GRID_CELLS, MEMORY_TIME, filled};
use rt_core::odometry::Pose2;
use rt_core::sensing::ObstacleSet;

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
pub(super) struct LocalMap {
    cells: Box<[MapCell]>,
    /// The clock of the current step (ms, wrapping).
    pub(super) now_ms: u32,
    /// The current step's number (wrapping).
    pub(super) step: u32,
    memory_ms: u32,
}

impl LocalMap {
    /// An empty grid.
    pub(super) fn new() -> Self {
        Self {
            cells: filled(EMPTY_CELL, GRID_CELLS * GRID_CELLS),
            now_ms: 0,
            step: 0,
            memory_ms: (MEMORY_TIME * 1e3) as u32,
        }
    }

    /// World cell of a position in R_A.
    pub(super) fn world_cell(x: f64, y: f64) -> [i64; 2] {
        [
            (x / GRID_CELL).floor() as i64,
            (y / GRID_CELL).floor() as i64,
        ]
    }

    fn slot(c: [i64; 2]) -> usize {
        Self::slot_row(c[1]) + Self::slot_column(c[0])
    }

    /// The part of a cell's slot that its row `y` (world cell) gives; with
    /// [`LocalMap::slot_column`], for walking a window without a division per cell.
    pub(super) fn slot_row(y: i64) -> usize {
        let n = GRID_CELLS as i64;
        (y.rem_euclid(n) * n) as usize
    }

    /// The part of a cell's slot that its column `x` (world cell) gives.
    pub(super) fn slot_column(x: i64) -> usize {
        x.rem_euclid(GRID_CELLS as i64) as usize
    }

    /// The remembered point of world cell `c`, and whether it was seen at this step.
    pub(super) fn get(&self, c: [i64; 2]) -> Option<([f64; 2], bool)> {
        self.get_in(Self::slot(c), c)
    }

    /// [`LocalMap::get`] with the slot of `c` given (`slot_row(c[1]) + slot_column(c[0])`).
    pub(super) fn get_in(&self, slot: usize, c: [i64; 2]) -> Option<([f64; 2], bool)> {
        let cell = &self.cells[slot];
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
    pub(super) fn insert(&mut self, pose: Pose2, obstacles: &ObstacleSet, clear_from: f64) {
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
