//! The latency/jitter plot (`latency.png` of a run and of a soak), drawn with plotters through
//! `invs-plot`. Top panel: end-to-end latency per frame (late maps in red) with the fusion
//! bound and the deadline; bottom panel: frame-period jitter per frame.

use invs_plot::plotters::prelude::*;
use invs_plot::{Area, draw_png, house_mesh, house_series_labels, text};
use std::path::Path;

const W: u32 = 1200;
const H: u32 = 700;
const ON_TIME: RGBColor = RGBColor(20, 90, 200);
const LATE: RGBColor = RGBColor(220, 0, 0);
const BOUND: RGBColor = RGBColor(255, 150, 0);
const JITTER: RGBColor = RGBColor(40, 150, 60);

/// The top panel: one dot per published map, the two limits as labelled lines.
fn latency_panel(
    area: &Area<'_>,
    frames: (f64, f64),
    e2e: &[(u64, u64, u64)],
    period_ms: f64,
    bound_ms: f64,
) -> anyhow::Result<()> {
    let mut chart = ChartBuilder::on(area)
        .caption("End-to-end latency per frame (ms)", text(22))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(56)
        .build_cartesian_2d(frames.0..frames.1, 0f64..period_ms * 1.5)?;
    house_mesh(
        chart
            .configure_mesh()
            .y_desc("latency (ms)")
            .x_label_formatter(&|f| format!("{f:.0}"))
            .y_label_formatter(&|v| format!("{v:.0}")),
        15,
        16,
    )
    .draw()?;
    chart
        .draw_series(e2e.iter().filter_map(|&(f, _, v)| {
            let ms = v as f64 / 1e6;
            (ms <= period_ms).then(|| Circle::new((f as f64, ms), 2, ON_TIME.filled()))
        }))?
        .label("map on time")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, ON_TIME.filled()));
    chart
        .draw_series(e2e.iter().filter_map(|&(f, _, v)| {
            let ms = v as f64 / 1e6;
            // Drawn at the top edge when beyond the panel, so no late map goes unseen.
            (ms > period_ms)
                .then(|| Circle::new((f as f64, ms.min(period_ms * 1.5)), 3, LATE.filled()))
        }))?
        .label("map late (deadline miss)")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, LATE.filled()));
    for (ms, colour, name) in [
        (bound_ms, BOUND, format!("fusion bound {bound_ms:.0} ms")),
        (period_ms, LATE, format!("deadline {period_ms:.0} ms")),
    ] {
        chart
            .draw_series(LineSeries::new(
                [(frames.0, ms), (frames.1, ms)],
                colour.stroke_width(2),
            ))?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(2)));
    }
    house_series_labels(&mut chart).draw()?;
    Ok(())
}

/// The bottom panel: the frame-period jitter of every frame as a bar from 0.
fn jitter_panel(
    area: &Area<'_>,
    frames: (f64, f64),
    jitter: &[(u64, u64, u64)],
    period_ms: f64,
) -> anyhow::Result<()> {
    let jmax = jitter
        .iter()
        .map(|r| r.2 as f64 / 1e6)
        .fold(1.0f64, f64::max)
        .min(period_ms);
    let mut chart = ChartBuilder::on(area)
        .caption("Frame-period jitter (ms)", text(22))
        .margin(10)
        .x_label_area_size(44)
        .y_label_area_size(56)
        .build_cartesian_2d(frames.0..frames.1, 0f64..jmax * 1.1)?;
    house_mesh(
        chart
            .configure_mesh()
            .x_desc("frame")
            .x_label_formatter(&|f| format!("{f:.0}"))
            .y_label_formatter(&|v| format!("{v:.1}"))
            .y_desc("jitter (ms)"),
        15,
        16,
    )
    .draw()?;
    chart.draw_series(jitter.iter().map(|&(f, _, v)| {
        let x = f as f64;
        PathElement::new([(x, 0.0), (x, (v as f64 / 1e6).min(jmax * 1.1))], JITTER)
    }))?;
    Ok(())
}

/// `e2e` and `jitter` are `(frame, capture_ns, value_ns)`.
pub fn write_png(
    path: &Path,
    e2e: &[(u64, u64, u64)],
    jitter: &[(u64, u64, u64)],
    period_ms: f64,
    bound_ms: f64,
) -> anyhow::Result<()> {
    let first = e2e.iter().chain(jitter).map(|r| r.0).min().unwrap_or(0);
    let last = e2e
        .iter()
        .chain(jitter)
        .map(|r| r.0)
        .max()
        .unwrap_or(1)
        .max(first + 1);
    let frames = (first as f64, last as f64);
    draw_png(path, (W, H), |root| {
        let (top, bottom) = root.split_vertically(460);
        latency_panel(&top, frames, e2e, period_ms, bound_ms)?;
        jitter_panel(&bottom, frames, jitter, period_ms)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use invs_plot::{count_colour, read_rgb_png};

    #[test]
    fn writes_a_png_with_on_time_and_late_maps() {
        let dir = std::env::temp_dir().join(format!("invs_plot_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("latency.png");
        let e2e: Vec<_> = (0..100u64)
            .map(|f| (f, f * 50_000_000, 10_000_000 + f * 100_000))
            .chain([(100, 5_000_000_000, 60_000_000)])
            .collect();
        let jit: Vec<_> = (1..100u64).map(|f| (f, f * 50_000_000, 200_000)).collect();
        write_png(&p, &e2e, &jit, 50.0, 35.0).unwrap();
        let (w, h, rgb) = read_rgb_png(&p).unwrap();
        assert_eq!((w, h), (W, H));
        for (c, what) in [
            (ON_TIME, "on-time maps"),
            (LATE, "the late map and the deadline"),
            (BOUND, "the fusion bound"),
            (JITTER, "jitter"),
        ] {
            assert!(count_colour(&rgb, c) > 50, "{what} not drawn");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
