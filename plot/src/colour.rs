//! Colours: the line palette and the black-to-yellow ramp of crash maps (the paper's Fig. 1).

use plotters::style::RGBColor;

/// Distinct line colours (Tableau 10), reused in order.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

pub(crate) fn series(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// Black (t = 0) through dark red and orange to yellow (t = 1).
pub(crate) fn heat(t: f64) -> RGBColor {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    const STOPS: [(f64, [f64; 3]); 4] = [
        (0.0, [0.0, 0.0, 0.0]),
        (0.4, [170.0, 20.0, 10.0]),
        (0.7, [245.0, 120.0, 0.0]),
        (1.0, [255.0, 230.0, 0.0]),
    ];
    let k = STOPS.windows(2).position(|w| t <= w[1].0).unwrap_or(2);
    let ((t0, c0), (t1, c1)) = (STOPS[k], STOPS[k + 1]);
    let u = (t - t0) / (t1 - t0);
    let mix = |i: usize| (c0[i] + (c1[i] - c0[i]) * u).round() as u8;
    RGBColor(mix(0), mix(1), mix(2))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heat_runs_from_black_to_yellow() {
        assert_eq!(heat(0.0), RGBColor(0, 0, 0));
        assert_eq!(heat(1.0), RGBColor(255, 230, 0));
        assert_eq!(heat(f64::NAN), RGBColor(0, 0, 0));
        let mut previous = 0u32;
        for i in 0..=20 {
            let RGBColor(r, g, b) = heat(i as f64 / 20.0);
            let brightness = u32::from(r) + u32::from(g) + u32::from(b);
            assert!(brightness >= previous, "not monotonic at {i}");
            previous = brightness;
        }
    }
}
