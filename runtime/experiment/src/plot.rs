//! The experiment's figures, rasterised here and written with the `png` crate: AP per vehicle
//! as grouped bars (the paper's figure a), the eight bins as a radar per scheme (figure b) and
//! AP against pose noise (robustness).

use invs_plot::BLACK;
pub use invs_plot::{Canvas, Rgb};
use std::path::Path;
const GRID: Rgb = [222, 222, 222];
const AXIS_GREY: Rgb = [120, 120, 120];

/// One colour per series, in series order (8 distinct, then repeating).
pub fn palette(i: usize) -> Rgb {
    const P: [Rgb; 8] = [
        [140, 140, 140], // grey
        [120, 180, 230], // light blue
        [30, 90, 200],   // blue
        [245, 150, 40],  // orange
        [190, 160, 40],  // ochre
        [40, 160, 70],   // green
        [215, 40, 40],   // red
        [140, 60, 190],  // purple
    ];
    P[i % P.len()]
}

/// A legend row: colour swatch + name, wrapped over as many rows as needed.
fn legend(c: &mut Canvas, x0: i64, y0: i64, max_w: i64, names: &[&str], first_color: usize) {
    let (mut x, mut y) = (x0, y0);
    for (i, n) in names.iter().enumerate() {
        let w = 26 + Canvas::text_width(n, 2) + 30;
        if x + w > x0 + max_w {
            x = x0;
            y += 26;
        }
        c.fill_rect(x, y, x + 18, y + 14, palette(first_color + i));
        c.text(x + 26, y, n, 2, BLACK);
        x += w;
    }
}

/// A value axis from 0 to `y_max` with grid lines every `step`.
struct Panel {
    x0: i64,
    y0: i64,
    w: i64,
    h: i64,
    y_max: f64,
}

impl Panel {
    fn y(&self, v: f64) -> i64 {
        let t = (v / self.y_max).clamp(0.0, 1.0);
        self.y0 + self.h - (t * self.h as f64).round() as i64
    }

    fn axes(&self, c: &mut Canvas, step: f64, title: &str) {
        let mut v = 0.0;
        while v <= self.y_max + 1e-9 {
            let y = self.y(v);
            c.line(self.x0, y, self.x0 + self.w, y, 1, GRID);
            let label = format!("{v:.1}");
            c.text(
                self.x0 - 10 - Canvas::text_width(&label, 2),
                y - 7,
                &label,
                2,
                BLACK,
            );
            v += step;
        }
        c.line(self.x0, self.y0, self.x0, self.y0 + self.h, 1, BLACK);
        c.line(
            self.x0,
            self.y0 + self.h,
            self.x0 + self.w,
            self.y0 + self.h,
            1,
            BLACK,
        );
        c.text(self.x0, self.y0 - 24, title, 2, BLACK);
    }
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
    let (w, h) = (1500usize, 980usize);
    let mut c = Canvas::new(w, h);
    c.text_centered(w as i64 / 2, 12, title, 3, BLACK);
    let panels = [
        (
            Panel {
                x0: 90,
                y0: 80,
                w: w as i64 - 130,
                h: 320,
                y_max: 1.0,
            },
            "AP_BEV @ IOU 0.7 (R40)",
            bev,
        ),
        (
            Panel {
                x0: 90,
                y0: 500,
                w: w as i64 - 130,
                h: 320,
                y_max: 1.0,
            },
            "AP_3D @ IOU 0.7 (R40)",
            three_d,
        ),
    ];
    let ng = groups.len().max(1) as i64;
    let ns = series.len().max(1) as i64;
    for (p, name, vals) in &panels {
        p.axes(&mut c, 0.2, name);
        let gw = p.w / ng;
        let bar_w = ((gw - 24) / ns).max(2);
        for (gi, g) in groups.iter().enumerate() {
            let gx = p.x0 + gi as i64 * gw + 12;
            for (si, row) in vals.iter().enumerate() {
                if let Some(Some(v)) = row.get(gi) {
                    let x = gx + si as i64 * bar_w;
                    c.fill_rect(x, p.y(*v), x + bar_w - 2, p.y(0.0) - 1, palette(si));
                }
            }
            c.text_centered(gx + (bar_w * ns) / 2, p.y0 + p.h + 10, g, 2, BLACK);
        }
    }
    legend(&mut c, 90, 880, w as i64 - 130, series, 0);
    c.write_png(path)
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
    let (w, h) = (720 * np, 900usize);
    let mut c = Canvas::new(w, h);
    c.text_centered(w as i64 / 2, 12, title, 3, BLACK);
    let n = axes.len().max(3);
    let r = 270.0f64;
    for (pi, (name, vals)) in panels.iter().enumerate() {
        let (cx, cy) = (360.0 + 720.0 * pi as f64, 400.0);
        c.text_centered(cx as i64, 56, name, 2, BLACK);
        let at = |i: usize, v: f64| {
            // Axis 0 points up, the rest go clockwise.
            let a = -std::f64::consts::FRAC_PI_2 + std::f64::consts::TAU * i as f64 / n as f64;
            let rr = r * v.clamp(0.0, 1.0);
            (
                (cx + rr * a.cos()).round() as i64,
                (cy + rr * a.sin()).round() as i64,
            )
        };
        for ring in 1..=5 {
            let v = ring as f64 / 5.0;
            for i in 0..n {
                let (x0, y0) = at(i, v);
                let (x1, y1) = at((i + 1) % n, v);
                c.line(x0, y0, x1, y1, 1, GRID);
            }
            // Ring values along the first spoke, just right of it, below each ring.
            let (lx, ly) = at(0, v);
            c.text(lx + 4, ly + 3, &format!("{v:.1}"), 1, AXIS_GREY);
        }
        for (i, a) in axes.iter().enumerate() {
            let (x, y) = at(i, 1.0);
            c.line(cx as i64, cy as i64, x, y, 1, AXIS_GREY);
            let (lx, ly) = at(i, 1.15);
            c.text_centered(lx, ly - 7, a, 2, BLACK);
        }
        for (si, row) in vals.iter().enumerate() {
            let pts: Vec<(i64, i64)> = (0..axes.len())
                .map(|i| at(i, row.get(i).copied().flatten().unwrap_or(0.0)))
                .collect();
            for i in 0..pts.len() {
                let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
                c.line(a.0, a.1, b.0, b.1, 3, palette(si));
            }
            for p in &pts {
                c.dot(p.0, p.1, 4, palette(si));
            }
        }
    }
    legend(&mut c, 40, 790, w as i64 - 80, series, 0);
    c.write_png(path)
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
    let np = panels.len().max(1) as i64;
    let (w, h) = (700 * np as usize, 640usize);
    let mut c = Canvas::new(w, h);
    c.text_centered(w as i64 / 2, 12, title, 3, BLACK);
    let x_min = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let x_max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let span = if x_max > x_min { x_max - x_min } else { 1.0 };
    for (pi, (name, vals)) in panels.iter().enumerate() {
        let p = Panel {
            x0: 90 + 700 * pi as i64,
            y0: 90,
            w: 560,
            h: 400,
            y_max: 1.0,
        };
        p.axes(&mut c, 0.2, name);
        let px = |x: f64| p.x0 + ((x - x_min) / span * p.w as f64).round() as i64;
        for &x in xs {
            let label = format!("{x:.1}");
            c.text_centered(px(x), p.y0 + p.h + 10, &label, 2, BLACK);
        }
        c.text_centered(p.x0 + p.w / 2, p.y0 + p.h + 36, x_label, 2, BLACK);
        for (si, row) in vals.iter().enumerate() {
            let pts: Vec<(i64, i64)> = xs
                .iter()
                .zip(row)
                .filter_map(|(&x, v)| v.map(|v| (px(x), p.y(v))))
                .collect();
            for win in pts.windows(2) {
                c.line(
                    win[0].0,
                    win[0].1,
                    win[1].0,
                    win[1].1,
                    3,
                    palette(first_color + si),
                );
            }
            for q in &pts {
                c.dot(q.0, q.1, 5, palette(first_color + si));
            }
        }
    }
    legend(&mut c, 90, 580, w as i64 - 120, series, first_color);
    c.write_png(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use invs_plot::WHITE;

    #[test]
    fn text_and_lines_touch_the_expected_pixels() {
        let mut c = Canvas::new(40, 20);
        c.text(1, 1, "1", 1, BLACK);
        // '1' has its stem in column 2 on every row but the first.
        assert_eq!(c.get(3, 3), BLACK);
        assert_eq!(c.get(0, 0), WHITE);
        c.line(0, 19, 39, 19, 1, [1, 2, 3]);
        assert_eq!(c.get(20, 19), [1, 2, 3]);
        assert_eq!(Canvas::text_width("ab", 2), 22);
    }
}
