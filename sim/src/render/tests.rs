use super::*;
use crate::world::{Barrier, RoadSample, Side, SideObject, Theme};

const W: u32 = 84;
const H: u32 = 84;

/// A straight, flat road along +x from x = 0 to x = 1000, 7 m wide.
fn straight_road(surface: Surface) -> Vec<RoadSample> {
    (0..=1000)
        .map(|i| RoadSample {
            s: i as f64,
            centre: Vec3::new(i as f64, 0.0, 0.0),
            heading: 0.0,
            bank: 0.0,
            half_width: 3.5,
            curvature: 0.0,
            surface,
        })
        .collect()
}

fn scene<'a>(road: &'a [RoadSample], theme: Theme) -> Scene<'a> {
    Scene {
        road,
        sample_spacing: 1.0,
        barriers: &[],
        objects: &[],
        theme,
    }
}

fn camera(x: f64, y: f64, z: f64, yaw: f64, pitch: f64, roll: f64) -> Camera {
    Camera {
        position: Vec3::new(x, y, z),
        yaw,
        pitch,
        roll,
        fov_y_deg: 60.0,
    }
}

fn render(scene: &Scene, cam: &Camera, s: f64) -> Vec<u8> {
    let mut r = Renderer::new(W, H);
    let mut out = vec![0u8; (W * H * 3) as usize];
    r.render(scene, cam, &Lighting::default(), s, &mut out);
    out
}

fn px(img: &[u8], x: u32, y: u32) -> [f32; 3] {
    let i = ((y * W + x) * 3) as usize;
    [img[i] as f32, img[i + 1] as f32, img[i + 2] as f32]
}

/// Mean colour of a block of pixels.
fn block(img: &[u8], x0: u32, y0: u32, x1: u32, y1: u32) -> [f32; 3] {
    let mut sum = [0.0; 3];
    let mut n = 0.0;
    for y in y0..y1 {
        for x in x0..x1 {
            let p = px(img, x, y);
            for k in 0..3 {
                sum[k] += p[k];
            }
            n += 1.0;
        }
    }
    sum.map(|v| v / n)
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn is_tarmac(p: [f32; 3]) -> bool {
    let grey = (p[0] - p[1]).abs() < 12.0 && (p[2] - p[0]).abs() < 16.0;
    grey && (50.0..115.0).contains(&p[0])
}

fn is_sky(p: [f32; 3]) -> bool {
    p[2] > p[0] + 20.0 && p[2] > 150.0
}

#[test]
fn straight_view_has_road_below_and_sky_above() {
    let road = straight_road(Surface::Tarmac);
    let sc = scene(&road, Theme::Mountain);
    // In the right-hand lane, 1.2 m above the road, looking along it.
    let img = render(&sc, &camera(100.0, -1.75, 1.2, 0.0, 0.0, 0.0), 100.0);
    for y in H - 6..H {
        for x in W / 2 - 3..W / 2 + 3 {
            let p = px(&img, x, y);
            assert!(is_tarmac(p), "pixel ({x}, {y}) = {p:?} is not tarmac");
        }
    }
    for y in 0..4 {
        for x in 0..W {
            let p = px(&img, x, y);
            assert!(is_sky(p), "pixel ({x}, {y}) = {p:?} is not sky");
        }
    }
}

#[test]
fn surfaces_have_their_colours() {
    let mut seen = Vec::new();
    for surface in [
        Surface::Tarmac,
        Surface::Gravel,
        Surface::Snow,
        Surface::Ice,
    ] {
        let road = straight_road(surface);
        let sc = scene(&road, Theme::Mountain);
        let img = render(&sc, &camera(100.0, -1.75, 1.2, 0.0, 0.0, 0.0), 100.0);
        let c = block(&img, W / 2 - 4, H - 8, W / 2 + 4, H);
        for other in &seen {
            assert!(
                dist(c, *other) > 15.0,
                "{surface:?} {c:?} looks like {other:?}"
            );
        }
        seen.push(c);
    }
    // Gravel is brown (red above blue), snow is whitish-blue.
    assert!(seen[1][0] > seen[1][2] + 20.0, "gravel {:?}", seen[1]);
    assert!(
        seen[2][2] > 200.0 && seen[2][2] >= seen[2][0],
        "snow {:?}",
        seen[2]
    );
}

#[test]
fn rolling_tilts_the_horizon() {
    let road = straight_road(Surface::Tarmac);
    let sc = scene(&road, Theme::Mountain);
    let level = render(&sc, &camera(100.0, -1.75, 1.2, 0.0, -0.1, 0.0), 100.0);
    let a = block(&level, 0, 0, 6, 6);
    let b = block(&level, W - 6, 0, W, 6);
    assert!(dist(a, b) < 10.0, "level view: corners {a:?} {b:?}");
    // Leaning right: the horizon rises on the right.
    let rolled = render(&sc, &camera(100.0, -1.75, 1.2, 0.0, -0.1, 0.8), 100.0);
    let a = block(&rolled, 0, 0, 6, 6);
    let b = block(&rolled, W - 6, 0, W, 6);
    assert!(dist(a, b) > 60.0, "rolled view: corners {a:?} {b:?}");
    assert!(is_sky(a), "top left should be sky, is {a:?}");
    assert!(!is_sky(b), "top right should be ground, is {b:?}");
}

#[test]
fn looking_across_the_road_sees_no_road_below() {
    let road = straight_road(Surface::Tarmac);
    let sc = scene(&road, Theme::Mountain);
    // In the left-hand lane, turned 90 degrees to the left.
    let img = render(
        &sc,
        &camera(100.0, 1.75, 1.2, std::f64::consts::FRAC_PI_2, 0.0, 0.0),
        100.0,
    );
    for y in H - 4..H {
        for x in W / 2 - 2..W / 2 + 2 {
            let p = px(&img, x, y);
            assert!(!is_tarmac(p), "pixel ({x}, {y}) = {p:?} looks like tarmac");
        }
    }
    // Turned right instead, across the road: the road lies in the lower half, not at the
    // horizon and not in the sky.
    let img = render(
        &sc,
        &camera(100.0, 1.75, 1.2, -std::f64::consts::FRAC_PI_2, 0.0, 0.0),
        100.0,
    );
    assert!(is_tarmac(px(&img, W / 2, H - 1)));
    assert!(is_sky(px(&img, W / 2, 2)));
}

#[test]
fn themes_look_different() {
    let road = straight_road(Surface::Tarmac);
    let themes = [
        Theme::Coast,
        Theme::Mountain,
        Theme::Snow,
        Theme::Desert,
        Theme::Forest,
    ];
    let means: Vec<[f32; 3]> = themes
        .iter()
        .map(|&t| {
            let sc = scene(&road, t);
            // Looking a little to the side, so the scenery fills most of the frame.
            let img = render(&sc, &camera(100.0, -1.75, 1.2, 0.3, -0.05, 0.0), 100.0);
            block(&img, 0, 0, W, H)
        })
        .collect();
    for i in 0..themes.len() {
        for j in i + 1..themes.len() {
            let d = dist(means[i], means[j]);
            assert!(
                d > 12.0,
                "{:?} {:?} and {:?} {:?} differ by only {d}",
                themes[i],
                means[i],
                themes[j],
                means[j]
            );
        }
    }
}

#[test]
fn lighting_changes_the_picture() {
    let road = straight_road(Surface::Tarmac);
    let sc = scene(&road, Theme::Coast);
    let cam = camera(100.0, -1.75, 1.2, 0.0, 0.0, 0.0);
    let mut r = Renderer::new(W, H);
    let mut a = vec![0u8; (W * H * 3) as usize];
    let mut b = a.clone();
    r.render(&sc, &cam, &Lighting::default(), 100.0, &mut a);
    let dusk = Lighting {
        brightness: 0.6,
        sky_tint: [0.1, -0.05, -0.1],
        haze: 0.8,
        time_s: 3.0,
    };
    r.render(&sc, &cam, &dusk, 100.0, &mut b);
    let ma = block(&a, 0, 0, W, H);
    let mb = block(&b, 0, 0, W, H);
    assert!(
        ma.iter().sum::<f32>() > mb.iter().sum::<f32>() + 60.0,
        "{ma:?} vs {mb:?}"
    );
}

fn check_no_panic(sc: &Scene, cam: &Camera, light: &Lighting, s: f64) {
    let mut r = Renderer::new(W, H);
    let mut out = vec![7u8; (W * H * 3) as usize];
    r.render(sc, cam, light, s, &mut out);
    // Every pixel was written: the same picture from a differently filled buffer.
    let mut again = vec![200u8; out.len()];
    r.render(sc, cam, light, s, &mut again);
    assert_eq!(out, again, "camera {cam:?}");
}

#[test]
fn odd_cameras_and_scenes_do_not_panic() {
    let road = straight_road(Surface::Tarmac);
    let barriers = [Barrier {
        kind: BarrierKind::GuardRail,
        side: Side::Right,
        s_start: 50.0,
        s_end: 300.0,
        offset: 0.5,
        height: 0.8,
    }];
    let objects: Vec<SideObject> = (60..300)
        .step_by(7)
        .map(|i| SideObject {
            kind: [
                ObjectKind::Tree,
                ObjectKind::Pole,
                ObjectKind::Rock,
                ObjectKind::Bush,
            ][i % 4],
            s: i as f64,
            position: Vec3::new(i as f64, 6.0, 0.0),
            radius: 0.5,
            height: 5.0,
        })
        .collect();
    let full = Scene {
        road: &road,
        sample_spacing: 1.0,
        barriers: &barriers,
        objects: &objects,
        theme: Theme::Forest,
    };
    let light = Lighting::default();
    let pi = std::f64::consts::PI;
    let cams = [
        camera(100.0, 0.0, -5.0, 0.0, 0.3, 0.0), // under the road, looking up
        camera(100.0, 0.0, 0.0, 0.0, 0.0, 0.0),  // eye in the road plane
        camera(100.0, 0.0, 0.05, 0.0, -1.5, 0.0), // nose on the road
        camera(1.0e6, -3.0e5, 50.0, 1.0, 0.0, 0.0), // far away
        camera(100.0, 0.0, 1.2, 0.0, pi / 2.0, 0.0),
        camera(100.0, 0.0, 1.2, 0.0, -pi / 2.0, 0.0),
        camera(100.0, 0.0, 1.2, 1.0e9, 3.0, pi),
        camera(100.0, 0.0, 1.2, 0.0, 0.0, -2.0 * pi),
        camera(200.0, 6.0, 1.0, pi / 2.0, 0.0, 0.0), // inside a tree
        camera(100.0, 0.0, 1.2, f64::NAN, 0.0, 0.0),
        camera(f64::NAN, 0.0, 1.2, 0.0, 0.0, 0.0),
        camera(f64::INFINITY, 0.0, 1.2, 0.0, 0.0, 0.0),
        Camera {
            fov_y_deg: 0.0,
            ..camera(100.0, 0.0, 1.2, 0.0, 0.0, 0.0)
        },
        Camera {
            fov_y_deg: 179.9,
            ..camera(100.0, 0.0, 1.2, 0.0, 0.0, 0.0)
        },
        Camera {
            fov_y_deg: f64::NAN,
            ..camera(100.0, 0.0, 1.2, 0.0, 0.0, 0.0)
        },
    ];
    for cam in &cams {
        for s in [100.0, -1e9, 1e12, f64::NAN, 990.0] {
            check_no_panic(&full, cam, &light, s);
        }
    }
    let odd_light = Lighting {
        brightness: f32::NAN,
        sky_tint: [f32::INFINITY, -3.0, f32::NAN],
        haze: -4.0,
        time_s: 1e30,
    };
    check_no_panic(&full, &cams[0], &odd_light, 100.0);

    // Degenerate roads: empty, one sample, all samples on one point, NaN samples, zero spacing.
    let one = &road[..1];
    let mut same = road.clone();
    for r in &mut same {
        r.centre = Vec3::new(5.0, 0.0, 0.0);
    }
    let mut nan = road.clone();
    for r in nan.iter_mut().step_by(3) {
        r.centre.z = f64::NAN;
        r.half_width = f64::NAN;
        r.bank = f64::INFINITY;
        r.curvature = f64::NAN;
    }
    let cam = camera(100.0, 0.0, 1.2, 0.0, 0.0, 0.0);
    for rd in [&[][..], one, &same, &nan] {
        let sc = scene(rd, Theme::Snow);
        check_no_panic(&sc, &cam, &light, 100.0);
    }
    for spacing in [0.0, -1.0, f64::NAN, 1e-9, 1e9] {
        let sc = Scene {
            sample_spacing: spacing,
            ..full
        };
        check_no_panic(&sc, &cam, &light, 100.0);
    }
    // Unsorted objects and inverted barriers.
    let mut shuffled = objects.clone();
    shuffled.reverse();
    let bad = [Barrier {
        s_start: 300.0,
        s_end: 50.0,
        offset: f64::NAN,
        height: -1.0,
        ..barriers[0]
    }];
    let sc = Scene {
        objects: &shuffled,
        barriers: &bad,
        ..full
    };
    check_no_panic(&sc, &cam, &light, 100.0);
}

#[test]
fn under_the_road_the_road_is_not_drawn() {
    let road = straight_road(Surface::Tarmac);
    let sc = scene(&road, Theme::Mountain);
    // Below the road, looking up at it: one-sided road and ground vanish, the sky shows.
    let img = render(&sc, &camera(100.0, 0.0, -3.0, 0.0, 0.5, 0.0), 100.0);
    let c = block(&img, W / 2 - 4, H / 2 - 4, W / 2 + 4, H / 2 + 4);
    assert!(is_sky(c), "{c:?}");
}

#[test]
fn zero_sized_renderer_is_fine() {
    let road = straight_road(Surface::Tarmac);
    let sc = scene(&road, Theme::Mountain);
    let mut r = Renderer::new(0, 0);
    r.render(
        &sc,
        &camera(100.0, 0.0, 1.2, 0.0, 0.0, 0.0),
        &Lighting::default(),
        100.0,
        &mut [],
    );
}

#[test]
#[should_panic(expected = "width * height * 3")]
fn wrong_buffer_size_is_an_error() {
    let road = straight_road(Surface::Tarmac);
    let sc = scene(&road, Theme::Mountain);
    let mut r = Renderer::new(W, H);
    let mut out = vec![0u8; 10];
    r.render(
        &sc,
        &camera(100.0, 0.0, 1.2, 0.0, 0.0, 0.0),
        &Lighting::default(),
        100.0,
        &mut out,
    );
}

#[test]
fn same_inputs_give_the_same_bytes() {
    let stage = synthetic::SyntheticStage::new(Theme::Mountain, 1500);
    let sc = stage.scene();
    let light = Lighting {
        brightness: 0.9,
        sky_tint: [0.02, 0.0, -0.03],
        haze: 0.4,
        time_s: 12.5,
    };
    let mut r1 = Renderer::new(W, H);
    let mut r2 = Renderer::new(W, H);
    let mut a = vec![0u8; (W * H * 3) as usize];
    let mut b = vec![255u8; a.len()];
    for s in [20.0, 300.0, 510.0, 900.0] {
        let cam = stage.camera(s, -1.5, 0.4, 60.0);
        // A renderer that drew something else before gives the same picture as a fresh one.
        r1.render(
            &sc,
            &stage.camera(s + 50.0, 1.0, -0.2, 45.0),
            &light,
            s + 50.0,
            &mut a,
        );
        r1.render(&sc, &cam, &light, s, &mut a);
        r2.render(&sc, &cam, &light, s, &mut b);
        assert_eq!(a, b, "s = {s}");
    }
}

#[test]
fn synthetic_stage_is_mostly_road_and_scenery() {
    // Along the whole synthetic stage the camera sees road at the bottom centre and sky at the
    // top: the projection, the level of detail and the culling hold up on curves and hills.
    for theme in [
        Theme::Coast,
        Theme::Mountain,
        Theme::Snow,
        Theme::Desert,
        Theme::Forest,
    ] {
        let stage = synthetic::SyntheticStage::new(theme, 2000);
        let sc = stage.scene();
        let pal = palette(theme);
        let mut r = Renderer::new(W, H);
        let mut out = vec![0u8; (W * H * 3) as usize];
        for s in (30..1600).step_by(97) {
            let cam = stage.camera(s as f64, -1.5, 0.0, 60.0);
            r.render(&sc, &cam, &Lighting::default(), s as f64, &mut out);
            let bottom = px(&out, W / 2, H - 2);
            let i = s as usize;
            let want = surface_colour(stage.road[i].surface, &pal).map(|c| c * 255.0);
            assert!(
                dist(bottom, want) < 40.0 || dist(bottom, LINE.map(|c| c * 255.0)) < 40.0,
                "{theme:?} s = {s}: bottom {bottom:?}, road {want:?}"
            );
        }
    }
}

#[test]
fn the_road_has_no_cracks() {
    // Looking straight down on the road from 3 m: every pixel is covered by some polygon (the
    // strips of the road and its markings share edges exactly), none shows the background.
    for (surface, x) in [
        (Surface::Tarmac, 100.3),
        (Surface::Tarmac, 103.0),
        (Surface::Gravel, 250.5),
    ] {
        let road = straight_road(surface);
        let sc = scene(&road, Theme::Coast);
        for yaw in [0.0, 0.3, 1.2] {
            let mut r = Renderer::new(W, H);
            let mut out = vec![0u8; (W * H * 3) as usize];
            let cam = Camera {
                fov_y_deg: 50.0,
                ..camera(x, -0.4, 3.0, yaw, -std::f64::consts::FRAC_PI_2 + 0.01, 0.0)
            };
            r.render(&sc, &cam, &Lighting::default(), x, &mut out);
            let holes = r.raster.zbuf.iter().filter(|&&z| z <= 0.0).count();
            assert_eq!(holes, 0, "{surface:?} at x = {x}, yaw {yaw}");
        }
    }
}

#[test]
fn the_road_under_the_camera_is_drawn() {
    // The road passes under the camera: near-plane clipping keeps the bottom rows covered.
    let road = straight_road(Surface::Tarmac);
    let sc = scene(&road, Theme::Mountain);
    let mut r = Renderer::new(W, H);
    let mut out = vec![0u8; (W * H * 3) as usize];
    r.render(
        &sc,
        &camera(100.0, -1.75, 1.2, 0.0, -0.5, 0.0),
        &Lighting::default(),
        100.0,
        &mut out,
    );
    for y in H / 2..H {
        for x in 0..W {
            assert!(
                r.raster.zbuf[(y * W + x) as usize] > 0.0,
                "pixel ({x}, {y}) not covered"
            );
        }
    }
}
