//! The world of the navigation tests: boxes seen by a simulated laser and sonar belt, a
//! unicycle driven through it by the navigator, and the checks of what a run showed.

use super::{NavState, Navigator};
use rt_core::config::{BaseGeometry, KnowledgeBase};
use rt_core::odometry::{Pose2, wrap_angle};
use rt_core::sensing::{ObstacleSet, outline_distance};

/// Simulation step (s): the default 200 Hz cycle.
pub(super) const DT: f64 = 0.005;

/// An axis-aligned box of the world (m).
#[derive(Debug, Clone, Copy)]
pub(super) struct Aabb {
    pub(super) x0: f64,
    pub(super) y0: f64,
    pub(super) x1: f64,
    pub(super) y1: f64,
}

/// A box of size (sx, sy) centred at (cx, cy).
pub(super) fn cbox(cx: f64, cy: f64, sx: f64, sy: f64) -> Aabb {
    Aabb {
        x0: cx - sx / 2.0,
        y0: cy - sy / 2.0,
        x1: cx + sx / 2.0,
        y1: cy + sy / 2.0,
    }
}

/// A wall from (x0, y0) to (x1, y1), axis-aligned, 0.1 m thick outside the given line.
pub(super) fn wall(x0: f64, y0: f64, x1: f64, y1: f64) -> Aabb {
    Aabb {
        x0: x0.min(x1),
        y0: y0.min(y1),
        x1: x0.max(x1),
        y1: y0.max(y1),
    }
}

/// The world of a test: boxes, and how it is sensed.
pub(super) struct World {
    pub(super) boxes: Vec<Aabb>,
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
    pub(super) fn clearance(&self, g: &BaseGeometry, pose: Pose2) -> f64 {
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
pub(super) struct Run {
    /// Time of the first Reached (s).
    reached: Option<f64>,
    /// Final pose and state.
    pose: Pose2,
    pub(super) state: NavState,
    /// Smallest outline-to-box distance over the run (m).
    pub(super) min_clearance: f64,
    /// Largest |Δv|/dt and |Δω|/dt (m/s², rad/s²), largest |v| and |ω|.
    max_accel: f64,
    max_alpha: f64,
    max_v: f64,
    max_omega: f64,
    /// Time spent Blocked (s).
    pub(super) blocked: f64,
    /// When and where the closest approach happened.
    closest_at: (f64, Pose2),
    /// The trajectory (one pose per step).
    pub(super) trace: Vec<Pose2>,
}

/// The embedded knowledge base.
pub(super) fn kb() -> KnowledgeBase {
    KnowledgeBase::embedded()
}

/// A navigator with the parameters of `kb`.
pub(super) fn navigator(kb: &KnowledgeBase) -> Navigator {
    Navigator::new(&kb.navigation, &kb.base, &kb.safety)
}

/// Degrees to radians.
fn deg(d: f64) -> f64 {
    d.to_radians()
}

/// Drives the unicycle from `start` to `target` for at most `t_max` seconds, sensing
/// every `sense_every` steps (1 = every cycle). Stops 0.5 s after Reached.
pub(super) fn run(
    world: &World,
    start: Pose2,
    target: Pose2,
    t_max: f64,
    sense_every: usize,
) -> Run {
    run_in(&|_| world, start, target, t_max, sense_every)
}

/// [`run`] in a world that may change with time.
pub(super) fn run_in<'w>(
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
pub(super) fn assert_reached(run: &Run, target: Pose2, clear: f64) {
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

/// Asserts that the run kept the acceleration and velocity limits.
pub(super) fn assert_limits(run: &Run) {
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
pub(super) struct Summary<'a>(pub(super) &'a Run);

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

/// A pose (m, m, degrees).
pub(super) fn pose(x: f64, y: f64, theta_deg: f64) -> Pose2 {
    Pose2 {
        x,
        y,
        theta: deg(theta_deg),
    }
}
