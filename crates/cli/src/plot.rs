//! `--plot FILE.png`: precision, recall and F1 against tolerance (plotters).

use anyhow::{Context as _, Result};
use plotters::prelude::*;
use std::path::Path;

/// Draw the three curves. Text needs the system fonts (fontconfig); if none is found the error
/// says so rather than panicking.
pub fn precision_recall(
    path: &Path,
    tolerances: &[f64],
    precision: &[f64],
    recall: &[f64],
    f1: &[f64],
    title: &str,
) -> Result<()> {
    let draw = || -> std::result::Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::new(path, (800, 520)).into_drawing_area();
        root.fill(&WHITE)?;
        let lo = tolerances.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = tolerances.iter().copied().fold(0.0, f64::max);
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("{title}: precision / recall / F1"),
                ("sans-serif", 24),
            )
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(54)
            .build_cartesian_2d((lo * 0.8..hi * 1.25).log_scale(), 0.0..1.0f64)?;
        chart
            .configure_mesh()
            .x_desc("tolerance (m)")
            .y_desc("score")
            .draw()?;
        for (name, ys, colour) in [
            ("precision (accuracy)", precision, &BLUE),
            ("recall (completeness)", recall, &RED),
            ("F1", f1, &BLACK),
        ] {
            let pts: Vec<(f64, f64)> = tolerances.iter().copied().zip(ys.iter().copied()).collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))?
                .label(name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
            chart.draw_series(pts.into_iter().map(|p| Circle::new(p, 4, colour.filled())))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerRight)
            .draw()?;
        root.present()?;
        Ok(())
    };
    draw()
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| {
            format!(
                "drawing {} failed (plots need system fonts through fontconfig, e.g. the fonts-dejavu package)",
                path.display()
            )
        })
}
