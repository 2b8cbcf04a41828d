//! Plane geometry of the simulated world: oriented rectangles, ray casting, overlap and
//! distance tests.
//!
//! Every obstacle (a wall with its thickness, a box, a solid object) is an oriented
//! rectangle ([`Obb`]), and so is the base outline. Sensors cast rays against the
//! rectangles ([`Obb::ray`]); the base checks overlap ([`Obb::overlaps`]) and tracks its
//! clearance ([`Obb::distance`]). Everything is allocation-free and uses `f64` metres.

/// A point or vector of the plane (m).
pub type Vec2 = [f64; 2];

fn sub(a: Vec2, b: Vec2) -> Vec2 {
    [a[0] - b[0], a[1] - b[1]]
}

fn dot(a: Vec2, b: Vec2) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

/// An oriented rectangle: centre, unit x axis, half extents along its x and y axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obb {
    /// Centre (m).
    pub centre: Vec2,
    /// Unit vector of the rectangle's own x axis.
    pub axis: Vec2,
    /// Half length along the x axis and half width along the y axis (m).
    pub half: Vec2,
    /// Radius of the bounding circle (m), for a quick rejection.
    pub radius: f64,
}

impl Obb {
    /// A rectangle of full size `size` (m) centred at `centre`, rotated by `yaw` (rad).
    pub fn new(centre: Vec2, size: Vec2, yaw: f64) -> Self {
        let (s, c) = yaw.sin_cos();
        let half = [size[0] / 2.0, size[1] / 2.0];
        Self {
            centre,
            axis: [c, s],
            half,
            radius: half[0].hypot(half[1]),
        }
    }

    /// A wall from `a` to `b` (m) with its `thickness` (m); the ends are extended by half
    /// the thickness so that walls meeting at a corner close it.
    pub fn wall(a: Vec2, b: Vec2, thickness: f64) -> Self {
        let d = sub(b, a);
        let len = d[0].hypot(d[1]);
        let yaw = d[1].atan2(d[0]);
        let centre = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
        Self::new(centre, [len + thickness, thickness], yaw)
    }

    /// The rectangle `[x_min, x_max] × [−half_width, half_width]` of a body frame placed at
    /// (`x`, `y`, `theta`): the base outline at a pose.
    pub fn outline(x: f64, y: f64, theta: f64, front: f64, rear: f64, half_width: f64) -> Self {
        let (s, c) = theta.sin_cos();
        let off = (front - rear) / 2.0;
        Self::new(
            [x + off * c, y + off * s],
            [front + rear, 2.0 * half_width],
            theta,
        )
    }

    /// The unit y axis (x axis turned by +90°).
    fn axis_y(&self) -> Vec2 {
        [-self.axis[1], self.axis[0]]
    }

    /// The four corners, counter-clockwise.
    pub fn corners(&self) -> [Vec2; 4] {
        let (u, v) = (self.axis, self.axis_y());
        let (hx, hy) = (self.half[0], self.half[1]);
        let at = |sx: f64, sy: f64| {
            [
                self.centre[0] + sx * hx * u[0] + sy * hy * v[0],
                self.centre[1] + sx * hx * u[1] + sy * hy * v[1],
            ]
        };
        [at(1.0, 1.0), at(-1.0, 1.0), at(-1.0, -1.0), at(1.0, -1.0)]
    }

    /// The point in this rectangle's own frame.
    fn local(&self, p: Vec2) -> Vec2 {
        let d = sub(p, self.centre);
        [dot(d, self.axis), dot(d, self.axis_y())]
    }

    /// Whether the point lies inside or on the boundary.
    pub fn contains(&self, p: Vec2) -> bool {
        let l = self.local(p);
        l[0].abs() <= self.half[0] && l[1].abs() <= self.half[1]
    }

    /// Distance along the ray from `origin` in unit direction `dir` to the first point of
    /// the rectangle, `None` if the ray misses it; 0 when the origin is inside.
    pub fn ray(&self, origin: Vec2, dir: Vec2) -> Option<f64> {
        let o = self.local(origin);
        let d = [dot(dir, self.axis), dot(dir, self.axis_y())];
        let mut t0 = f64::NEG_INFINITY;
        let mut t1 = f64::INFINITY;
        for k in 0..2 {
            if d[k].abs() < 1e-15 {
                if o[k].abs() > self.half[k] {
                    return None;
                }
            } else {
                let a = (-self.half[k] - o[k]) / d[k];
                let b = (self.half[k] - o[k]) / d[k];
                let (a, b) = if a < b { (a, b) } else { (b, a) };
                t0 = t0.max(a);
                t1 = t1.min(b);
                if t0 > t1 {
                    return None;
                }
            }
        }
        if t1 < 0.0 { None } else { Some(t0.max(0.0)) }
    }

    /// Whether the two rectangles overlap with a positive area (separating axis test;
    /// touching edges do not count).
    pub fn overlaps(&self, other: &Obb) -> bool {
        let d = sub(other.centre, self.centre);
        if dot(d, d) >= (self.radius + other.radius).powi(2) {
            return false;
        }
        let axes = [self.axis, self.axis_y(), other.axis, other.axis_y()];
        axes.iter().all(|&n| {
            let ra =
                self.half[0] * dot(self.axis, n).abs() + self.half[1] * dot(self.axis_y(), n).abs();
            let rb = other.half[0] * dot(other.axis, n).abs()
                + other.half[1] * dot(other.axis_y(), n).abs();
            dot(d, n).abs() < ra + rb
        })
    }

    /// Smallest distance between the two rectangles (m); 0 when they overlap.
    pub fn distance(&self, other: &Obb) -> f64 {
        if self.overlaps(other) {
            return 0.0;
        }
        let (ca, cb) = (self.corners(), other.corners());
        let mut best = f64::INFINITY;
        for (p, poly) in ca
            .iter()
            .map(|p| (p, &cb))
            .chain(cb.iter().map(|p| (p, &ca)))
        {
            for i in 0..4 {
                best = best.min(point_segment(*p, poly[i], poly[(i + 1) % 4]));
            }
        }
        best
    }

    /// A lower bound of [`Obb::distance`] from the bounding circles (cheap).
    pub fn distance_lower_bound(&self, other: &Obb) -> f64 {
        let d = sub(other.centre, self.centre);
        (dot(d, d).sqrt() - self.radius - other.radius).max(0.0)
    }
}

/// Distance from point `p` to the segment `a`-`b`.
pub fn point_segment(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    let ab = sub(b, a);
    let ap = sub(p, a);
    let len2 = dot(ab, ab);
    let t = if len2 > 0.0 {
        (dot(ap, ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let q = [a[0] + t * ab[0] - p[0], a[1] + t * ab[1] - p[1]];
    q[0].hypot(q[1])
}

/// Nearest hit of a ray against a set of rectangles, `None` if it hits none.
pub fn cast(obstacles: &[Obb], origin: Vec2, dir: Vec2, max: f64) -> Option<f64> {
    let mut best: Option<f64> = None;
    for o in obstacles {
        // Quick rejection: the bounding circle is behind the origin or beyond `max`.
        let d = sub(o.centre, origin);
        let along = dot(d, dir);
        if along < -o.radius || along - o.radius > max.min(best.unwrap_or(f64::INFINITY)) {
            continue;
        }
        let perp = d[0] * dir[1] - d[1] * dir[0];
        if perp.abs() > o.radius {
            continue;
        }
        if let Some(t) = o.ray(origin, dir)
            && best.is_none_or(|b| t < b)
        {
            best = Some(t);
        }
    }
    best.filter(|&t| t <= max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn ray_hits_front_face() {
        let b = Obb::new([5.0, 0.0], [2.0, 2.0], 0.0);
        assert!((b.ray([0.0, 0.0], [1.0, 0.0]).unwrap() - 4.0).abs() < 1e-12);
        assert_eq!(b.ray([0.0, 0.0], [-1.0, 0.0]), None);
        assert_eq!(b.ray([0.0, 2.0], [1.0, 0.0]), None);
        assert_eq!(b.ray([5.0, 0.0], [1.0, 0.0]), Some(0.0));
        let r = Obb::new([5.0, 0.0], [2.0, 2.0], FRAC_PI_2 / 2.0);
        assert!((r.ray([0.0, 0.0], [1.0, 0.0]).unwrap() - (5.0 - 2f64.sqrt())).abs() < 1e-12);
    }

    #[test]
    fn wall_covers_its_ends() {
        let w = Obb::wall([0.0, 0.0], [4.0, 0.0], 0.2);
        assert!(w.contains([-0.09, 0.0]) && w.contains([4.09, 0.09]) && !w.contains([2.0, 0.11]));
    }

    #[test]
    fn overlap_and_distance() {
        let a = Obb::new([0.0, 0.0], [2.0, 2.0], 0.0);
        let b = Obb::new([3.0, 0.0], [2.0, 2.0], 0.0);
        assert!(!a.overlaps(&b));
        assert!((a.distance(&b) - 1.0).abs() < 1e-12);
        let c = Obb::new([1.9, 0.0], [2.0, 2.0], 0.3);
        assert!(a.overlaps(&c) && a.distance(&c) == 0.0);
        // Touching faces do not overlap.
        let d = Obb::new([2.0, 0.0], [2.0, 2.0], 0.0);
        assert!(!a.overlaps(&d));
        // A diamond whose corner points at a's face.
        let e = Obb::new(
            [1.0 + 0.5 + 2f64.sqrt() / 2.0, 0.0],
            [1.0, 1.0],
            FRAC_PI_2 / 2.0,
        );
        assert!((a.distance(&e) - 0.5).abs() < 1e-12);
        assert!(a.distance_lower_bound(&e) <= a.distance(&e));
    }

    #[test]
    fn outline_extends_front_and_rear() {
        let o = Obb::outline(1.0, 2.0, FRAC_PI_2, 0.7, 0.32, 0.34);
        assert!(o.contains([1.0, 2.69]) && !o.contains([1.0, 2.71]));
        assert!(o.contains([1.0, 1.69]) && !o.contains([1.0, 1.67]));
        assert!(o.contains([1.33, 2.0]) && !o.contains([1.35, 2.0]));
    }

    #[test]
    fn cast_takes_nearest() {
        let obs = [
            Obb::new([5.0, 0.0], [1.0, 1.0], 0.0),
            Obb::new([3.0, 0.0], [1.0, 1.0], 0.0),
        ];
        assert!((cast(&obs, [0.0, 0.0], [1.0, 0.0], 10.0).unwrap() - 2.5).abs() < 1e-12);
        assert_eq!(cast(&obs, [0.0, 0.0], [1.0, 0.0], 2.0), None);
        assert_eq!(cast(&obs, [0.0, 0.0], [0.0, 1.0], 10.0), None);
    }
}
