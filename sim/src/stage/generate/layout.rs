//! Draws a stage layout as stage-file text (docs/stages.md): straights, corners with clothoid
//! transitions and blocks of hairpins, in a theme's [`Style`], from a seeded random stream. The
//! real loader validates what it writes; a layout may still fail (the road touching itself),
//! which the caller handles by drawing again.

use super::style::Style;
use super::theme_name;
use crate::world::Theme;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::fmt::Write as _;

/// What a layout is drawn for.
#[derive(Clone, Copy, Debug)]
pub struct Plan<'a> {
    /// The stage's name (`name = ...`); it also seeds the jitter of side objects.
    pub name: &'a str,
    pub description: &'a str,
    /// Scenery and road character.
    pub theme: Theme,
    /// Length aimed at, m; the drawn layout ends near it (within a few tens of metres when the
    /// last corner ends close to it, longer when it overshoots: callers check).
    pub length_m: f64,
}

/// Draws one layout from `rng` and returns it as stage-file text, from `name = ...` on.
pub fn draw_toml(plan: &Plan, rng: &mut ChaCha8Rng) -> String {
    let style = Style::of(plan.theme);
    let mut writer = Writer {
        style,
        target_m: plan.length_m,
        rng,
        out: String::new(),
        length: 0.0,
        heading: 0.0,
        base: 0.0,
        grade: 0.0,
        surface: style.main_surface,
        patch_allowed: true,
    };
    writer.draw();
    let mut text = String::new();
    let _ = writeln!(text, "name = \"{}\"", plan.name);
    let _ = writeln!(text, "theme = \"{}\"", theme_name(plan.theme));
    let _ = writeln!(text, "description = \"{}\"\n", plan.description);
    let _ = writeln!(
        text,
        "[start]\nx = 0.0\ny = 0.0\nz = 100.0\nheading_deg = 90.0\n"
    );
    let _ = writeln!(
        text,
        "[defaults]\nwidth = {}\nsurface = \"{}\"\nbank = {}\n",
        style.width.0, style.main_surface, style.bank
    );
    text.push_str(&writer.out);
    text
}

fn side_table(spec: &str) -> String {
    if spec.is_empty() {
        String::new()
    } else {
        format!("{{ {spec} }}")
    }
}

/// Rounds to 0.1, so the file reads well.
fn round(x: f64) -> f64 {
    (x * 10.0).round() / 10.0
}

/// The layout drawn so far.
struct Writer<'a> {
    style: &'static Style,
    target_m: f64,
    rng: &'a mut ChaCha8Rng,
    out: String,
    length: f64,
    /// Heading relative to the start, degrees.
    heading: f64,
    /// The direction the stage progresses in, relative to the start, degrees; wanders slowly.
    base: f64,
    grade: f64,
    surface: &'static str,
    /// Off for the final straight: the finish is on the main surface.
    patch_allowed: bool,
}

impl Writer<'_> {
    /// Grade line and the other shared lines (width, surface, sides) of a new piece of road.
    fn common(&mut self, corner: bool, hairpin: bool) -> (String, String) {
        let r = self.style;
        let mut text = String::new();
        // Surface patches last a section or two.
        if self.surface == r.patch_surface {
            if self.rng.random_bool(0.6) {
                self.surface = r.main_surface;
            }
        } else if self.patch_allowed && self.rng.random_bool(r.patch_chance) {
            self.surface = r.patch_surface;
        }
        let limit = if hairpin {
            r.max_grade.min(6.0)
        } else {
            r.max_grade
        };
        let grade =
            (self.grade + self.rng.random_range(-3.0..3.0) + 0.15 * (r.grade_bias - self.grade))
                .clamp(-limit, limit);
        self.grade = round(grade);
        let width = round(self.rng.random_range(r.width.0..r.width.1));
        let (left, right) = (r.sides)(self.rng, corner);
        let grade_line = format!("grade = {}\n", self.grade);
        let _ = writeln!(text, "width = {width}");
        let _ = writeln!(text, "surface = \"{}\"", self.surface);
        let _ = writeln!(text, "left = {}", side_table(&left));
        let _ = writeln!(text, "right = {}", side_table(&right));
        (grade_line, text)
    }

    fn straight(&mut self, length: f64) {
        let length = round(length);
        let (grade, common) = self.common(false, false);
        let _ = writeln!(
            self.out,
            "[[section]]\nkind = \"straight\"\nlength = {length}"
        );
        self.out.push_str(&grade);
        if length > 60.0 && self.rng.random_bool(0.3) {
            // Crests and dips, gentle enough for the grade limit.
            let hump = round(self.rng.random_range(-1.0..1.0) * (length * 0.02).min(2.5));
            if hump.abs() >= 0.3 {
                let _ = writeln!(self.out, "hump = {hump}");
            }
        }
        self.out.push_str(&common);
        self.out.push('\n');
        self.length += length;
    }

    /// A corner turning `angle` degrees (signed, positive left) at `radius`, with clothoid
    /// transitions in and out.
    fn corner(&mut self, angle: f64, radius: f64, hairpin: bool) {
        let radius = round(radius);
        let transition = round((radius * 0.5).clamp(10.0, 40.0));
        // Each transition turns half as much as an arc of its length.
        let transition_turn = (transition / radius).to_degrees();
        let arc_angle = round(angle.abs() - transition_turn).max(5.0);
        let turn = if angle > 0.0 { "left" } else { "right" };
        let label = if hairpin { "hairpin" } else { "corner" };
        let (grade, common) = self.common(true, hairpin);
        let _ = writeln!(
            self.out,
            "# {label}: {turn} {:.0} degrees\n[[section]]\nkind = \"transition\"\nlength = {transition}\n{common}",
            angle.abs()
        );
        let _ = writeln!(
            self.out,
            "[[section]]\nkind = \"arc\"\nradius = {radius}\nturn = \"{turn}\"\nangle_deg = {arc_angle}"
        );
        if hairpin {
            let _ = writeln!(self.out, "bank = 6");
        }
        self.out.push_str(&grade);
        self.out.push_str(&common);
        let _ = writeln!(
            self.out,
            "\n[[section]]\nkind = \"transition\"\nlength = {transition}\n{common}"
        );
        let turned = (arc_angle + transition_turn) * angle.signum();
        self.heading += turned;
        self.length += 2.0 * transition + arc_angle.to_radians() * radius;
    }

    /// A block of switchbacks: across the direction of progress, zig-zag, and back.
    fn hairpin_block(&mut self) {
        let r = self.style;
        let count = self
            .rng
            .random_range(r.hairpins_per_block.0..=r.hairpins_per_block.1);
        // Turn across the direction of progress first, then zig-zag up the slope.
        let mut side = if self.rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let across = self.base + 85.0 * side;
        let first = across - self.heading;
        let radius = self.rng.random_range(r.radius.0..r.radius.1).max(25.0);
        self.corner(first, radius, false);
        for _ in 0..count {
            let length = self.rng.random_range(70.0..150.0);
            self.straight(length);
            side = -side;
            let target = self.base + 85.0 * side;
            let radius = self.rng.random_range(10.0..15.0);
            self.corner(target - self.heading, radius, true);
        }
        let length = self.rng.random_range(60.0..120.0);
        self.straight(length);
        let back = self.base - self.heading;
        let radius = self.rng.random_range(r.radius.0..r.radius.1).max(25.0);
        self.corner(back, radius, false);
    }

    fn draw(&mut self) {
        let r = self.style;
        while self.length < self.target_m - 400.0 {
            let length = self.rng.random_range(r.straight.0..r.straight.1);
            self.straight(length);
            if self.length < self.target_m - 1500.0 && self.rng.random_bool(r.hairpin_chance) {
                self.hairpin_block();
                continue;
            }
            self.base = (self.base + self.rng.random_range(-15.0..15.0)).clamp(-50.0, 50.0);
            let radius = self.rng.random_range(r.radius.0..r.radius.1);
            let mut angle = self.rng.random_range(20.0..110.0)
                * if self.rng.random_bool(0.5) { 1.0 } else { -1.0 };
            // Keep heading within 70 degrees of the direction of progress.
            if (self.heading + angle - self.base).abs() > 70.0 {
                angle = -angle;
            }
            if (self.heading + angle - self.base).abs() > 70.0 {
                angle = self.base - self.heading;
            }
            if angle.abs() < 10.0 {
                continue;
            }
            self.corner(angle, radius, false);
        }
        let rest = (self.target_m - self.length).max(20.0);
        self.surface = r.main_surface;
        self.patch_allowed = false;
        self.straight(rest);
    }
}
