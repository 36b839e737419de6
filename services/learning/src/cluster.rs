//! Euclidean clusters of points by breadth-first growth over a hash grid whose cells are one
//! link wide: two points closer than the link belong to one cluster. Used by the label
//! refinement and discovery on a vehicle's own points, with the bits of view geometry both use.

use std::collections::HashMap;

/// Reused buffers of [`Grower`]: the grid and the membership flags.
#[derive(Debug, Default)]
pub struct Grower {
    grid: HashMap<(i32, i32, i32), Vec<u32>>,
    /// `taken[i]`: point i belongs to a grown cluster.
    pub taken: Vec<bool>,
    link_m: f32,
}

impl Grower {
    /// Indexes `points` for growth with link `link_m`; every point starts untaken.
    pub fn index(&mut self, points: &[[f32; 3]], link_m: f32) {
        self.link_m = link_m;
        for v in self.grid.values_mut() {
            v.clear();
        }
        for (i, q) in points.iter().enumerate() {
            self.grid.entry(self.cell(q)).or_default().push(i as u32);
        }
        self.taken.clear();
        self.taken.resize(points.len(), false);
    }

    fn cell(&self, q: &[f32; 3]) -> (i32, i32, i32) {
        (
            (q[0] / self.link_m).floor() as i32,
            (q[1] / self.link_m).floor() as i32,
            (q[2] / self.link_m).floor() as i32,
        )
    }

    /// Grows the cluster from `queue` (indices into the indexed `points`, already marked
    /// taken) over the 27 neighbouring cells; `queue` ends holding the whole cluster.
    pub fn grow(&mut self, points: &[[f32; 3]], queue: &mut Vec<u32>) {
        let link_sq = self.link_m * self.link_m;
        let mut head = 0;
        while head < queue.len() {
            let q = points[queue[head] as usize];
            head += 1;
            let (cx, cy, cz) = self.cell(&q);
            for ix in cx - 1..=cx + 1 {
                for iy in cy - 1..=cy + 1 {
                    for iz in cz - 1..=cz + 1 {
                        let Some(members) = self.grid.get(&(ix, iy, iz)) else {
                            continue;
                        };
                        for &j in members {
                            if self.taken[j as usize] {
                                continue;
                            }
                            let r = points[j as usize];
                            let d = [r[0] - q[0], r[1] - q[1], r[2] - q[2]];
                            if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= link_sq {
                                self.taken[j as usize] = true;
                                queue.push(j);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The sensor sees a side of a box when it is this far off the box's sides (m).
pub const SIDE_IN_VIEW_M: f32 = 0.3;

/// Whether azimuth `azimuth_rad` lies within a degree of the edge of a horizontal field of
/// view centred on `center_rad`, `half_rad` wide on each side (never for a full turn): an
/// object with a point there may go on outside the view.
pub fn near_fov_edge(azimuth_rad: f32, center_rad: f32, half_rad: f32) -> bool {
    half_rad < std::f32::consts::PI
        && angle_diff(azimuth_rad, center_rad).abs() > half_rad - 1f32.to_radians()
}

/// The footprint's extents along the axes (cos, sin) and (−sin, cos): [a0, a1, b0, b1].
pub fn extents(xy: &[[f32; 2]], sin: f32, cos: f32) -> [f32; 4] {
    let mut e = [f32::MAX, f32::MIN, f32::MAX, f32::MIN];
    for q in xy {
        let a = cos * q[0] + sin * q[1];
        let b = -sin * q[0] + cos * q[1];
        e = [e[0].min(a), e[1].max(a), e[2].min(b), e[3].max(b)];
    }
    e
}

/// The rectangle at heading `theta` with extents `[a0, a1, b0, b1]` ([`extents`]): its
/// longer side, its shorter side and the heading along the longer one.
pub fn long_side(theta: f32, [a0, a1, b0, b1]: [f32; 4]) -> (f32, f32, f32) {
    if a1 - a0 >= b1 - b0 {
        (a1 - a0, b1 - b0, theta)
    } else {
        (b1 - b0, a1 - a0, theta + std::f32::consts::FRAC_PI_2)
    }
}

/// The heading in [0, π/2) whose rectangle the points hug closest: the closeness criterion
/// of Zhang et al. (2017), Σ 1 / max(d, 1 cm) with d each point's distance to the nearer of
/// the rectangle's edges, searched in 1° steps.
pub fn l_shape_heading(xy: &[[f32; 2]]) -> f32 {
    let mut best = (f32::MIN, 0.0);
    for step in 0..90 {
        let theta = (step as f32).to_radians();
        let (sin, cos) = theta.sin_cos();
        let [a0, a1, b0, b1] = extents(xy, sin, cos);
        let mut score = 0.0;
        for q in xy {
            let a = cos * q[0] + sin * q[1];
            let b = -sin * q[0] + cos * q[1];
            let da = (a - a0).min(a1 - a);
            let db = (b - b0).min(b1 - b);
            score += 1.0 / da.min(db).max(0.01);
        }
        if score > best.0 {
            best = (score, theta);
        }
    }
    best.1
}

/// `a − b` wrapped into (−π, π].
fn angle_diff(a: f32, b: f32) -> f32 {
    let d = (a - b).rem_euclid(std::f32::consts::TAU);
    if d > std::f32::consts::PI {
        d - std::f32::consts::TAU
    } else {
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_closer_than_the_link_are_one_cluster() {
        // Two rows of points 0.5 m apart, the rows 1 m apart.
        let mut pts: Vec<[f32; 3]> = (0..10).map(|i| [0.5 * i as f32, 0.0, 0.0]).collect();
        pts.extend((0..10).map(|i| [0.5 * i as f32, 1.0, 0.0]));
        let mut g = Grower::default();
        g.index(&pts, 0.6);
        g.taken[0] = true;
        let mut q = vec![0];
        g.grow(&pts, &mut q);
        q.sort_unstable();
        assert_eq!(q, (0..10).collect::<Vec<u32>>());
        g.index(&pts, 1.05);
        g.taken[0] = true;
        let mut q = vec![0];
        g.grow(&pts, &mut q);
        assert_eq!(q.len(), 20);
    }
}
