//! DBSCAN on 2D points with scikit-learn's semantics: a point's neighbourhood is every point at
//! distance `≤ eps` (itself included); a core point has at least `min_samples` neighbours;
//! clusters grow from core points in input order and a border point joins the first cluster
//! that reaches it; points reached by no cluster are noise.
//!
//! Neighbour queries go through a uniform grid of `eps`-sized cells ([`CellGrid`], reusable
//! buffers, no allocation after warm-up): every neighbour of a point lies in the 3 × 3 cells
//! around its own. Building is O(n log n); a query is O(1 + k) for bounded density.
//!
//! [`Dbscan::run_with`] clusters in any metric that is never shorter than the 2D distance of
//! the points (the fusion's 7-D box distance): the grid finds the 2D candidates and a caller's
//! predicate decides which of them are neighbours.

use crate::grid::CellGrid;

/// Label of a point that belongs to no cluster.
pub const NOISE: i32 = -1;
const UNSET: i32 = -2;

/// DBSCAN with reusable buffers.
#[derive(Debug, Default, Clone)]
pub struct Dbscan {
    grid: CellGrid,
    core: Vec<bool>,
    stack: Vec<u32>,
}

#[inline]
fn within(a: [f64; 2], b: [f64; 2], eps2: f64) -> bool {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    dx * dx + dy * dy <= eps2
}

impl Dbscan {
    pub fn new() -> Self {
        Self::default()
    }

    /// Sizes the buffers for up to `n` points.
    pub fn reserve(&mut self, n: usize) {
        self.grid.reserve(n);
        self.core.reserve(n);
        self.stack.reserve(n);
    }

    /// Calls `f(j)` for every neighbour `j` of `points[i]` (itself included).
    #[inline]
    fn for_each_neighbour(
        &self,
        points: &[[f64; 2]],
        i: usize,
        eps2: f64,
        near: &impl Fn(usize, usize) -> bool,
        mut f: impl FnMut(usize),
    ) {
        let p = points[i];
        self.grid.for_each_candidate(p, |j| {
            if within(p, points[j], eps2) && near(i, j) {
                f(j);
            }
        });
    }

    /// Clusters `points`; `labels[i]` becomes the cluster id (0, 1, … in order of each cluster's
    /// first core point) or [`NOISE`]. Returns the number of clusters. `eps` must be > 0 and the
    /// points finite (the fusion rejects other objects before clustering).
    pub fn run(
        &mut self,
        points: &[[f64; 2]],
        eps: f64,
        min_samples: usize,
        labels: &mut Vec<i32>,
    ) -> usize {
        self.run_with(points, eps, min_samples, labels, |_, _| true)
    }

    /// As [`Dbscan::run`], with `i` and `j` neighbours only where their 2D distance is `≤ eps`
    /// **and** `near(i, j)`: for a metric d ≥ the 2D distance, `near` = "d(i, j) ≤ eps". `near`
    /// must be symmetric and true for `i == j`.
    pub fn run_with(
        &mut self,
        points: &[[f64; 2]],
        eps: f64,
        min_samples: usize,
        labels: &mut Vec<i32>,
        near: impl Fn(usize, usize) -> bool,
    ) -> usize {
        let n = points.len();
        labels.clear();
        labels.resize(n, UNSET);
        if n == 0 {
            return 0;
        }
        let eps2 = eps * eps;
        self.grid.build(points.iter().copied(), eps);

        self.core.clear();
        if min_samples <= 1 {
            self.core.resize(n, true);
        } else {
            self.core.resize(n, false);
            for i in 0..n {
                let mut count = 0usize;
                self.for_each_neighbour(points, i, eps2, &near, |_| count += 1);
                self.core[i] = count >= min_samples;
            }
        }

        let mut clusters = 0i32;
        let mut stack = std::mem::take(&mut self.stack);
        for i in 0..n {
            if labels[i] != UNSET || !self.core[i] {
                continue;
            }
            let c = clusters;
            clusters += 1;
            labels[i] = c;
            stack.clear();
            stack.push(i as u32);
            while let Some(j) = stack.pop() {
                let j = j as usize;
                // Only core points spread the cluster; a border point is claimed but stops.
                if !self.core[j] {
                    continue;
                }
                // The label first: in a dense cluster most candidates are claimed already, and
                // the distance (the caller's metric) is the costly part.
                let p = points[j];
                self.grid.for_each_candidate(p, |q| {
                    if labels[q] == UNSET && within(p, points[q], eps2) && near(j, q) {
                        labels[q] = c;
                        stack.push(q as u32);
                    }
                });
            }
        }
        self.stack = stack;
        for l in labels.iter_mut() {
            if *l == UNSET {
                *l = NOISE;
            }
        }
        clusters as usize
    }
}

/// The same algorithm with O(n²) neighbour search: the reference the grid version is tested
/// against (and a baseline for the benchmark). Allocates.
pub fn dbscan_brute_force(points: &[[f64; 2]], eps: f64, min_samples: usize) -> (Vec<i32>, usize) {
    let eps2 = eps * eps;
    dbscan_brute_force_by(points.len(), min_samples, |i, j| {
        within(points[i], points[j], eps2)
    })
}

/// Brute-force DBSCAN over `n` items whose neighbourhood relation is `near` (symmetric,
/// reflexive): the oracle of [`Dbscan::run_with`].
pub fn dbscan_brute_force_by(
    n: usize,
    min_samples: usize,
    near: impl Fn(usize, usize) -> bool,
) -> (Vec<i32>, usize) {
    let near = &near;
    let neighbours = |i: usize| (0..n).filter(move |&j| near(i, j));
    let core: Vec<bool> = (0..n)
        .map(|i| neighbours(i).count() >= min_samples.max(1))
        .collect();
    let mut labels = vec![UNSET; n];
    let mut clusters = 0;
    for i in 0..n {
        if labels[i] != UNSET || !core[i] {
            continue;
        }
        labels[i] = clusters;
        let mut queue = std::collections::VecDeque::from([i]);
        while let Some(j) = queue.pop_front() {
            if !core[j] {
                continue;
            }
            for q in neighbours(j) {
                if labels[q] == UNSET {
                    labels[q] = clusters;
                    queue.push_back(q);
                }
            }
        }
        clusters += 1;
    }
    for l in &mut labels {
        if *l == UNSET {
            *l = NOISE;
        }
    }
    (labels, clusters as usize)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn grid(points: &[[f64; 2]], eps: f64, min_samples: usize) -> (Vec<i32>, usize) {
        let mut d = Dbscan::new();
        let mut labels = Vec::new();
        let n = d.run(points, eps, min_samples, &mut labels);
        (labels, n)
    }

    #[test]
    fn chains_at_exactly_eps_inclusive() {
        // Spacing exactly 1.5 (exactly representable): one chain; one ulp more breaks it.
        let pts: Vec<[f64; 2]> = (0..6).map(|i| [i as f64 * 1.5, -3.0]).collect();
        assert_eq!(grid(&pts, 1.5, 1), (vec![0; 6], 1));
        let pts2 = vec![[0.0, 0.0], [1.5, 0.0], [3.0f64.next_up(), 0.0]];
        assert!(pts2[2][0] - pts2[1][0] > 1.5);
        assert_eq!(grid(&pts2, 1.5, 1), (vec![0, 0, 1], 2));
        for p in [&pts, &pts2] {
            assert_eq!(grid(p, 1.5, 1), dbscan_brute_force(p, 1.5, 1));
        }
        // Diagonal chain across cell corners at exactly eps = 5 (3-4-5 steps, exact in f64).
        let pts3: Vec<[f64; 2]> = (0..5).map(|i| [i as f64 * 3.0, i as f64 * 4.0]).collect();
        assert_eq!(grid(&pts3, 5.0, 1), (vec![0; 5], 1));
        assert_eq!(grid(&pts3, 5.0f64.next_down(), 1).1, 5);
    }

    #[test]
    fn min_samples_makes_noise_and_borders() {
        // A dense triple, a border point within eps of one of them, and a far lone point.
        let pts = vec![[0.0, 0.0], [0.5, 0.0], [0.0, 0.5], [1.9, 0.0], [10.0, 10.0]];
        let (labels, n) = grid(&pts, 1.5, 3);
        assert_eq!(n, 1);
        assert_eq!(labels, vec![0, 0, 0, 0, NOISE]);
        assert_eq!((labels.clone(), n), dbscan_brute_force(&pts, 1.5, 3));
        // Labels come in order of each cluster's first core point.
        let pts = vec![[50.0, 0.0], [0.0, 0.0], [50.5, 0.0]];
        assert_eq!(grid(&pts, 1.5, 1).0, vec![0, 1, 0]);
    }

    #[test]
    fn empty_and_negative_coordinates() {
        assert_eq!(grid(&[], 1.5, 1), (vec![], 0));
        let pts = vec![[-0.1, -0.1], [0.1, 0.1], [-1000.0, 999.0]];
        assert_eq!(grid(&pts, 1.5, 1), (vec![0, 0, 1], 2));
    }

    proptest! {
        #[test]
        fn grid_equals_brute_force(
            pts in prop::collection::vec((-20i32..20, -20i32..20), 0..120),
            eps_steps in 1u32..8,
            min_samples in 1usize..5,
        ) {
            // Coordinates on a 0.25 m lattice so many pairs sit at exactly eps.
            let eps = eps_steps as f64 * 0.25;
            let pts: Vec<[f64; 2]> = pts.iter().map(|&(x, y)| [x as f64 * 0.25, y as f64 * 0.25]).collect();
            prop_assert_eq!(grid(&pts, eps, min_samples), dbscan_brute_force(&pts, eps, min_samples));
        }

        #[test]
        fn run_with_equals_brute_force_in_a_longer_metric(
            pts in prop::collection::vec((-20i32..20, -20i32..20, -8i32..8), 0..120),
            min_samples in 1usize..4,
        ) {
            // A third coordinate makes the metric longer than the 2D distance, as the fusion's
            // 7-D box distance is; the grid must still find every neighbour.
            let p3: Vec<[f64; 3]> = pts.iter().map(|&(x, y, z)| [x as f64 * 0.25, y as f64 * 0.25, z as f64 * 0.25]).collect();
            let p2: Vec<[f64; 2]> = p3.iter().map(|p| [p[0], p[1]]).collect();
            let eps = 1.5;
            let near = |i: usize, j: usize| {
                let d: f64 = (0..3).map(|a| (p3[i][a] - p3[j][a]).powi(2)).sum();
                d <= eps * eps
            };
            let mut d = Dbscan::new();
            let mut labels = Vec::new();
            let n = d.run_with(&p2, eps, min_samples, &mut labels, near);
            prop_assert_eq!((labels, n), dbscan_brute_force_by(p3.len(), min_samples, near));
        }

        #[test]
        fn grid_equals_brute_force_continuous(
            pts in prop::collection::vec((-30.0f64..30.0, -30.0f64..30.0), 0..150),
            min_samples in 1usize..4,
        ) {
            let pts: Vec<[f64; 2]> = pts.iter().map(|&(x, y)| [x, y]).collect();
            prop_assert_eq!(grid(&pts, 1.5, min_samples), dbscan_brute_force(&pts, 1.5, min_samples));
        }
    }
}
