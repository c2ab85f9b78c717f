//! Every picture of rally-plot, drawn to a temporary folder and checked: a PNG of the promised
//! size, with text in the title band and the data colours where they must be.

use std::path::Path;

use rally_plot::{
    bar_chart, contact_sheet, crash_map, line_chart, saliency_picture, Chart, RgbFrame, Series,
    SheetCell,
};

fn open(path: &Path) -> image::RgbImage {
    image::open(path).unwrap().to_rgb8()
}

/// Pixels that are neither white nor (nearly) grey, i.e. drawn in a colour.
fn coloured(img: &image::RgbImage) -> usize {
    img.pixels()
        .filter(|p| {
            let [r, g, b] = p.0;
            r.max(g).max(b) - r.min(g).min(b) > 40
        })
        .count()
}

/// Dark pixels (text, axes) in the rows `y0..y1`.
fn dark_in_rows(img: &image::RgbImage, y0: u32, y1: u32) -> usize {
    (y0..y1)
        .flat_map(|y| (0..img.width()).map(move |x| (x, y)))
        .filter(|&(x, y)| img.get_pixel(x, y).0.iter().all(|&c| c < 100))
        .count()
}

#[test]
fn line_chart_draws_lines_bands_title_and_legend() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sub/line.png");
    let xs: Vec<f64> = (0..50).map(|i| i as f64 * 1000.0).collect();
    let chart = Chart {
        title: "Distance per run".into(),
        x_label: "env steps".into(),
        y_label: "distance (m)".into(),
        series: vec![
            Series {
                label: "mean".into(),
                points: xs.iter().map(|&x| (x, x / 100.0)).collect(),
                band: Some(
                    xs.iter()
                        .map(|&x| (x, x / 100.0 - 50.0, x / 100.0 + 50.0))
                        .collect(),
                ),
            },
            Series {
                label: "other".into(),
                points: xs.iter().map(|&x| (x, 200.0)).collect(),
                band: None,
            },
        ],
    };
    line_chart(&path, &chart).unwrap();
    let img = open(&path);
    assert_eq!(img.dimensions(), (1200, 700));
    assert!(dark_in_rows(&img, 0, 45) > 100, "no title text");
    // Tableau blue of the first line and orange of the second.
    let has = |rgb: [u8; 3]| img.pixels().any(|p| p.0 == rgb);
    assert!(has([31, 119, 180]) && has([255, 127, 14]));
    assert!(coloured(&img) > 5000, "band missing");

    let empty = Chart {
        series: vec![Series {
            label: "nan".into(),
            points: vec![(f64::NAN, 1.0)],
            band: None,
        }],
        ..chart
    };
    let msg = line_chart(&dir.path().join("empty.png"), &empty)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("empty.png") && msg.contains("no finite points"),
        "{msg}"
    );
}

#[test]
fn bar_chart_draws_one_bar_per_value() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bars.png");
    let bars = vec![("paper".to_string(), 420.0), ("mnih".to_string(), 380.5)];
    bar_chart(&path, "Distance per run", "encoder", "distance (m)", &bars).unwrap();
    let img = open(&path);
    assert_eq!(img.dimensions(), (1200, 700));
    assert!(coloured(&img) > 20_000);
    // The bars fill the width: the last bar reaches the right part of the plot.
    let bar_blue = |x: u32| (60..640).any(|y| img.get_pixel(x, y).0 == [31, 119, 180]);
    assert!(
        bar_blue(800),
        "no bar in the right half: an empty segment at the end?"
    );
    bar_chart(&path, "One bar", "x", "y (m)", &bars[..1]).unwrap();
    assert!(coloured(&open(&path)) > 40_000);
    assert!(bar_chart(&path, "t", "x", "y", &[]).is_err());
    assert!(bar_chart(&path, "t", "x", "y", &[("a".into(), f64::NAN)]).is_err());
}

#[test]
fn crash_map_colours_the_worst_segment_yellow() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("crashes.png");
    let road: Vec<(f64, f64)> = (0..=200)
        .map(|i| {
            let a = i as f64 / 200.0 * 3.0;
            (300.0 * a.cos(), 150.0 * a.sin())
        })
        .collect();
    let crashes = [(road[50].0, road[50].1, 1), (road[120].0, road[120].1, 6)];
    crash_map(&path, "Crashes, test stage", &road, &crashes).unwrap();
    let img = open(&path);
    assert_eq!(img.dimensions(), (1200, 900));
    assert!(dark_in_rows(&img, 0, 45) > 100, "no title text");
    let yellow = img.pixels().filter(|p| p.0 == [255, 230, 0]).count();
    assert!(
        yellow > 50,
        "the 6-crash segment is not yellow ({yellow} px)"
    );
    crash_map(&dir.path().join("none.png"), "No crashes", &road, &[]).unwrap();
    assert!(crash_map(&path, "t", &road[..1], &crashes).is_err());
}

fn frame(width: u32, height: u32) -> RgbFrame {
    let pixels = (0..width * height)
        .flat_map(|i| [(i % 256) as u8, (i / 7 % 256) as u8, 90])
        .collect();
    RgbFrame {
        width,
        height,
        pixels,
    }
}

#[test]
fn saliency_picture_shows_the_frame_and_the_overlay() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("saliency.png");
    let f = frame(84, 84);
    let mut saliency = vec![0.0f32; 84 * 84];
    for v in &mut saliency[84 * 40..84 * 44] {
        *v = 1.0;
    }
    let lines = vec!["step 10".to_string(), "class 14".to_string()];
    saliency_picture(&path, "Guided backpropagation", &f, &saliency, 4, &lines).unwrap();
    let img = open(&path);
    assert!(img.width() > 2 * 336 && img.height() > 336);
    // The frame is copied 4x at (20, 48): its pixel (1, 0) at (24..28, 48..52).
    assert_eq!(img.get_pixel(25, 49).0, [1, 0, 90]);
    // The highlighted rows are yellow in the overlay (second panel, x from 2 * 20 + 336).
    assert_eq!(img.get_pixel(376 + 100, 48 + 42 * 4).0, [255, 230, 0]);
    assert!(saliency_picture(&path, "t", &f, &saliency[1..], 4, &lines).is_err());
}

#[test]
fn contact_sheet_has_a_cell_per_frame() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sheet.png");
    let cells: Vec<SheetCell> = (0..5)
        .map(|i| SheetCell {
            frame: frame(84, 84),
            caption: format!("frame-{i}.png"),
            detail: "class 13 (p 0.40)".into(),
            steering: i as f32 / 2.0 - 1.0,
            gas: 0.5,
            brake: 0.0,
        })
        .collect();
    contact_sheet(&path, "Predictions", &cells, 3).unwrap();
    let img = open(&path);
    // 3 columns of 216 px, 2 rows of 310 px.
    assert_eq!(img.height(), 50 + 2 * 310 + 40);
    assert!(img.width() >= 3 * 216);
    assert!(contact_sheet(&path, "none", &[], 3).is_err());
}
