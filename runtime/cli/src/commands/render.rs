//! `invs-runtime render --config FILE --frame N --out bev.png`: a bird's-eye picture of one frame.
//! `--recording R.mcap` draws a recorded run instead, in the paper's Fig. 3 style: truth black
//! (grey where no LiDAR sees it), each ego vehicle filled in its colour with its heading and
//! field of view and its local map shaded in that colour, the fused global map red with each
//! box's score (`FP` where it overlaps no truth box), a title, legend and scale bar;
//! `--frames A-B` writes one PNG per frame into the folder `--out`.
//! The command only; a simulated frame's picture is invs-sim's `render`.

use anyhow::Context;
use glam::Vec2;
use invs_plot::plotters::prelude::*;
use invs_record::reader::{FrameData, Recording};
use invs_sim::World;
use invs_sim::render::{
    OverlayCloud, PALETTE, RenderOptions, box_corners, render_bev, render_overlay,
};
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Frame to draw (the world is simulated up to it; with --recording: the frame number).
    #[arg(long, default_value_t = 0)]
    pub frame: u32,
    /// With --recording: frames A to B (inclusive), one PNG each, into the folder --out.
    #[arg(long, value_name = "A-B", requires = "recording", value_parser = parse_range)]
    pub frames: Option<(u64, u64)>,
    /// Draw from an MCAP recording (overlays of truth, local maps and the fused map).
    #[arg(long, value_name = "R.mcap")]
    pub recording: Option<PathBuf>,
    /// PNG file to write (a folder with --frames).
    #[arg(long, default_value = "bev.png")]
    pub out: PathBuf,
    /// Half the side of the square area shown, around the junction (m).
    #[arg(long, default_value_t = 80.0)]
    pub half_extent_m: f32,
    /// Resolution (pixels per metre).
    #[arg(long, default_value_t = 8.0)]
    pub px_per_m: f32,
}

fn parse_range(s: &str) -> Result<(u64, u64), String> {
    let bad = || format!("{s:?}: expected A-B, e.g. 10-20");
    let (a, b) = s.split_once('-').ok_or_else(bad)?;
    let (a, b): (u64, u64) = (
        a.trim().parse().map_err(|_| bad())?,
        b.trim().parse().map_err(|_| bad())?,
    );
    if a > b {
        return Err(format!("{s:?}: A must not be after B"));
    }
    Ok((a, b))
}

/// `config_given`: whether `--config` was on the command line (with --recording it is refused).
pub fn run(config: &Path, config_given: bool, args: Args) -> anyhow::Result<()> {
    if args.recording.is_some() {
        let what = match (config_given, super::overrides().first()) {
            (_, Some(o)) => Some(format!("--set {}", o.key)),
            (true, None) => Some(format!("--config {}", config.display())),
            (false, None) => None,
        };
        if let Some(what) = what {
            anyhow::bail!(
                "{what} cannot be honoured with --recording: the picture is what the recording \
                 holds (its own config, truth and maps); to see other fusion settings, replay \
                 the edge with them (`invs-runtime replay R.mcap --only edge --set \
                 fusion.FIELD=VALUE`)"
            );
        }
    }
    anyhow::ensure!(
        args.half_extent_m > 0.0
            && args.px_per_m > 0.0
            && args.half_extent_m * args.px_per_m <= 4096.0,
        "--half-extent-m × --px-per-m must be positive and at most 4096 (an 8192-pixel image)"
    );
    let opts = RenderOptions {
        half_extent_m: args.half_extent_m,
        px_per_m: args.px_per_m,
        ..Default::default()
    };
    if let Some(rec) = &args.recording {
        return render_recording(rec, &args, &opts);
    }
    let (cfg, path) = super::load_config(config)?;
    let mut world = World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar)
        .with_context(|| format!("building the world of {}", path.display()))?;
    for _ in 0..args.frame {
        world.step();
    }
    let img = render_bev(&mut world, &opts)?;
    invs_plot::write_rgb_png(&args.out, img.width, img.height, &img.rgb)?;
    println!(
        "{}: frame {} of {} ({}×{} px)",
        args.out.display(),
        args.frame,
        cfg.scenario.name,
        img.width,
        img.height
    );
    Ok(())
}

fn render_recording(path: &Path, args: &Args, opts: &RenderOptions) -> anyhow::Result<()> {
    let rec = Recording::read(path)?;
    if let Some(d) = &rec.damage {
        eprintln!("warning: {}: {d}; drawing what is readable", path.display());
    }
    let meta = rec
        .meta
        .as_ref()
        .with_context(|| format!("{} has no invs.recording metadata", path.display()))?;
    let cfg = invs_scenario::Config::from_toml_str(&meta.config_toml, Path::new(&meta.config_path))
        .context("the recording's scenario config")?;
    // The roads and buildings: the scenario's map (static), from the recorded config.
    let world = World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar)
        .context("building the recorded scenario's map")?;
    let frames = rec.frames();
    let (a, b) = args
        .frames
        .unwrap_or((args.frame as u64, args.frame as u64));
    if args.frames.is_some() {
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("cannot create {}", args.out.display()))?;
    }
    let mut written = 0;
    for (f, data) in frames.range(a..=b) {
        let out = if args.frames.is_some() {
            args.out.join(format!("frame_{f:06}.png"))
        } else {
            args.out.clone()
        };
        let fig = Figure::new(&cfg, opts, *f, data);
        let map = overlay(&world, opts, data, meta.mount_height_m as f32)?;
        fig.draw(&out, &map)?;
        println!("{}: frame {f}: {}", out.display(), fig.summary());
        written += 1;
    }
    anyhow::ensure!(
        written > 0,
        "{} has no frame in {a}-{b} (it holds {})",
        path.display(),
        match (frames.keys().next(), frames.keys().last()) {
            (Some(x), Some(y)) => format!("frames {x}-{y}"),
            _ => "no frames".into(),
        }
    );
    Ok(())
}

/// The roads, buildings and (light) clouds of a recorded frame: the picture the boxes go on.
fn overlay(
    world: &World,
    opts: &RenderOptions,
    d: &FrameData,
    mount_m: f32,
) -> anyhow::Result<invs_sim::render::Image> {
    // Ground returns left out: the picture is about the boxes.
    let above: Vec<(u32, &invs_msgs::PoseMsg, Vec<[f32; 4]>)> = d
        .clouds
        .iter()
        .map(|(k, p, pts)| {
            let v = pts
                .iter()
                .filter(|q| q.z_m > -mount_m + 0.15)
                .map(|q| [q.x_m, q.y_m, q.z_m, q.intensity])
                .collect();
            (*k, p, v)
        })
        .collect();
    let clouds: Vec<OverlayCloud<'_>> = above
        .iter()
        .map(|(k, p, pts)| OverlayCloud {
            origin_m: Vec2::new(p.x_m as f32, p.y_m as f32),
            yaw_rad: p.yaw_rad as f32,
            points: pts,
            rgb: vehicle_rgb(*k),
        })
        .collect();
    Ok(render_overlay(world, opts, &clouds, &[])?)
}

fn vehicle_rgb(k: u32) -> [u8; 3] {
    PALETTE[k as usize % PALETTE.len()]
}

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

const TRUTH: RGBColor = RGBColor(0, 0, 0);
/// Truth that no vehicle's cloud has ≥ 5 points on.
const TRUTH_UNSEEN: RGBColor = RGBColor(125, 125, 125);
const FUSED: RGBColor = RGBColor(220, 0, 0);
/// A fused box counts as a false positive when its best BEV IoU with any truth box is below
/// this: it overlaps no object (or grazes one).
const FP_IOU: f32 = 0.1;

/// A box in the world frame, in BEV.
#[derive(Debug, Clone, Copy)]
struct Bev {
    center: Vec2,
    half: Vec2,
    yaw: f32,
}

impl Bev {
    fn of(center: [f32; 3], size: [f32; 3], yaw: f32) -> Self {
        Self {
            center: Vec2::new(center[0], center[1]),
            half: Vec2::new(0.5 * size[0], 0.5 * size[1]),
            yaw,
        }
    }
    fn geometry(&self) -> invs_geometry::Box3d {
        invs_geometry::Box3d {
            center_m: self.center.extend(0.0),
            size_m: (2.0 * self.half).extend(1.0),
            yaw_rad: self.yaw,
        }
    }
}

/// One recorded frame as the figure shows it: the boxes in the world frame, classified.
struct Figure<'a> {
    opts: &'a RenderOptions,
    title: String,
    /// (box, seen by some LiDAR, ego vehicle index).
    truth: Vec<(Bev, bool, Option<u32>)>,
    /// (vehicle, its boxes).
    local: Vec<(u32, Vec<Bev>)>,
    /// (box, score, false positive).
    fused: Vec<(Bev, f32, bool)>,
    /// Every vehicle the recording names (local maps or egos), in order.
    vehicles: Vec<u32>,
    fov_rad: f32,
    fov_center_rad: f32,
}

impl<'a> Figure<'a> {
    fn new(cfg: &invs_scenario::Config, opts: &'a RenderOptions, f: u64, d: &FrameData) -> Self {
        let truth: Vec<(Bev, bool, Option<u32>)> = d
            .truth
            .iter()
            .map(|t| {
                (
                    Bev::of(t.center_m, t.size_m, t.yaw_rad),
                    t.seen_mask != 0,
                    t.intelligent.checked_sub(1),
                )
            })
            .collect();
        let local: Vec<(u32, Vec<Bev>)> = d
            .local_maps
            .iter()
            .map(|(k, p, objs)| {
                // Into the world frame with the pose the vehicle sent (its own estimate).
                let (s, c) = (p.yaw_rad as f32).sin_cos();
                let origin = Vec2::new(p.x_m as f32, p.y_m as f32);
                let boxes = objs
                    .iter()
                    .map(|o| {
                        let (x, y) = (o.center_m[0], o.center_m[1]);
                        Bev {
                            center: origin + Vec2::new(x * c - y * s, x * s + y * c),
                            ..Bev::of(o.center_m, o.size_m, o.yaw_rad + p.yaw_rad as f32)
                        }
                    })
                    .collect();
                (*k, boxes)
            })
            .collect();
        let fused = d
            .global_map
            .iter()
            .map(|o| {
                let b = Bev::of(o.center_m, o.size_m, o.yaw_rad);
                let g = b.geometry();
                let best = truth
                    .iter()
                    .map(|(t, ..)| invs_geometry::bev_iou(&g, &t.geometry()))
                    .fold(0.0f32, f32::max);
                (b, o.score, best < FP_IOU)
            })
            .collect();
        let mut vehicles: Vec<u32> = local
            .iter()
            .map(|(k, _)| *k)
            .chain(truth.iter().filter_map(|t| t.2))
            .collect();
        vehicles.sort_unstable();
        vehicles.dedup();
        let rate = cfg.scenario.rate_hz;
        Self {
            opts,
            title: format!(
                "{}: frame {f}, t = {:.2} s (frame / {rate} Hz)",
                cfg.scenario.name,
                f as f64 / rate
            ),
            truth,
            local,
            fused,
            vehicles,
            fov_rad: (cfg.lidar.horizontal_fov_deg as f32).to_radians(),
            fov_center_rad: (cfg.lidar.horizontal_center_deg as f32).to_radians(),
        }
    }

    fn in_view(&self, b: &Bev) -> bool {
        let d = (b.center - self.opts.center_m).abs();
        d.x <= self.opts.half_extent_m && d.y <= self.opts.half_extent_m
    }

    fn local_count(&self, k: u32) -> usize {
        self.local
            .iter()
            .filter(|(v, _)| *v == k)
            .map(|(_, b)| b.len())
            .sum()
    }

    fn false_positives(&self) -> usize {
        self.fused.iter().filter(|f| f.2).count()
    }

    /// The printout's counts, as the picture shows them.
    fn summary(&self) -> String {
        let in_view = |bs: &mut dyn Iterator<Item = &Bev>| bs.filter(|b| self.in_view(b)).count();
        let locals: Vec<String> = self
            .vehicles
            .iter()
            .map(|&k| format!("vehicle {k}: {}", self.local_count(k)))
            .collect();
        format!(
            "truth {} ({} in view; black, grey where no LiDAR sees it), local maps {} ({}; \
             shaded in vehicle colours), fused {} (red; {} overlap no truth box: FP)",
            self.truth.len(),
            in_view(&mut self.truth.iter().map(|t| &t.0)),
            self.local.iter().map(|l| l.1.len()).sum::<usize>(),
            locals.join(", "),
            self.fused.len(),
            self.false_positives()
        )
    }

    /// Draws the figure: title above, `map` (the picture [`overlay`] drew) with the boxes over
    /// it, the legend beside it, the scale bar in its corner.
    fn draw(&self, out: &Path, map: &invs_sim::render::Image) -> anyhow::Result<()> {
        let side = map.width;
        anyhow::ensure!(map.height == side, "the map picture is not square");
        // Text scales with the picture, within what stays legible.
        let font = (side / 50).clamp(12, 24);
        let title_h = 2 * font;
        let panel_w = 16 * font + 24;
        let (w, h) = (side + panel_w, title_h + side.max(24 * font));
        let mut canvas = vec![255u8; w as usize * h as usize * 3];
        for y in 0..side as usize {
            let from = &map.rgb[y * side as usize * 3..(y + 1) * side as usize * 3];
            let at = ((y + title_h as usize) * w as usize) * 3;
            canvas[at..at + from.len()].copy_from_slice(from);
        }
        invs_plot::draw_png_on(out, (w, h), canvas, |root| {
            let (top, _) = root.split_vertically(title_h);
            top.draw(&Text::new(
                self.title.clone(),
                (font as i32 / 2, (font / 3) as i32),
                invs_plot::text(font + font / 3),
            ))?;
            let (map_area, panel) = root.split_vertically(title_h).1.split_horizontally(side);
            self.draw_boxes(&map_area, font)?;
            self.draw_scale_bar(&map_area, font)?;
            self.draw_legend(&panel, font)?;
            Ok(())
        })
    }

    fn px(&self, p: Vec2) -> (i32, i32) {
        self.opts.to_px(p)
    }

    /// The shown square (m).
    fn view(&self) -> (Vec2, Vec2) {
        let h = Vec2::splat(self.opts.half_extent_m);
        (self.opts.center_m - h, self.opts.center_m + h)
    }

    /// A line from `a` to `b` (m), the part inside the picture. plotters clamps coordinates
    /// outside an area onto its edge, so what lies outside must be cut off before.
    fn line(
        &self,
        area: &invs_plot::Area<'_>,
        a: Vec2,
        b: Vec2,
        style: ShapeStyle,
    ) -> anyhow::Result<()> {
        let (lo, hi) = self.view();
        if let Some((a, b)) = clip_segment(a, b, lo, hi) {
            area.draw(&PathElement::new(vec![self.px(a), self.px(b)], style))?;
        }
        Ok(())
    }

    fn outline(
        &self,
        area: &invs_plot::Area<'_>,
        b: &Bev,
        style: ShapeStyle,
    ) -> anyhow::Result<()> {
        let c = box_corners(b.center, b.half, b.yaw);
        for i in 0..4 {
            self.line(area, c[i], c[(i + 1) % 4], style)?;
        }
        Ok(())
    }

    fn fill(
        &self,
        area: &invs_plot::Area<'_>,
        corners: &[Vec2],
        style: ShapeStyle,
    ) -> anyhow::Result<()> {
        let (lo, hi) = self.view();
        let inside = clip_polygon(corners, lo, hi);
        if inside.len() >= 3 {
            area.draw(&Polygon::new(
                inside.iter().map(|&p| self.px(p)).collect::<Vec<_>>(),
                style,
            ))?;
        }
        Ok(())
    }

    fn draw_boxes(&self, area: &invs_plot::Area<'_>, font: u32) -> anyhow::Result<()> {
        let ppm = self.opts.px_per_m;
        // The egos first: filled in their colour, the field of view's edges, the heading.
        for (t, _, ego) in &self.truth {
            let Some(k) = ego else { continue };
            let c = rgb(vehicle_rgb(*k));
            let pos = t.center;
            if self.fov_rad < std::f32::consts::TAU - 1e-3 {
                for e in [
                    self.fov_center_rad - 0.5 * self.fov_rad,
                    self.fov_center_rad + 0.5 * self.fov_rad,
                ] {
                    let tip = pos + Vec2::from_angle(t.yaw + e) * 40.0;
                    self.line(area, pos, tip, c.stroke_width(1))?;
                }
            }
            self.fill(area, &box_corners(t.center, t.half, t.yaw), c.filled())?;
            self.outline(area, t, TRUTH.stroke_width(1))?;
            // Heading: an arrow from the centre to 2 m beyond the front.
            let dir = Vec2::from_angle(t.yaw);
            let tip = pos + dir * (t.half.x + 2.0);
            let head = 1.2f32.max(6.0 / ppm);
            let back = tip - dir * head;
            self.line(area, pos, back, TRUTH.stroke_width(2))?;
            self.fill(
                area,
                &[
                    tip,
                    back + dir.perp() * 0.5 * head,
                    back - dir.perp() * 0.5 * head,
                ],
                TRUTH.filled(),
            )?;
        }
        // The local maps: shaded, so that each stays visible under truth and fused outlines
        // (a box two vehicles agree on shows both colours mixed).
        for (k, boxes) in &self.local {
            let c = rgb(vehicle_rgb(*k));
            for b in boxes {
                self.fill(
                    area,
                    &box_corners(b.center, b.half, b.yaw),
                    c.mix(0.45).filled(),
                )?;
                self.outline(area, b, c.stroke_width(1))?;
            }
        }
        for (t, seen, ego) in &self.truth {
            if ego.is_none() {
                let c = if *seen { TRUTH } else { TRUTH_UNSEEN };
                self.outline(area, t, c.stroke_width(1))?;
            }
        }
        for (b, ..) in &self.fused {
            self.outline(area, b, FUSED.stroke_width(2))?;
        }
        // Scores beside the fused boxes (right of the box at its top, left where the picture
        // ends), on a light patch.
        let style = invs_plot::text((font * 3 / 4).max(11)).color(&FUSED);
        let (side, _) = area.dim_in_pixel();
        for (b, score, fp) in &self.fused {
            if !self.in_view(b) {
                continue;
            }
            let corners: Vec<_> = box_corners(b.center, b.half, b.yaw)
                .iter()
                .map(|&p| self.px(p))
                .collect();
            let label = if *fp {
                format!("{score:.2} FP")
            } else {
                format!("{score:.2}")
            };
            let (tw, th) = area.estimate_text_size(&label, &style)?;
            let (tw, th) = (tw as i32, th as i32);
            let mut x = corners.iter().map(|p| p.0).max().unwrap_or(0) + 3;
            if x + tw >= side as i32 {
                x = corners.iter().map(|p| p.0).min().unwrap_or(0) - 3 - tw;
            }
            let y = corners.iter().map(|p| p.1).min().unwrap_or(0).max(0);
            area.draw(&Rectangle::new(
                [(x - 1, y - 1), (x + tw + 1, y + th + 1)],
                WHITE.mix(0.8).filled(),
            ))?;
            area.draw(&Text::new(label, (x, y), style.clone()))?;
        }
        Ok(())
    }

    /// A bar of a round length near an eighth of the picture, bottom left, on a white patch.
    fn draw_scale_bar(&self, area: &invs_plot::Area<'_>, font: u32) -> anyhow::Result<()> {
        let ppm = self.opts.px_per_m;
        let side_m = 2.0 * self.opts.half_extent_m;
        let len_m = [1.0f32, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0]
            .into_iter()
            .rev()
            .find(|&l| l <= side_m / 8.0)
            .unwrap_or(1.0);
        let len_px = (len_m * ppm).round() as i32;
        let (_, h) = area.dim_in_pixel();
        let pad = font as i32 / 2;
        let (x0, y0) = (pad * 2, h as i32 - pad * 2);
        let style = invs_plot::text(font);
        let label = format!("{len_m} m");
        let (tw, th) = area.estimate_text_size(&label, &style)?;
        area.draw(&Rectangle::new(
            [
                (x0 - pad, y0 - th as i32 - 2 * pad),
                (x0 + len_px.max(tw as i32) + pad, y0 + pad),
            ],
            WHITE.mix(0.85).filled(),
        ))?;
        area.draw(&Rectangle::new(
            [(x0, y0 - 4), (x0 + len_px, y0)],
            BLACK.filled(),
        ))?;
        for x in [x0, x0 + len_px] {
            area.draw(&PathElement::new(
                vec![(x, y0 - 9), (x, y0)],
                BLACK.stroke_width(2),
            ))?;
        }
        area.draw(&Text::new(label, (x0, y0 - th as i32 - pad), style))?;
        Ok(())
    }

    fn draw_legend(&self, panel: &invs_plot::Area<'_>, font: u32) -> anyhow::Result<()> {
        let x = font as i32;
        let (pw, _) = panel.dim_in_pixel();
        let mut y = font as i32 / 2;
        let unseen = self.truth.iter().filter(|t| !t.1 && t.2.is_none()).count();
        let in_view = self.truth.iter().filter(|t| self.in_view(&t.0)).count();
        let mut entries: Vec<(String, RGBColor)> = vec![
            (
                format!("truth: {} ({in_view} in view)", self.truth.len()),
                TRUTH,
            ),
            (format!("truth no LiDAR sees: {unseen}"), TRUTH_UNSEEN),
        ];
        for &k in &self.vehicles {
            entries.push((
                format!("vehicle {k}: local map {}", self.local_count(k)),
                rgb(vehicle_rgb(k)),
            ));
        }
        entries.push((
            format!(
                "fused map: {} ({} FP)",
                self.fused.len(),
                self.false_positives()
            ),
            FUSED,
        ));
        for (name, colour) in &entries {
            // One entry a row.
            y = invs_plot::legend_sized(
                panel,
                (x, y),
                pw as i32 - x,
                &[(name.as_str(), *colour)],
                font,
            )?;
        }
        y += font as i32 / 2;
        let note_px = (font * 3 / 4).max(11);
        let note = invs_plot::text(note_px);
        for line in [
            "ego vehicle: filled in its colour,".to_string(),
            "  arrow: heading, lines: field of view".into(),
            "local map: shaded in its colour".into(),
            "fused map: red, its score beside".into(),
            format!("FP: overlaps no truth box (BEV IoU < {FP_IOU})"),
            "truth: every vehicle of the scenario".into(),
        ] {
            panel.draw(&Text::new(line, (x, y), note.clone()))?;
            y += note_px as i32 + 5;
        }
        Ok(())
    }
}

/// The part of the segment a–b inside the rectangle lo–hi (Liang–Barsky), if any.
fn clip_segment(a: Vec2, b: Vec2, lo: Vec2, hi: Vec2) -> Option<(Vec2, Vec2)> {
    let d = b - a;
    let (mut t0, mut t1) = (0.0f32, 1.0f32);
    for (p, q) in [
        (-d.x, a.x - lo.x),
        (d.x, hi.x - a.x),
        (-d.y, a.y - lo.y),
        (d.y, hi.y - a.y),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    (t0 <= t1).then(|| (a + d * t0, a + d * t1))
}

/// The part of a convex polygon inside the rectangle lo–hi (Sutherland–Hodgman).
fn clip_polygon(poly: &[Vec2], lo: Vec2, hi: Vec2) -> Vec<Vec2> {
    let mut out = poly.to_vec();
    // Each edge of the rectangle as "inside" test and the crossing of a–b with it.
    type Edge = (fn(Vec2, Vec2, Vec2) -> bool, usize, bool);
    let edges: [Edge; 4] = [
        (|p, lo, _| p.x >= lo.x, 0, false),
        (|p, _, hi| p.x <= hi.x, 0, true),
        (|p, lo, _| p.y >= lo.y, 1, false),
        (|p, _, hi| p.y <= hi.y, 1, true),
    ];
    for (inside, axis, high) in edges {
        let bound = if high { hi[axis] } else { lo[axis] };
        let input = std::mem::take(&mut out);
        for (i, &b) in input.iter().enumerate() {
            let a = input[(i + input.len() - 1) % input.len()];
            let cross = || a + (b - a) * ((bound - a[axis]) / (b[axis] - a[axis]));
            match (inside(a, lo, hi), inside(b, lo, hi)) {
                (true, true) => out.push(b),
                (true, false) => out.push(cross()),
                (false, true) => {
                    out.push(cross());
                    out.push(b);
                }
                (false, false) => {}
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_figure_places_local_maps_in_the_world_and_marks_false_positives() {
        let cfg = invs_scenario::Config::from_toml_str(
            include_str!("../../../../config/smoke.toml"),
            Path::new("smoke.toml"),
        )
        .unwrap();
        let opts = RenderOptions::default();
        let car = |x: f32, y: f32| invs_msgs::TruthObject {
            center_m: [x, y, 0.8],
            size_m: [4.5, 1.8, 1.6],
            yaw_rad: 0.0,
            id: 1,
            region_mask: 1,
            seen_mask: 1,
            intelligent: 0,
            kind: 0,
        };
        let fused = |x: f32, y: f32, score: f32| invs_msgs::MapObject {
            center_m: [x, y, 0.8],
            size_m: [4.5, 1.8, 1.6],
            yaw_rad: 0.0,
            score,
            support_mask: 1,
            support_count: 1,
            id: 0,
            _reserved: 0,
        };
        let ego = invs_msgs::TruthObject {
            intelligent: 1,
            ..car(-20.0, 0.0)
        };
        // Vehicle 0 at (-20, 0) facing north sees the car at (10, 0) in its frame: (-20, 10).
        let pose = invs_msgs::PoseMsg {
            x_m: -20.0,
            y_m: 0.0,
            z_m: 0.0,
            yaw_rad: std::f64::consts::FRAC_PI_2,
        };
        let seen = invs_msgs::ObjectMsg {
            center_m: [10.0, 0.0, 0.8],
            size_m: [4.5, 1.8, 1.6],
            yaw_rad: 0.0,
            score: 0.9,
            id: 0,
            _reserved: 0,
        };
        let d = FrameData {
            truth: vec![car(-20.0, 10.0), ego],
            local_maps: vec![(0, pose, vec![seen])],
            global_map: vec![fused(-20.0, 10.2, 0.9), fused(30.0, 30.0, 0.2)],
            ..Default::default()
        };
        let fig = Figure::new(&cfg, &opts, 30, &d);
        let l = fig.local[0].1[0];
        assert!((l.center - Vec2::new(-20.0, 10.0)).length() < 1e-4, "{l:?}");
        assert!((l.yaw - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        assert_eq!(
            fig.fused.iter().map(|f| f.2).collect::<Vec<_>>(),
            [false, true]
        );
        assert_eq!(fig.vehicles, [0]);
        assert_eq!(fig.truth[1].2, Some(0), "the ego is vehicle 0");
        assert!(fig.title.contains("frame 30, t = 1.50 s"), "{}", fig.title);
        let s = fig.summary();
        assert!(
            s.contains("truth 2 (2 in view")
                && s.contains("local maps 1 (vehicle 0: 1")
                && s.contains("fused 2 (red; 1 overlap no truth box"),
            "{s}"
        );
    }

    #[test]
    fn clipping_keeps_the_inside_only() {
        let (lo, hi) = (Vec2::splat(-1.0), Vec2::splat(1.0));
        assert_eq!(
            clip_segment(Vec2::new(-3.0, 0.0), Vec2::new(0.0, 0.0), lo, hi),
            Some((Vec2::new(-1.0, 0.0), Vec2::new(0.0, 0.0)))
        );
        assert_eq!(
            clip_segment(Vec2::new(2.0, 0.0), Vec2::new(3.0, 5.0), lo, hi),
            None
        );
        let inside = [
            Vec2::new(0.0, 0.0),
            Vec2::new(0.5, 0.0),
            Vec2::new(0.5, 0.5),
        ];
        assert_eq!(clip_polygon(&inside, lo, hi), inside.to_vec());
        // A square from 0 to 2: its inside quarter.
        let sq = [
            Vec2::new(0.0, 0.0),
            Vec2::new(2.0, 0.0),
            Vec2::new(2.0, 2.0),
            Vec2::new(0.0, 2.0),
        ];
        let c = clip_polygon(&sq, lo, hi);
        assert!(c.iter().all(|p| p.x <= 1.0 && p.y <= 1.0), "{c:?}");
        assert!(c.contains(&Vec2::new(1.0, 1.0)), "{c:?}");
        assert!(
            clip_polygon(
                &[
                    Vec2::new(3.0, 3.0),
                    Vec2::new(4.0, 3.0),
                    Vec2::new(4.0, 4.0)
                ],
                lo,
                hi
            )
            .is_empty()
        );
    }
}
