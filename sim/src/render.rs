//! Bird's-eye picture of one frame, rasterised into an RGB buffer (the caller encodes it):
//! roads, buildings, every vehicle's box, each LiDAR's points in its own colour (ground returns
//! dimmed, so the shadows that buildings and vehicles cast are visible), the intelligent
//! vehicles filled in their colour with their field of view drawn. Boxes that no LiDAR has
//! ≥ 5 points on are drawn in red: hidden from the whole fleet.

use crate::{MIN_POINTS_SEEN, World};
use glam::Vec2;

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

struct Canvas {
    img: Image,
    o: RenderOptions,
}

impl Canvas {
    fn px(&self, p: Vec2) -> Vec2 {
        let d = (p - self.o.center_m) * self.o.px_per_m;
        let h = self.img.width as f32 * 0.5;
        // North up: image y grows southwards.
        Vec2::new(h + d.x, h - d.y)
    }

    fn put(&mut self, x: i32, y: i32, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.img.width && (y as u32) < self.img.height {
            let i = 3 * (y as usize * self.img.width as usize + x as usize);
            self.img.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Fills a convex polygon given in world coordinates.
    fn fill(&mut self, poly: &[Vec2], c: [u8; 3]) {
        let pts: Vec<Vec2> = poly.iter().map(|&p| self.px(p)).collect();
        let (mut lo, mut hi) = (pts[0], pts[0]);
        for p in &pts {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
        let (x0, x1) = (
            lo.x.floor().max(0.0) as i32,
            hi.x.ceil().min(self.img.width as f32) as i32,
        );
        let (y0, y1) = (
            lo.y.floor().max(0.0) as i32,
            hi.y.ceil().min(self.img.height as f32) as i32,
        );
        let n = pts.len();
        // Orientation-independent inside test: all edge cross products share a sign.
        for y in y0..y1 {
            for x in x0..x1 {
                let q = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                let (mut pos, mut neg) = (false, false);
                for i in 0..n {
                    let (a, b) = (pts[i], pts[(i + 1) % n]);
                    let cr = (b - a).perp_dot(q - a);
                    pos |= cr > 0.0;
                    neg |= cr < 0.0;
                }
                if !(pos && neg) {
                    self.put(x, y, c);
                }
            }
        }
    }

    fn line(&mut self, a: Vec2, b: Vec2, c: [u8; 3]) {
        let (pa, pb) = (self.px(a), self.px(b));
        let steps = (pb - pa).abs().max_element().ceil().max(1.0) as i32;
        for i in 0..=steps {
            let p = pa + (pb - pa) * (i as f32 / steps as f32);
            self.put(p.x as i32, p.y as i32, c);
        }
    }

    fn polyline(&mut self, poly: &[Vec2], c: [u8; 3]) {
        for i in 0..poly.len() {
            self.line(poly[i], poly[(i + 1) % poly.len()], c);
        }
    }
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
pub fn render_bev(world: &mut World, o: &RenderOptions) -> Image {
    let side = (2.0 * o.half_extent_m * o.px_per_m).round().max(1.0) as u32;
    let mut cv = Canvas {
        img: Image {
            width: side,
            height: side,
            rgb: BACKGROUND.repeat((side * side) as usize),
        },
        o: *o,
    };
    let map = world.map().clone();
    let (w, l) = (map.half_road_m, map.arm_length_m);
    for &a in &map.arms {
        let dir = Vec2::from_angle(a as f32 * std::f32::consts::FRAC_PI_2 + std::f32::consts::PI);
        let c = dir * (0.5 * l);
        cv.fill(&rect(c, Vec2::new(0.5 * l, w), dir.y.atan2(dir.x)), ROAD);
    }
    let j = map.junction_half_m;
    cv.fill(&rect(Vec2::ZERO, Vec2::splat(j), 0.0), ROAD);
    for b in &map.buildings {
        cv.fill(&rect(b.center, b.half, 0.0), BUILDING);
    }
    // Points, vehicle by vehicle, in world coordinates.
    let mount = world.lidar_config().mount_height_m as f32;
    let mut cloud = Vec::new();
    for k in 0..world.num_intelligent() {
        world.scan_into(k, &mut cloud);
        let pose = world.world_from_vehicle(k);
        let (s, c) = (pose.yaw_rad as f32).sin_cos();
        let origin = Vec2::new(pose.x_m as f32, pose.y_m as f32);
        let col = PALETTE[k % PALETTE.len()];
        for p in &cloud {
            let q = origin + Vec2::new(p[0] * c - p[1] * s, p[0] * s + p[1] * c);
            let ground = p[2] < -mount + 0.15;
            let px = cv.px(q);
            let (x, y) = (px.x as i32, px.y as i32);
            if ground {
                cv.put(x, y, scale(col, 0.45));
            } else {
                // Returns from objects and walls a little bigger, so they stand out.
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    cv.put(x + dx, y + dy, col);
                }
            }
        }
    }
    let k_n = world.num_intelligent();
    let vehicles = world.vehicles().to_vec();
    for (slot, v) in vehicles.iter().enumerate().filter(|(_, v)| v.active) {
        let poly = rect(v.pos_m, v.half_xy(), v.yaw_rad);
        if let Some(k) = v.intelligent {
            let col = PALETTE[k as usize % PALETTE.len()];
            cv.fill(&poly, col);
            cv.polyline(&poly, SEEN);
            // Field of view edges, 40 m long.
            let lc = world.lidar_config();
            let (fov, ctr) = (
                (lc.horizontal_fov_deg as f32).to_radians(),
                (lc.horizontal_center_deg as f32).to_radians(),
            );
            if fov < std::f32::consts::TAU - 1e-3 {
                for e in [ctr - 0.5 * fov, ctr + 0.5 * fov] {
                    cv.line(
                        v.pos_m,
                        v.pos_m + Vec2::from_angle(v.yaw_rad + e) * 40.0,
                        scale(col, 0.8),
                    );
                }
            }
            continue;
        }
        let seen = (0..k_n).any(|k| world.points_on(k, slot).0 >= MIN_POINTS_SEEN);
        cv.polyline(&poly, if seen { SEEN } else { HIDDEN });
    }
    cv.img
}
