//! PNG charts (learning curves, bands over seeds, bar grids, trajectories) with plotters'
//! bitmap backend. The font is
//! DejaVu Sans, embedded, so charts look the same on every machine and need no system fonts.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use crate::{Error, Result};

/// One named line of a chart.
#[derive(Clone, Copy, Debug)]
pub struct Series<'a> {
    /// Legend entry.
    pub name: &'a str,
    /// `(x, y)` points, in drawing order; non-finite points are left out.
    pub points: &'a [(f64, f64)],
}

/// Chart size in pixels.
pub const CHART_SIZE: (u32, u32) = (960, 540);

static FONT: Once = Once::new();

fn register() {
    FONT.call_once(|| {
        // The embedded font is valid TrueType; registration cannot fail for it.
        let _ = register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
    });
}

type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;
type DrawResult<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// The frame of a line chart on `root`: caption, axes over `x` × `y`, their labels and mesh.
fn axes<'a, 'b>(
    root: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    x: (f64, f64),
    y: (f64, f64),
) -> DrawResult<Chart<'a, 'b>> {
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 26))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(72)
        .build_cartesian_2d(x.0..x.1, y.0..y.1)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .draw()?;
    Ok(chart)
}

/// A tick label: env-step counts as `2.5M` or `500k` rather than `2500000.0`, other values
/// with at most three decimals and no trailing zeros (`0.62`, `5400`).
fn tick(v: f64) -> String {
    let short = |x: f64| {
        let t = format!("{x:.3}");
        let t = t.trim_end_matches('0').trim_end_matches('.');
        if t == "-0" {
            "0".to_string()
        } else {
            t.to_string()
        }
    };
    match v.abs() {
        a if a >= 1e6 => format!("{}M", short(v / 1e6)),
        a if a >= 1e5 => format!("{}k", short(v / 1e3)),
        _ => short(v),
    }
}

/// The legend of the series drawn on `chart`.
fn legend<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>) -> DrawResult<()> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .draw()?;
    Ok(())
}

/// Draws `series` as lines into the PNG `path`, axes fitted to the finite points.
pub fn line_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series<'_>],
) -> Result<()> {
    register();
    let finite = |&&(x, y): &&(f64, f64)| x.is_finite() && y.is_finite();
    let ((x0, x1), (y0, y1)) = fitted(series.iter().flat_map(|s| s.points.iter().copied()));
    let draw = || -> DrawResult<()> {
        let root = BitMapBackend::new(path, CHART_SIZE).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = axes(&root, title, x_label, y_label, (x0, x1), (y0, y1))?;
        for (i, s) in series.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(
                    s.points.iter().filter(finite).copied(),
                    color.stroke_width(2),
                ))?
                .label(s.name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        legend(&mut chart)?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| drawing_error(path, e))
}

/// One named band of a chart: a line between a lower and an upper edge (e.g. the mean and
/// the min–max over seeds).
#[derive(Clone, Copy, Debug)]
pub struct Band<'a> {
    /// Legend entry.
    pub name: &'a str,
    /// `(x, lower, line, upper)` points in x order; non-finite points are left out.
    pub points: &'a [(f64, f64, f64, f64)],
}

/// The x and y ranges of the finite values, padded in y, or the unit square.
fn fitted(points: impl Iterator<Item = (f64, f64)>) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in points.filter(|(x, y)| x.is_finite() && y.is_finite()) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if x1 - x0 < 1e-12 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-3);
    ((x0, x1), (y0 - pad, y1 + pad))
}

fn drawing_error(path: &Path, e: Box<dyn std::error::Error>) -> Error {
    Error::Corrupt {
        path: path.to_path_buf(),
        why: format!("cannot draw the chart: {e}"),
    }
}

/// Draws each band as a shaded area between its edges with its line on top, and `lines` as
/// plain lines (a reference level, say), into the PNG `path`.
pub fn band_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    bands: &[Band<'_>],
    lines: &[Series<'_>],
) -> Result<()> {
    register();
    let finite = |p: &&(f64, f64, f64, f64)| {
        p.0.is_finite() && p.1.is_finite() && p.2.is_finite() && p.3.is_finite()
    };
    let ((x0, x1), (y0, y1)) = fitted(
        bands
            .iter()
            .flat_map(|b| b.points.iter().filter(finite))
            .flat_map(|p| [(p.0, p.1), (p.0, p.3)])
            .chain(lines.iter().flat_map(|s| s.points.iter().copied())),
    );
    let draw = || -> DrawResult<()> {
        let root = BitMapBackend::new(path, CHART_SIZE).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = axes(&root, title, x_label, y_label, (x0, x1), (y0, y1))?;
        for (i, b) in bands.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let pts: Vec<_> = b.points.iter().filter(finite).copied().collect();
            let outline: Vec<(f64, f64)> = pts
                .iter()
                .map(|p| (p.0, p.1))
                .chain(pts.iter().rev().map(|p| (p.0, p.3)))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(
                outline,
                color.mix(0.2).filled(),
            )))?;
            chart
                .draw_series(LineSeries::new(
                    pts.iter().map(|p| (p.0, p.2)),
                    color.stroke_width(2),
                ))?
                .label(b.name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        for (i, s) in lines.iter().enumerate() {
            let color = Palette99::pick(bands.len() + i).to_rgba();
            chart
                .draw_series(LineSeries::new(
                    s.points
                        .iter()
                        .filter(|p| p.0.is_finite() && p.1.is_finite())
                        .copied(),
                    color.stroke_width(1),
                ))?
                .label(s.name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(1))
                });
        }
        legend(&mut chart)?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| drawing_error(path, e))
}

/// One bar of a [`Panel`]: a value with an interval drawn as a whisker.
#[derive(Clone, Copy, Debug)]
pub struct Bar {
    /// Height.
    pub value: f64,
    /// Lower end of the whisker.
    pub lower: f64,
    /// Upper end of the whisker.
    pub upper: f64,
}

/// One small bar chart of a [`bar_grid`]: a title and one bar per legend entry.
#[derive(Clone, Debug)]
pub struct Panel {
    /// Title above the panel.
    pub title: String,
    /// One bar per entry of the grid's legend, in its order (non-finite: left out).
    pub bars: Vec<Bar>,
}

/// Draws `panels` as a grid of small bar charts, `columns` wide, all on the y range
/// `y_range`, under one legend naming the bars (`legend[k]` is every panel's `k`-th bar).
pub fn bar_grid(
    path: &Path,
    title: &str,
    legend: &[&str],
    y_range: (f64, f64),
    panels: &[Panel],
    columns: usize,
) -> Result<()> {
    register();
    let columns = columns.max(1);
    let rows = panels.len().div_ceil(columns).max(1);
    let (w, h) = (300 * columns as u32, 110 + 220 * rows as u32);
    let draw = || -> DrawResult<()> {
        let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (head, grid) = root.split_vertically(110);
        head.draw_text(title, &("sans-serif", 26).into_text_style(&head), (16, 12))?;
        let mut x = 16;
        for (k, name) in legend.iter().enumerate() {
            let color = Palette99::pick(k).to_rgba();
            head.draw(&Rectangle::new([(x, 62), (x + 18, 80)], color.filled()))?;
            head.draw_text(
                name,
                &("sans-serif", 16).into_text_style(&head),
                (x + 24, 62),
            )?;
            x += 34 + 9 * name.chars().count() as i32;
        }
        let n = legend.len().max(1) as f64;
        for (area, panel) in grid.split_evenly((rows, columns)).iter().zip(panels) {
            let mut chart = ChartBuilder::on(area)
                .caption(&panel.title, ("sans-serif", 15))
                .margin(6)
                .y_label_area_size(34)
                .x_label_area_size(4)
                .build_cartesian_2d(0.0..n, y_range.0..y_range.1)?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .disable_x_axis()
                .y_labels(3)
                .label_style(("sans-serif", 12))
                .draw()?;
            for (k, b) in panel.bars.iter().enumerate() {
                if !b.value.is_finite() {
                    continue;
                }
                let color = Palette99::pick(k).to_rgba();
                let x = k as f64;
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x + 0.1, y_range.0), (x + 0.9, b.value)],
                    color.filled(),
                )))?;
                if b.lower.is_finite() && b.upper.is_finite() {
                    chart.draw_series(std::iter::once(PathElement::new(
                        vec![(x + 0.5, b.lower), (x + 0.5, b.upper)],
                        BLACK.stroke_width(2),
                    )))?;
                }
            }
        }
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| drawing_error(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_read_as_numbers_a_person_writes() {
        assert_eq!(tick(0.0), "0");
        assert_eq!(tick(0.62), "0.62");
        assert_eq!(tick(0.30000000000000004), "0.3");
        assert_eq!(tick(-0.0001), "0");
        assert_eq!(tick(5400.0), "5400");
        assert_eq!(tick(500_000.0), "500k");
        assert_eq!(tick(1_000_000.0), "1M");
        assert_eq!(tick(2_500_000.0), "2.5M");
        assert_eq!(tick(-3_000_000.0), "-3M");
    }

    #[test]
    fn a_chart_is_a_png_with_ink_on_it() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.png");
        let a: Vec<(f64, f64)> = (0..50)
            .map(|i| (i as f64, (i as f64 / 5.0).sin()))
            .collect();
        let b = [(0.0, f64::NAN), (10.0, 0.5), (40.0, -0.5)];
        line_chart(
            &p,
            "test",
            "x",
            "y",
            &[
                Series {
                    name: "sin",
                    points: &a,
                },
                Series {
                    name: "gappy",
                    points: &b,
                },
            ],
        )
        .unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        // Lines and text make the image far from blank: many distinct byte values.
        assert!(bytes.len() > 10_000, "{} bytes", bytes.len());
    }

    #[test]
    fn bands_and_bar_grids_are_pngs_with_ink_on_them() {
        let dir = tempfile::tempdir().unwrap();
        let band: Vec<(f64, f64, f64, f64)> = (0..20)
            .map(|i| {
                let x = i as f64;
                (x, x / 40.0, x / 30.0, x / 20.0)
            })
            .collect();
        let level = [(0.0, 0.5), (19.0, 0.5)];
        let p = dir.path().join("bands.png");
        band_chart(
            &p,
            "bands",
            "x",
            "y",
            &[Band {
                name: "a",
                points: &band,
            }],
            &[Series {
                name: "level",
                points: &level,
            }],
        )
        .unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        assert!(bytes.len() > 10_000, "{} bytes", bytes.len());

        let bar = |v: f64| Bar {
            value: v,
            lower: v - 0.1,
            upper: v + 0.1,
        };
        let panels: Vec<Panel> = (0..5)
            .map(|k| Panel {
                title: format!("row {k}"),
                bars: vec![bar(0.2 * k as f64), bar(0.5), bar(f64::NAN)],
            })
            .collect();
        let p = dir.path().join("bars.png");
        bar_grid(&p, "bars", &["a", "b", "c"], (0.0, 1.0), &panels, 3).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        assert!(bytes.len() > 10_000, "{} bytes", bytes.len());
    }
}
