//! The eye-in-hand monochrome CCD of the simulated robot (paper §5.1): renders what the
//! camera sees from its true pose, straight into the caller's pixel buffer (the loaned
//! iceoryx2 sample in real time), with the plant's objects' ground truth for tests.
//!
//! The scene: a dark background (floor and everything far), walls and boxes (tables) as
//! grey boxes of their height, and the world's objects as bright ellipsoids filling their
//! size box (a sphere when the three sizes are equal) at their grey level. Each pixel
//! centre casts one ray through the pinhole model of `rt_core::camera`; the nearest
//! surface gives the pixel's grey level, plus Gaussian sensor noise from a seeded stream.
//! Only the pixels inside a primitive's projected bounding box are cast against it, so a
//! frame costs the background fill plus the area the scene covers.

use crate::rng::Rng;
use crate::world::World;
use nalgebra::{Matrix3, Vector3};
use rt_core::camera::{Pinhole, View, camera_pose};
use rt_core::config::KnowledgeBase;
use rt_core::frames::{ARM_JOINTS, CAMERA_MAX_PIXELS, CameraFrame, Header};
use rt_core::odometry::Pose2;
use std::mem::MaybeUninit;
use std::ptr::addr_of_mut;

/// Noise stream of the camera (the plant's sources use 1..=4).
const CAMERA_STREAM: u64 = 5;

/// Grey level of the background (floor, far away), of 255.
pub const BACKGROUND_GREY: f32 = 14.0;
/// Grey level of walls and boxes (tables), of 255.
pub const TABLE_GREY: f32 = 90.0;

/// What a primitive is.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Shape {
    /// A box rotated by a yaw about z: half extents.
    Box { half: Vector3<f64> },
    /// An axis-aligned ellipsoid: radii.
    Ellipsoid { radii: Vector3<f64> },
}

/// One thing the camera can see.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Prim {
    centre: Vector3<f64>,
    /// Rotation from the primitive's frame to R_A (a yaw about z).
    rot: Matrix3<f64>,
    shape: Shape,
    grey: f32,
}

impl Prim {
    fn half_extent(&self) -> Vector3<f64> {
        match self.shape {
            Shape::Box { half } => half,
            Shape::Ellipsoid { radii } => radii,
        }
    }

    /// Ray parameter of the first hit in front of the origin (`o + t·d`, t > 0), with the
    /// ray given in the primitive's own frame.
    fn hit_local(&self, o: &[f64; 3], d: &[f64; 3]) -> Option<f64> {
        match self.shape {
            Shape::Box { half } => {
                let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
                for k in 0..3 {
                    if d[k].abs() < 1e-15 {
                        if o[k].abs() > half[k] {
                            return None;
                        }
                        continue;
                    }
                    let inv = 1.0 / d[k];
                    let (a, b) = ((-half[k] - o[k]) * inv, (half[k] - o[k]) * inv);
                    let (a, b) = if a < b { (a, b) } else { (b, a) };
                    t0 = t0.max(a);
                    t1 = t1.min(b);
                    if t0 > t1 {
                        return None;
                    }
                }
                (t0 > 0.0).then_some(t0)
            }
            Shape::Ellipsoid { .. } => {
                // o and d are already scaled to the unit sphere.
                let a = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                let b = o[0] * d[0] + o[1] * d[1] + o[2] * d[2];
                let c = o[0] * o[0] + o[1] * o[1] + o[2] * o[2] - 1.0;
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / a;
                (t > 0.0).then_some(t)
            }
        }
    }

    /// The camera centre in the primitive's frame, and the matrix that takes a pixel's
    /// (u, v, 1) to its ray direction in that frame (an ellipsoid's frame is scaled to the
    /// unit sphere); the ray parameter stays the camera's depth z_C.
    fn local_ray(&self, view: &View) -> ([f64; 3], Matrix3<f64>) {
        let rt = self.rot.transpose();
        let r_ac = view.a_t_c.fixed_view::<3, 3>(0, 0).into_owned();
        let k_inv = view
            .pinhole
            .k()
            .try_inverse()
            .unwrap_or_else(Matrix3::identity);
        let mut o = rt * (view.centre() - self.centre);
        let mut m = rt * r_ac * k_inv;
        if let Shape::Ellipsoid { radii } = self.shape {
            for k in 0..3 {
                o[k] /= radii[k];
                for j in 0..3 {
                    m[(k, j)] /= radii[k];
                }
            }
        }
        ([o.x, o.y, o.z], m)
    }
}

fn yaw(theta: f64) -> Matrix3<f64> {
    let (s, c) = theta.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Where an object of the world is, and where the camera sees its centre.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectTruth {
    /// The object's name in the world file.
    pub name: String,
    /// Its centre in R_A (m).
    pub position: Vector3<f64>,
    /// The projection of the centre (u, v) (px), if in front of the camera and in the image.
    pub uv: Option<(f64, f64)>,
}

/// What a frame reports about the state it was taken at.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Capture {
    /// Joint positions at capture (rad), as the encoders read them.
    pub q: [f64; ARM_JOINTS],
    /// Base pose at capture (m, m, rad).
    pub base_pose: [f64; 3],
    /// [`camera_flag`](rt_core::frames::camera_flag) bits.
    pub flags: u32,
}

/// The simulated eye-in-hand camera: the scene of a world and the knowledge base's camera.
pub struct Camera {
    kb: KnowledgeBase,
    pinhole: Pinhole,
    prims: Vec<Prim>,
    names: Vec<(String, Vector3<f64>)>,
    depth: Vec<f32>,
    grey: Vec<f32>,
    rng: Rng,
    noise: f64,
}

impl Camera {
    /// The camera of `kb` in `world`; `seed` drives its noise.
    pub fn new(kb: &KnowledgeBase, world: &World, seed: u64) -> Self {
        let mut prims = Vec::new();
        for w in &world.walls {
            let (dx, dy) = (w.to[0] - w.from[0], w.to[1] - w.from[1]);
            let len = (dx * dx + dy * dy).sqrt();
            prims.push(Prim {
                centre: Vector3::new(
                    (w.from[0] + w.to[0]) / 2.0,
                    (w.from[1] + w.to[1]) / 2.0,
                    w.height / 2.0,
                ),
                rot: yaw(dy.atan2(dx)),
                shape: Shape::Box {
                    half: Vector3::new(
                        (len + w.thickness) / 2.0,
                        w.thickness / 2.0,
                        w.height / 2.0,
                    ),
                },
                grey: TABLE_GREY,
            });
        }
        for b in &world.boxes {
            prims.push(Prim {
                centre: Vector3::new(b.centre[0], b.centre[1], b.height / 2.0),
                rot: yaw(b.yaw),
                shape: Shape::Box {
                    half: Vector3::new(b.size[0] / 2.0, b.size[1] / 2.0, b.height / 2.0),
                },
                grey: TABLE_GREY,
            });
        }
        let mut names = Vec::new();
        for o in &world.objects {
            let centre = Vector3::from(o.position);
            prims.push(Prim {
                centre,
                rot: Matrix3::identity(),
                shape: Shape::Ellipsoid {
                    radii: Vector3::from(o.size) / 2.0,
                },
                grey: (o.intensity.clamp(0.0, 1.0) * 255.0) as f32,
            });
            names.push((o.name.clone(), centre));
        }
        let pinhole = Pinhole::new(&kb.camera);
        Self {
            kb: kb.clone(),
            pinhole,
            prims,
            names,
            depth: vec![0.0; (pinhole.width * pinhole.height) as usize],
            grey: vec![BACKGROUND_GREY; (pinhole.width * pinhole.height) as usize],
            rng: Rng::stream(seed, CAMERA_STREAM),
            noise: kb.camera.noise_grey,
        }
    }

    /// The camera model.
    pub fn pinhole(&self) -> Pinhole {
        self.pinhole
    }

    /// Sets the sensor noise (standard deviation, grey levels); 0 renders exact images.
    pub fn set_noise(&mut self, sigma: f64) {
        self.noise = sigma;
    }

    /// The view (model and pose) of the camera for the base at `pose` and the joints at `q`.
    pub fn view(&self, pose: Pose2, q: &[f64; ARM_JOINTS]) -> View {
        View::new(
            self.pinhole,
            camera_pose(&self.kb.base, &self.kb.arm, &self.kb.camera, pose, q),
        )
    }

    /// The objects of the world and where this view sees their centres.
    pub fn truth(&self, pose: Pose2, q: &[f64; ARM_JOINTS]) -> Vec<ObjectTruth> {
        let view = self.view(pose, q);
        self.names
            .iter()
            .map(|(name, p)| ObjectTruth {
                name: name.clone(),
                position: *p,
                uv: view
                    .project(p)
                    .filter(|uv| self.pinhole.contains(uv))
                    .map(|uv| (uv.x, uv.y)),
            })
            .collect()
    }

    /// Renders the image seen from the true base `pose` and joints `q` into `out`
    /// (`width × height` grey levels, row-major). Every pixel of `out` is written.
    ///
    /// # Panics
    /// If `out` is shorter than `width × height`.
    pub fn render(&mut self, pose: Pose2, q: &[f64; ARM_JOINTS], out: &mut [u8]) {
        // SAFETY: `MaybeUninit<u8>` has the layout of `u8`, and `render_uninit` only writes
        // initialised bytes, so `out` stays initialised.
        let out = unsafe { &mut *(out as *mut [u8] as *mut [MaybeUninit<u8>]) };
        self.render_uninit(pose, q, out);
    }

    /// Renders one [`CameraFrame`] in place, into a loaned (uninitialised) sample: the
    /// header, the state at capture, and the image written pixel by pixel into the
    /// sample's own memory (no image is built elsewhere and copied). `pose` and `q` are
    /// the true state the image is rendered from; `capture` is what the frame reports
    /// (the encoders' joints, the base pose).
    pub fn render_frame(
        &mut self,
        frame: &mut MaybeUninit<CameraFrame>,
        header: Header,
        pose: Pose2,
        q: &[f64; ARM_JOINTS],
        capture: Capture,
    ) {
        let (w, h) = (self.pinhole.width as usize, self.pinhole.height as usize);
        let p = frame.as_mut_ptr();
        // SAFETY: `p` points to memory valid for a whole `CameraFrame` (the sample), which
        // we only write: every field through `addr_of_mut!` without reading it, and the
        // pixel array as a slice of `MaybeUninit<u8>` (same layout as `[u8; N]`), of
        // which `render_uninit` writes the first w × h and the loop below the rest. After
        // this every byte of the frame's fields is initialised.
        unsafe {
            addr_of_mut!((*p).header).write(header);
            addr_of_mut!((*p).q).write(capture.q);
            addr_of_mut!((*p).base_pose).write(capture.base_pose);
            addr_of_mut!((*p).width).write(w as u32);
            addr_of_mut!((*p).height).write(h as u32);
            addr_of_mut!((*p).flags).write(capture.flags);
            addr_of_mut!((*p)._reserved).write(0);
            let px = std::slice::from_raw_parts_mut(
                addr_of_mut!((*p).pixels).cast::<MaybeUninit<u8>>(),
                CAMERA_MAX_PIXELS,
            );
            self.render_uninit(pose, q, &mut px[..w * h]);
            for b in &mut px[w * h..] {
                b.write(0);
            }
        }
    }

    fn render_uninit(&mut self, pose: Pose2, q: &[f64; ARM_JOINTS], out: &mut [MaybeUninit<u8>]) {
        let (w, h) = (self.pinhole.width as usize, self.pinhole.height as usize);
        let out = &mut out[..w * h];
        let view = self.view(pose, q);
        self.depth.fill(f32::INFINITY);
        self.grey.fill(BACKGROUND_GREY);
        for prim in &self.prims {
            let Some((u0, u1, v0, v1)) = screen_box(&self.pinhole, &view, prim) else {
                continue;
            };
            let (o, m) = prim.local_ray(&view);
            for v in v0..=v1 {
                let vf = v as f64;
                let row = [
                    m[(0, 1)] * vf + m[(0, 2)],
                    m[(1, 1)] * vf + m[(1, 2)],
                    m[(2, 1)] * vf + m[(2, 2)],
                ];
                let col = [m[(0, 0)], m[(1, 0)], m[(2, 0)]];
                for u in u0..=u1 {
                    let uf = u as f64;
                    let d = [
                        col[0] * uf + row[0],
                        col[1] * uf + row[1],
                        col[2] * uf + row[2],
                    ];
                    if let Some(t) = prim.hit_local(&o, &d) {
                        let i = v * w + u;
                        let t = t as f32;
                        if t < self.depth[i] {
                            self.depth[i] = t;
                            self.grey[i] = prim.grey;
                        }
                    }
                }
            }
        }
        for (px, g) in out.iter_mut().zip(self.grey.iter()) {
            let n = if self.noise > 0.0 {
                self.rng.normal(self.noise) as f32
            } else {
                0.0
            };
            px.write((g + n).round().clamp(0.0, 255.0) as u8);
        }
    }
}

/// The pixel rectangle (u0, u1, v0, v1) a primitive's bounding box projects into, clipped
/// to the image; the whole image when a corner is behind the camera.
fn screen_box(pinhole: &Pinhole, view: &View, prim: &Prim) -> Option<(usize, usize, usize, usize)> {
    const NEAR: f64 = 1e-3;
    let (w, h) = (pinhole.width as f64, pinhole.height as f64);
    let e = prim.half_extent();
    let corners: [Vector3<f64>; 8] = std::array::from_fn(|k| {
        let s = Vector3::new(
            if k & 1 == 0 { -1.0 } else { 1.0 },
            if k & 2 == 0 { -1.0 } else { 1.0 },
            if k & 4 == 0 { -1.0 } else { 1.0 },
        );
        view.to_camera(&(prim.centre + prim.rot * e.component_mul(&s)))
    });
    let (mut umin, mut umax, mut vmin, mut vmax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let mut take = |c: &Vector3<f64>| {
        if let Some(uv) = pinhole.project_c(c) {
            umin = umin.min(uv.x);
            umax = umax.max(uv.x);
            vmin = vmin.min(uv.y);
            vmax = vmax.max(uv.y);
        }
    };
    // The box clipped by the near plane: its corners in front, and where its 12 edges
    // cross the plane. Their projections bound its image (a convex solid's).
    for c in corners.iter().filter(|c| c.z > NEAR) {
        take(c);
    }
    for a in 0..8 {
        for bit in [1, 2, 4] {
            let b = a | bit;
            if b == a {
                continue;
            }
            let (ca, cb) = (corners[a], corners[b]);
            if (ca.z > NEAR) != (cb.z > NEAR) {
                let t = (NEAR * 1.01 - ca.z) / (cb.z - ca.z);
                take(&(ca + (cb - ca) * t));
            }
        }
    }
    if umin > umax {
        return None;
    }
    if umax < 0.0 || vmax < 0.0 || umin > w - 1.0 || vmin > h - 1.0 {
        return None;
    }
    let clip = |x: f64, hi: f64| x.clamp(0.0, hi) as usize;
    Some((
        clip(umin.floor(), w - 1.0),
        clip(umax.ceil(), w - 1.0),
        clip(vmin.floor(), h - 1.0),
        clip(vmax.ceil(), h - 1.0),
    ))
}
