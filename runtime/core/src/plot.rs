//! The latency/jitter plot: a PNG rasterised here (no plotting crate). Top panel: end-to-end
//! latency per frame with the fusion bound (orange) and the deadline (red); bottom panel:
//! frame-period jitter. Grid lines every 10 ms (top) and 1 ms (bottom).

use std::io::BufWriter;
use std::path::Path;

const W: usize = 1200;
const H: usize = 700;

struct Canvas {
    px: Vec<[u8; 3]>,
}

impl Canvas {
    fn new() -> Self {
        Self {
            px: vec![[255, 255, 255]; W * H],
        }
    }
    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < W && (y as usize) < H {
            self.px[y as usize * W + x as usize] = c;
        }
    }
    fn hline(&mut self, x0: i64, x1: i64, y: i64, c: [u8; 3]) {
        for x in x0..=x1 {
            self.set(x, y, c);
        }
    }
    fn vline(&mut self, x: i64, y0: i64, y1: i64, c: [u8; 3]) {
        for y in y0.min(y1)..=y0.max(y1) {
            self.set(x, y, c);
        }
    }
    fn dot(&mut self, x: i64, y: i64, c: [u8; 3]) {
        for dy in -1..=1 {
            for dx in -1..=1 {
                self.set(x + dx, y + dy, c);
            }
        }
    }
}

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
    fn frame(&self, c: &mut Canvas, grid_ms: f64) {
        let grey = [225, 225, 225];
        let mut g = grid_ms;
        while g < self.y_max_ms {
            c.hline(self.x0, self.x0 + self.w, self.y(g), grey);
            g += grid_ms;
        }
        let black = [0, 0, 0];
        c.hline(self.x0, self.x0 + self.w, self.y0, black);
        c.hline(self.x0, self.x0 + self.w, self.y0 + self.h, black);
        c.vline(self.x0, self.y0, self.y0 + self.h, black);
        c.vline(self.x0 + self.w, self.y0, self.y0 + self.h, black);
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
    let mut c = Canvas::new();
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
    top.frame(&mut c, 10.0);
    bottom.frame(&mut c, 1.0);
    let x_of = |p: &Panel, f: u64| {
        p.x0 + ((f - first) as f64 / (last - first) as f64 * p.w as f64).round() as i64
    };
    c.hline(top.x0, top.x0 + top.w, top.y(bound_ms), [255, 150, 0]);
    c.hline(top.x0, top.x0 + top.w, top.y(period_ms), [220, 0, 0]);
    for &(f, _, v) in e2e {
        let ms = v as f64 / 1e6;
        let col = if ms > period_ms {
            [220, 0, 0]
        } else {
            [20, 90, 200]
        };
        c.dot(x_of(&top, f), top.y(ms), col);
    }
    for &(f, _, v) in jitter {
        let x = x_of(&bottom, f);
        c.vline(x, bottom.y(0.0), bottom.y(v as f64 / 1e6), [40, 150, 60]);
    }
    let file = std::fs::File::create(path)?;
    let mut enc = png::Encoder::new(BufWriter::new(file), W as u32, H as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header()?;
    let data: Vec<u8> = c.px.iter().flat_map(|p| p.iter().copied()).collect();
    w.write_image_data(&data)?;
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
