//! Line plots to PNG with `plotters`: learning curves (`curve.png`) and the experiment figures
//! (mean and one standard deviation over seeds). Drawn on plotters' bitmap backend with an
//! embedded TrueType font (DejaVu Sans) and encoded with `png`, so there is no system
//! dependency.

use std::path::Path;
use std::sync::Once;

use anyhow::{Context, Result, anyhow};
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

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
    /// Label of the y axis.
    pub y_label: String,
    /// The curves.
    pub series: Vec<Series>,
    /// Fixed y range; `None` fits the data.
    pub y_range: Option<(f64, f64)>,
}

/// Colours of successive series (the usual ten-colour cycle).
pub const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
];

/// Size of one panel in pixels.
pub const PANEL_W: u32 = 640;
/// Height of the figure in pixels.
pub const PANEL_H: u32 = 440;

const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

fn register_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType font, embedded at build time.
        let _ = register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// A tick value as short text: `10`, not `10.0`; `0.25`; `-19.5`.
fn tick_label(v: f64) -> String {
    if v == v.round() && v.abs() < 1e9 {
        format!("{}", v as i64)
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// The x and y ranges of `panel`'s data (bands included), padded a little.
fn ranges(panel: &Panel) -> ((f64, f64), (f64, f64)) {
    let xs = panel.series.iter().flat_map(|s| s.x.iter().copied());
    let (x0, x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(x), b.max(x))
    });
    let (x0, x1) = if x0.is_finite() { (x0, x1) } else { (0.0, 1.0) };
    let x1 = if x1 > x0 { x1 } else { x0 + 1.0 };
    let y = panel.y_range.unwrap_or_else(|| {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for s in &panel.series {
            for (i, &y) in s.y.iter().enumerate() {
                let d = s
                    .spread
                    .as_ref()
                    .and_then(|d| d.get(i))
                    .copied()
                    .unwrap_or(0.0);
                if (y - d).is_finite() && (y + d).is_finite() {
                    lo = lo.min(y - d);
                    hi = hi.max(y + d);
                }
            }
        }
        if !lo.is_finite() {
            (0.0, 1.0)
        } else {
            let pad = ((hi - lo) * 0.05).max(1e-6);
            (lo - pad, hi + pad)
        }
    });
    ((x0, x1), y)
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &Panel,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing {}: {e:?}", panel.title);
    let ((x0, x1), (y0, y1)) = ranges(panel);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(&panel.x_label)
        .y_desc(&panel.y_label)
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14))
        .light_line_style(RGBColor(240, 240, 240))
        .max_light_lines(2)
        .x_label_formatter(&|v| tick_label(*v))
        .y_label_formatter(&|v| tick_label(*v))
        .draw()
        .map_err(err)?;
    let mut k = 0;
    for s in &panel.series {
        // An unlabelled series is a marker (an episode boundary): thin, grey, not in the legend.
        let colour = if s.label.is_empty() {
            RGBColor(170, 170, 170)
        } else {
            let [r, g, b] = PALETTE[k % PALETTE.len()];
            k += 1;
            RGBColor(r, g, b)
        };
        if let Some(spread) = &s.spread {
            let upper =
                s.x.iter()
                    .zip(&s.y)
                    .zip(spread)
                    .map(|((&x, &y), &d)| (x, y + d));
            let lower: Vec<(f64, f64)> =
                s.x.iter()
                    .zip(&s.y)
                    .zip(spread)
                    .map(|((&x, &y), &d)| (x, y - d))
                    .collect();
            let band: Vec<(f64, f64)> = upper.chain(lower.into_iter().rev()).collect();
            chart
                .draw_series(std::iter::once(Polygon::new(
                    band,
                    colour.mix(0.2).filled(),
                )))
                .map_err(err)?;
        }
        let points = s.x.iter().copied().zip(s.y.iter().copied());
        let width = if s.label.is_empty() { 1 } else { 2 };
        let drawn = chart
            .draw_series(LineSeries::new(points, colour.stroke_width(width)))
            .map_err(err)?;
        if !s.label.is_empty() {
            drawn.label(&s.label).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
            });
        }
    }
    if panel.series.iter().any(|s| !s.label.is_empty()) {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .label_font(("sans-serif", 13))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(200, 200, 200))
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

/// Renders `panels` side by side into an RGB buffer of `PANEL_W * panels` x `PANEL_H`.
pub fn render(panels: &[Panel]) -> Result<(u32, u32, Vec<u8>)> {
    register_fonts();
    let (w, h) = (PANEL_W * panels.len().max(1) as u32, PANEL_H);
    let mut rgb = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("drawing: {e:?}"))?;
        let areas = root.split_evenly((1, panels.len().max(1)));
        for (area, panel) in areas.iter().zip(panels) {
            draw_panel(area, panel)?;
        }
        root.present().map_err(|e| anyhow!("drawing: {e:?}"))?;
    }
    Ok((w, h, rgb))
}

/// Draws `panels` side by side into the PNG file `path`.
pub fn save_png(path: &Path, panels: &[Panel]) -> Result<()> {
    let (w, h, rgb) = render(panels)?;
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder
        .write_header()
        .with_context(|| format!("writing {}", path.display()))?;
    writer
        .write_image_data(&rgb)
        .with_context(|| format!("writing {}", path.display()))?;
    writer
        .finish()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn panel(title: &str) -> Panel {
        Panel {
            title: title.into(),
            x_label: "episodes".into(),
            y_label: "success".into(),
            series: vec![Series {
                label: "a".into(),
                x: vec![0.0, 1.0],
                y: vec![0.0, 1.0],
                spread: Some(vec![0.1, 0.1]),
            }],
            ..Panel::default()
        }
    }

    #[test]
    fn a_plot_is_a_png_with_the_curve_and_text_drawn() {
        let dir = std::env::temp_dir().join(format!("advice-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("p.png");
        save_png(&path, &[panel("t"), panel("u")]).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (2 * PANEL_W, PANEL_H));
        // The first palette colour appears (the curve), and most pixels are white.
        let px: Vec<&[u8]> = buf.chunks(3).collect();
        assert!(px.iter().any(|p| *p == PALETTE[0]));
        assert!(px.iter().filter(|p| **p == [255, 255, 255]).count() > px.len() / 2);
        // Text is antialiased: grey levels between black and white exist (a bitmap font
        // would draw none).
        assert!(
            px.iter()
                .any(|p| p[0] == p[1] && p[1] == p[2] && p[0] > 40 && p[0] < 200)
        );
    }

    #[test]
    fn tick_labels_are_short() {
        assert_eq!(tick_label(10.0), "10");
        assert_eq!(tick_label(-20.0), "-20");
        assert_eq!(tick_label(0.25), "0.25");
        assert_eq!(tick_label(0.1 + 0.2), "0.3");
    }

    #[test]
    fn the_title_changes_the_image() {
        let (_, _, a) = render(&[panel("success rate")]).unwrap();
        let (_, _, b) = render(&[panel("return")]).unwrap();
        assert_ne!(a, b, "the caption is drawn");
    }

    #[test]
    fn empty_and_flat_data_still_draw() {
        let flat = Panel {
            series: vec![Series {
                x: vec![5.0],
                y: vec![2.0],
                ..Series::default()
            }],
            ..Panel::default()
        };
        assert!(render(&[Panel::default(), flat]).is_ok());
    }
}
