//! The latency/jitter plot: a PNG rasterised here (no plotting crate). Top panel: end-to-end
//! latency per frame with the fusion bound (orange) and the deadline (red); bottom panel:
//! frame-period jitter. Grid lines every 10 ms (top) and 1 ms (bottom).

use invs_plot::{BLACK, Canvas, Rgb};
use std::path::Path;

const W: usize = 1200;
const H: usize = 700;
const GRID: Rgb = [225, 225, 225];
const LABEL: Rgb = [70, 70, 70];

/// A panel: pixel rectangle and the value range of its y axis (ms).
struct Panel {
    x0: i64,
    y0: i64,
    w: i64,
    h: i64,
    y_max_ms: f64,
}

impl Panel {
    fn y(&self, ms: f64) -> i64 {
        let t = (ms / self.y_max_ms).clamp(0.0, 1.0);
        self.y0 + self.h - (t * self.h as f64).round() as i64
    }
    /// Border, a grid line every `grid_ms` labelled on the y axis, and the panel's title.
    fn frame(&self, c: &mut Canvas, grid_ms: f64, title: &str) {
        let mut g = 0.0;
        while g <= self.y_max_ms {
            if g > 0.0 {
                c.line(self.x0, self.y(g), self.x0 + self.w, self.y(g), 1, GRID);
            }
            let label = format!("{g:.0}");
            let x = self.x0 - 6 - Canvas::text_width(&label, 1);
            c.text(x, self.y(g) - 3, &label, 1, LABEL);
            g += grid_ms;
        }
        c.rect_outline(self.x0, self.y0, self.x0 + self.w, self.y0 + self.h, BLACK);
        c.text(self.x0, self.y0 - 12, title, 1, BLACK);
    }
}

/// `e2e` and `jitter` are `(frame, capture_ns, value_ns)`.
pub fn write_png(
    path: &Path,
    e2e: &[(u64, u64, u64)],
    jitter: &[(u64, u64, u64)],
    period_ms: f64,
    bound_ms: f64,
) -> anyhow::Result<()> {
    let mut c = Canvas::new(W, H);
    let first = e2e.iter().chain(jitter).map(|r| r.0).min().unwrap_or(0);
    let last = e2e
        .iter()
        .chain(jitter)
        .map(|r| r.0)
        .max()
        .unwrap_or(1)
        .max(first + 1);
    let top = Panel {
        x0: 60,
        y0: 30,
        w: W as i64 - 90,
        h: 420,
        y_max_ms: period_ms * 1.5,
    };
    let jmax = jitter
        .iter()
        .map(|r| r.2 as f64 / 1e6)
        .fold(1.0f64, f64::max)
        .min(period_ms);
    let bottom = Panel {
        x0: 60,
        y0: 490,
        w: W as i64 - 90,
        h: 180,
        y_max_ms: jmax * 1.1,
    };
    top.frame(
        &mut c,
        10.0,
        "END-TO-END LATENCY PER FRAME (MS): ORANGE = FUSION BOUND, RED = DEADLINE",
    );
    let jitter_grid_ms = if jmax > 10.0 { 5.0 } else { 1.0 };
    bottom.frame(&mut c, jitter_grid_ms, "FRAME-PERIOD JITTER (MS)");
    let x_of = |p: &Panel, f: u64| {
        p.x0 + ((f - first) as f64 / (last - first) as f64 * p.w as f64).round() as i64
    };
    c.line(
        top.x0,
        top.y(bound_ms),
        top.x0 + top.w,
        top.y(bound_ms),
        1,
        [255, 150, 0],
    );
    c.line(
        top.x0,
        top.y(period_ms),
        top.x0 + top.w,
        top.y(period_ms),
        1,
        [220, 0, 0],
    );
    for &(f, _, v) in e2e {
        let ms = v as f64 / 1e6;
        let col = if ms > period_ms {
            [220, 0, 0]
        } else {
            [20, 90, 200]
        };
        c.dot(x_of(&top, f), top.y(ms), 1, col);
    }
    for &(f, _, v) in jitter {
        let x = x_of(&bottom, f);
        c.line(
            x,
            bottom.y(0.0),
            x,
            bottom.y(v as f64 / 1e6),
            1,
            [40, 150, 60],
        );
    }
    let label = format!("FRAMES {first}-{last}");
    c.text_centered(
        bottom.x0 + bottom.w / 2,
        bottom.y0 + bottom.h + 8,
        &label,
        1,
        LABEL,
    );
    c.write_png(path)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_decodable_png() {
        let dir = std::env::temp_dir().join(format!("invs_plot_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("latency.png");
        let e2e: Vec<_> = (0..100u64)
            .map(|f| (f, f * 50_000_000, 10_000_000 + f * 100_000))
            .collect();
        let jit: Vec<_> = (1..100u64).map(|f| (f, f * 50_000_000, 200_000)).collect();
        write_png(&p, &e2e, &jit, 50.0, 35.0).unwrap();
        let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&p).unwrap()));
        let r = dec.read_info().unwrap();
        assert_eq!((r.info().width, r.info().height), (W as u32, H as u32));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
