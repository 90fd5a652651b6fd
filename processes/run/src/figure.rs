//! The matrix as a grouped-bar SVG: a group per row, a pair of bars per column (ours
//! solid, the paper's light beside it), success in %.

use crate::matrix::Report;
use anyhow::{Result, anyhow};
use plotters::prelude::*;
use std::path::Path;

/// One colour per column, in the matrix's order (tab10).
const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Draws `report` into `path`.
pub fn bars(report: &Report, path: &Path) -> Result<()> {
    let m = &report.matrix;
    let e = |e: String| anyhow!(e);
    let rows = m.rows.len();
    let root = SVGBackend::new(path, (260 * rows as u32 + 120, 460)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
    // Below 0 %: room for the rows' names inside the plot.
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Success, % (solid: ours; light: the paper's)",
            ("sans-serif", 20),
        )
        .margin(12)
        .y_label_area_size(45)
        .x_label_area_size(5)
        .build_cartesian_2d(0f64..rows as f64, -14f64..105f64)
        .map_err(|x| e(x.to_string()))?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .disable_x_axis()
        .light_line_style(WHITE)
        .y_labels(12)
        .y_label_formatter(&|y| {
            if *y < 0.0 {
                String::new()
            } else {
                format!("{y:.0}")
            }
        })
        .draw()
        .map_err(|x| e(x.to_string()))?;
    for (c, column) in m.columns.iter().enumerate() {
        let colour = COLOURS[c % COLOURS.len()];
        let mut rects = Vec::new();
        for (r, row) in m.rows.iter().enumerate() {
            let here: Vec<&str> = (m.columns.iter())
                .filter(|d| m.has(row, d))
                .map(|d| d.name.as_str())
                .collect();
            let Some(k) = here.iter().position(|n| *n == column.name) else {
                continue;
            };
            let slot = 0.8 / here.len() as f64;
            let x0 = r as f64 + 0.1 + k as f64 * slot;
            let cell =
                (report.cells.iter()).find(|x| x.row == row.label && x.column == column.name);
            if let Some(x) = cell.filter(|x| x.episodes > 0) {
                let ours = 100.0 * x.successes as f64 / x.episodes as f64;
                rects.push(Rectangle::new(
                    [(x0, 0.0), (x0 + slot * 0.48, ours)],
                    colour.filled(),
                ));
            }
            if let Some(&p) = row.paper.get(&column.name) {
                let (a, b) = (x0 + slot * 0.5, x0 + slot * 0.98);
                rects.push(Rectangle::new(
                    [(a, 0.0), (b, p.max(0.8))],
                    colour.mix(0.35).filled(),
                ));
            }
        }
        chart
            .draw_series(rects)
            .map_err(|x| e(x.to_string()))?
            .label(column.name.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], colour.filled()));
    }
    let names = m.rows.iter().enumerate().map(|(r, row)| {
        Text::new(
            row.label.clone(),
            (r as f64 + 0.12, -7.0),
            ("sans-serif", 15).into_font(),
        )
    });
    chart.draw_series(names).map_err(|x| e(x.to_string()))?;
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|x| e(x.to_string()))?;
    root.present().map_err(|x| e(x.to_string()))?;
    Ok(())
}
