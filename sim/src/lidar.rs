//! The LiDAR, cast in the sensor's own angular grid instead of ray by ray.
//!
//! Every box of the scene (building, vehicle part) stands upright, so a ray's intersection with
//! it splits into a horizontal part that depends only on the azimuth column (a 2D slab test
//! giving the horizontal range interval `[r_in, r_out]`) and a vertical part that depends only on
//! the channel's elevation (`z = r · tan e`). For each box we visit only the columns of its
//! azimuth window, and in each column only the channels whose elevation can meet it (a binary
//! search on `tan e`), writing the nearest hit per ray into a depth buffer like a z-buffer. The
//! ground is the analytic plane `z = −mount_height`, the buffer's initial value.
//!
//! Because each object's rays are enumerated on their own, the caster also counts, per object,
//! every ray that hits its surface whatever is in front: the points it would get alone.

use crate::building::Building;
use crate::config::LidarConfig;
use crate::shapes;
use crate::traffic::Vehicle;
use glam::{Vec2, Vec3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use std::f32::consts::PI;

const NONE: u32 = u32::MAX;
const GROUND: u32 = u32::MAX - 1;
/// `Prim::object` of a building.
const STATIC: u32 = u32::MAX;
const GROUND_REFLECTIVITY: f32 = 0.3;
const BUILDING_REFLECTIVITY: f32 = 0.5;
const GAUSS_TABLE: usize = 4096;

/// One upright box in the sensor frame.
#[derive(Debug, Clone, Copy)]
struct Prim {
    center: Vec2,
    cos_yaw: f32,
    sin_yaw: f32,
    half: Vec2,
    z: [f32; 2],
    object: u32,
    reflectivity: f32,
}

/// splitmix64 (advance, then mix): the simulator's seeded hash. The runtime's copy is
/// `invs_transport::run_id::splitmix64`; this one stays because sim cannot depend on runtime/
/// and its output fixes the simulated clouds bit for bit.
pub fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// What a ray hit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hit {
    Ground,
    Building,
    /// A part of the vehicle in this slot of the traffic.
    Vehicle(u32),
}

/// Where the sensor is in the world.
#[derive(Debug, Clone, Copy)]
pub struct SensorPose {
    pub pos: Vec2,
    pub yaw: f32,
}

#[derive(Debug, Clone)]
pub struct Caster {
    channels: usize,
    cols: usize,
    step_rad: f32,
    /// Azimuth of column 0 relative to the field of view's centre.
    alpha0_rad: f32,
    center_rad: f32,
    fov_rad: f32,
    range_m: f32,
    mount_m: f32,
    noise_sigma_m: f32,
    dropout: f32,
    tan_e: Vec<f32>,
    inv_ce: Vec<f32>,
    se: Vec<f32>,
    ce: Vec<f32>,
    col_ca: Vec<f32>,
    col_sa: Vec<f32>,
    ground_t: Vec<f32>,
    ground_prim: Vec<u32>,
    gauss: Vec<f32>,
    depth: Vec<f32>,
    prim: Vec<u32>,
    cosi: Vec<f32>,
    stamp: Vec<u32>,
    generation: u32,
    prims: Vec<Prim>,
}

impl Caster {
    pub fn new(cfg: &LidarConfig, seed: u64) -> Caster {
        let channels = cfg.channels as usize;
        let cols = cfg.columns();
        let fov = (cfg.horizontal_fov_deg as f32).to_radians();
        let step = fov / cols as f32;
        let alpha0 = -0.5 * fov + 0.5 * step;
        let center = (cfg.horizontal_center_deg as f32).to_radians();
        let elev: Vec<f32> = cfg
            .elevations_deg()
            .into_iter()
            .map(f32::to_radians)
            .collect();
        // Keep tan e away from 0 so z-slab divisions stay finite.
        let tan_e: Vec<f32> = elev
            .iter()
            .map(|e| {
                let t = e.tan();
                if t.abs() < 1e-7 {
                    1e-7f32.copysign(t)
                } else {
                    t
                }
            })
            .collect();
        let range = cfg.range_m as f32;
        let mount = cfg.mount_height_m as f32;
        let ground_t: Vec<f32> = elev
            .iter()
            .map(|e| {
                let t = if e.sin() < 0.0 {
                    mount / -e.sin()
                } else {
                    f32::INFINITY
                };
                if t <= range { t } else { f32::INFINITY }
            })
            .collect();
        let ground_prim = ground_t
            .iter()
            .map(|t| if t.is_finite() { GROUND } else { NONE })
            .collect();
        let (col_ca, col_sa) = (0..cols)
            .map(|j| {
                let a = center + alpha0 + j as f32 * step;
                (a.cos(), a.sin())
            })
            .unzip();
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6A05_5000);
        let gauss = (0..GAUSS_TABLE)
            .map(|_| StandardNormal.sample(&mut rng))
            .collect();
        let rays = channels * cols;
        Caster {
            channels,
            cols,
            step_rad: step,
            alpha0_rad: alpha0,
            center_rad: center,
            fov_rad: fov,
            range_m: range,
            mount_m: mount,
            noise_sigma_m: cfg.range_noise_sigma_m as f32,
            dropout: cfg.dropout as f32,
            inv_ce: elev.iter().map(|e| 1.0 / e.cos()).collect(),
            se: elev.iter().map(|e| e.sin()).collect(),
            ce: elev.iter().map(|e| e.cos()).collect(),
            tan_e,
            col_ca,
            col_sa,
            ground_t,
            ground_prim,
            gauss,
            depth: vec![0.0; rays],
            prim: vec![NONE; rays],
            cosi: vec![0.0; rays],
            stamp: vec![0; rays],
            generation: 0,
            prims: Vec::with_capacity(256),
        }
    }

    pub fn rays(&self) -> usize {
        self.channels * self.cols
    }

    pub fn range_m(&self) -> f32 {
        self.range_m
    }

    /// Unit direction of ray `ray` (column-major, as the scan emits them) in the sensor frame:
    /// x forward, y left, z up, origin at the LiDAR.
    pub fn ray_direction(&self, ray: usize) -> Vec3 {
        let (j, cc) = (ray / self.channels, ray % self.channels);
        Vec3::new(
            self.ce[cc] * self.col_ca[j],
            self.ce[cc] * self.col_sa[j],
            self.se[cc],
        )
    }

    /// The nearest surface ray `ray` met in the last scan, before range noise and dropout:
    /// range along the ray (m) and what it hit. For the parry oracle and tests.
    pub fn last_hit(&self, ray: usize) -> Option<(f32, Hit)> {
        let hit = match self.prim[ray] {
            NONE => return None,
            GROUND => Hit::Ground,
            p => match self.prims[p as usize].object {
                STATIC => Hit::Building,
                slot => Hit::Vehicle(slot),
            },
        };
        Some((self.depth[ray], hit))
    }

    #[allow(clippy::too_many_arguments)]
    fn push_prim(
        &mut self,
        sensor: SensorPose,
        center_w: Vec2,
        yaw_w: f32,
        half: Vec2,
        z_w: [f32; 2],
        object: u32,
        reflectivity: f32,
    ) {
        let (s, c) = sensor.yaw.sin_cos();
        let d = center_w - sensor.pos;
        let center = Vec2::new(d.x * c + d.y * s, -d.x * s + d.y * c);
        if center.length() - half.length() > self.range_m {
            return;
        }
        let (sy, cy) = (yaw_w - sensor.yaw).sin_cos();
        self.prims.push(Prim {
            center,
            cos_yaw: cy,
            sin_yaw: sy,
            half,
            z: [z_w[0] - self.mount_m, z_w[1] - self.mount_m],
            object,
            reflectivity,
        });
    }

    /// Casts one scan of the sensor mounted on `vehicles[ego]`. Calls `sink(i, [x, y, z, i])`
    /// for every return in ray order (column by column, top channel first), adds each
    /// vehicle's points to `points_on[slot]` and its would-be points when cast alone to
    /// `unoccluded[slot]` (both indexed like `vehicles`). Allocates nothing once warm.
    #[allow(clippy::too_many_arguments)]
    pub fn scan<F: FnMut(usize, [f32; 4])>(
        &mut self,
        vehicles: &[Vehicle],
        ego: usize,
        buildings: &[Building],
        scan_seed: u64,
        points_on: &mut [u32],
        unoccluded: &mut [u32],
        mut sink: F,
    ) -> usize {
        let me = &vehicles[ego];
        let sensor = SensorPose {
            pos: me.pos_m,
            yaw: me.yaw_rad,
        };
        self.prims.clear();
        for b in buildings {
            self.push_prim(
                sensor,
                b.center,
                0.0,
                b.half,
                [0.0, b.height_m],
                STATIC,
                BUILDING_REFLECTIVITY,
            );
        }
        for (slot, v) in vehicles.iter().enumerate() {
            // The sensor does not see its own vehicle (as CARLA's ray-cast LiDAR ignores its parent).
            if slot == ego || !v.active {
                continue;
            }
            let fwd = Vec2::from_angle(v.yaw_rad);
            for part in shapes::parts(v.kind, v.size_m) {
                let c = v.pos_m + fwd * part.center_xy_m[0];
                self.push_prim(
                    sensor,
                    c,
                    v.yaw_rad,
                    Vec2::from(part.half_xy_m),
                    part.z_m,
                    slot as u32,
                    part.reflectivity,
                );
            }
        }
        let ch = self.channels;
        for j in 0..self.cols {
            self.depth[j * ch..(j + 1) * ch].copy_from_slice(&self.ground_t);
            self.prim[j * ch..(j + 1) * ch].copy_from_slice(&self.ground_prim);
        }
        let mut last_object = STATIC;
        for p in 0..self.prims.len() {
            let object = self.prims[p].object;
            if object != STATIC && object != last_object {
                // A new stamp per object, so a ray through both of its parts counts once.
                if self.generation == u32::MAX {
                    self.stamp.fill(0);
                    self.generation = 0;
                }
                self.generation += 1;
                last_object = object;
            }
            self.rasterise(p, scan_seed, unoccluded);
        }
        self.emit(scan_seed, points_on, &mut sink)
    }

    fn dropped(&self, scan_seed: u64, ray: usize) -> bool {
        self.dropout > 0.0
            && ((splitmix64(scan_seed ^ ray as u64) >> 40) as f32) * (1.0 / (1u64 << 24) as f32)
                < self.dropout
    }

    fn rasterise(&mut self, p: usize, scan_seed: u64, unoccluded: &mut [u32]) {
        let pr = self.prims[p];
        let (c, s) = (pr.cos_yaw, pr.sin_yaw);
        // Sensor origin in the box's frame.
        let o = Vec2::new(
            -(pr.center.x * c + pr.center.y * s),
            -(-pr.center.x * s + pr.center.y * c),
        );
        let inside = o.x.abs() <= pr.half.x && o.y.abs() <= pr.half.y;
        let mut lo = -self.fov_rad;
        let mut hi = self.fov_rad;
        let mut full = inside;
        if !inside {
            let (sc, cc) = self.center_rad.sin_cos();
            let ax = Vec2::new(c, s) * pr.half.x;
            let ay = Vec2::new(-s, c) * pr.half.y;
            let mut angs = [0.0f32; 4];
            for (k, corner) in [ax + ay, ax - ay, -ax + ay, -ax - ay]
                .into_iter()
                .enumerate()
            {
                let q = pr.center + corner;
                // Relative to the centre of the field of view.
                let rel = Vec2::new(q.x * cc + q.y * sc, -q.x * sc + q.y * cc);
                angs[k] = rel.y.atan2(rel.x);
            }
            let (mut a0, mut a1) = (angs[0], angs[0]);
            for &a in &angs[1..] {
                a0 = a0.min(a);
                a1 = a1.max(a);
            }
            if a1 - a0 > PI {
                // Straddles the back (±π): work in [0, 2π).
                let (mut b0, mut b1) = (f32::MAX, f32::MIN);
                for &a in &angs {
                    let a = if a < 0.0 { a + 2.0 * PI } else { a };
                    b0 = b0.min(a);
                    b1 = b1.max(a);
                }
                if b1 - b0 > PI {
                    full = true;
                } else {
                    lo = b0;
                    hi = b1;
                }
            } else {
                lo = a0;
                hi = a1;
            }
        }
        if full {
            self.columns(p, 0, self.cols, o, scan_seed, unoccluded);
            return;
        }
        for shift in [-2.0 * PI, 0.0, 2.0 * PI] {
            let (l, h) = (lo + shift, hi + shift);
            let j0 = ((l - self.alpha0_rad) / self.step_rad).ceil().max(0.0);
            let j1 = ((h - self.alpha0_rad) / self.step_rad).floor() + 1.0;
            let j1 = j1.min(self.cols as f32);
            if j1 > j0 {
                self.columns(p, j0 as usize, j1 as usize, o, scan_seed, unoccluded);
            }
        }
    }

    #[inline]
    fn columns(
        &mut self,
        p: usize,
        j0: usize,
        j1: usize,
        o: Vec2,
        scan_seed: u64,
        unoccluded: &mut [u32],
    ) {
        let pr = self.prims[p];
        let (c, s) = (pr.cos_yaw, pr.sin_yaw);
        let [zb, zt] = pr.z;
        let ch = self.channels;
        let is_vehicle = pr.object != STATIC;
        let generation = self.generation;
        for j in j0..j1 {
            let (ca, sa) = (self.col_ca[j], self.col_sa[j]);
            let dx = ca * c + sa * s;
            let dy = -ca * s + sa * c;
            let (x0, x1) = slab(o.x, dx, pr.half.x);
            let (y0, y1) = slab(o.y, dy, pr.half.y);
            let mut r_in = x0.max(y0);
            let r_out = x1.min(y1);
            if r_out <= r_in.max(0.0) || r_in > self.range_m {
                continue;
            }
            let side_cos = if x0 > y0 { dx.abs() } else { dy.abs() };
            let side = r_in >= 0.0;
            if !side {
                r_in = 0.0;
            }
            let r_near = r_in.max(1e-3);
            let tan_hi = if zt >= 0.0 { zt / r_near } else { zt / r_out };
            let tan_lo = if zb < 0.0 { zb / r_near } else { zb / r_out };
            // tan e falls with the channel index.
            let c0 = self.tan_e.partition_point(|&t| t > tan_hi);
            let c1 = self.tan_e.partition_point(|&t| t >= tan_lo);
            for cc in c0..c1 {
                let te = self.tan_e[cc];
                let z_in = te * r_in;
                let (r_hit, cosi) = if z_in >= zb && z_in <= zt {
                    if !side {
                        continue;
                    }
                    (r_in, side_cos * self.ce[cc])
                } else if z_in > zt {
                    if te >= 0.0 {
                        continue;
                    }
                    (zt / te, -self.se[cc])
                } else {
                    if te <= 0.0 {
                        continue;
                    }
                    (zb / te, self.se[cc])
                };
                if r_hit > r_out {
                    continue;
                }
                let t = r_hit * self.inv_ce[cc];
                if t > self.range_m {
                    continue;
                }
                let ray = j * ch + cc;
                if is_vehicle && self.stamp[ray] != generation {
                    self.stamp[ray] = generation;
                    if !self.dropped(scan_seed, ray) {
                        unoccluded[pr.object as usize] += 1;
                    }
                }
                if t < self.depth[ray] {
                    self.depth[ray] = t;
                    self.prim[ray] = p as u32;
                    self.cosi[ray] = cosi;
                }
            }
        }
    }

    fn emit<F: FnMut(usize, [f32; 4])>(
        &self,
        scan_seed: u64,
        points_on: &mut [u32],
        sink: &mut F,
    ) -> usize {
        let ch = self.channels;
        let mut n = 0;
        for j in 0..self.cols {
            let (ca, sa) = (self.col_ca[j], self.col_sa[j]);
            for cc in 0..ch {
                let ray = j * ch + cc;
                let p = self.prim[ray];
                if p == NONE {
                    continue;
                }
                let h = splitmix64(scan_seed ^ ray as u64);
                if self.dropout > 0.0
                    && ((h >> 40) as f32) * (1.0 / (1u64 << 24) as f32) < self.dropout
                {
                    continue;
                }
                let mut t = self.depth[ray];
                if self.noise_sigma_m > 0.0 {
                    t = (t + self.noise_sigma_m * self.gauss[(h as usize) & (GAUSS_TABLE - 1)])
                        .max(0.05);
                }
                let (refl, cosi) = if p == GROUND {
                    (GROUND_REFLECTIVITY, -self.se[cc])
                } else {
                    let pr = &self.prims[p as usize];
                    if pr.object != STATIC {
                        points_on[pr.object as usize] += 1;
                    }
                    (pr.reflectivity, self.cosi[ray])
                };
                // Brighter for reflective, face-on, near surfaces; always in [0, 1].
                let intensity = (refl * (0.25 + 0.75 * cosi.clamp(0.0, 1.0)) * (-0.004 * t).exp())
                    .clamp(0.0, 1.0);
                let hz = t * self.ce[cc];
                sink(n, [hz * ca, hz * sa, t * self.se[cc], intensity]);
                n += 1;
            }
        }
        n
    }
}

/// Range interval along a ray from `o` with direction `d` inside the slab `|x| ≤ h`.
#[inline(always)]
fn slab(o: f32, d: f32, h: f32) -> (f32, f32) {
    if d.abs() < 1e-12 {
        if o.abs() <= h {
            (f32::NEG_INFINITY, f32::INFINITY)
        } else {
            (f32::INFINITY, f32::NEG_INFINITY)
        }
    } else {
        let inv = 1.0 / d;
        let a = (-h - o) * inv;
        let b = (h - o) * inv;
        (a.min(b), a.max(b))
    }
}
