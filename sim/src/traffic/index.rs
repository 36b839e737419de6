//! The traffic's lookups by place, rebuilt from the vehicles' positions when a phase needs
//! them, so that the phases look at the few vehicles that can matter instead of all of them:
//! the vehicles on every road segment, and a uniform grid of cells over the map. Both are
//! flat arrays (counts, then items) that keep their size once built: nothing is allocated
//! after the first frames.

use glam::Vec2;

/// Items (vehicle indices) grouped by a key in `0..keys`, in ascending index within a key.
#[derive(Debug, Clone, Default)]
pub struct Buckets {
    start: Vec<u32>,
    items: Vec<u32>,
    /// Each item's key (`u32::MAX`: none), scratch between the two passes of `build`.
    key: Vec<u32>,
}

impl Buckets {
    /// Groups items `0..n` by `key_of` (`None`: left out).
    pub fn build(&mut self, keys: usize, n: usize, mut key_of: impl FnMut(usize) -> Option<u32>) {
        self.start.clear();
        self.start.resize(keys + 1, 0);
        self.key.clear();
        for i in 0..n {
            let k = key_of(i).unwrap_or(u32::MAX);
            self.key.push(k);
            if k != u32::MAX {
                self.start[k as usize + 1] += 1;
            }
        }
        for k in 0..keys {
            self.start[k + 1] += self.start[k];
        }
        self.items.clear();
        self.items.resize(self.start[keys] as usize, 0);
        // Fill from each key's start, moving it along; shifted back afterwards.
        for (i, &k) in self.key.iter().enumerate() {
            if k != u32::MAX {
                let at = &mut self.start[k as usize];
                self.items[*at as usize] = i as u32;
                *at += 1;
            }
        }
        for k in (1..=keys).rev() {
            self.start[k] = self.start[k - 1];
        }
        self.start[0] = 0;
    }

    /// The items of key `k`, in ascending order.
    pub fn of(&self, k: usize) -> &[u32] {
        &self.items[self.start[k] as usize..self.start[k + 1] as usize]
    }
}

/// Vehicles by the grid cell of their footprint centre; cells cover a square around the
/// origin, and a point beyond it falls into the nearest edge cell.
#[derive(Debug, Clone)]
pub struct CellGrid {
    cell_m: f32,
    half_m: f32,
    side: usize,
    buckets: Buckets,
}

impl CellGrid {
    /// Cells of `cell_m` over the square of half side `half_m` around the origin.
    pub fn new(half_m: f32, cell_m: f32) -> CellGrid {
        let side = ((2.0 * half_m / cell_m).ceil() as usize).max(1);
        CellGrid {
            cell_m,
            half_m,
            side,
            buckets: Buckets::default(),
        }
    }

    fn coord(&self, v: f32) -> usize {
        // Monotone in v, so a point's cell lies inside any range of cells that covers it.
        (((v + self.half_m) / self.cell_m).floor().max(0.0) as usize).min(self.side - 1)
    }

    /// Puts items `0..n` at `pos_of` (`None`: left out).
    pub fn build(&mut self, n: usize, mut pos_of: impl FnMut(usize) -> Option<Vec2>) {
        let side = self.side;
        let (half, cell) = (self.half_m, self.cell_m);
        let coord = |v: f32| (((v + half) / cell).floor().max(0.0) as usize).min(side - 1);
        self.buckets.build(side * side, n, |i| {
            pos_of(i).map(|p| (coord(p.y) * side + coord(p.x)) as u32)
        });
    }

    /// Calls `f` with every item in a cell that overlaps the square of half side `radius_m`
    /// around `p`: every item within `radius_m` of p, and some beyond.
    pub fn for_each_near(&self, p: Vec2, radius_m: f32, mut f: impl FnMut(u32)) {
        let (x0, x1) = (self.coord(p.x - radius_m), self.coord(p.x + radius_m));
        let (y0, y1) = (self.coord(p.y - radius_m), self.coord(p.y + radius_m));
        for y in y0..=y1 {
            for x in x0..=x1 {
                for &i in self.buckets.of(y * self.side + x) {
                    f(i);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn buckets_hold_every_item_once_in_order() {
        let mut b = Buckets::default();
        b.build(4, 10, |i| (i % 3 != 0).then_some((i % 4) as u32));
        let all: Vec<Vec<u32>> = (0..4).map(|k| b.of(k).to_vec()).collect();
        assert_eq!(all, vec![vec![4, 8], vec![1, 5], vec![2], vec![7]]);
        // Rebuilt smaller, nothing stale is left.
        b.build(2, 3, |i| Some((i % 2) as u32));
        assert_eq!((b.of(0), b.of(1)), (&[0u32, 2][..], &[1u32][..]));
    }

    #[test]
    fn near_finds_everything_within_the_radius() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let pts: Vec<Vec2> = (0..500)
            .map(|_| {
                Vec2::new(
                    rng.random_range(-130.0..130.0),
                    rng.random_range(-130.0..130.0),
                )
            })
            .collect();
        let mut g = CellGrid::new(120.0, 8.0);
        g.build(pts.len(), |i| Some(pts[i]));
        for _ in 0..200 {
            let p = Vec2::new(
                rng.random_range(-140.0..140.0),
                rng.random_range(-140.0..140.0),
            );
            let r = rng.random_range(0.5..30.0);
            let mut found = Vec::new();
            g.for_each_near(p, r, |i| found.push(i));
            let mut sorted = found.clone();
            sorted.sort_unstable();
            sorted.dedup();
            assert_eq!(sorted.len(), found.len(), "an item twice");
            for (i, q) in pts.iter().enumerate() {
                if (*q - p).length() <= r {
                    assert!(
                        found.contains(&(i as u32)),
                        "{i} at {q} missed near {p} r {r}"
                    );
                }
            }
        }
    }
}
