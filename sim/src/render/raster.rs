//! The rasterizer: convex camera-space polygons are clipped against the near plane, projected
//! with a pinhole camera, culled, split into a fan of triangles and scan-converted with flat
//! colours into an RGB8 frame against a 1/z depth buffer.
//!
//! Camera space: x right, y up, z forward (metres). Screen: x right, y down, pixel centres at
//! half-integers. A pixel is covered when its centre lies inside a triangle; shared edges are
//! evaluated identically by both triangles, so there are no cracks and no double coverage.

use std::ops::{Add, Mul, Sub};

/// A camera-space point or direction, f32 (the renderer subtracts the eye in f64 first).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct V3 {
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

impl V3 {
    pub const fn new(x: f32, y: f32, z: f32) -> Self {
        Self { x, y, z }
    }
    pub fn dot(self, o: Self) -> f32 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    pub fn length(self) -> f32 {
        self.dot(self).sqrt()
    }
    pub fn lerp(self, o: Self, t: f32) -> Self {
        self + (o - self) * t
    }
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite()
    }
}

impl Add for V3 {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}
impl Sub for V3 {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Self::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}
impl Mul<f32> for V3 {
    type Output = Self;
    fn mul(self, k: f32) -> Self {
        Self::new(self.x * k, self.y * k, self.z * k)
    }
}

/// A projected vertex: screen position and 1/z (affine in screen space).
#[derive(Clone, Copy, Debug, Default)]
struct P {
    x: f32,
    y: f32,
    w: f32,
}

/// Which polygons to skip by their facing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Cull {
    /// Two-sided (barriers, billboards, far scenery).
    None,
    /// One-sided: drawn only when seen from the side its vertices wind counter-clockwise
    /// (the road and the ground, listed counter-clockwise seen from above, vanish from below).
    Back,
}

/// Most vertices a polygon may have (before clipping adds at most one).
pub(crate) const MAX_POLY: usize = 8;

pub(crate) struct Raster {
    pub w: usize,
    pub h: usize,
    pub cx: f32,
    pub cy: f32,
    /// Pixels per unit of x/z (and y/z).
    pub focal: f32,
    /// Near clipping plane, m.
    pub near: f32,
    /// 1/z of the nearest thing drawn at each pixel; 0 where nothing was (the background).
    pub zbuf: Vec<f32>,
}

impl Raster {
    pub fn new(w: usize, h: usize) -> Self {
        Self {
            w,
            h,
            cx: w as f32 * 0.5,
            cy: h as f32 * 0.5,
            focal: h as f32 * 0.5,
            near: 0.1,
            zbuf: vec![0.0; w * h],
        }
    }

    /// Sets the focal length from the vertical field of view (radians).
    pub fn set_fov_y(&mut self, fov_y: f32) {
        let half = (fov_y * 0.5).tan();
        self.focal = self.h.max(1) as f32 * 0.5 / half;
    }

    pub fn clear(&mut self) {
        self.zbuf.fill(0.0);
    }

    /// Draws a convex polygon (3 to [`MAX_POLY`] camera-space vertices) in one flat colour.
    pub fn poly(&mut self, out: &mut [u8], pts: &[V3], col: [u8; 3], cull: Cull) {
        let n = pts.len();
        if !(3..=MAX_POLY).contains(&n) {
            return;
        }
        let near = self.near;
        let mut all_in = true;
        let mut any_in = false;
        for p in pts {
            if !p.is_finite() {
                return;
            }
            if p.z >= near {
                any_in = true;
            } else {
                all_in = false;
            }
        }
        if !any_in {
            return;
        }
        // Near-plane clipping (Sutherland-Hodgman against z = near).
        let mut clipped = [V3::default(); MAX_POLY * 2];
        let mut m = 0;
        if all_in {
            clipped[..n].copy_from_slice(pts);
            m = n;
        } else {
            for i in 0..n {
                let a = pts[i];
                let b = pts[(i + 1) % n];
                let a_in = a.z >= near;
                let b_in = b.z >= near;
                if a_in {
                    clipped[m] = a;
                    m += 1;
                }
                if a_in != b_in {
                    let t = (near - a.z) / (b.z - a.z);
                    let mut q = a.lerp(b, t);
                    q.z = near;
                    clipped[m] = q;
                    m += 1;
                }
            }
            if m < 3 {
                return;
            }
        }
        // Projection.
        let mut proj = [P::default(); MAX_POLY * 2];
        let (mut x0, mut x1, mut y0, mut y1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
        for i in 0..m {
            let v = clipped[i];
            let w = 1.0 / v.z;
            let p = P {
                x: self.cx + v.x * self.focal * w,
                y: self.cy - v.y * self.focal * w,
                w,
            };
            x0 = x0.min(p.x);
            x1 = x1.max(p.x);
            y0 = y0.min(p.y);
            y1 = y1.max(p.y);
            proj[i] = p;
        }
        // Off-screen, or covering no pixel centre.
        if x1 < 0.5 || y1 < 0.5 || x0 > self.w as f32 - 0.5 || y0 > self.h as f32 - 0.5 {
            return;
        }
        if (x0 - 0.5).ceil() > (x1 - 0.5).floor() || (y0 - 0.5).ceil() > (y1 - 0.5).floor() {
            return;
        }
        if cull == Cull::Back {
            let mut area2 = 0.0;
            for i in 0..m {
                let a = proj[i];
                let b = proj[(i + 1) % m];
                area2 += a.x * b.y - b.x * a.y;
            }
            // Screen y points down: counter-clockwise seen by the viewer is negative here.
            if !(area2 < 0.0) {
                return;
            }
        }
        for i in 1..m - 1 {
            self.tri(out, proj[0], proj[i], proj[i + 1], col);
        }
    }

    fn tri(&mut self, out: &mut [u8], a: P, b: P, c: P, col: [u8; 3]) {
        // Plane of 1/z over the screen.
        let det = (b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y);
        if !(det.abs() > 1e-7) {
            return;
        }
        let inv = 1.0 / det;
        let dwdx = ((b.w - a.w) * (c.y - a.y) - (c.w - a.w) * (b.y - a.y)) * inv;
        let dwdy = ((c.w - a.w) * (b.x - a.x) - (b.w - a.w) * (c.x - a.x)) * inv;
        // Sort by y (ties by x, so a shared edge has the same endpoints in both triangles).
        let mut v = [a, b, c];
        let before = |p: &P, q: &P| p.y < q.y || (p.y == q.y && p.x < q.x);
        if before(&v[1], &v[0]) {
            v.swap(0, 1);
        }
        if before(&v[2], &v[1]) {
            v.swap(1, 2);
        }
        if before(&v[1], &v[0]) {
            v.swap(0, 1);
        }
        let [p0, p1, p2] = v;
        let hf = self.h as f32;
        let wf = self.w as f32;
        let row_start = (p0.y - 0.5).ceil().clamp(0.0, hf) as usize;
        let row_end = (p2.y - 0.5).ceil().clamp(0.0, hf) as usize;
        if row_start >= row_end {
            return;
        }
        let slope = |p: P, q: P| {
            let dy = q.y - p.y;
            if dy > 0.0 {
                (q.x - p.x) / dy
            } else {
                0.0
            }
        };
        let s02 = slope(p0, p2);
        let s01 = slope(p0, p1);
        let s12 = slope(p1, p2);
        let w = self.w;
        for row in row_start..row_end {
            let yc = row as f32 + 0.5;
            let xa = p0.x + (yc - p0.y) * s02;
            let xb = if yc < p1.y {
                p0.x + (yc - p0.y) * s01
            } else {
                p1.x + (yc - p1.y) * s12
            };
            let (xl, xr) = if xa < xb { (xa, xb) } else { (xb, xa) };
            let xs = (xl - 0.5).ceil().clamp(0.0, wf) as usize;
            let xe = (xr - 0.5).ceil().clamp(0.0, wf) as usize;
            if xs >= xe {
                continue;
            }
            let mut wv = a.w + (xs as f32 + 0.5 - a.x) * dwdx + (yc - a.y) * dwdy;
            let zrow = &mut self.zbuf[row * w + xs..row * w + xe];
            let orow = &mut out[(row * w + xs) * 3..(row * w + xe) * 3];
            for (z, o) in zrow.iter_mut().zip(orow.chunks_exact_mut(3)) {
                if wv > *z {
                    *z = wv;
                    o.copy_from_slice(&col);
                }
                wv += dwdx;
            }
        }
    }
}
