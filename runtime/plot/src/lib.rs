//! The drawing home of the runtime and the experiment: every chart is drawn with `plotters`
//! on its bitmap backend, styled here (one font, one palette, one legend) and written as PNG
//! with the `png` crate.
//!
//! Text uses DejaVu Sans, shipped in `fonts/` and registered with plotters' `ab_glyph` font
//! support, so drawing needs no system font library (plotters' `ttf` feature would pull
//! font-kit and fontconfig) and gives the same pixels on every machine.

use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::io::BufWriter;
use std::path::Path;
use std::sync::Once;

pub use plotters;

/// A drawing area in pixels over an RGB buffer, origin top left.
pub type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// The family every text style names; [`draw_png`] registers the shipped font under it.
pub const FONT: &str = "sans-serif";

static FONT_TTF: &[u8] = include_bytes!("../fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Registers the shipped font with plotters (once per process). Call before drawing text on an
/// area that [`draw_png`] did not make.
pub fn register_font() {
    REGISTER.call_once(|| {
        // The bytes are compiled in and known to parse; a failure here is a broken build.
        if plotters::style::register_font(FONT, FontStyle::Normal, FONT_TTF).is_err() {
            panic!("the shipped DejaVuSans.ttf does not parse");
        }
    });
}

/// Text in the shared font, `px` pixels high.
pub fn text(px: u32) -> TextStyle<'static> {
    (FONT, px).into_font().color(&BLACK)
}

/// Text in the shared font, `px` pixels high, centred on its anchor.
pub fn text_centered(px: u32) -> TextStyle<'static> {
    text(px).pos(plotters::style::text_anchor::Pos::new(
        plotters::style::text_anchor::HPos::Center,
        plotters::style::text_anchor::VPos::Center,
    ))
}

/// Light grey of grid lines.
pub const GRID: RGBColor = RGBColor(222, 222, 222);

/// The house style of a chart's mesh: grey major grid, no minor grid, labels of `label_px`
/// and axis descriptions of `desc_px` in the shared font.
pub fn house_mesh<'m, 'a, 'b, X, Y, DB>(
    mesh: &'m mut plotters::chart::MeshStyle<'a, 'b, X, Y, DB>,
    label_px: u32,
    desc_px: u32,
) -> &'m mut plotters::chart::MeshStyle<'a, 'b, X, Y, DB>
where
    X: plotters::coord::ranged1d::Ranged,
    Y: plotters::coord::ranged1d::Ranged,
    DB: plotters::backend::DrawingBackend,
{
    mesh.bold_line_style(GRID)
        .light_line_style(WHITE)
        .label_style(text(label_px))
        .axis_desc_style(text(desc_px))
}
/// The house style of a chart's series legend (the labels given with `.label(..).legend(..)`):
/// upper left, on white at 85 % over the plot, black border, labels 15 px. Call `.draw()` on
/// it, after changing what differs.
pub fn house_series_labels<'a, 'b, DB, CT>(
    chart: &'b mut plotters::chart::ChartContext<'a, DB, CT>,
) -> plotters::chart::SeriesLabelStyle<'a, 'b, DB, CT>
where
    DB: plotters::backend::DrawingBackend + 'a,
    CT: plotters::coord::CoordTranslate,
{
    let mut labels = chart.configure_series_labels();
    labels
        .position(plotters::chart::SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(text(15));
    labels
}

/// Mid grey of secondary axes and their labels.
pub const AXIS_GREY: RGBColor = RGBColor(120, 120, 120);

/// One colour per series, in series order (8 distinct, then repeating).
pub fn palette(i: usize) -> RGBColor {
    const P: [RGBColor; 8] = [
        RGBColor(140, 140, 140), // grey
        RGBColor(120, 180, 230), // light blue
        RGBColor(30, 90, 200),   // blue
        RGBColor(245, 150, 40),  // orange
        RGBColor(190, 160, 40),  // ochre
        RGBColor(40, 160, 70),   // green
        RGBColor(215, 40, 40),   // red
        RGBColor(140, 60, 190),  // purple
    ];
    P[i % P.len()]
}

/// A legend of colour swatches and names from (x0, y0), wrapped into rows `max_w` wide.
pub fn legend(
    area: &Area<'_>,
    (x0, y0): (i32, i32),
    max_w: i32,
    entries: &[(&str, RGBColor)],
) -> anyhow::Result<()> {
    legend_sized(area, (x0, y0), max_w, entries, 22).map(|_| ())
}

/// [`legend`] with text `px` high (swatches and rows scaled with it); returns the y below its
/// last row.
pub fn legend_sized(
    area: &Area<'_>,
    (x0, y0): (i32, i32),
    max_w: i32,
    entries: &[(&str, RGBColor)],
    px: u32,
) -> anyhow::Result<i32> {
    let style = text(px);
    let s = |v: i32| v * px as i32 / 22;
    let (mut x, mut y) = (x0, y0);
    for (name, colour) in entries {
        let (tw, _) = area.estimate_text_size(name, &style)?;
        let w = s(26) + tw as i32 + s(30);
        if x + w > x0 + max_w && x > x0 {
            x = x0;
            y += s(30);
        }
        area.draw(&Rectangle::new(
            [(x, y + s(2)), (x + s(18), y + s(18))],
            colour.filled(),
        ))?;
        area.draw(&Text::new(name.to_string(), (x + s(26), y), style.clone()))?;
        x += w;
    }
    Ok(y + s(30))
}

/// Draws a `w × h` picture with `draw` on a white area and writes it to `path` as PNG.
pub fn draw_png(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    draw_png_on(path, (w, h), vec![255u8; w as usize * h as usize * 3], draw)
}

/// [`draw_png`] over a given picture: `rgb` (8-bit RGB, rows top to bottom, `w × h`) is the
/// background `draw` draws on, e.g. a map rendered elsewhere, to add text and legends.
pub fn draw_png_on(
    path: &Path,
    (w, h): (u32, u32),
    mut rgb: Vec<u8>,
    draw: impl FnOnce(&Area<'_>) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        rgb.len() == w as usize * h as usize * 3,
        "{}: {} bytes for a {w}×{h} RGB background",
        path.display(),
        rgb.len()
    );
    register_font();
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        draw(&root).with_context(|| format!("drawing {}", path.display()))?;
        root.present()?;
    }
    write_rgb_png(path, w, h, &rgb)
}

/// Writes 8-bit RGB pixels (rows top to bottom) as a PNG file.
pub fn write_rgb_png(path: &Path, w: u32, h: u32, rgb: &[u8]) -> anyhow::Result<()> {
    anyhow::ensure!(
        rgb.len() == w as usize * h as usize * 3,
        "{}: {} bytes for a {w}×{h} RGB image",
        path.display(),
        rgb.len()
    );
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut wr = enc
        .write_header()
        .with_context(|| format!("writing {}", path.display()))?;
    wr.write_image_data(rgb)
        .with_context(|| format!("writing {}", path.display()))?;
    wr.finish()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Reads a PNG written by [`draw_png`] back as (width, height, RGB bytes): for tests.
pub fn read_rgb_png(path: &Path) -> anyhow::Result<(u32, u32, Vec<u8>)> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut r = png::Decoder::new(std::io::BufReader::new(file)).read_info()?;
    let mut buf = vec![0; r.output_buffer_size().context("PNG too large")?];
    let info = r.next_frame(&mut buf)?;
    anyhow::ensure!(
        info.color_type == png::ColorType::Rgb && info.bit_depth == png::BitDepth::Eight,
        "{}: not 8-bit RGB",
        path.display()
    );
    buf.truncate(info.buffer_size());
    Ok((info.width, info.height, buf))
}

/// How many pixels of `rgb` have exactly colour `c`: lets tests check that a series was drawn.
pub fn count_colour(rgb: &[u8], c: RGBColor) -> usize {
    rgb.chunks_exact(3)
        .filter(|p| p[0] == c.0 && p[1] == c.1 && p[2] == c.2)
        .count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_text_and_shapes_into_a_png() {
        let dir = std::env::temp_dir().join(format!("invs_plot_lib_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("t.png");
        draw_png(&p, (200, 80), |a| {
            a.draw(&Rectangle::new([(0, 0), (49, 39)], palette(2).filled()))?;
            a.draw(&Text::new("AP 0.7", (60, 10), text(20)))?;
            legend(a, (0, 50), 200, &[("one", palette(5))])?;
            Ok(())
        })
        .unwrap();
        let (w, h, rgb) = read_rgb_png(&p).unwrap();
        assert_eq!((w, h), (200, 80));
        // plotters fills a rectangle up to, not including, its far corner.
        assert_eq!(count_colour(&rgb, palette(2)), 49 * 39);
        // The text rasterised something dark right of the rectangle.
        let dark = (0..40)
            .flat_map(|y| (55..200).map(move |x| (x, y)))
            .filter(|&(x, y)| rgb[3 * (y * 200 + x)] < 100)
            .count();
        assert!(dark > 20, "no text drawn ({dark} dark pixels)");
        assert!(count_colour(&rgb, palette(5)) > 100, "legend swatch");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_series_legend_sits_upper_left_with_its_swatch_and_border() {
        let dir = std::env::temp_dir().join(format!("invs_plot_labels_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("t.png");
        let line = palette(3);
        draw_png(&p, (300, 200), |a| {
            let mut chart = ChartBuilder::on(a).build_cartesian_2d(0f64..1.0, 0f64..1.0)?;
            // The line runs along the bottom, so only the legend can put its colour up top.
            chart
                .draw_series(LineSeries::new(
                    [(0.0, 0.0), (1.0, 0.0)],
                    line.stroke_width(2),
                ))?
                .label("a series")
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], line.stroke_width(2))
                });
            house_series_labels(&mut chart).draw()?;
            Ok(())
        })
        .unwrap();
        let (_, _, rgb) = read_rgb_png(&p).unwrap();
        let upper_left = |c: RGBColor| {
            (0..100)
                .flat_map(|y| (0..150).map(move |x| 3 * (y * 300 + x)))
                .filter(|&i| rgb[i..i + 3] == [c.0, c.1, c.2])
                .count()
        };
        assert!(upper_left(line) >= 20, "legend swatch upper left");
        assert!(
            upper_left(BLACK) >= 40,
            "legend border (and its text) upper left"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn refuses_a_buffer_of_the_wrong_size() {
        let p = std::env::temp_dir().join("invs_plot_wrong_size.png");
        assert!(write_rgb_png(&p, 2, 2, &[0; 11]).is_err());
    }
}
