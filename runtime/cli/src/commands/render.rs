//! `invs-runtime render --config FILE --frame N --out bev.png`: a bird's-eye picture of one frame.
//! `--recording R.mcap` draws a recorded run instead, in the paper's Fig. 3 style: truth black,
//! each vehicle's local map in its colour, the fused global map red; `--frames A-B` writes one
//! PNG per frame into the folder `--out`.

use anyhow::Context;
use glam::Vec2;
use invs_record::reader::{FrameData, Recording};
use invs_sim::World;
use invs_sim::render::{
    OverlayBox, OverlayCloud, PALETTE, RenderOptions, render_bev, render_overlay,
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

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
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
        let img = overlay(&world, opts, data, meta.mount_height_m as f32)?;
        invs_plot::write_rgb_png(&out, img.width, img.height, &img.rgb)?;
        println!(
            "{}: frame {f}: truth {} (black), local maps {} (vehicle colours), fused {} (red)",
            out.display(),
            data.truth.len(),
            data.local_maps.iter().map(|l| l.2.len()).sum::<usize>(),
            data.global_map.len()
        );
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

fn overlay(
    world: &World,
    opts: &RenderOptions,
    d: &FrameData,
    mount_m: f32,
) -> anyhow::Result<invs_sim::render::Image> {
    let colour = |k: u32| PALETTE[k as usize % PALETTE.len()];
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
            rgb: colour(*k),
        })
        .collect();
    let mut boxes = Vec::new();
    for t in &d.truth {
        boxes.push(OverlayBox {
            center_m: Vec2::new(t.center_m[0], t.center_m[1]),
            length_m: t.size_m[0],
            width_m: t.size_m[1],
            yaw_rad: t.yaw_rad,
            rgb: [0, 0, 0],
            stroke_px: 1,
        });
    }
    for (k, p, objs) in &d.local_maps {
        let (s, c) = (p.yaw_rad as f32).sin_cos();
        let origin = Vec2::new(p.x_m as f32, p.y_m as f32);
        for o in objs {
            let (x, y) = (o.center_m[0], o.center_m[1]);
            boxes.push(OverlayBox {
                center_m: origin + Vec2::new(x * c - y * s, x * s + y * c),
                length_m: o.size_m[0],
                width_m: o.size_m[1],
                yaw_rad: o.yaw_rad + p.yaw_rad as f32,
                rgb: colour(*k),
                stroke_px: 1,
            });
        }
    }
    for o in &d.global_map {
        boxes.push(OverlayBox {
            center_m: Vec2::new(o.center_m[0], o.center_m[1]),
            length_m: o.size_m[0],
            width_m: o.size_m[1],
            yaw_rad: o.yaw_rad,
            rgb: [220, 0, 0],
            stroke_px: 2,
        });
    }
    Ok(render_overlay(world, opts, &clouds, &boxes)?)
}
