//! A uniform grid over 2D points for fixed-radius neighbour queries, on reusable buffers.
//!
//! Cells are twice the query radius r wide. Points are sorted by cell (each cell's points are
//! one contiguous run) and the occupied cells go into an open-addressing hash table. The disc of
//! radius r around a point lies inside the 2 × 2 block of cells on the side of the point's
//! quadrant of its cell, so a query is four O(1) look-ups (a point within 1e-4 cell widths of
//! its cell's midline takes the three cells of that axis, so rounding can never lose a
//! neighbour). Building is O(n log n) (the sort); nothing allocates once the buffers have grown
//! to the largest frame.

#[derive(Debug, Default, Clone)]
pub struct CellGrid {
    inv_cell: f64,
    /// (cell key, point index), sorted by key.
    sorted: Vec<(u64, u32)>,
    /// Hash table of occupied cells: (key, start, end) into `sorted`; `end == 0` marks a free
    /// slot (an occupied cell has `end > start ≥ 0`).
    table: Vec<(u64, u32, u32)>,
    mask: usize,
}

/// `floor` without the libm call (`f64::floor` is not inlined without SSE4.1).
#[inline]
fn floor_i64(v: f64) -> i64 {
    let t = v as i64;
    if (t as f64) > v { t - 1 } else { t }
}

#[inline]
fn cell_coords(p: [f64; 2], inv: f64) -> (i64, i64) {
    (floor_i64(p[0] * inv), floor_i64(p[1] * inv))
}

/// The cell offsets to visit along one axis for a point at `f` cell widths.
#[inline]
fn span(f: f64) -> (i64, i64, i64) {
    let c = floor_i64(f);
    let frac = f - c as f64;
    const SLACK: f64 = 1e-4;
    if frac < 0.5 - SLACK {
        (c, -1, 0)
    } else if frac >= 0.5 + SLACK {
        (c, 0, 1)
    } else {
        (c, -1, 1)
    }
}

/// Packs a cell into a key. Coordinates are truncated to 32 bits: cells 2³² apart share a key,
/// which only adds candidates that the caller's exact distance test rejects.
#[inline]
fn key(cx: i64, cy: i64) -> u64 {
    ((cx as u32 as u64) << 32) | (cy as u32 as u64)
}

#[inline]
fn hash(k: u64) -> usize {
    (k.wrapping_mul(0x9e37_79b9_7f4a_7c15) >> 32) as usize
}

impl CellGrid {
    pub fn reserve(&mut self, n: usize) {
        self.sorted.reserve(n);
        self.table.reserve((2 * n).next_power_of_two().max(16));
    }

    /// Builds the grid over `points` for queries of radius `radius` (> 0).
    pub fn build(&mut self, points: impl ExactSizeIterator<Item = [f64; 2]>, radius: f64) {
        self.inv_cell = 1.0 / (2.0 * radius);
        let inv = self.inv_cell;
        self.sorted.clear();
        self.sorted.extend(points.enumerate().map(|(i, p)| {
            let (cx, cy) = cell_coords(p, inv);
            (key(cx, cy), i as u32)
        }));
        // In-place, no allocation; (key, index) pairs are unique.
        self.sorted.sort_unstable();
        let size = (2 * self.sorted.len()).next_power_of_two().max(16);
        self.table.clear();
        self.table.resize(size, (0, 0, 0));
        self.mask = size - 1;
        let mut start = 0usize;
        while start < self.sorted.len() {
            let k = self.sorted[start].0;
            let mut end = start + 1;
            while end < self.sorted.len() && self.sorted[end].0 == k {
                end += 1;
            }
            let mut h = hash(k) & self.mask;
            while self.table[h].2 != 0 {
                h = (h + 1) & self.mask;
            }
            self.table[h] = (k, start as u32, end as u32);
            start = end;
        }
    }

    #[inline]
    fn run_of(&self, k: u64) -> &[(u64, u32)] {
        let mut h = hash(k) & self.mask;
        loop {
            let (tk, s, e) = self.table[h];
            if e == 0 {
                return &[];
            }
            if tk == k {
                return &self.sorted[s as usize..e as usize];
            }
            h = (h + 1) & self.mask;
        }
    }

    /// Calls `f(j)` for a superset of the points within the build radius of `p` (each once).
    #[inline]
    pub fn for_each_candidate(&self, p: [f64; 2], mut f: impl FnMut(usize)) {
        if self.sorted.is_empty() {
            return;
        }
        let (cx, x0, x1) = span(p[0] * self.inv_cell);
        let (cy, y0, y1) = span(p[1] * self.inv_cell);
        for dx in x0..=x1 {
            for dy in y0..=y1 {
                for &(_, j) in self.run_of(key(cx + dx, cy + dy)) {
                    f(j as usize);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_candidate_is_visited_once_around_negative_cells() {
        // Cell (−1, −1) packs to all ones: it must not alias a neighbouring cell.
        let pts = [[-0.5, -0.5], [-0.5, -1.5], [0.5, 0.5], [5.0, 5.0]];
        let mut g = CellGrid::default();
        g.build(pts.iter().copied(), 0.5);
        let mut seen = Vec::new();
        g.for_each_candidate([-0.5, -0.5], |j| seen.push(j));
        seen.sort();
        assert_eq!(seen, vec![0, 1, 2]);
        assert_eq!(floor_i64(-0.5), -1);
        assert_eq!(floor_i64(-1.0), -1);
        assert_eq!(floor_i64(2.0), 2);
        assert_eq!(floor_i64(2.7), 2);
    }
}
