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
pub(crate) struct P {
    x: f32,
    y: f32,
    w: f32,
}

/// A camera-space vertex with its projection, computed once and shared by the polygons that
/// meet there. `front` says whether it is in front of the near plane (and `p` valid).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Vert {
    pub c: V3,
    p: P,
    front: bool,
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
/// Room for a clipped polygon's projection; a power of two, see `MASK`.
const PROJ_N: usize = 16;
const MASK: usize = PROJ_N - 1;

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

    /// Projects a camera-space point.
    pub fn vert(&self, c: V3) -> Vert {
        let front = c.z >= self.near && c.is_finite();
        let p = if front {
            let w = 1.0 / c.z;
            P {
                x: self.cx + c.x * self.focal * w,
                y: self.cy - c.y * self.focal * w,
                w,
            }
        } else {
            P::default()
        };
        Vert { c, p, front }
    }

    /// Draws a convex polygon of projected vertices: the fast path when all are in front of the
    /// near plane, else clipped like [`Raster::poly`].
    pub fn poly_v(&mut self, out: &mut [u8], vs: &[&Vert], col: [u8; 3], cull: Cull) {
        let n = vs.len();
        if !(3..=MAX_POLY).contains(&n) {
            return;
        }
        if vs.iter().all(|v| v.front) {
            let mut proj = [P::default(); PROJ_N];
            for (p, v) in proj.iter_mut().zip(vs) {
                *p = v.p;
            }
            self.fill(out, &proj, n, col, cull);
        } else {
            let mut pts = [V3::default(); MAX_POLY];
            for (p, v) in pts.iter_mut().zip(vs) {
                *p = v.c;
            }
            self.poly(out, &pts[..n], col, cull);
        }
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
        let mut clipped = [V3::default(); PROJ_N];
        let mut m = 0;
        if all_in {
            clipped[..n].copy_from_slice(pts);
            m = n;
        } else {
            for i in 0..n {
                let a = pts[i];
                let b = pts[if i + 1 == n { 0 } else { i + 1 }];
                let a_in = a.z >= near;
                let b_in = b.z >= near;
                if a_in {
                    clipped[m & MASK] = a;
                    m += 1;
                }
                if a_in != b_in {
                    let t = (near - a.z) / (b.z - a.z);
                    let mut q = a.lerp(b, t);
                    q.z = near;
                    clipped[m & MASK] = q;
                    m += 1;
                }
            }
            if m < 3 {
                return;
            }
        }
        let mut proj = [P::default(); PROJ_N];
        for (p, v) in proj.iter_mut().zip(&clipped[..m]) {
            let w = 1.0 / v.z;
            *p = P {
                x: self.cx + v.x * self.focal * w,
                y: self.cy - v.y * self.focal * w,
                w,
            };
        }
        self.fill(out, &proj, m, col, cull);
    }

    /// Scan-converts a convex screen polygon: walks its two chains from the top vertex down.
    fn fill(&mut self, out: &mut [u8], v: &[P; PROJ_N], m: usize, col: [u8; 3], cull: Cull) {
        // Indices are masked so the compiler can drop the bounds checks.
        let m = m.clamp(3, PROJ_N);
        let (w, h) = (self.w, self.h);
        if out.len() < w * h * 3 || self.zbuf.len() < w * h {
            return;
        }
        let mut top = 0;
        let mut bottom = 0;
        let mut left = 0;
        let mut right = 0;
        for i in 1..m {
            let p = v[i & MASK];
            top = if p.y < v[top & MASK].y { i } else { top };
            bottom = if p.y > v[bottom & MASK].y { i } else { bottom };
            left = if p.x < v[left & MASK].x { i } else { left };
            right = if p.x > v[right & MASK].x { i } else { right };
        }
        let wf = w as f32;
        let hf = h as f32;
        // Covering no pixel centre (this also rejects anything off-screen).
        let row_start = ceil_clamp(v[top & MASK].y - 0.5, hf);
        let row_end = ceil_clamp(v[bottom & MASK].y - 0.5, hf);
        if row_start >= row_end
            || ceil_clamp(v[left & MASK].x - 0.5, wf) >= ceil_clamp(v[right & MASK].x - 0.5, wf)
        {
            return;
        }
        // Signed area and the plane of 1/z from the fan triangle with the largest area.
        let a = v[0];
        let mut area2 = 0.0;
        let mut best = 0.0f32;
        let mut bi = 1;
        for i in 1..m - 1 {
            let b = v[i & MASK];
            let c = v[(i + 1) & MASK];
            let det = (b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y);
            area2 += det;
            if det.abs() > best {
                best = det.abs();
                bi = i;
            }
        }
        // Screen y points down: counter-clockwise seen by the viewer is negative here.
        // (NaN areas fail too.)
        if cull == Cull::Back && area2.partial_cmp(&0.0) != Some(std::cmp::Ordering::Less) {
            return;
        }
        if best.partial_cmp(&1e-6) != Some(std::cmp::Ordering::Greater) {
            return;
        }
        let (b, c) = (v[bi & MASK], v[(bi + 1) & MASK]);
        let det = (b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y);
        let inv = 1.0 / det;
        let dwdx = ((b.w - a.w) * (c.y - a.y) - (c.w - a.w) * (b.y - a.y)) * inv;
        let dwdy = ((c.w - a.w) * (b.x - a.x) - (b.w - a.w) * (c.x - a.x)) * inv;
        // 1/z at the centre of pixel (0, 0).
        let w00 = a.w + (0.5 - a.x) * dwdx + (0.5 - a.y) * dwdy;

        // Two chains from the top vertex to the bottom one, one each way round.
        let next = |i: usize| if i + 1 == m { 0 } else { i + 1 };
        let prev = |i: usize| if i == 0 { m - 1 } else { i - 1 };
        let slope = |p: P, q: P| {
            let dy = q.y - p.y;
            if dy > 0.0 {
                (q.x - p.x) / dy
            } else {
                0.0
            }
        };
        let (mut ja, mut jb) = (next(top), prev(top));
        let mut pa = v[top & MASK];
        let mut pb = pa;
        let mut qa = v[ja & MASK];
        let mut qb = v[jb & MASK];
        let mut sa = slope(pa, qa);
        let mut sb = slope(pb, qb);
        let zbuf = self.zbuf.as_mut_ptr();
        let rgb = out.as_mut_ptr();
        for row in row_start..row_end {
            let yc = row as f32 + 0.5;
            while qa.y < yc && ja != bottom {
                ja = next(ja);
                pa = qa;
                qa = v[ja & MASK];
                sa = slope(pa, qa);
            }
            while qb.y < yc && jb != bottom {
                jb = prev(jb);
                pb = qb;
                qb = v[jb & MASK];
                sb = slope(pb, qb);
            }
            let xa = pa.x + (yc - pa.y) * sa;
            let xb = pb.x + (yc - pb.y) * sb;
            let (xl, xr) = if xa < xb { (xa, xb) } else { (xb, xa) };
            let xs = ceil_clamp(xl - 0.5, wf);
            let xe = ceil_clamp(xr - 0.5, wf);
            let mut wv = w00 + xs as f32 * dwdx + row as f32 * dwdy;
            let base = row * w;
            for x in xs..xe {
                // SAFETY: row < h and xs <= x < xe <= w, and both buffers hold at least w * h
                // pixels (checked above).
                unsafe {
                    let z = zbuf.add(base + x);
                    if wv > *z {
                        *z = wv;
                        let o = rgb.add((base + x) * 3);
                        *o = col[0];
                        *o.add(1) = col[1];
                        *o.add(2) = col[2];
                    }
                }
                wv += dwdx;
            }
        }
    }
}

/// `ceil(x)` clamped to `[0, max]`, as an index (NaN gives 0). Avoids the libm call.
#[inline]
pub(crate) fn ceil_clamp(x: f32, max: f32) -> usize {
    // `max`/`min` return the other operand for NaN, so `x` ends up in [0, max].
    let x = x.max(0.0).min(max);
    // SAFETY: x is finite and within [0, max], max being a frame size.
    let i: i32 = unsafe { x.to_int_unchecked() };
    (i + ((i as f32) < x) as i32) as usize
}
