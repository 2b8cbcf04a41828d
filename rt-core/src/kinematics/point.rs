//! Position-only IKM for Cartesian targets (x, y, z) in R_M, and the workspace test
//! ("does (x, y, z) belong to the current workspace", paper §6.4, PLARA's Position
//! Calculation).
//!
//! # The rule that chooses the approach direction
//!
//! A point fixes 3 of the 6 pose coordinates. The solver picks the approach direction
//! a = z_E (the gripper points from the wrist centre to O_E along it), then q1..q5 follow
//! in closed form (W = p − d_eff·a, the q1..q3 sub-problem of [`super::ik`], then q4, q5
//! from a in the row-4 frame: u = R_4ᵀ·a = (cos θ5·sin θ6, −cos θ6, sin θ5·sin θ6)), and
//! the roll q6, which does not move O_E, stays at its current value clamped into its
//! limits. Directions are tried in this order, the first that has a solution within the
//! joint limits wins, and among its branches the one nearest the current configuration:
//!
//! 1. In the target's vertical plane (through z_M and the point; the x_M z_M plane for a
//!    point on z_M): straight down (a top-down grasp), then tilted by 1°, 2°, ... up to
//!    180°, outward (away from z_M) before inward at each tilt: the most top-down grasp
//!    the limits allow, on a 1° grid, through horizontal and beyond.
//! 2. Around: tilts of 10°, 20°, ... 180° from straight down, at azimuths 10°, 20°, ...
//!    170° either side of the target's plane (smaller tilt first, then the azimuth
//!    nearest the plane).
//!
//! If no direction of 1-2 has a solution within the limits, the point may still be
//! reachable through a thin set of directions (a joint near its limit, a point near the
//! workspace boundary). Existence is then settled in joint space:
//!
//! 3. A 3° grid over (q1, q5) within their limits, the limit lines included: for given q1
//!    and q5, q4 follows from the lateral offset of O_E from the arm plane
//!    (d2 + d_eff·sin θ5·sin θ6) and q3, q2 from a planar 2R, in closed form.
//! 4. Damped least-squares descents of |p − O_E(q)|, projected into the limits, from the
//!    8 least-violating candidates of 1-2, the best cell of the 8 best q1 columns of 3,
//!    the current configuration and 24 quasi-random configurations; a converged descent
//!    is solved again exactly as in 3.
//!
//! A returned solution is always verified (within the limits, DKM reproduces the point
//! to 1e-9 m), so a point is never reported reachable when it is not. The converse holds
//! up to the search: in tests, none of 10,000 random configurations and none of 60,000
//! with one, two or three joints on limits was missed. A point exactly where the
//! workspace shrinks to one configuration with three joints on their limits can be (one
//! such point is known). An unreachable point that passes the pre-check costs 1-3 ms.
//!
//! # The workspace test
//!
//! [`Ulm::workspace_test`] runs a cheap necessary pre-check first
//! ([`Ulm::workspace_precheck`]: height band and the distance from S = (0, 0, d1) between
//! the minimum and maximum reach spheres allowed by the limits of q2 and q3, see
//! [`ReachBounds`]), then the position-only IKM above.

use super::ik::{IkError, IkSolutions, check_config};
use super::search::UNREACHABLE;
use super::{Ulm, position};
use crate::frames::ARM_JOINTS;
use nalgebra::{Matrix4, Vector3};
use std::f64::consts::{FRAC_PI_2, TAU};

/// Necessary bounds of the workspace in R_M (m), from the geometry and the joint limits.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ReachBounds {
    /// Height of the centre S = (0, 0, d1) of the reach spheres.
    pub centre_z: f64,
    /// No point closer to S than this is reachable.
    pub r_min: f64,
    /// No point farther from S than this is reachable.
    pub r_max: f64,
    /// No point lower than this is reachable.
    pub z_min: f64,
    /// No point higher than this is reachable.
    pub z_max: f64,
}

/// Why a point is not in the workspace.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum WorkspaceError {
    /// The point has a NaN or infinite coordinate.
    #[error("non-finite point")]
    NonFinite,
    /// Pre-check: farther from the shoulder than the arm reaches.
    #[error("beyond the maximum reach")]
    BeyondMaxReach,
    /// Pre-check: closer to the shoulder than the joint limits allow.
    #[error("inside the minimum reach")]
    InsideMinReach,
    /// Pre-check: above or below every reachable height.
    #[error("outside the reachable height range")]
    OutsideHeightRange,
    /// Passed the pre-check, but no approach direction has a real solution.
    #[error("out of reach: no real solution")]
    OutOfReach,
    /// Real solutions exist, none within the joint limits.
    #[error("solutions exist, none within the joint limits")]
    OutsideJointLimits,
}

impl WorkspaceError {
    /// A short snake-case name of the reason (for logs and the `kin` tool).
    pub fn code(self) -> &'static str {
        match self {
            Self::NonFinite => "non_finite",
            Self::BeyondMaxReach => "beyond_max_reach",
            Self::InsideMinReach => "inside_min_reach",
            Self::OutsideHeightRange => "outside_height_range",
            Self::OutOfReach => "out_of_reach",
            Self::OutsideJointLimits => "outside_joint_limits",
        }
    }
}

/// The chosen solution of the position-only IKM.
#[derive(Debug, Clone, PartialEq)]
pub struct PointSolution {
    /// The chosen joint configuration (rad).
    pub q: [f64; ARM_JOINTS],
    /// The chosen pose ᴹT_E = DKM(q); its position is the target.
    pub pose: Matrix4<f64>,
    /// The approach direction z_E (unit, in R_M).
    pub approach: Vector3<f64>,
    /// Angle between the approach and straight down −z_M (rad): 0 is a top-down grasp.
    pub tilt: f64,
    /// Whether the approach lies in the target's vertical plane (rule step 1).
    pub in_plane: bool,
    /// Every 6-D solution of `pose` within the limits, nearest to the current first
    /// (contains `q`).
    pub solutions: IkSolutions,
}

/// (min, max) of sin x over [x0, x1].
fn sin_range(x0: f64, x1: f64) -> (f64, f64) {
    let (a, b) = (x0.sin(), x1.sin());
    let (mut lo, mut hi) = (a.min(b), a.max(b));
    // Interior maximum at π/2 + 2πk, minimum at −π/2 + 2πk.
    let has = |c: f64| ((x0 - c) / TAU).ceil() * TAU + c <= x1;
    if has(FRAC_PI_2) {
        hi = 1.0;
    }
    if has(-FRAC_PI_2) {
        lo = -1.0;
    }
    (lo, hi)
}

impl Ulm {
    /// The necessary bounds of the workspace (computed once by [`Ulm::new`]).
    pub fn reach_bounds(&self) -> ReachBounds {
        self.reach
    }

    /// Computes [`ReachBounds`] from the geometry and the limits of q2 and q3.
    pub(super) fn compute_reach_bounds(&self) -> ReachBounds {
        let (l1, d4) = (self.l1, self.d4);
        let t2 = (
            self.q_min[1] + self.offset[1],
            self.q_max[1] + self.offset[1],
        );
        let t4 = (
            self.q_min[2] + self.offset[2],
            self.q_max[2] + self.offset[2],
        );
        // |(ρ, h)|² = L1² + d4² + 2·L1·d4·sin(θ4 − φ1).
        let (s_lo, s_hi) = sin_range(t4.0 - self.phi1, t4.1 - self.phi1);
        let planar = |s: f64| (l1 * l1 + d4 * d4 + 2.0 * l1 * d4 * s).max(0.0);
        let d2s = self.d2 * self.d2;
        let r_max = (d2s + planar(s_hi)).sqrt() + self.d_eff;
        let r_min = ((d2s + planar(s_lo)).sqrt() - self.d_eff).max(0.0);
        // h = L1·sin(θ2 + φ1) − d4·cos(θ2 + θ4).
        let (u_lo, u_hi) = sin_range(t2.0 + self.phi1, t2.1 + self.phi1);
        let (c_lo, c_hi) = sin_range(t2.0 + t4.0 + FRAC_PI_2, t2.1 + t4.1 + FRAC_PI_2);
        ReachBounds {
            centre_z: self.d1,
            r_min,
            r_max,
            z_min: self.d1 + l1 * u_lo - d4 * c_hi - self.d_eff,
            z_max: self.d1 + l1 * u_hi - d4 * c_lo + self.d_eff,
        }
    }

    /// The cheap necessary pre-check of the workspace test: `Ok` does not mean reachable.
    pub fn workspace_precheck(&self, p: &Vector3<f64>) -> Result<(), WorkspaceError> {
        const MARGIN: f64 = 1e-9;
        if !p.iter().all(|x| x.is_finite()) {
            return Err(WorkspaceError::NonFinite);
        }
        let b = &self.reach;
        if p.z < b.z_min - MARGIN || p.z > b.z_max + MARGIN {
            return Err(WorkspaceError::OutsideHeightRange);
        }
        let r = (p - Vector3::new(0.0, 0.0, b.centre_z)).norm();
        if r > b.r_max + MARGIN {
            return Err(WorkspaceError::BeyondMaxReach);
        }
        if r < b.r_min - MARGIN {
            return Err(WorkspaceError::InsideMinReach);
        }
        Ok(())
    }

    /// The workspace test: whether some configuration within the joint limits puts O_E at
    /// `p` (R_M). Exact through the position-only IKM (see the [module doc](self)).
    pub fn workspace_test(&self, p: &Vector3<f64>) -> Result<(), WorkspaceError> {
        self.workspace_precheck(p)?;
        // Feasibility does not depend on the current configuration (it only picks q6 and
        // a singular q4 within their limits).
        match self.search(p, &[0.0; ARM_JOINTS]) {
            Ok(_) => Ok(()),
            Err(IkError::OutsideJointLimits) => Err(WorkspaceError::OutsideJointLimits),
            Err(_) => Err(WorkspaceError::OutOfReach),
        }
    }

    /// The position-only IKM: a configuration within the limits that puts O_E at `p`
    /// (R_M), the approach chosen by the rule of the [module doc](self).
    pub fn ikm_point(
        &self,
        p: &Vector3<f64>,
        current: &[f64; ARM_JOINTS],
    ) -> Result<PointSolution, IkError> {
        check_config(current)?;
        match self.workspace_precheck(p) {
            Err(WorkspaceError::NonFinite) => return Err(IkError::NonFinite),
            Err(_) => return Err(IkError::OutOfReach),
            Ok(()) => {}
        }
        let found = self.search(p, current)?;
        let pose = self.dkm(&found.q);
        let mut solutions = self.ikm(&pose, current).unwrap_or_default();
        if !solutions
            .iter()
            .any(|s| s.iter().zip(&found.q).all(|(a, b)| (a - b).abs() < 1e-7))
        {
            // Cannot happen short of rounding at a singularity; keep `q` in the list.
            if solutions.is_full() {
                solutions.pop();
            }
            let _ = solutions.push(found.q);
            super::ik::sort_by_distance(&mut solutions, current);
        }
        Ok(PointSolution {
            q: found.q,
            pose,
            approach: found.approach,
            tilt: (-found.approach.z).clamp(-1.0, 1.0).acos(),
            in_plane: found.in_plane,
            solutions,
        })
    }

    /// The position IKM for a given approach direction z_E (5-D): the solution within the
    /// limits nearest to `current`, q6 kept at its current value clamped into its limits.
    pub fn ikm_approach(
        &self,
        p: &Vector3<f64>,
        approach: &Vector3<f64>,
        current: &[f64; ARM_JOINTS],
    ) -> Result<[f64; ARM_JOINTS], IkError> {
        check_config(current)?;
        let n = approach.norm();
        if !p.iter().chain(approach.iter()).all(|x| x.is_finite()) || !n.is_finite() {
            return Err(IkError::NonFinite);
        }
        if n < 1e-12 {
            return Err(IkError::NotRigid);
        }
        let e = self.eval_direction(p, &(approach / n), current);
        match e.best {
            Some((q, _)) => Ok(q),
            None if e.violation >= UNREACHABLE => Err(IkError::OutOfReach),
            None => Err(IkError::OutsideJointLimits),
        }
    }
}

/// The position of O_E for `q` (convenience for callers of the position-only IKM).
impl Ulm {
    /// O_E in R_M for joint positions `q`.
    pub fn tool_point(&self, q: &[f64; ARM_JOINTS]) -> Vector3<f64> {
        position(&self.dkm(q))
    }
}
