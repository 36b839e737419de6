//! Bird's-eye picture of one frame, drawn with plotters into an RGB buffer (the caller encodes
//! it): roads, buildings, every vehicle's box, each LiDAR's points in its own colour (ground
//! returns dimmed, so the shadows that buildings and vehicles cast are visible), the
//! intelligent vehicles filled in their colour with their field of view drawn. Boxes that no
//! LiDAR has ≥ 5 points on are drawn in red: hidden from the whole fleet.
//! Not the `invs-runtime render` command, which draws with it (and also draws recorded runs).
//!
//! plotters directly, not `invs-plot`: the simulator sits below `runtime/` and this picture
//! has no text, so it needs neither the shared font nor the chart styling.

use crate::{MIN_POINTS_SEEN, World};
use glam::Vec2;
use plotters::coord::Shift;
use plotters::prelude::*;

/// An 8-bit RGB image, rows top to bottom.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// World point at the image centre.
    pub center_m: Vec2,
    /// Half the side of the square area shown.
    pub half_extent_m: f32,
    pub px_per_m: f32,
}

impl RenderOptions {
    /// Side of the square picture (pixels).
    pub fn side_px(&self) -> u32 {
        (2.0 * self.half_extent_m * self.px_per_m).round().max(1.0) as u32
    }

    /// World metres to picture pixels, north up: how [`render_bev`] and [`render_overlay`]
    /// place things, so a caller can draw over their pictures.
    pub fn to_px(&self, p: Vec2) -> (i32, i32) {
        let d = (p - self.center_m) * self.px_per_m;
        let h = self.side_px() as f32 * 0.5;
        // North up: image y grows southwards.
        ((h + d.x).floor() as i32, (h - d.y).floor() as i32)
    }
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            center_m: Vec2::ZERO,
            half_extent_m: 80.0,
            px_per_m: 8.0,
        }
    }
}

/// Colours of the LiDARs, one per intelligent vehicle (cycled beyond 8).
pub const PALETTE: [[u8; 3]; 8] = [
    [66, 160, 255],
    [255, 170, 40],
    [80, 220, 100],
    [230, 90, 230],
    [250, 240, 70],
    [70, 230, 230],
    [255, 120, 120],
    [170, 140, 255],
];

const BACKGROUND: [u8; 3] = [28, 30, 32];
const ROAD: [u8; 3] = [58, 60, 64];
const BUILDING: [u8; 3] = [120, 96, 78];
const SEEN: [u8; 3] = [235, 235, 235];
const HIDDEN: [u8; 3] = [255, 50, 50];

/// Why a picture could not be drawn.
#[derive(Debug, thiserror::Error)]
#[error("drawing the bird's-eye view: {0}")]
pub struct RenderError(String);

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

fn colour(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// World metres to image pixels, north up.
struct View {
    o: RenderOptions,
}

impl View {
    fn px(&self, p: Vec2) -> (i32, i32) {
        self.o.to_px(p)
    }

    fn poly(&self, poly: &[Vec2]) -> Vec<(i32, i32)> {
        poly.iter().map(|&p| self.px(p)).collect()
    }

    fn closed(&self, poly: &[Vec2]) -> Vec<(i32, i32)> {
        let mut v = self.poly(poly);
        v.push(v[0]);
        v
    }
}

fn err<E: std::fmt::Display>(e: E) -> RenderError {
    RenderError(e.to_string())
}

/// The four corners of a box (centre, half length and width, heading), in order around it.
pub fn box_corners(center: Vec2, half: Vec2, yaw: f32) -> [Vec2; 4] {
    rect(center, half, yaw)
}

fn rect(center: Vec2, half: Vec2, yaw: f32) -> [Vec2; 4] {
    let (ax, ay) = (
        Vec2::from_angle(yaw) * half.x,
        Vec2::from_angle(yaw).perp() * half.y,
    );
    [
        center + ax + ay,
        center - ax + ay,
        center - ax - ay,
        center + ax - ay,
    ]
}

fn scale(c: [u8; 3], f: f32) -> [u8; 3] {
    c.map(|v| (v as f32 * f) as u8)
}

/// Draws the world's current frame (casting every LiDAR of the frame).
pub fn render_bev(world: &mut World, o: &RenderOptions) -> Result<Image, RenderError> {
    let side = o.side_px();
    let view = View { o: *o };
    let mut rgb = vec![0u8; side as usize * side as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (side, side)).into_drawing_area();
        root.fill(&colour(BACKGROUND)).map_err(err)?;
        draw_scenery(&root, &view, world)?;
        draw_points(&root, &view, world)?;
        draw_vehicles(&root, &view, world)?;
        root.present().map_err(err)?;
    }
    Ok(Image {
        width: side,
        height: side,
        rgb,
    })
}

/// Roads and buildings.
fn draw_scenery(root: &Area<'_>, view: &View, world: &World) -> Result<(), RenderError> {
    let map = world.map();
    let road = colour(ROAD).filled();
    for (c, half, yaw) in map.road_rects() {
        let r = rect(c, half, yaw);
        root.draw(&Polygon::new(view.poly(&r), road)).map_err(err)?;
    }
    for b in &map.buildings {
        let r = rect(b.center, b.half, 0.0);
        root.draw(&Polygon::new(view.poly(&r), colour(BUILDING).filled()))
            .map_err(err)?;
    }
    Ok(())
}

/// Every LiDAR's points in world coordinates, in the colour of its vehicle.
fn draw_points(root: &Area<'_>, view: &View, world: &mut World) -> Result<(), RenderError> {
    let mount = world.lidar_config().mount_height_m as f32;
    let mut cloud = Vec::new();
    for k in 0..world.num_intelligent() {
        world.scan_into(k, &mut cloud);
        let pose = world.world_from_vehicle(k);
        let (s, c) = (pose.yaw_rad as f32).sin_cos();
        let origin = Vec2::new(pose.x_m as f32, pose.y_m as f32);
        let col = PALETTE[k % PALETTE.len()];
        let (dim, full) = (colour(scale(col, 0.45)), colour(col).filled());
        for p in &cloud {
            let q = origin + Vec2::new(p[0] * c - p[1] * s, p[0] * s + p[1] * c);
            let (x, y) = view.px(q);
            if p[2] < -mount + 0.15 {
                // Ground returns dimmed, one pixel: the shadows of occluders stay visible.
                root.draw_pixel((x, y), &dim).map_err(err)?;
            } else {
                // Returns from objects and walls 2 × 2 pixels, so they stand out.
                root.draw(&Rectangle::new([(x, y), (x + 2, y + 2)], full))
                    .map_err(err)?;
            }
        }
    }
    Ok(())
}

/// Boxes: intelligent vehicles filled with their field of view, the others outlined, red when
/// no LiDAR has ≥ 5 points on them.
fn draw_vehicles(root: &Area<'_>, view: &View, world: &World) -> Result<(), RenderError> {
    let k_n = world.num_intelligent();
    let lc = world.lidar_config();
    let (fov, ctr) = (
        (lc.horizontal_fov_deg as f32).to_radians(),
        (lc.horizontal_center_deg as f32).to_radians(),
    );
    for (slot, v) in world
        .vehicles()
        .iter()
        .enumerate()
        .filter(|(_, v)| v.active)
    {
        let poly = rect(v.pos_m, v.half_xy(), v.yaw_rad);
        if let Some(k) = v.intelligent {
            let col = PALETTE[k as usize % PALETTE.len()];
            root.draw(&Polygon::new(view.poly(&poly), colour(col).filled()))
                .map_err(err)?;
            root.draw(&PathElement::new(view.closed(&poly), colour(SEEN)))
                .map_err(err)?;
            // Field of view edges, 40 m long.
            if fov < std::f32::consts::TAU - 1e-3 {
                for e in [ctr - 0.5 * fov, ctr + 0.5 * fov] {
                    let tip = v.pos_m + Vec2::from_angle(v.yaw_rad + e) * 40.0;
                    root.draw(&PathElement::new(
                        view.poly(&[v.pos_m, tip]),
                        colour(scale(col, 0.8)),
                    ))
                    .map_err(err)?;
                }
            }
            continue;
        }
        let seen = (0..k_n).any(|k| world.points_on(k, slot).0 >= MIN_POINTS_SEEN);
        let c = colour(if seen { SEEN } else { HIDDEN });
        root.draw(&PathElement::new(view.closed(&poly), c))
            .map_err(err)?;
    }
    Ok(())
}

/// A box drawn over [`render_overlay`]'s picture (world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OverlayBox {
    pub center_m: Vec2,
    pub length_m: f32,
    pub width_m: f32,
    pub yaw_rad: f32,
    pub rgb: [u8; 3],
    /// Outline width in pixels.
    pub stroke_px: u32,
}

/// A vehicle's cloud for [`render_overlay`]: sensor-frame points and the vehicle's pose.
#[derive(Debug, Clone, Copy)]
pub struct OverlayCloud<'a> {
    pub origin_m: Vec2,
    pub yaw_rad: f32,
    pub points: &'a [[f32; 4]],
    pub rgb: [u8; 3],
}

const PAPER: [u8; 3] = [255, 255, 255];
const PAPER_ROAD: [u8; 3] = [226, 226, 226];
const PAPER_BUILDING: [u8; 3] = [196, 186, 176];

/// The paper's Fig. 3 style (white ground): the world's roads and buildings, the given clouds
/// (light, one pixel), then the boxes in order (later on top). Draws what it is given, so a
/// recording's maps can be drawn without re-simulating them.
pub fn render_overlay(
    world: &World,
    o: &RenderOptions,
    clouds: &[OverlayCloud<'_>],
    boxes: &[OverlayBox],
) -> Result<Image, RenderError> {
    let side = o.side_px();
    let view = View { o: *o };
    let mut rgb = vec![0u8; side as usize * side as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (side, side)).into_drawing_area();
        root.fill(&colour(PAPER)).map_err(err)?;
        let map = world.map();
        for (c, half, yaw) in map.road_rects() {
            let r = rect(c, half, yaw);
            root.draw(&Polygon::new(view.poly(&r), colour(PAPER_ROAD).filled()))
                .map_err(err)?;
        }
        for b in &map.buildings {
            let r = rect(b.center, b.half, 0.0);
            root.draw(&Polygon::new(
                view.poly(&r),
                colour(PAPER_BUILDING).filled(),
            ))
            .map_err(err)?;
        }
        for c in clouds {
            let (s, co) = c.yaw_rad.sin_cos();
            // Light: the boxes are the subject.
            let light = colour(c.rgb.map(|v| (v as f32 * 0.35 + 255.0 * 0.65) as u8));
            for p in c.points {
                let q = c.origin_m + Vec2::new(p[0] * co - p[1] * s, p[0] * s + p[1] * co);
                root.draw_pixel(view.px(q), &light).map_err(err)?;
            }
        }
        for b in boxes {
            let poly = rect(
                b.center_m,
                Vec2::new(0.5 * b.length_m, 0.5 * b.width_m),
                b.yaw_rad,
            );
            root.draw(&PathElement::new(
                view.closed(&poly),
                colour(b.rgb).stroke_width(b.stroke_px.max(1)),
            ))
            .map_err(err)?;
        }
        root.present().map_err(err)?;
    }
    Ok(Image {
        width: side,
        height: side,
        rgb,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{LidarConfig, ScenarioConfig, TrafficConfig};

    fn count(img: &Image, c: [u8; 3]) -> usize {
        img.rgb.chunks_exact(3).filter(|p| *p == c).count()
    }

    #[test]
    fn draws_roads_buildings_points_and_vehicles() {
        let mut w = World::new(
            &ScenarioConfig::default(),
            &TrafficConfig::default(),
            &LidarConfig::default(),
        )
        .unwrap();
        let o = RenderOptions {
            px_per_m: 2.0,
            ..Default::default()
        };
        let img = render_bev(&mut w, &o).unwrap();
        assert_eq!((img.width, img.height), (320, 320));
        assert_eq!(img.rgb.len(), 320 * 320 * 3);
        // The junction's centre is road, and every kind of thing got some pixels.
        let centre = 3 * (160 * 320 + 160);
        assert_eq!(img.rgb[centre..centre + 3], ROAD);
        for (c, what) in [
            (BUILDING, "buildings"),
            (PALETTE[0], "vehicle 0 and its points"),
            (scale(PALETTE[0], 0.45), "vehicle 0's ground returns"),
            (SEEN, "outlines of seen vehicles"),
        ] {
            assert!(count(&img, c) > 20, "{what}: {} px", count(&img, c));
        }
    }

    #[test]
    fn overlays_draw_the_boxes_they_are_given() {
        let w = World::new(
            &ScenarioConfig::default(),
            &TrafficConfig::default(),
            &LidarConfig::default(),
        )
        .unwrap();
        let o = RenderOptions {
            px_per_m: 2.0,
            ..Default::default()
        };
        let b = |x: f32, rgb| OverlayBox {
            center_m: Vec2::new(x, 0.0),
            length_m: 10.0,
            width_m: 4.0,
            yaw_rad: 0.0,
            rgb,
            stroke_px: 1,
        };
        let pts = [[5.0f32, 0.0, 0.0, 1.0]];
        let cloud = OverlayCloud {
            origin_m: Vec2::new(0.0, 30.0),
            yaw_rad: 0.0,
            points: &pts,
            rgb: PALETTE[0],
        };
        let none = render_overlay(&w, &o, &[], &[]).unwrap();
        assert_eq!(count(&none, [0, 0, 0]), 0);
        let img = render_overlay(
            &w,
            &o,
            &[cloud],
            &[b(-20.0, [0, 0, 0]), b(20.0, [255, 0, 0])],
        )
        .unwrap();
        assert!(count(&img, [0, 0, 0]) > 20, "the black box");
        assert!(count(&img, [255, 0, 0]) > 20, "the red box");
        assert_ne!(img.rgb, none.rgb);
    }
}
