//! The experiment's figures, drawn with plotters through `invs-plot`: AP per vehicle as grouped
//! bars (the paper's figure a), the eight bins as a radar per scheme (figure b) and AP against
//! pose noise (robustness).

pub use invs_plot::palette;
use invs_plot::plotters::prelude::*;
use invs_plot::{AXIS_GREY, Area, GRID, draw_png, house_mesh, legend, text, text_centered};
use std::path::Path;

/// The legend entries of `series`, coloured from `palette(first_color)` on.
fn entries<'a>(series: &[&'a str], first_color: usize) -> Vec<(&'a str, RGBColor)> {
    series
        .iter()
        .enumerate()
        .map(|(i, n)| (*n, palette(first_color + i)))
        .collect()
}

/// One panel of grouped bars: `vals[series][group]`, AP from 0 to 1 on the y axis and the
/// group names under the bars.
fn bar_panel(
    area: &Area<'_>,
    name: &str,
    groups: &[String],
    vals: &[Vec<Option<f64>>],
) -> anyhow::Result<()> {
    let ng = groups.len().max(1);
    let ns = vals.len().max(1);
    let mut chart = ChartBuilder::on(area)
        .caption(name, text(24))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(0f64..ng as f64, 0f64..1f64)?;
    house_mesh(
        chart
            .configure_mesh()
            .disable_x_mesh()
            // Group names are drawn under each group below; the x axis has no numbers.
            .x_labels(0)
            .y_labels(6)
            .y_label_formatter(&|v| format!("{v:.1}"))
            .y_desc("AP"),
        18,
        18,
    )
    .draw()?;
    let bar_w = 0.9 / ns as f64;
    chart.draw_series(vals.iter().enumerate().flat_map(|(si, row)| {
        row.iter().enumerate().filter_map(move |(gi, v)| {
            let x = gi as f64 + 0.05 + si as f64 * bar_w;
            v.map(|v| {
                Rectangle::new(
                    [(x, 0.0), (x + bar_w * 0.92, v.clamp(0.0, 1.0))],
                    palette(si).filled(),
                )
            })
        })
    }))?;
    let base = area.get_base_pixel();
    for (gi, g) in groups.iter().enumerate() {
        let (x, y) = chart.backend_coord(&(gi as f64 + 0.5, 0.0));
        area.draw(&Text::new(
            g.clone(),
            (x - base.0, y - base.1 + 18),
            text_centered(20),
        ))?;
    }
    Ok(())
}

/// Grouped bars: `values[series][group]` (None = no truth, drawn as nothing), two panels
/// (BEV on top, 3D below), one legend.
pub fn grouped_bars(
    path: &Path,
    title: &str,
    groups: &[String],
    series: &[&str],
    bev: &[Vec<Option<f64>>],
    three_d: &[Vec<Option<f64>>],
) -> anyhow::Result<()> {
    draw_png(path, (1500, 980), |root| {
        let (body, foot) = root.split_vertically(880);
        let body = body.margin(8, 0, 0, 0).titled(title, text(30))?;
        let panels = body.split_evenly((2, 1));
        bar_panel(&panels[0], "AP_BEV @ IoU 0.7 (R40)", groups, bev)?;
        bar_panel(&panels[1], "AP_3D @ IoU 0.7 (R40)", groups, three_d)?;
        legend(&foot, (90, 10), 1370, &entries(series, 0))
    })
}

/// One radar on `area` (720 × 900 px): axis 0 points up, the rest go clockwise; values in
/// [0, 1] (None drawn as 0).
fn radar_panel(
    area: &Area<'_>,
    name: &str,
    axes: &[&str],
    vals: &[Vec<Option<f64>>],
) -> anyhow::Result<()> {
    let n = axes.len().max(3);
    let (cx, cy, r) = (360.0f64, 400.0f64, 270.0f64);
    let at = |i: usize, v: f64| {
        let a = -std::f64::consts::FRAC_PI_2 + std::f64::consts::TAU * i as f64 / n as f64;
        let rr = r * v.clamp(0.0, 1.0);
        (
            (cx + rr * a.cos()).round() as i32,
            (cy + rr * a.sin()).round() as i32,
        )
    };
    area.draw(&Text::new(name.to_string(), (360, 70), text_centered(24)))?;
    for ring in 1..=5 {
        let v = ring as f64 / 5.0;
        let mut pts: Vec<(i32, i32)> = (0..n).map(|i| at(i, v)).collect();
        pts.push(pts[0]);
        area.draw(&PathElement::new(pts, GRID))?;
        // Ring values along the first spoke, just right of it, below each ring.
        let (lx, ly) = at(0, v);
        area.draw(&Text::new(
            format!("{v:.1}"),
            (lx + 5, ly + 2),
            text(15).color(&AXIS_GREY),
        ))?;
    }
    for (i, a) in axes.iter().enumerate() {
        area.draw(&PathElement::new(
            vec![(cx as i32, cy as i32), at(i, 1.0)],
            AXIS_GREY,
        ))?;
        area.draw(&Text::new(a.to_string(), at(i, 1.13), text_centered(22)))?;
    }
    for (si, row) in vals.iter().enumerate() {
        let mut pts: Vec<(i32, i32)> = (0..axes.len())
            .map(|i| at(i, row.get(i).copied().flatten().unwrap_or(0.0)))
            .collect();
        let markers = pts.clone();
        pts.push(pts[0]);
        area.draw(&PathElement::new(pts, palette(si).stroke_width(3)))?;
        for p in markers {
            area.draw(&Circle::new(p, 5, palette(si).filled()))?;
        }
    }
    Ok(())
}

/// Radar charts: `values[series][axis]` in [0, 1] (None drawn as 0), one radar per panel.
pub fn radar(
    path: &Path,
    title: &str,
    axes: &[&str],
    series: &[&str],
    panels: &[(&str, &[Vec<Option<f64>>])],
) -> anyhow::Result<()> {
    let np = panels.len().max(1);
    draw_png(path, (720 * np as u32, 900), |root| {
        root.draw(&Text::new(
            title.to_string(),
            (360 * np as i32, 24),
            text_centered(30),
        ))?;
        let cells = root.split_evenly((1, np));
        for (cell, (name, vals)) in cells.iter().zip(panels) {
            radar_panel(cell, name, axes, vals)?;
        }
        legend(root, (40, 800), 720 * np as i32 - 80, &entries(series, 0))
    })
}

/// One panel of lines over `xs`, AP from 0 to 1, series colours from `first_color` on.
fn lines_panel(
    area: &Area<'_>,
    name: &str,
    x_label: &str,
    xs: &[f64],
    first_color: usize,
    vals: &[Vec<Option<f64>>],
) -> anyhow::Result<()> {
    let x_min = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let x_max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (x_min, x_max) = if x_max > x_min {
        (x_min, x_max)
    } else {
        (x_min.min(0.0), x_min.max(0.0) + 1.0)
    };
    let pad = 0.04 * (x_max - x_min);
    let mut chart = ChartBuilder::on(area)
        .caption(name, text(24))
        .margin(16)
        .x_label_area_size(56)
        .y_label_area_size(64)
        .build_cartesian_2d((x_min - pad)..(x_max + pad), 0f64..1f64)?;
    house_mesh(
        chart
            .configure_mesh()
            .x_labels(xs.len().clamp(2, 12))
            .y_labels(6)
            .x_label_formatter(&|v| format!("{v:.1}"))
            .y_label_formatter(&|v| format!("{v:.1}"))
            .x_desc(x_label)
            .y_desc("AP"),
        18,
        18,
    )
    .draw()?;
    for (si, row) in vals.iter().enumerate() {
        let c = palette(first_color + si);
        let pts: Vec<(f64, f64)> = xs
            .iter()
            .zip(row)
            .filter_map(|(&x, v)| v.map(|v| (x, v)))
            .collect();
        chart.draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(3)))?;
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 6, c.filled())))?;
    }
    Ok(())
}

/// Lines over a numeric x axis: `values[series][i]` at `xs[i]`, BEV and 3D side by side;
/// series i gets colour `palette(first_color + i)`.
#[allow(clippy::too_many_arguments)]
pub fn lines(
    path: &Path,
    title: &str,
    x_label: &str,
    xs: &[f64],
    series: &[&str],
    first_color: usize,
    panels: &[(&str, &[Vec<Option<f64>>])],
) -> anyhow::Result<()> {
    let np = panels.len().max(1);
    let w = 700 * np as u32;
    draw_png(path, (w, 640), |root| {
        let (body, foot) = root.split_vertically(580);
        let body = body.margin(8, 0, 0, 0).titled(title, text(30))?;
        let cells = body.split_evenly((1, np));
        for (cell, (name, vals)) in cells.iter().zip(panels) {
            lines_panel(cell, name, x_label, xs, first_color, vals)?;
        }
        legend(
            &foot,
            (90, 8),
            w as i32 - 120,
            &entries(series, first_color),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use invs_plot::{count_colour, read_rgb_png};

    fn tmp(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("invs_exp_plot_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn bars_draw_every_series_and_leave_missing_values_out() {
        let p = tmp("bars.png");
        let groups = vec!["vehicle 0".to_string(), "all".to_string()];
        let bev = vec![vec![Some(0.5), Some(0.9)], vec![None, None]];
        let d3 = vec![vec![Some(0.2), None], vec![None, None]];
        grouped_bars(&p, "AP", &groups, &["a", "b"], &bev, &d3).unwrap();
        let (w, h, rgb) = read_rgb_png(&p).unwrap();
        assert_eq!((w, h), (1500, 980));
        // Series 0 has three bars plus its legend swatch; series 1 only the swatch.
        let (a, b) = (
            count_colour(&rgb, palette(0)),
            count_colour(&rgb, palette(1)),
        );
        assert!(a > 20 * b, "series 0 {a} px, series 1 {b} px");
        assert!(b > 0, "series 1 is in the legend");
    }

    #[test]
    fn radar_and_lines_have_the_sizes_of_their_panels() {
        let p = tmp("radar.png");
        let vals = vec![vec![Some(0.8), Some(0.4), None]];
        radar(
            &p,
            "bins",
            &["SR", "MR", "LR"],
            &["s"],
            &[("BEV", &vals), ("3D", &vals)],
        )
        .unwrap();
        let (w, h, rgb) = read_rgb_png(&p).unwrap();
        assert_eq!((w, h), (1440, 900));
        assert!(count_colour(&rgb, palette(0)) > 500);
        let p = tmp("lines.png");
        let vals = vec![vec![Some(0.8), Some(0.6), Some(0.5)]];
        lines(
            &p,
            "noise",
            "sigma",
            &[0.0, 0.1, 0.2],
            &["m"],
            3,
            &[("BEV", &vals)],
        )
        .unwrap();
        let (w, h, rgb) = read_rgb_png(&p).unwrap();
        assert_eq!((w, h), (700, 640));
        assert!(
            count_colour(&rgb, palette(3)) > 300,
            "series drawn in colour 3"
        );
    }
}
