//! Line plots to PNG, with no system dependencies: learning curves (`curve.png`) and the
//! experiment figures (mean and one standard deviation over seeds). A small raster canvas,
//! an 8x8 bitmap font and the `png` encoder.

use std::path::Path;

use anyhow::{Context, Result};

/// One curve: points `(x, y)`, optionally a band `y +- spread` drawn under it.
#[derive(Debug, Clone, Default)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// Abscissae, increasing.
    pub x: Vec<f64>,
    /// Ordinates.
    pub y: Vec<f64>,
    /// Half-width of the band at each point (e.g. one standard deviation over seeds).
    pub spread: Option<Vec<f64>>,
}

/// One set of axes.
#[derive(Debug, Clone, Default)]
pub struct Panel {
    /// Title above the axes.
    pub title: String,
    /// Label under the x axis.
    pub x_label: String,
    /// Label of the y axis (drawn above it).
    pub y_label: String,
    /// The curves.
    pub series: Vec<Series>,
    /// Fixed y range; `None` fits the data.
    pub y_range: Option<(f64, f64)>,
}

/// Colours of successive series (the usual ten-colour cycle).
const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
];

struct Canvas {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl Canvas {
    fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            rgb: vec![255; width * height * 3],
        }
    }

    fn blend(&mut self, x: i64, y: i64, c: [u8; 3], alpha: f64) {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return;
        }
        let i = (y as usize * self.width + x as usize) * 3;
        for k in 0..3 {
            let old = self.rgb[i + k] as f64;
            self.rgb[i + k] = (old + (c[k] as f64 - old) * alpha).round() as u8;
        }
    }

    fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
        for y in y0.min(y1)..=y0.max(y1) {
            for x in x0.min(x1)..=x0.max(x1) {
                self.blend(x, y, c, 1.0);
            }
        }
    }

    /// A line `width` pixels wide (samples along the segment).
    fn line(&mut self, a: (f64, f64), b: (f64, f64), c: [u8; 3], width: f64) {
        let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()) * 2.0)
            .ceil()
            .max(1.0) as usize;
        let r = width / 2.0;
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
            for dy in (-r.ceil() as i64)..=(r.ceil() as i64) {
                for dx in (-r.ceil() as i64)..=(r.ceil() as i64) {
                    let (px, py) = (x.round() as i64 + dx, y.round() as i64 + dy);
                    let d = ((px as f64 - x).powi(2) + (py as f64 - y).powi(2)).sqrt();
                    if d <= r + 0.5 {
                        self.blend(px, py, c, (r + 0.5 - d).clamp(0.0, 1.0));
                    }
                }
            }
        }
    }

    /// Text with its top-left corner at `(x, y)`, each font pixel `scale` pixels.
    fn text(&mut self, x: i64, y: i64, s: &str, c: [u8; 3], scale: i64) {
        for (k, ch) in s.chars().enumerate() {
            let glyph = font8x8::legacy::BASIC_LEGACY
                .get(ch as usize)
                .copied()
                .unwrap_or([0; 8]);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits & (1 << col) != 0 {
                        let (px, py) = (x + (k as i64 * 8 + col) * scale, y + row as i64 * scale);
                        self.rect(px, py, px + scale - 1, py + scale - 1, c);
                    }
                }
            }
        }
    }

    fn text_width(s: &str, scale: i64) -> i64 {
        s.chars().count() as i64 * 8 * scale
    }
}

/// Up to about `n` round tick values covering `[lo, hi]`.
fn ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

fn label(v: f64) -> String {
    if v.abs() >= 10_000.0 {
        format!("{:.0}k", v / 1000.0)
    } else if v.fract().abs() < 1e-9 {
        format!("{v:.0}")
    } else if (v * 10.0).fract().abs() < 1e-9 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

const PANEL_W: usize = 560;
const PANEL_H: usize = 400;

fn draw_panel(canvas: &mut Canvas, panel: &Panel, ox: i64) {
    let black = [0, 0, 0];
    let grey = [225, 225, 225];
    let (left, right, top, bottom) = (
        ox + 70,
        ox + PANEL_W as i64 - 20,
        50i64,
        PANEL_H as i64 - 60,
    );
    let points = panel.series.iter().flat_map(|s| {
        s.x.iter()
            .copied()
            .zip(s.y.iter().copied())
            .enumerate()
            .map(move |(i, p)| (s, i, p))
    });
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (s, i, (x, y)) in points {
        let sp = s
            .spread
            .as_ref()
            .and_then(|v| v.get(i))
            .copied()
            .unwrap_or(0.0);
        if x.is_finite() && y.is_finite() {
            (x0, x1) = (x0.min(x), x1.max(x));
            (y0, y1) = (y0.min(y - sp), y1.max(y + sp));
        }
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if x1 - x0 < 1e-12 {
        x1 = x0 + 1.0;
    }
    if let Some((a, b)) = panel.y_range {
        (y0, y1) = (a, b);
    } else {
        // A flat curve still gets a readable range around it.
        let pad = ((y1 - y0) * 0.05).max(0.05 * y0.abs().max(y1.abs()).max(1.0));
        (y0, y1) = (y0 - pad, y1 + pad);
    }
    let px = |x: f64| left as f64 + (x - x0) / (x1 - x0) * (right - left) as f64;
    let py = |y: f64| bottom as f64 - (y - y0) / (y1 - y0) * (bottom - top) as f64;
    for t in ticks(y0, y1, 6) {
        let y = py(t).round() as i64;
        canvas.rect(left, y, right, y, grey);
        let l = label(t);
        canvas.text(left - 6 - Canvas::text_width(&l, 1), y - 4, &l, black, 1);
    }
    for t in ticks(x0, x1, 6) {
        let x = px(t).round() as i64;
        canvas.rect(x, top, x, bottom, grey);
        let l = label(t);
        canvas.text(x - Canvas::text_width(&l, 1) / 2, bottom + 8, &l, black, 1);
    }
    canvas.rect(left, top, left, bottom, black);
    canvas.rect(left, bottom, right, bottom, black);
    let title_w = Canvas::text_width(&panel.title, 2);
    canvas.text(
        ox + PANEL_W as i64 / 2 - title_w / 2,
        12,
        &panel.title,
        black,
        2,
    );
    canvas.text(left, top - 14, &panel.y_label, black, 1);
    let xl_w = Canvas::text_width(&panel.x_label, 1);
    canvas.text(
        (left + right) / 2 - xl_w / 2,
        bottom + 26,
        &panel.x_label,
        black,
        1,
    );
    // Every band first, then every line over them, so no band tints another series' line.
    for (k, s) in panel.series.iter().enumerate() {
        let c = PALETTE[k % PALETTE.len()];
        if let Some(spread) = &s.spread {
            // The band, column by column between consecutive points.
            for w in 0..s.x.len().saturating_sub(1) {
                let (xa, xb) = (px(s.x[w]), px(s.x[w + 1]));
                // Every pixel column from this point up to the next one, none skipped
                // (the next segment draws the next point's column).
                let (first, last) = (xa.round() as i64, xb.round() as i64);
                let last = if w + 2 == s.x.len() { last } else { last - 1 };
                for x in first..=last.max(first) {
                    let t = ((x as f64 - xa) / (xb - xa).max(1e-9)).clamp(0.0, 1.0);
                    let y = s.y[w] + (s.y[w + 1] - s.y[w]) * t;
                    let sp = spread[w] + (spread[w + 1] - spread[w]) * t;
                    let (ya, yb) = (
                        py((y + sp).min(y1)).round() as i64,
                        py((y - sp).max(y0)).round() as i64,
                    );
                    for yy in ya..=yb {
                        canvas.blend(x, yy, c, 0.18);
                    }
                }
            }
        }
    }
    for (k, s) in panel.series.iter().enumerate() {
        let c = PALETTE[k % PALETTE.len()];
        for w in 0..s.x.len().saturating_sub(1) {
            canvas.line(
                (px(s.x[w]), py(s.y[w])),
                (px(s.x[w + 1]), py(s.y[w + 1])),
                c,
                2.0,
            );
        }
        if s.x.len() == 1 {
            canvas.line((px(s.x[0]), py(s.y[0])), (px(s.x[0]), py(s.y[0])), c, 4.0);
        }
        // Legend, top left inside the axes.
        let ly = top + 8 + k as i64 * 14;
        canvas.rect(left + 10, ly + 3, left + 28, ly + 4, c);
        canvas.text(left + 34, ly, &s.label, black, 1);
    }
}

/// Draws `panels` side by side and writes the PNG to `path`.
pub fn save_png(path: &Path, panels: &[Panel]) -> Result<()> {
    let mut canvas = Canvas::new(PANEL_W * panels.len().max(1), PANEL_H);
    for (k, p) in panels.iter().enumerate() {
        draw_panel(&mut canvas, p, (k * PANEL_W) as i64);
    }
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut encoder = png::Encoder::new(
        std::io::BufWriter::new(file),
        canvas.width as u32,
        canvas.height as u32,
    );
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder
        .write_header()
        .with_context(|| format!("writing {}", path.display()))?;
    writer
        .write_image_data(&canvas.rgb)
        .with_context(|| format!("writing {}", path.display()))?;
    writer
        .finish()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        let t = ticks(0.0, 1.0, 5);
        let want = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0];
        assert_eq!(t.len(), want.len(), "{t:?}");
        assert!(
            t.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-9),
            "{t:?}"
        );
        assert_eq!(label(t[3]), "0.6");
        let t = ticks(-37.0, -3.0, 6);
        assert!(t.iter().all(|v| (v / 5.0).fract().abs() < 1e-9), "{t:?}");
        assert!(t.first().unwrap() >= &-37.0 && t.last().unwrap() <= &-3.0);
    }

    #[test]
    fn a_plot_is_a_png_with_the_curve_drawn() {
        let dir = std::env::temp_dir().join(format!("advice-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("p.png");
        let panel = Panel {
            title: "t".into(),
            series: vec![Series {
                label: "a".into(),
                x: vec![0.0, 1.0],
                y: vec![0.0, 1.0],
                spread: Some(vec![0.1, 0.1]),
            }],
            ..Panel::default()
        };
        save_png(&path, &[panel]).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (PANEL_W as u32, PANEL_H as u32));
        // The first palette colour appears (the curve), and most pixels are white.
        let px: Vec<&[u8]> = buf.chunks(3).collect();
        assert!(px.iter().any(|p| *p == PALETTE[0]));
        assert!(px.iter().filter(|p| **p == [255, 255, 255]).count() > px.len() / 2);
    }
}
