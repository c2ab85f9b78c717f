//! The game's 3D renderer: the camera image the agent sees (84x84 by default) and people watch
//! (any size, e.g. 320x240).
//!
//! A true perspective projection from the camera's full pose (position, yaw, pitch, roll, vertical
//! field of view), so a car that is sideways in a drift, on a crest or banked looks right. Each
//! frame:
//!
//! 1. The road window around the camera (`s_hint - 30 m` to `s_hint + 400 m`) is walked once,
//!    with a level of detail that merges samples by their distance to the eye (every sample near,
//!    up to every 16 m far, always at indices aligned to the step so nothing shimmers), and each
//!    kept sample's centre and lateral directions are moved to camera space (f64 subtraction of
//!    the eye, then f32).
//! 2. Between consecutive kept samples the cross-section is drawn as quads: the road (with edge
//!    lines and a dashed centre line on tarmac near the camera), a verge and a wide ground strip
//!    on each side that follow the road's elevation and slope gently down away from it, and the
//!    barriers (guard rails, rock walls, snow banks) as vertical quads. Segments whose bounding
//!    sphere is outside the view frustum are skipped.
//! 3. Side objects are upright billboards turned to face the eye (conifers or broadleaf trees,
//!    poles, rocks, bushes); trees sway with `lighting.time_s`.
//! 4. A far ring of hills (peaks, headlands, mesas or woods by theme) is drawn around the eye.
//! 5. Every pixel nothing covered gets the background from a per-frame lookup table indexed by the
//!    view ray's elevation: the sky gradient above the horizon, and below it the far ground plane
//!    (or the sea, shimmering with time) fading into the haze.
//!
//! Polygons are clipped against the near plane, projected, back-face culled where one-sided, and
//! scan-converted with flat colours against a 1/z depth buffer ([`raster`]). Colours are lit by
//! `lighting.brightness`, tinted and hazed by distance towards the horizon colour.
//!
//! Everything is deterministic: the same inputs give the same bytes.

mod palette;
mod raster;
mod skyline;
pub mod synthetic;
#[cfg(test)]
mod tests;

use crate::math::Vec3;
use crate::world::{BarrierKind, Camera, Lighting, ObjectKind, Scene, Surface, Theme};
use palette::{hash, palette, surface_colour, Palette, Rgb, LINE};
use raster::{ceil_clamp, Cull, Raster, Vert, V3};

/// How far behind the hint the road window starts, m.
pub const WINDOW_BEHIND_M: f64 = 30.0;
/// How far ahead of the hint the road window reaches, m.
pub const WINDOW_AHEAD_M: f64 = 400.0;

/// Width of the verge strip next to the road edge, m.
const VERGE_M: f32 = 1.2;
/// How far the verge's outer edge lies below the road edge, m.
const VERGE_DROP_M: f32 = 0.03;
/// The ground beyond the verge falls away from the road by this much per metre.
const GROUND_SLOPE: f32 = 0.04;
/// Width of the painted lines on tarmac, m.
const EDGE_LINE_M: f32 = 0.15;
const CENTRE_LINE_HALF_M: f32 = 0.06;
/// Centre-line dashes: `DASH_M` painted in every `DASH_PERIOD_M`.
const DASH_PERIOD_M: f64 = 12.0;
const DASH_M: f64 = 4.0;
/// Where the sea lies on coast stages (world x, y): south, away from the headlands.
const SEA_DIR: [f32; 2] = [0.0, -1.0];
/// Radius of the far skyline ring, m.
const SKYLINE_M: f32 = 5000.0;

/// Renders scenes into RGB8 frames of a fixed size. Holds every buffer it needs, so rendering
/// allocates nothing after the first frame.
pub struct Renderer {
    width: u32,
    height: u32,
    raster: Raster,
    samples: Vec<Sample>,
    barriers: Vec<usize>,
    lut: Vec<[u8; 3]>,
    /// The far skyline of the last theme drawn.
    skyline: Vec<skyline::Placed>,
    skyline_theme: Option<Theme>,
}

/// Cross-section vertices of a kept sample, right to left.
const X_GROUND_R: usize = 0;
const X_VERGE_R: usize = 1;
const X_EDGE_R: usize = 2;
const X_LINE_R: usize = 3;
const X_CENTRE_R: usize = 4;
const X_CENTRE_L: usize = 5;
const X_LINE_L: usize = 6;
const X_EDGE_L: usize = 7;
const X_VERGE_L: usize = 8;
const X_GROUND_L: usize = 9;
const X_N: usize = 10;

/// A kept road sample, in camera space.
#[derive(Clone, Copy, Debug)]
struct Sample {
    s: f64,
    /// Centre of the road.
    c: V3,
    /// Unit vector to the left on the banked road plane.
    lat: V3,
    /// Unit vector to the left in the ground plane.
    lf: V3,
    /// The same, in the world (x, y), for sun shading.
    left_w: [f32; 2],
    hw: f32,
    dist: f32,
    surface: Surface,
    /// The cross-section, projected; the painted-line vertices only where `marks`.
    x: [Vert; X_N],
    /// Near enough for painted lines.
    marks: bool,
    /// Some cross-section vertex is in front of the near plane.
    any_front: bool,
}

/// The camera's frame: eye and orthonormal right / up / forward axes in the world.
struct Frame {
    eye: Vec3,
    right: Vec3,
    up: Vec3,
    fwd: Vec3,
}

impl Frame {
    fn new(cam: &Camera) -> Self {
        let (sy, cy) = cam.yaw.sin_cos();
        let (sp, cp) = cam.pitch.sin_cos();
        let (sr, cr) = cam.roll.sin_cos();
        let fwd = Vec3::new(cy * cp, sy * cp, sp);
        let right0 = Vec3::new(sy, -cy, 0.0);
        let up0 = right0.cross(fwd);
        // Positive roll turns the view clockwise as the driver sees it: the up axis leans right.
        let up = up0 * cr + right0 * sr;
        let right = right0 * cr - up0 * sr;
        Self {
            eye: cam.position,
            right,
            up,
            fwd,
        }
    }
    fn dir(&self, d: Vec3) -> V3 {
        V3::new(
            d.dot(self.right) as f32,
            d.dot(self.up) as f32,
            d.dot(self.fwd) as f32,
        )
    }
    fn point(&self, p: Vec3) -> V3 {
        self.dir(p - self.eye)
    }
}

/// Light and haze for one frame.
struct Shader {
    brightness: f32,
    fog_col: Rgb,
    density: f32,
}

impl Shader {
    fn fog(&self, dist: f32) -> f32 {
        1.0 - (-dist.max(0.0) * self.density).exp()
    }
    /// `base` lit by `k` and the frame's brightness, hazed by `fog` (0 to 1).
    fn col(&self, base: Rgb, k: f32, fog: f32) -> [u8; 3] {
        let mut o = [0u8; 3];
        for i in 0..3 {
            let c = base[i] * k * self.brightness;
            let c = c + (self.fog_col[i] - c) * fog;
            o[i] = to_u8(c);
        }
        o
    }
}

fn to_u8(c: f32) -> u8 {
    // NaN maps to 0.
    (c * 255.0 + 0.5).clamp(0.0, 255.0) as u8
}

fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// What every drawing pass of one frame shares.
struct Ctx<'a> {
    pal: Palette,
    shader: Shader,
    /// World up in camera space.
    up: V3,
    /// Sun direction in the world ground plane (unit).
    sun_xy: [f32; 2],
    /// Frustum: tangents of the half angles.
    tan_x: f32,
    tan_y: f32,
    /// Lengths of the side planes' normals (1, 0, tan): a sphere's radius scales by them.
    norm_x: f32,
    norm_y: f32,
    near: f32,
    /// Painted lines are drawn nearer than this, m.
    line_cutoff: f32,
    time: f32,
    scene: &'a Scene<'a>,
}

impl Ctx<'_> {
    /// Whether a sphere (camera space) may be seen.
    fn visible(&self, c: V3, r: f32) -> bool {
        if (c.z + r).partial_cmp(&self.near).is_none_or(|o| o.is_lt()) {
            return false;
        }
        let rx = r * self.norm_x;
        let ry = r * self.norm_y;
        self.tan_x * c.z - c.x >= -rx
            && self.tan_x * c.z + c.x >= -rx
            && self.tan_y * c.z - c.y >= -ry
            && self.tan_y * c.z + c.y >= -ry
    }
    /// Light factor of a vertical face whose outward normal is `n` (world ground plane).
    fn face_light(&self, n: [f32; 2]) -> f32 {
        0.8 + 0.25 * (n[0] * self.sun_xy[0] + n[1] * self.sun_xy[1])
    }
}

impl Renderer {
    pub fn new(width: u32, height: u32) -> Renderer {
        Renderer {
            width,
            height,
            raster: Raster::new(width as usize, height as usize),
            samples: Vec::with_capacity(512),
            barriers: Vec::with_capacity(64),
            lut: Vec::with_capacity(1024),
            skyline: Vec::new(),
            skyline_theme: None,
        }
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// Renders `scene` from `camera` into `out_rgb` (RGB8, row-major, top row first,
    /// `width * height * 3` bytes). `s_hint_m` is the camera's distance along the stage: the road
    /// from 30 m behind it to 400 m ahead is drawn.
    ///
    /// Panics if `out_rgb` is not `width * height * 3` bytes long. Any scene, camera or lighting
    /// values (NaN, degenerate roads, cameras under the road or looking straight up) give a
    /// picture, never a panic.
    pub fn render(
        &mut self,
        scene: &Scene,
        camera: &Camera,
        lighting: &Lighting,
        s_hint_m: f64,
        out_rgb: &mut [u8],
    ) {
        let (w, h) = (self.width as usize, self.height as usize);
        assert_eq!(
            out_rgb.len(),
            w * h * 3,
            "render: out_rgb must be width * height * 3 = {} bytes",
            w * h * 3
        );
        if w == 0 || h == 0 {
            return;
        }
        let fov = if camera.fov_y_deg.is_finite() {
            camera.fov_y_deg.clamp(1.0, 170.0)
        } else {
            60.0
        };
        self.raster.set_fov_y(fov.to_radians() as f32);
        self.raster.clear();
        let frame = Frame::new(camera);
        let pal = palette(scene.theme);

        let brightness = if lighting.brightness.is_finite() {
            lighting.brightness.clamp(0.0, 3.0)
        } else {
            1.0
        };
        let haze = if lighting.haze.is_finite() {
            lighting.haze.clamp(0.0, 1.0)
        } else {
            0.2
        };
        let tint = lighting.sky_tint.map(|t| {
            if t.is_finite() {
                t.clamp(-0.5, 0.5)
            } else {
                0.0
            }
        });
        let time = if lighting.time_s.is_finite() {
            // Keep the phase precise over long runs.
            (lighting.time_s as f64).rem_euclid(3600.0) as f32
        } else {
            0.0
        };
        let horizon = mix(pal.sky_horizon, [0.86, 0.87, 0.89], haze * 0.6);
        let horizon = [
            (horizon[0] + tint[0]) * brightness,
            (horizon[1] + tint[1]) * brightness,
            (horizon[2] + tint[2]) * brightness,
        ];
        let zenith = [
            (pal.sky_zenith[0] + tint[0]) * brightness,
            (pal.sky_zenith[1] + tint[1]) * brightness,
            (pal.sky_zenith[2] + tint[2]) * brightness,
        ];
        let shader = Shader {
            brightness,
            fog_col: horizon,
            density: 0.0006 + 0.005 * haze,
        };
        let focal = self.raster.focal;
        let sun = [0.6f32, 0.8f32];
        let ctx = Ctx {
            pal,
            shader,
            up: frame.dir(Vec3::new(0.0, 0.0, 1.0)),
            sun_xy: sun,
            tan_x: w as f32 * 0.5 / focal,
            tan_y: h as f32 * 0.5 / focal,
            norm_x: (1.0 + (w as f32 * 0.5 / focal).powi(2)).sqrt(),
            norm_y: (1.0 + (h as f32 * 0.5 / focal).powi(2)).sqrt(),
            near: self.raster.near,
            line_cutoff: EDGE_LINE_M * focal / 0.6,
            time,
            scene,
        };

        let s_hint = if s_hint_m.is_finite() { s_hint_m } else { 0.0 };
        let eye_height = self.build_samples(scene, &frame, s_hint, &ctx);
        build_lut(&mut self.lut, h, &ctx, zenith, horizon, eye_height);
        fill_background(&self.raster, out_rgb, &frame, &self.lut);
        let s_lo = s_hint - WINDOW_BEHIND_M;
        let s_hi = s_hint + WINDOW_AHEAD_M;
        self.barriers.clear();
        for (i, b) in scene.barriers.iter().enumerate() {
            if b.s_end >= s_lo && b.s_start <= s_hi {
                self.barriers.push(i);
            }
        }
        draw_road(
            &mut self.raster,
            out_rgb,
            &self.samples,
            &self.barriers,
            &ctx,
        );
        draw_objects(&mut self.raster, out_rgb, &frame, &ctx, s_lo, s_hi);
        if self.skyline_theme != Some(scene.theme) {
            self.skyline = skyline::place(&skyline::shapes(&pal), SKYLINE_M as f64);
            self.skyline_theme = Some(scene.theme);
        }
        draw_skyline(&mut self.raster, out_rgb, &frame, &ctx, haze, &self.skyline);
    }

    /// Picks the road samples to draw and moves them to camera space. Returns the eye's height
    /// above the road near the hint (for the far ground plane).
    fn build_samples(&mut self, scene: &Scene, frame: &Frame, s_hint: f64, ctx: &Ctx) -> f32 {
        self.samples.clear();
        let road = scene.road;
        if road.is_empty() {
            return 1.5;
        }
        let spacing = if scene.sample_spacing.is_finite() && scene.sample_spacing > 1e-3 {
            scene.sample_spacing
        } else {
            1.0
        };
        let last = road.len() - 1;
        // Float-to-int casts saturate (NaN gives 0), so any hint gives valid indices.
        let idx = |s: f64| ((s / spacing).max(0.0) as usize).min(last);
        let i_lo = idx((s_hint - WINDOW_BEHIND_M).floor());
        let i_hi = idx((s_hint + WINDOW_AHEAD_M).ceil());
        let i_mid = idx(s_hint);
        let eye_height = (frame.eye.z - road[i_mid].centre.z) as f32;
        let eye_height = if eye_height.is_finite() {
            eye_height.clamp(1.0, 300.0)
        } else {
            1.5
        };
        let up = ctx.up;
        let raster = &self.raster;
        // Metres per step grow with distance, 24 m per focal length (a 2 m step from 6 m away
        // at 84x84): the chord of even a tight bend then strays a pixel or two from the curve.
        let lod_k = 24.0 / raster.focal.max(1.0);
        let mut i = i_lo;
        loop {
            let rs = &road[i];
            let d = rs.centre - frame.eye;
            let dist = d.length() as f32;
            let left = rs.left();
            let c = frame.dir(d);
            let lf = frame.dir(left);
            let (sb, cb) = (rs.bank as f32).sin_cos();
            let lat = lf * cb - up * sb;
            let hw = (rs.half_width as f32).clamp(0.5, 50.0);
            let mut ground_l = (20.0 + 0.25 * dist).min(120.0);
            let mut ground_r = ground_l;
            if ctx.pal.sea {
                // The beach is narrow on the sea side: the water comes close to the road.
                let toward = left.x as f32 * SEA_DIR[0] + left.y as f32 * SEA_DIR[1];
                ground_l *= 1.0 - 0.85 * toward.clamp(0.0, 1.0);
                ground_r *= 1.0 - 0.85 * (-toward).clamp(0.0, 1.0);
            }
            let k = rs.curvature as f32;
            if k.abs() > 1e-4 {
                // Keep the inner ground strip from folding over itself in tight bends.
                let lim = (0.85 / k.abs() - hw - VERGE_M).max(2.0);
                if k > 0.0 {
                    ground_l = ground_l.min(lim);
                } else {
                    ground_r = ground_r.min(lim);
                }
            }
            let marks = rs.surface == Surface::Tarmac && dist < ctx.line_cutoff;
            // The road plane, then the verges and ground sloping gently down away from it.
            let edge_l = c + lat * hw;
            let edge_r = c - lat * hw;
            let verge_l = edge_l + lf * VERGE_M - up * VERGE_DROP_M;
            let verge_r = edge_r - lf * VERGE_M - up * VERGE_DROP_M;
            let mut x = [Vert::default(); X_N];
            x[X_GROUND_R] = raster.vert(verge_r - lf * ground_r - up * (GROUND_SLOPE * ground_r));
            x[X_VERGE_R] = raster.vert(verge_r);
            x[X_EDGE_R] = raster.vert(edge_r);
            x[X_EDGE_L] = raster.vert(edge_l);
            x[X_VERGE_L] = raster.vert(verge_l);
            x[X_GROUND_L] = raster.vert(verge_l + lf * ground_l - up * (GROUND_SLOPE * ground_l));
            if marks {
                x[X_LINE_R] = raster.vert(c - lat * (hw - EDGE_LINE_M));
                x[X_CENTRE_R] = raster.vert(c - lat * CENTRE_LINE_HALF_M);
                x[X_CENTRE_L] = raster.vert(c + lat * CENTRE_LINE_HALF_M);
                x[X_LINE_L] = raster.vert(c + lat * (hw - EDGE_LINE_M));
            }
            let any_front = x.iter().any(|v| v.c.z >= raster.near);
            let want_m = (dist * lod_k).clamp(1.0, 32.0);
            let mut step_m = 1.0f32;
            while step_m * 2.0 <= want_m {
                step_m *= 2.0;
            }
            let step = ((step_m as f64 / spacing).round() as usize).clamp(1, 64);
            let step = step.next_power_of_two();
            self.samples.push(Sample {
                s: rs.s,
                c,
                lat,
                lf,
                left_w: [left.x as f32, left.y as f32],
                hw,
                dist,
                surface: rs.surface,
                x,
                marks,
                any_front,
            });
            if i >= i_hi {
                break;
            }
            i = ((i / step + 1) * step).min(i_hi);
        }
        eye_height
    }
}

fn draw_road(r: &mut Raster, out: &mut [u8], samples: &[Sample], barriers: &[usize], ctx: &Ctx) {
    if samples.len() < 2 {
        return;
    }
    let pal = &ctx.pal;
    let up = ctx.up;
    // Beyond this the verge is narrower than about two pixels: the ground reaches the road.
    let verge_cutoff = VERGE_M * r.focal * 0.5;
    let ground_cutoff = 1.2 * r.focal;
    for k in 0..samples.len() - 1 {
        let a = &samples[k];
        let b = &samples[k + 1];
        if !(a.any_front || b.any_front) {
            continue;
        }
        let mid = (a.c + b.c) * 0.5;
        let extent = (a.c - b.c).length() * 0.5
            + 0.5
                * (a.x[X_GROUND_L].c - a.x[X_GROUND_R].c)
                    .length()
                    .max((b.x[X_GROUND_L].c - b.x[X_GROUND_R].c).length())
            + 6.0;
        if !ctx.visible(mid, extent) {
            continue;
        }
        let dist = 0.5 * (a.dist + b.dist);
        let fog = ctx.shader.fog(dist);
        let patch = (hash((a.s / 4.0).floor() as i64 as u32) & 1) as f32;
        let vary = 0.97 + 0.06 * patch;
        // A strip between cross-section vertices `lo` (right) and `hi` (left).
        let quad = |lo: usize, hi: usize| [&a.x[hi], &a.x[lo], &b.x[lo], &b.x[hi]];

        // The road surface.
        let road = surface_colour(a.surface, pal);
        let road_c = ctx.shader.col(road, vary, fog);
        if a.marks && b.marks {
            let line_c = ctx.shader.col(LINE, 1.0, fog);
            let dashed = a.s.rem_euclid(DASH_PERIOD_M) < DASH_M;
            let strips = [
                (X_EDGE_R, X_LINE_R, line_c),
                (X_LINE_R, X_CENTRE_R, road_c),
                (X_CENTRE_R, X_CENTRE_L, if dashed { line_c } else { road_c }),
                (X_CENTRE_L, X_LINE_L, road_c),
                (X_LINE_L, X_EDGE_L, line_c),
            ];
            for (lo, hi, col) in strips {
                r.poly_v(out, &quad(lo, hi), col, Cull::Back);
            }
        } else {
            r.poly_v(out, &quad(X_EDGE_R, X_EDGE_L), road_c, Cull::Back);
        }

        // Verges and ground.
        let ground = ctx.shader.col(
            if patch > 0.5 {
                pal.ground
            } else {
                pal.ground_alt
            },
            1.0,
            fog,
        );
        // Far away, ground strips below eye level add nothing to the far ground plane behind
        // them; they are drawn only where they rise into the sky (hills ahead).
        let far = dist > ground_cutoff;
        let above = |i: usize| a.x[i].c.dot(up) > -0.5 || b.x[i].c.dot(up) > -0.5;
        if far {
            if above(X_EDGE_L) || above(X_GROUND_L) {
                r.poly_v(out, &quad(X_EDGE_L, X_GROUND_L), ground, Cull::Back);
            }
            if above(X_EDGE_R) || above(X_GROUND_R) {
                r.poly_v(out, &quad(X_GROUND_R, X_EDGE_R), ground, Cull::Back);
            }
        } else if dist < verge_cutoff {
            let verge = ctx.shader.col(pal.shoulder, vary, fog);
            r.poly_v(out, &quad(X_EDGE_L, X_VERGE_L), verge, Cull::Back);
            r.poly_v(out, &quad(X_VERGE_R, X_EDGE_R), verge, Cull::Back);
            r.poly_v(out, &quad(X_VERGE_L, X_GROUND_L), ground, Cull::Back);
            r.poly_v(out, &quad(X_GROUND_R, X_VERGE_R), ground, Cull::Back);
        } else {
            r.poly_v(out, &quad(X_EDGE_L, X_GROUND_L), ground, Cull::Back);
            r.poly_v(out, &quad(X_GROUND_R, X_EDGE_R), ground, Cull::Back);
        }

        // Barriers along the edges.
        let ds = b.s - a.s;
        if ds <= 0.0 {
            continue;
        }
        for &bi in barriers {
            let bar = &ctx.scene.barriers[bi];
            if !(bar.s_end > a.s && bar.s_start < b.s) {
                continue;
            }
            let t0 = (((bar.s_start - a.s) / ds).max(0.0)) as f32;
            let t1 = (((bar.s_end - a.s) / ds).min(1.0)) as f32;
            let sign = bar.side.sign() as f32;
            let offset = (bar.offset as f32).clamp(0.0, 50.0);
            let height = (bar.height as f32).clamp(0.05, 50.0);
            let sink = 0.3;
            let base_a = a.c + a.lat * (sign * a.hw) + a.lf * (sign * offset) - up * sink;
            let base_b = b.c + b.lat * (sign * b.hw) + b.lf * (sign * offset) - up * sink;
            let p0 = base_a.lerp(base_b, t0);
            let p1 = base_a.lerp(base_b, t1);
            // The side of the barrier the eye sees, and its light.
            let lf = a.lf * sign;
            let seen = if lf.dot(p0) < 0.0 { sign } else { -sign };
            let light = ctx.face_light([a.left_w[0] * seen, a.left_w[1] * seen]);
            match bar.kind {
                BarrierKind::GuardRail => {
                    let top = sink + height;
                    let band = height.min(0.35);
                    let col = ctx.shader.col([0.72, 0.74, 0.78], light, fog);
                    r.poly(
                        out,
                        &[
                            p0 + up * (top - band),
                            p1 + up * (top - band),
                            p1 + up * top,
                            p0 + up * top,
                        ],
                        col,
                        Cull::None,
                    );
                    // Posts every 4 m near the eye.
                    if dist < ctx.line_cutoff * 1.5 {
                        let post_s = (a.s / 4.0).ceil() * 4.0;
                        if post_s < b.s && post_s >= bar.s_start && post_s <= bar.s_end {
                            let t = ((post_s - a.s) / ds) as f32;
                            let p = base_a.lerp(base_b, t);
                            let along = (b.c - a.c) * (0.07 / (b.c - a.c).length().max(1e-3));
                            let post = ctx.shader.col([0.36, 0.36, 0.38], light, fog);
                            r.poly(
                                out,
                                &[
                                    p - along,
                                    p + along,
                                    p + along + up * (top - band),
                                    p - along + up * (top - band),
                                ],
                                post,
                                Cull::None,
                            );
                        }
                    }
                }
                BarrierKind::RockWall => {
                    let col = ctx.shader.col(pal.rock_wall, light * vary, fog);
                    let top = up * (sink + height);
                    // Leans back a little from the road.
                    let lean_a = a.lf * (sign * 0.15 * height);
                    let lean_b = b.lf * (sign * 0.15 * height);
                    let lean0 = lean_a.lerp(lean_b, t0);
                    let lean1 = lean_a.lerp(lean_b, t1);
                    r.poly(
                        out,
                        &[p0, p1, p1 + top + lean1, p0 + top + lean0],
                        col,
                        Cull::None,
                    );
                }
                BarrierKind::SnowBank => {
                    let col =
                        ctx.shader
                            .col([0.94, 0.96, 1.0], 0.6 + 0.4 * light + 0.02 * patch, fog);
                    let top = up * (sink + height);
                    let out_a = a.lf * (sign * 0.6 * height);
                    let out_b = b.lf * (sign * 0.6 * height);
                    let o0 = out_a.lerp(out_b, t0);
                    let o1 = out_a.lerp(out_b, t1);
                    r.poly(
                        out,
                        &[p0, p1, p1 + top + o1, p0 + top + o0],
                        col,
                        Cull::None,
                    );
                }
            }
        }
    }
}

fn draw_objects(r: &mut Raster, out: &mut [u8], frame: &Frame, ctx: &Ctx, s_lo: f64, s_hi: f64) {
    let objects = ctx.scene.objects;
    let first = objects.partition_point(|o| o.s < s_lo);
    let pal = &ctx.pal;
    let up = ctx.up;
    for o in &objects[first..] {
        if o.s > s_hi {
            break;
        }
        let p = frame.point(o.position);
        let radius = (o.radius as f32).clamp(0.05, 20.0);
        let height = (o.height as f32).clamp(0.1, 60.0);
        let reach = match o.kind {
            ObjectKind::Tree => radius.max(0.3 * height),
            _ => radius,
        };
        if !ctx.visible(p + up * (0.5 * height), 0.5 * height + reach) {
            continue;
        }
        // Upright, turned to face the eye.
        let d = o.position - frame.eye;
        let len = (d.x * d.x + d.y * d.y).sqrt();
        let right = if len > 1e-3 {
            frame.dir(Vec3::new(d.y / len, -d.x / len, 0.0))
        } else {
            frame.dir(frame.right)
        };
        let dist = p.length();
        // Projected height in pixels: skip what is too small to see, simplify what is small.
        let px = height * r.focal / dist.max(0.1);
        if px < 0.7 {
            continue;
        }
        let fog = ctx.shader.fog(dist);
        let bits = hash((o.s * 8.0) as i64 as u32 ^ o.kind as u32);
        let phase = (bits & 0xffff) as f32 / 65535.0 * std::f32::consts::TAU;
        let shade = 0.9 + 0.2 * ((bits >> 16) & 0xff) as f32 / 255.0;
        let at = |u: f32, v: f32| p + right * u + up * v;
        match o.kind {
            ObjectKind::Tree if px < 14.0 => {
                // A far tree: just its crown.
                let crown = reach;
                let canopy = ctx.shader.col(pal.canopy, shade, fog);
                if pal.conifer {
                    r.poly(
                        out,
                        &[
                            at(-crown, 0.1 * height),
                            at(crown, 0.1 * height),
                            at(0.0, height),
                        ],
                        canopy,
                        Cull::None,
                    );
                } else {
                    r.poly(
                        out,
                        &[
                            at(-0.15 * crown, 0.0),
                            at(0.15 * crown, 0.0),
                            at(crown, 0.6 * height),
                            at(0.5 * crown, height),
                            at(-0.5 * crown, height),
                            at(-crown, 0.6 * height),
                        ],
                        canopy,
                        Cull::None,
                    );
                }
            }
            ObjectKind::Tree => {
                let sway = (ctx.time * 1.3 + phase).sin() * 0.03 * height;
                let trunk_w = (0.025 * height).min(radius * 0.5).max(0.08);
                let crown = reach;
                let trunk = ctx.shader.col(pal.trunk, 1.0, fog);
                let canopy = ctx.shader.col(pal.canopy, shade, fog);
                if pal.conifer {
                    r.poly(
                        out,
                        &[
                            at(-trunk_w, 0.0),
                            at(trunk_w, 0.0),
                            at(trunk_w, 0.3 * height),
                            at(-trunk_w, 0.3 * height),
                        ],
                        trunk,
                        Cull::None,
                    );
                    r.poly(
                        out,
                        &[
                            at(-crown, 0.18 * height),
                            at(crown, 0.18 * height),
                            at(0.5 * sway, 0.7 * height),
                        ],
                        canopy,
                        Cull::None,
                    );
                    r.poly(
                        out,
                        &[
                            at(-0.72 * crown, 0.45 * height),
                            at(0.72 * crown, 0.45 * height),
                            at(sway, height),
                        ],
                        canopy,
                        Cull::None,
                    );
                } else {
                    r.poly(
                        out,
                        &[
                            at(-trunk_w, 0.0),
                            at(trunk_w, 0.0),
                            at(trunk_w, 0.5 * height),
                            at(-trunk_w, 0.5 * height),
                        ],
                        trunk,
                        Cull::None,
                    );
                    let cy = 0.68 * height;
                    let ry = 0.32 * height;
                    let s = sway;
                    r.poly(
                        out,
                        &[
                            at(-0.4 * crown, cy - ry),
                            at(0.4 * crown, cy - ry),
                            at(crown, cy - 0.35 * ry),
                            at(crown + 0.5 * s, cy + 0.35 * ry),
                            at(0.4 * crown + s, cy + ry),
                            at(-0.4 * crown + s, cy + ry),
                            at(-crown + 0.5 * s, cy + 0.35 * ry),
                            at(-crown, cy - 0.35 * ry),
                        ],
                        canopy,
                        Cull::None,
                    );
                }
            }
            ObjectKind::Pole => {
                let pw = radius.clamp(0.05, 0.5);
                let body = ctx.shader.col([0.9, 0.9, 0.88], 1.0, fog);
                let cap = ctx.shader.col([0.85, 0.25, 0.12], 1.0, fog);
                let band = 0.8 * height;
                r.poly(
                    out,
                    &[at(-pw, 0.0), at(pw, 0.0), at(pw, band), at(-pw, band)],
                    body,
                    Cull::None,
                );
                r.poly(
                    out,
                    &[at(-pw, band), at(pw, band), at(pw, height), at(-pw, height)],
                    cap,
                    Cull::None,
                );
            }
            ObjectKind::Rock => {
                let col = ctx.shader.col(pal.rock, shade, fog);
                let (rw, h) = (radius, height);
                r.poly(
                    out,
                    &[
                        at(-rw, -0.1),
                        at(rw, -0.1),
                        at(0.85 * rw, 0.55 * h),
                        at(0.3 * rw, h),
                        at(-0.45 * rw, 0.9 * h),
                        at(-0.95 * rw, 0.45 * h),
                    ],
                    col,
                    Cull::None,
                );
            }
            ObjectKind::Bush => {
                let col = ctx.shader.col(pal.bush, shade, fog);
                let (rw, h) = (radius, height);
                let s = 0.3 * (ctx.time * 1.7 + phase).sin() * 0.03 * h;
                r.poly(
                    out,
                    &[
                        at(-0.8 * rw, -0.05),
                        at(0.8 * rw, -0.05),
                        at(rw, 0.45 * h),
                        at(0.6 * rw + s, h),
                        at(-0.6 * rw + s, h),
                        at(-rw, 0.45 * h),
                    ],
                    col,
                    Cull::None,
                );
            }
        }
    }
}

/// The far skyline around the eye (rotation only: it stays at the horizon).
fn draw_skyline(
    r: &mut Raster,
    out: &mut [u8],
    frame: &Frame,
    ctx: &Ctx,
    haze: f32,
    shapes: &[skyline::Placed],
) {
    let pal = &ctx.pal;
    let fog = 0.3 + 0.45 * haze;
    let cols = [
        ctx.shader.col(pal.hills, 1.0, fog),
        ctx.shader.col(pal.hills_near, 1.0, fog * 0.85),
        ctx.shader.col(pal.hill_caps, 1.0, fog * 0.85),
    ];
    for s in shapes {
        let mut pts = [V3::default(); 4];
        let (mut ahead, mut left, mut right) = (false, true, true);
        for (p, w) in pts.iter_mut().zip(&s.pts[..s.n]) {
            let c = frame.dir(*w);
            ahead |= c.z > 0.0;
            left &= c.x < -ctx.tan_x * c.z;
            right &= c.x > ctx.tan_x * c.z;
            *p = c;
        }
        if ahead && !left && !right {
            r.poly(out, &pts[..s.n], cols[s.colour.min(2)], Cull::None);
        }
    }
}

/// Background colours by the sine of the view ray's elevation, from -1 to 1.
fn build_lut(
    lut: &mut Vec<[u8; 3]>,
    h: usize,
    ctx: &Ctx,
    zenith: Rgb,
    horizon: Rgb,
    eye_height: f32,
) {
    let n = (2 * h).clamp(64, 1024);
    lut.clear();
    let pal = &ctx.pal;
    let far = pal.far;
    let b = ctx.shader.brightness;
    for i in 0..n {
        let t = -1.0 + 2.0 * i as f32 / (n - 1) as f32;
        let c = if t >= 0.0 {
            let u = (t / 0.55).min(1.0);
            let u = 1.0 - (1.0 - u) * (1.0 - u);
            mix(horizon, zenith, u)
        } else {
            // Where the ray meets a ground plane at the road's level below the eye.
            let d = eye_height / -t;
            let fog = 1.0 - (-d * ctx.shader.density * 1.3).exp();
            let mut k = 1.0;
            if pal.sea {
                k += 0.08 * (ctx.time * 1.6 - d * 0.25).sin() * (1.0 - fog);
            }
            let g = [far[0] * k * b, far[1] * k * b, far[2] * k * b];
            mix(g, horizon, fog)
        };
        lut.push([to_u8(c[0]), to_u8(c[1]), to_u8(c[2])]);
    }
}

/// Paints `run` (whole pixels) with one colour, four pixels per 12-byte store.
fn fill_run(run: &mut [u8], c: [u8; 3]) {
    let pat = [
        c[0], c[1], c[2], c[0], c[1], c[2], c[0], c[1], c[2], c[0], c[1], c[2],
    ];
    let mut quads = run.chunks_exact_mut(12);
    for q in &mut quads {
        q.copy_from_slice(&pat);
    }
    for o in quads.into_remainder().chunks_exact_mut(3) {
        o.copy_from_slice(&c);
    }
}

/// Paints the whole frame with the background, before any geometry.
fn fill_background(r: &Raster, out: &mut [u8], frame: &Frame, lut: &[[u8; 3]]) {
    let (w, h) = (r.w, r.h);
    let f = r.focal;
    let rz = frame.right.z as f32;
    let uz = frame.up.z as f32;
    let fz = frame.fwd.z as f32;
    let n = lut.len();
    if n == 0 || w == 0 {
        return;
    }
    let top = (n - 1) as i32;
    let scale = 0.5 * (n - 1) as f32;
    // The table index is affine along a row: step it in 16.16 fixed point.
    const ONE: f32 = 65536.0;
    let lim = 4.0 * n as f32;
    let wf = w as f32;
    for (row, orow) in out.chunks_exact_mut(w * 3).take(h).enumerate() {
        let b = (r.cy - (row as f32 + 0.5)) / f;
        let inv_len = 1.0 / (1.0 + b * b).sqrt();
        let t0 = (fz + uz * b + rz * (0.5 - r.cx) / f) * inv_len;
        let dt = rz / f * inv_len;
        // Clamped in float first, so the fixed-point sums cannot overflow (NaN gives 0).
        let i0 = (((t0 + 1.0) * scale + 0.5).clamp(-lim, lim) * ONE) as i32;
        let di = ((dt * scale).clamp(-lim / w as f32, lim / w as f32) * ONE) as i32;
        // Runs of one colour: the index changes every 65536 / |di| pixels at most.
        let (i0, di) = (i0 as i64, di as i64);
        let inv_di = if di != 0 { 1.0 / di as f32 } else { 0.0 };
        let mut x = 0usize;
        while x < w {
            let fi = i0 + di * x as i64;
            let c = (fi >> 16).clamp(0, top as i64);
            // Pixels until the index leaves c (near enough: each run recomputes its colour).
            let steps = if di > 0 && c < top as i64 {
                ceil_clamp((((c + 1) << 16) - fi) as f32 * inv_di, wf)
            } else if di < 0 && c > 0 {
                ceil_clamp(((c << 16) - 1 - fi) as f32 * inv_di, wf)
            } else {
                w
            };
            let next = (x + steps) as i64;
            let end = (next.max(x as i64 + 1) as usize).min(w);
            fill_run(&mut orow[x * 3..end * 3], lut[c as usize]);
            x = end;
        }
    }
}
