//! The picture of a run in the style of the paper's Fig. 2: (a) image point errors, (b)
//! estimated depths beside the true ones, (c) translational and (d) angular velocity, all
//! against time; as PNG and SVG.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::run::StepRecord;

pub(crate) fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // ab_glyph needs a font in memory: DejaVu Sans, shipped in the `dejavu` crate.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

type Series = Vec<(String, Vec<(f64, f64)>, bool)>;

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    y_label: &str,
    series: &Series,
) -> Result<(), String> {
    let t_max = series
        .iter()
        .flat_map(|s| s.1.iter().map(|p| p.0))
        .fold(0.0f64, f64::max)
        .max(1e-3);
    let (mut lo, mut hi) = series
        .iter()
        .flat_map(|s| s.1.iter().map(|p| p.1))
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        (lo, hi) = (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-9);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..t_max, (lo - pad)..(hi + pad))
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(y_label)
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(|e| e.to_string())?;
    for (i, (name, points, dashed)) in series.iter().enumerate() {
        let colour = Palette99::pick(i).to_rgba();
        let style = ShapeStyle::from(colour).stroke_width(if *dashed { 1 } else { 2 });
        let finite: Vec<(f64, f64)> = points.iter().copied().filter(|p| p.1.is_finite()).collect();
        let drawn = if *dashed {
            chart.draw_series(DashedLineSeries::new(finite, 4, 3, style))
        } else {
            chart.draw_series(LineSeries::new(finite, style))
        }
        .map_err(|e| e.to_string())?;
        if !name.is_empty() {
            drawn
                .label(name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour));
        }
    }
    if series.iter().any(|s| !s.0.is_empty()) {
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 12))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    records: &[StepRecord],
) -> Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .map_err(|e| e.to_string())?;
    let areas = root.split_evenly((2, 2));
    let n = records.first().map_or(0, |r| r.true_depths.len());
    let per_point = |f: &dyn Fn(&StepRecord, usize) -> f64| -> Vec<Vec<(f64, f64)>> {
        (0..n)
            .map(|i| records.iter().map(|r| (r.t, f(r, i))).collect())
            .collect()
    };
    let mut errors: Series = Vec::new();
    for (i, pts) in per_point(&|r, i| r.errors[i].map_or(f64::NAN, |e| e[0]))
        .into_iter()
        .enumerate()
    {
        errors.push((if i == 0 { "x".into() } else { String::new() }, pts, false));
    }
    for (i, pts) in per_point(&|r, i| r.errors[i].map_or(f64::NAN, |e| e[1]))
        .into_iter()
        .enumerate()
    {
        errors.push((
            if i == 0 {
                "y (dashed)".into()
            } else {
                String::new()
            },
            pts,
            true,
        ));
    }
    let mut depths: Series = Vec::new();
    for (i, pts) in per_point(&|r, i| r.estimated_depths[i].unwrap_or(f64::NAN) * 1e3)
        .into_iter()
        .enumerate()
    {
        depths.push((
            if i == 0 {
                "estimated".into()
            } else {
                String::new()
            },
            pts,
            false,
        ));
    }
    for (i, pts) in per_point(&|r, i| r.true_depths[i] * 1e3)
        .into_iter()
        .enumerate()
    {
        depths.push((
            if i == 0 {
                "true (dashed)".into()
            } else {
                String::new()
            },
            pts,
            true,
        ));
    }
    let component =
        |f: &dyn Fn(&StepRecord) -> f64| records.iter().map(|r| (r.t, f(r))).collect::<Vec<_>>();
    let linear: Series = (0..3)
        .map(|k| {
            (
                ["vx", "vy", "vz"][k].to_string(),
                component(&|r| r.twist.linear[k] * 1e3),
                false,
            )
        })
        .collect();
    let angular: Series = (0..3)
        .map(|k| {
            (
                ["wx", "wy", "wz"][k].to_string(),
                component(&|r| r.twist.angular[k]),
                false,
            )
        })
        .collect();
    panel(&areas[0], "a) image point errors", "px", &errors)?;
    panel(&areas[1], "b) depths", "mm", &depths)?;
    panel(&areas[2], "c) camera velocity", "mm/s", &linear)?;
    panel(&areas[3], "d) camera angular velocity", "rad/s", &angular)?;
    root.present().map_err(|e| e.to_string())
}

/// Writes `<stem>.png` and `<stem>.svg` into `dir`.
pub fn write(dir: &Path, stem: &str, title: &str, records: &[StepRecord]) -> anyhow::Result<()> {
    register_font();
    let png = dir.join(format!("{stem}.png"));
    let svg = dir.join(format!("{stem}.svg"));
    draw(
        BitMapBackend::new(&png, (1200, 900)).into_drawing_area(),
        title,
        records,
    )
    .map_err(|e| anyhow::anyhow!("drawing {}: {e}", png.display()))?;
    draw(
        SVGBackend::new(&svg, (1200, 900)).into_drawing_area(),
        title,
        records,
    )
    .map_err(|e| anyhow::anyhow!("drawing {}: {e}", svg.display()))?;
    Ok(())
}
