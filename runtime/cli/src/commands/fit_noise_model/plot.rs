//! `noise_model.png`: the real detector and the noise model side by side on held-out
//! validation frames — every error histogram, recall and false positives by range, AP.

use super::report::Report;
use invs_plot::plotters::prelude::*;
use invs_plot::{draw_png, house_mesh, house_series_labels, text};
use std::path::Path;

const W: u32 = 1800;
const H: u32 = 1250;
pub const REAL: RGBColor = RGBColor(30, 90, 200);
pub const MODEL: RGBColor = RGBColor(245, 150, 40);

/// One panel: two series of (x, y) as lines with markers.
fn panel(
    area: &invs_plot::Area<'_>,
    caption: &str,
    (x_desc, y_desc): (&str, &str),
    (x0, x1): (f64, f64),
    real: &[(f64, f64)],
    model: &[(f64, f64)],
) -> anyhow::Result<()> {
    let y_max = real
        .iter()
        .chain(model)
        .map(|p| p.1)
        .fold(0.0f64, f64::max)
        .max(1e-3)
        * 1.15;
    let mut chart = ChartBuilder::on(area)
        .caption(caption, text(17))
        .margin(8)
        .x_label_area_size(34)
        .y_label_area_size(62)
        .build_cartesian_2d(x0..x1, 0f64..y_max)?;
    house_mesh(
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .x_labels(6)
            .y_labels(5)
            .y_label_formatter(&|v| format!("{v:.2}")),
        13,
        14,
    )
    .draw()?;
    for (name, c, pts) in [("real detector", REAL, real), ("noise model", MODEL, model)] {
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    house_series_labels(&mut chart)
        .position(SeriesLabelPosition::UpperRight)
        .label_font(text(13))
        .draw()?;
    Ok(())
}

/// A histogram's shares as a step line over its bins.
fn steps(lo: f64, hi: f64, shares: &[f64]) -> Vec<(f64, f64)> {
    let w = (hi - lo) / shares.len() as f64;
    shares
        .iter()
        .enumerate()
        .flat_map(|(i, s)| [(lo + i as f64 * w, *s), (lo + (i + 1) as f64 * w, *s)])
        .collect()
}

pub fn write_png(path: &Path, rep: &Report) -> anyhow::Result<()> {
    draw_png(path, (W, H), |root| {
        let (title, body) = root.split_vertically(50);
        title.draw(&Text::new(
            format!(
                "Noise model (synthetic load) vs the real detector: held-out validation frames {} \
                 of seed {} ({} vehicle frames), fitted on frames {}",
                rep.held_out_frames,
                rep.scenario_seed,
                rep.held_out_vehicle_frames,
                rep.fitted_frames
            ),
            (16, 14),
            text(20),
        ))?;
        let cells = body.split_evenly((3, 4));
        for (h, cell) in rep.histograms.iter().zip(&cells) {
            let caption = format!("{} (hits {} / {})", h.name, h.real_n, h.model_n);
            let x_desc = if h.unit.is_empty() { "" } else { h.unit };
            panel(
                cell,
                &caption,
                (x_desc, "share of the hits"),
                (h.lo, h.hi),
                &steps(h.lo, h.hi, &h.real),
                &steps(h.lo, h.hi, &h.model),
            )?;
        }
        let b = &rep.by_range;
        let mids: Vec<f64> = b
            .range_edges_m
            .windows(2)
            .map(|w| 0.5 * (w[0] + w[1]) as f64)
            .collect();
        let xy = |v: &[f64]| {
            mids.iter()
                .copied()
                .zip(v.iter().copied())
                .collect::<Vec<_>>()
        };
        let x_end = *b.range_edges_m.last().unwrap_or(&100.0) as f64;
        panel(
            &cells[8],
            "recall of the seen truth by range",
            ("range (m)", "recall"),
            (0.0, x_end),
            &xy(&b.real_recall),
            &xy(&b.model_recall),
        )?;
        panel(
            &cells[9],
            "false positives per vehicle frame by range",
            ("range (m)", "per vehicle frame"),
            (0.0, x_end),
            &xy(&b.real_fp_per_frame),
            &xy(&b.model_fp_per_frame),
        )?;
        // The AP table in the last two cells.
        let area = &cells[10];
        let style = text(15);
        area.draw(&Text::new(
            format!(
                "AP R40 at IoU {} (%): real / noise model / in-sample",
                rep.iou
            ),
            (12, 14),
            text(17),
        ))?;
        let pct = |x: Option<f64>| x.map_or("-".into(), |v| format!("{:.1}", 100.0 * v));
        for (i, row) in rep.ap.iter().enumerate() {
            let y = 44 + 21 * i as i32;
            let (cell, y) = if y < 390 {
                (area, y)
            } else {
                (&cells[11], y - 380)
            };
            cell.draw(&Text::new(
                format!(
                    "{:<5} {:<3}  BEV {} / {} / {}   3D {} / {} / {}",
                    row.truth,
                    row.bin,
                    pct(row.real.bev_r40),
                    pct(row.model.bev_r40),
                    pct(row.model_in_sample.bev_r40),
                    pct(row.real.three_d_r40),
                    pct(row.model.three_d_r40),
                    pct(row.model_in_sample.three_d_r40)
                ),
                (12, y),
                style.clone(),
            ))?;
        }
        Ok(())
    })
}
