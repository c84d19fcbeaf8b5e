//! The picture of a run in the style of the paper's Fig. 2: (a) image point errors, (b)
//! estimated depths beside the true ones, (c) translational and (d) angular velocity, all
//! against time; as PNG and SVG.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use servo_record::plot::{Series, panel, register_font};

use crate::run::StepRecord;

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
