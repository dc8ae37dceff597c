//! Line plots as PNG files, drawn with `plotters` on [`Canvas`] (an RGB buffer with
//! text from a built-in font: no system fonts needed), encoded with `png` and written
//! atomically.

pub mod canvas;

use canvas::Canvas;
use crate::error::{Error, Result};
use plotters::coord::ranged1d::{AsRangedCoord, Ranged, ValueFormatter};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// The size of a single-panel plot, pixels.
const SIZE: (u32, u32) = (900, 560);
/// The family name plotters' styles carry (the canvas has one font and ignores it).
const FONT: &str = "sans-serif";

/// Distinct, colour-blind-friendly line colours (Okabe–Ito, then black).
const COLOURS: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(120, 120, 0),
    RGBColor(0, 0, 0),
];

/// One panel's content.
struct Panel<'a> {
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    series: &'a [(&'a str, Vec<(f64, f64)>)],
    log_y: bool,
}

/// The points of a series that can be drawn: finite, and y > 0 on a log axis.
fn drawable(points: &[(f64, f64)], log_y: bool) -> Vec<(f64, f64)> {
    points.iter().copied().filter(|&(x, y)| x.is_finite() && y.is_finite() && (!log_y || y > 0.0)).collect()
}

/// A range around `lo..hi` with a margin, widened where it is a single value.
fn padded(lo: f64, hi: f64, log: bool) -> (f64, f64) {
    if !lo.is_finite() || !hi.is_finite() {
        return if log { (0.1, 10.0) } else { (0.0, 1.0) };
    }
    if log {
        let (lo, hi) = if hi / lo < 1.01 { (lo / 2.0, hi * 2.0) } else { (lo, hi) };
        (lo / 1.15, hi * 1.15)
    } else {
        let span = if hi - lo > 1e-12 * hi.abs().max(1e-300) { hi - lo } else { hi.abs().max(1.0) };
        (lo - 0.05 * span, hi + 0.05 * span)
    }
}

fn bounds(series: &[Vec<(f64, f64)>], pick: impl Fn(&(f64, f64)) -> f64) -> (f64, f64) {
    series.iter().flatten().map(pick).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)))
}

/// A tick label: at most 4 significant digits, no trailing zeros (`0.3`, not
/// `0.30000000000000004`; `1000`, not `1000.0`).
fn tick(v: &f64) -> String {
    if *v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let rounded: f64 = format!("{v:.3e}").parse().unwrap_or(*v);
    if rounded.abs() >= 1e-4 && rounded.abs() < 1e7 { format!("{rounded}") } else { format!("{rounded:e}") }
}

/// Draws `panel` on `area`; `x_range` shares the x axis between stacked panels.
fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, panel: &Panel<'_>, x_range: Option<(f64, f64)>) -> std::result::Result<(), String> {
    let points: Vec<Vec<(f64, f64)>> = panel.series.iter().map(|(_, p)| drawable(p, panel.log_y)).collect();
    let (x0, x1) = x_range.unwrap_or_else(|| {
        let (lo, hi) = bounds(&points, |p| p.0);
        padded(lo, hi, false)
    });
    let (lo, hi) = bounds(&points, |p| p.1);
    let (y0, y1) = padded(lo, hi, panel.log_y);
    // plotters labels a log axis at powers of ten only: within one decade it would
    // have no labels at all, so such a range is drawn linear.
    if panel.log_y && y1 / y0 >= 10.0 {
        draw_chart(area, panel, &points, x0..x1, (y0..y1).log_scale())
    } else {
        let (y0, y1) = padded(lo, hi, false);
        let linear = Panel { log_y: false, ..*panel };
        draw_chart(area, &linear, &points, x0..x1, y0..y1)
    }
}

fn draw_chart<DB: DrawingBackend, Y>(area: &DrawingArea<DB, Shift>, panel: &Panel<'_>, points: &[Vec<(f64, f64)>], x: std::ops::Range<f64>, y: Y) -> std::result::Result<(), String>
where
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let mut chart = ChartBuilder::on(area)
        .caption(panel.title, (FONT, 22))
        .margin(12)
        .x_label_area_size(46)
        .y_label_area_size(78)
        .build_cartesian_2d(x, y)
        .map_err(e)?;
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(panel.x_label)
        .y_desc(panel.y_label)
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 16))
        .light_line_style(RGBColor(238, 238, 238));
    if panel.log_y {
        // A log axis has light lines at every minor decade step: too dense to help.
        mesh.y_max_light_lines(0);
    }
    mesh.draw().map_err(e)?;
    let mut labelled = false;
    for (k, ((name, _), pts)) in panel.series.iter().zip(points).enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        let style = colour.stroke_width(2);
        // A single point draws no line: mark every point of short series.
        if pts.len() <= 2 {
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, colour.filled()))).map_err(e)?;
        }
        let drawn = chart.draw_series(LineSeries::new(pts.iter().copied(), style)).map_err(e)?;
        if !name.is_empty() {
            drawn.label(*name).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], colour.stroke_width(2)));
            labelled = true;
        }
    }
    if labelled {
        chart
            .configure_series_labels()
            .label_font((FONT, 15))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(e)?;
    }
    Ok(())
}

/// Draws into a white RGB buffer of `size` with `draw`, and encodes it as PNG.
fn render(size: (u32, u32), draw: impl FnOnce(&DrawingArea<Canvas<'_>, Shift>) -> std::result::Result<(), String>) -> Result<Vec<u8>> {
    let mut rgb = vec![255u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = Canvas::new(&mut rgb, size).into_drawing_area();
        draw(&root).map_err(|m| Error::Internal(format!("cannot draw the plot: {m}")))?;
        root.present().map_err(|m| Error::Internal(format!("cannot draw the plot: {m}")))?;
    }
    encode_png(size.0, size.1, &rgb).map_err(|e| Error::Internal(format!("cannot encode the plot as PNG: {e}")))
}

/// An 8-bit RGB image as PNG bytes (to be written atomically by the caller).
pub(crate) fn encode_png(width: u32, height: u32, rgb: &[u8]) -> std::io::Result<Vec<u8>> {
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(std::io::Error::other)?;
    writer.write_image_data(rgb).map_err(std::io::Error::other)?;
    writer.finish().map_err(std::io::Error::other)?;
    Ok(bytes)
}

/// [`line_plot`]'s PNG bytes, for callers that write several files together.
pub fn line_plot_png(title: &str, x_label: &str, y_label: &str, series: &[(&str, Vec<(f64, f64)>)], log_y: bool) -> Result<Vec<u8>> {
    let panel = Panel { title, x_label, y_label, series, log_y };
    render(SIZE, |root| {
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        draw_panel(root, &panel, None)
    })
}

/// A line plot of `series` (name, points; one colour and legend entry each, a series
/// named "" has no legend entry) written to `path` as PNG, atomically. Non-finite
/// points are left out, and so are y ≤ 0 where `log_y`; an empty plot still draws
/// its axes.
pub fn line_plot(path: &Path, title: &str, x_label: &str, y_label: &str, series: &[(&str, Vec<(f64, f64)>)], log_y: bool) -> Result<()> {
    let bytes = line_plot_png(title, x_label, y_label, series, log_y)?;
    crate::files::write_atomically(path, &bytes)
}

/// [`curves_plot`]'s PNG bytes.
pub fn curves_plot_png(loss: &[(f64, f64)], val_imae: &[(f64, f64)]) -> Result<Vec<u8>> {
    let loss = [("training loss", loss.to_vec())];
    let imae = [("validation iMAE", val_imae.to_vec())];
    // The same steps on both x axes, so the panels line up.
    let both: Vec<Vec<(f64, f64)>> = vec![drawable(&loss[0].1, false), drawable(&imae[0].1, false)];
    let (lo, hi) = bounds(&both, |p| p.0);
    let x = padded(lo, hi, false);
    // A loss that reaches 0 or below cannot go on a log axis: then linear.
    let log_loss = !loss[0].1.is_empty() && loss[0].1.iter().all(|&(_, y)| y > 0.0 || !y.is_finite());
    let top = Panel { title: "training loss", x_label: "step", y_label: "loss", series: &loss, log_y: log_loss };
    let bottom = Panel { title: "validation iMAE", x_label: "step", y_label: "iMAE (1/m)", series: &imae, log_y: false };
    render((SIZE.0, 2 * SIZE.1 - 60), |root| {
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let (upper, lower) = root.split_vertically(SIZE.1 - 30);
        draw_panel(&upper, &top, Some(x))?;
        draw_panel(&lower, &bottom, Some(x))
    })
}

/// Training curves in two panels one above the other, on one step axis: the training
/// loss (log scale while it is positive) on top, the validation iMAE (m⁻¹) below.
/// Written to `path` (e.g. `curves.png`) as PNG, atomically.
pub fn curves_plot(path: &Path, loss: &[(f64, f64)], val_imae: &[(f64, f64)]) -> Result<()> {
    let bytes = curves_plot_png(loss, val_imae)?;
    crate::files::write_atomically(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
        let mut reader = png::Decoder::new(std::io::Cursor::new(bytes)).read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        (info.width, info.height, buf)
    }

    #[test]
    fn plots_draw_lines_text_and_survive_odd_data() {
        let series = [("a", vec![(0.0, 1.0), (1.0, 0.1), (2.0, 0.01)]), ("b", vec![(0.0, 0.5), (2.0, f64::NAN), (3.0, -1.0)])];
        let (w, h, rgb) = decode(&line_plot_png("t", "x", "y", &series, true).unwrap());
        assert_eq!((w, h), SIZE);
        let coloured = rgb.chunks(3).filter(|p| p[0] != p[1] || p[1] != p[2]).count();
        assert!(coloured > 200, "the lines are drawn ({coloured} coloured pixels)");
        // Empty, single-point and constant series do not fail.
        line_plot_png("empty", "x", "y", &[], false).unwrap();
        line_plot_png("one", "x", "y", &[("p", vec![(5.0, 2.0)])], true).unwrap();
        line_plot_png("flat", "x", "y", &[("p", vec![(1.0, 0.0), (2.0, 0.0)])], false).unwrap();
        let (w, h, _) = decode(&curves_plot_png(&[(0.0, 2.0), (10.0, 0.5)], &[(10.0, 0.03)]).unwrap());
        assert_eq!((w, h), (SIZE.0, 2 * SIZE.1 - 60));
        curves_plot_png(&[], &[]).unwrap();
        curves_plot_png(&[(0.0, 0.0), (1.0, -0.5)], &[]).unwrap();
        let ticks: Vec<String> = [0.30000000000000004, 1000.0, 0.0, 2.5e-6, 123456.7, -0.05].iter().map(tick).collect();
        assert_eq!(ticks, ["0.3", "1000", "0", "2.5e-6", "123500", "-0.05"]);
    }
}
