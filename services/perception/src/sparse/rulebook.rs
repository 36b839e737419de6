//! Active-site sets and rulebooks (per kernel tap, the list of
//! `(input row, output row)` pairs that tap connects).

use super::hash::{CoordHash, MAX_KEY};

/// Largest kernel extent per dimension.
pub const MAX_KERNEL: u32 = 8;

/// Grids of at most this many cells index their sites with a dense `u32`
/// array (4 MiB at the limit) instead of the hash: one load per lookup, no
/// probing. The network's 0.4 m, 0.8 m and BEV grids (240 k, 30 k and 10 k
/// cells) are dense; the voxel and 0.2 m grids (15 M, 1.9 M) hash.
pub const DENSE_MAX_CELLS: u64 = 1 << 20;

const NO_ROW: u32 = u32::MAX;

/// The active sites of one sparse tensor: grid shape, coordinates (row order)
/// and the map from packed coordinate to row (dense array or hash).
#[derive(Debug, Clone, Default)]
pub struct Sites {
    shape: [u32; 3],
    coords: Vec<[u32; 3]>,
    hash: CoordHash,
    /// Row per cell (`NO_ROW`: inactive) when `use_dense`; kept across
    /// frames and cleared cell by cell from `coords`, so after the first frame
    /// a reset costs O(sites), not O(cells), and allocates nothing.
    dense: Vec<u32>,
    use_dense: bool,
}

impl Sites {
    pub fn new() -> Self {
        Self {
            hash: CoordHash::new(),
            ..Default::default()
        }
    }

    /// Empties the set and sets the grid shape. Panics if the grid has more
    /// cells than a `u32` key can index (configs are validated against this).
    pub fn reset(&mut self, shape: [u32; 3], expected: usize) {
        let cells = shape.iter().map(|&s| s as u64).product::<u64>();
        assert!(
            cells <= MAX_KEY as u64 + 1,
            "sparse grid {shape:?} has {cells} cells, more than a u32 key can index"
        );
        if self.use_dense {
            for c in &self.coords {
                let k = self.key(*c) as usize;
                self.dense[k] = NO_ROW;
            }
        }
        self.shape = shape;
        self.coords.clear();
        self.use_dense = cells <= DENSE_MAX_CELLS;
        if self.use_dense {
            // Grows once; a shape change on a reused set (tests) refills it.
            if self.dense.len() != cells as usize {
                self.dense.clear();
                self.dense.resize(cells as usize, NO_ROW);
            }
        } else {
            self.hash.reset(expected);
        }
    }

    /// Row of the packed key `key` (of an in-bounds coordinate), if active.
    #[inline]
    pub fn row_of_key(&self, key: u32) -> Option<u32> {
        if self.use_dense {
            let r = self.dense[key as usize];
            (r != NO_ROW).then_some(r)
        } else {
            self.hash.get(key)
        }
    }

    #[inline]
    pub fn shape(&self) -> [u32; 3] {
        self.shape
    }

    #[inline]
    pub fn coords(&self) -> &[[u32; 3]] {
        &self.coords
    }

    #[inline]
    pub fn len(&self) -> usize {
        self.coords.len()
    }

    #[inline]
    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    /// Packed key of an in-bounds coordinate.
    #[inline]
    pub fn key(&self, c: [u32; 3]) -> u32 {
        (c[0] * self.shape[1] + c[1]) * self.shape[2] + c[2]
    }

    /// Row of `c` (in bounds), if active.
    #[inline]
    pub fn row(&self, c: [u32; 3]) -> Option<u32> {
        self.row_of_key(self.key(c))
    }

    /// Row of `c`, activating it (as the next row) if new. Returns
    /// `(row, inserted)`. `c` must be inside the shape.
    #[inline]
    pub fn insert(&mut self, c: [u32; 3]) -> (u32, bool) {
        debug_assert!(c.iter().zip(self.shape).all(|(&a, s)| a < s));
        let next = self.coords.len() as u32;
        let key = self.key(c);
        let (row, inserted) = if self.use_dense {
            let slot = &mut self.dense[key as usize];
            if *slot == NO_ROW {
                *slot = next;
                (next, true)
            } else {
                (*slot, false)
            }
        } else {
            self.hash.get_or_insert(key, next)
        };
        if inserted {
            self.coords.push(c);
        }
        (row, inserted)
    }
}

/// Kernel, stride and zero padding of a regular (possibly strided) sparse
/// convolution, per dimension `[x, y, z]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvGeom {
    pub kernel: [u32; 3],
    pub stride: [u32; 3],
    pub pad: [u32; 3],
}

impl ConvGeom {
    pub fn taps(&self) -> usize {
        self.kernel.iter().map(|&k| k as usize).product()
    }

    /// Output grid shape (`(in + 2·pad − k) / stride + 1` per dimension), or
    /// `None` when the kernel does not fit the padded input.
    pub fn out_shape(&self, input: [u32; 3]) -> Option<[u32; 3]> {
        let mut out = [0u32; 3];
        for d in 0..3 {
            let padded = input[d] + 2 * self.pad[d];
            if self.kernel[d] == 0 || self.stride[d] == 0 || padded < self.kernel[d] {
                return None;
            }
            out[d] = (padded - self.kernel[d]) / self.stride[d] + 1;
        }
        Some(out)
    }
}

/// Per-tap `(input row, output row)` pairs of one convolution.
///
/// For a submanifold rulebook the centre tap is the identity (`identity ==
/// true`, no pairs stored): output row `i` takes input row `i`.
#[derive(Debug, Clone, Default)]
pub struct Rulebook {
    taps: usize,
    identity: bool,
    n_in: usize,
    n_out: usize,
    pairs: Vec<Vec<[u32; 2]>>,
    /// Scratch for submanifold tap offsets (kept to avoid allocation).
    deltas: Vec<([i32; 3], i64)>,
    /// Strided builds, per dimension: the valid `(tap, output)` pairs of input
    /// coordinate `c` are `dim_tab[d][dim_start[d][c] .. dim_start[d][c + 1]]`
    /// (computed once per call for every coordinate instead of per site).
    dim_start: [Vec<u32>; 3],
    dim_tab: [Vec<(u32, u32)>; 3],
}

impl Rulebook {
    pub fn new() -> Self {
        Self::default()
    }

    fn reset(&mut self, taps: usize, identity: bool, n_in: usize, n_out: usize) {
        self.taps = taps;
        self.identity = identity;
        self.n_in = n_in;
        self.n_out = n_out;
        while self.pairs.len() < taps {
            self.pairs.push(Vec::new());
        }
        for p in &mut self.pairs[..taps] {
            p.clear();
        }
    }

    #[inline]
    pub fn taps(&self) -> usize {
        self.taps
    }

    /// The identity tap index (centre), when this is a submanifold rulebook.
    #[inline]
    pub fn identity_tap(&self) -> Option<usize> {
        self.identity.then_some(self.taps / 2)
    }

    #[inline]
    pub fn n_in(&self) -> usize {
        self.n_in
    }

    #[inline]
    pub fn n_out(&self) -> usize {
        self.n_out
    }

    /// Pairs of `tap` (empty for the identity tap).
    #[inline]
    pub fn pairs(&self, tap: usize) -> &[[u32; 2]] {
        &self.pairs[tap]
    }

    /// Multiply-accumulate rows: stored pairs plus the identity rows.
    pub fn total_pairs(&self) -> usize {
        let stored: usize = self.pairs[..self.taps].iter().map(Vec::len).sum();
        stored + if self.identity { self.n_out } else { 0 }
    }
}

/// Submanifold rulebook (stride 1, output set = input set) for an odd
/// `kernel`. Queries only the first half of the taps and mirrors each hit:
/// if site `j` = `i + off_t`, then `(j → i)` is a pair of tap `t` and
/// `(i → j)` one of the mirrored tap `T − 1 − t` (offset `−off_t`).
pub fn build_subm(sites: &Sites, kernel: [u32; 3], rb: &mut Rulebook) {
    assert!(
        kernel.iter().all(|&k| k % 2 == 1 && k <= MAX_KERNEL),
        "submanifold kernel {kernel:?} must be odd and ≤ {MAX_KERNEL} per dimension"
    );
    let taps = kernel.iter().map(|&k| k as usize).product::<usize>();
    let n = sites.len();
    rb.reset(taps, true, n, n);
    let shape = sites.shape();
    let (sy, sz) = (shape[1] as i64 * shape[2] as i64, shape[2] as i64);
    rb.deltas.clear();
    for t in 0..taps / 2 {
        let kz = (t % kernel[2] as usize) as i32;
        let ky = ((t / kernel[2] as usize) % kernel[1] as usize) as i32;
        let kx = (t / (kernel[2] as usize * kernel[1] as usize)) as i32;
        let off = [
            kx - (kernel[0] / 2) as i32,
            ky - (kernel[1] / 2) as i32,
            kz - (kernel[2] / 2) as i32,
        ];
        let dkey = off[0] as i64 * sy + off[1] as i64 * sz + off[2] as i64;
        rb.deltas.push((off, dkey));
    }
    let deltas = std::mem::take(&mut rb.deltas);
    for (i, &c) in sites.coords().iter().enumerate() {
        let key = sites.key(c) as i64;
        for (t, &(off, dkey)) in deltas.iter().enumerate() {
            // Negative coordinates wrap to huge u32 values and fail the bound.
            let nx = (c[0] as i32 + off[0]) as u32;
            let ny = (c[1] as i32 + off[1]) as u32;
            let nz = (c[2] as i32 + off[2]) as u32;
            if nx >= shape[0] || ny >= shape[1] || nz >= shape[2] {
                continue;
            }
            if let Some(j) = sites.row_of_key((key + dkey) as u32) {
                rb.pairs[t].push([j, i as u32]);
                rb.pairs[taps - 1 - t].push([i as u32, j]);
            }
        }
    }
    rb.deltas = deltas;
}

/// Valid `(tap index, output index)` pairs of one dimension for input
/// coordinate `c`: output `o` reads input `o·s − p + k`, so
/// `k ≡ c + p (mod s)`; only those taps are enumerated (no per-tap division).
#[inline]
fn dim_taps(
    c: u32,
    k: u32,
    s: u32,
    p: u32,
    out: u32,
    buf: &mut [(u32, u32); MAX_KERNEL as usize],
) -> usize {
    let cp = c + p;
    // Strides are 1, 2 or the collapsed height: shift and mask instead of a
    // division where possible (two divisions per dimension per input site
    // were a visible share of the rulebook time).
    let (mut q, r) = if s.is_power_of_two() {
        (cp >> s.trailing_zeros(), cp & (s - 1))
    } else {
        (cp / s, cp % s)
    }; // q: output index for tap r
    let mut n = 0;
    let mut kk = r;
    while kk < k {
        if q < out {
            buf[n] = (kk, q);
            n += 1;
        }
        if q == 0 {
            break;
        }
        q -= 1;
        kk += s;
    }
    n
}

/// Regular sparse convolution rulebook: the output set is every output site
/// whose receptive field holds an active input (in order of discovery), and
/// each tap lists only valid `(input, output)` pairs.
pub fn build_strided(input: &Sites, geom: &ConvGeom, out: &mut Sites, rb: &mut Rulebook) {
    assert!(
        geom.kernel.iter().all(|&k| k <= MAX_KERNEL),
        "kernel {:?} exceeds {MAX_KERNEL} per dimension",
        geom.kernel
    );
    let out_shape = geom
        .out_shape(input.shape())
        .unwrap_or_else(|| panic!("conv {geom:?} does not fit input grid {:?}", input.shape()));
    out.reset(out_shape, input.len());
    let taps = geom.taps();
    rb.reset(taps, false, input.len(), 0);
    let [_, ky_n, kz_n] = geom.kernel;
    let in_shape = input.shape();
    let mut buf = [(0u32, 0u32); MAX_KERNEL as usize];
    for d in 0..3 {
        let (start, tab) = (&mut rb.dim_start[d], &mut rb.dim_tab[d]);
        start.clear();
        tab.clear();
        for c in 0..in_shape[d] {
            start.push(tab.len() as u32);
            let n = dim_taps(
                c,
                geom.kernel[d],
                geom.stride[d],
                geom.pad[d],
                out_shape[d],
                &mut buf,
            );
            tab.extend_from_slice(&buf[..n]);
        }
        start.push(tab.len() as u32);
    }
    let [sx, sy, sz] = &rb.dim_start;
    let [tx, ty, tz] = &rb.dim_tab;
    let span = |start: &[u32], c: u32| start[c as usize] as usize..start[c as usize + 1] as usize;
    for (i, &c) in input.coords().iter().enumerate() {
        for &(kx, ox) in &tx[span(sx, c[0])] {
            for &(ky, oy) in &ty[span(sy, c[1])] {
                let txy = (kx * ky_n + ky) * kz_n;
                for &(kz, oz) in &tz[span(sz, c[2])] {
                    let (row, _) = out.insert([ox, oy, oz]);
                    rb.pairs[(txy + kz) as usize].push([i as u32, row]);
                }
            }
        }
    }
    rb.n_out = out.len();
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::collections::{BTreeSet, HashMap};

    fn random_sites(shape: [u32; 3], n: usize, seed: u64) -> Sites {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut s = Sites::new();
        s.reset(shape, 4);
        for _ in 0..n {
            let c = [
                rng.random_range(0..shape[0]),
                rng.random_range(0..shape[1]),
                rng.random_range(0..shape[2]),
            ];
            s.insert(c);
        }
        s
    }

    fn lookup(s: &Sites) -> HashMap<[u32; 3], u32> {
        s.coords()
            .iter()
            .enumerate()
            .map(|(i, &c)| (c, i as u32))
            .collect()
    }

    /// Pairs of every tap, found by visiting every (output, tap).
    fn brute_force(
        input: &Sites,
        out_coords: &[[u32; 3]],
        geom: &ConvGeom,
    ) -> Vec<BTreeSet<[u32; 2]>> {
        let map = lookup(input);
        let k = geom.kernel;
        let mut taps = vec![BTreeSet::new(); geom.taps()];
        for (o, oc) in out_coords.iter().enumerate() {
            for kx in 0..k[0] {
                for ky in 0..k[1] {
                    for kz in 0..k[2] {
                        let p = [
                            (oc[0] * geom.stride[0] + kx) as i64 - geom.pad[0] as i64,
                            (oc[1] * geom.stride[1] + ky) as i64 - geom.pad[1] as i64,
                            (oc[2] * geom.stride[2] + kz) as i64 - geom.pad[2] as i64,
                        ];
                        if p.iter().any(|&v| v < 0) {
                            continue;
                        }
                        let p = [p[0] as u32, p[1] as u32, p[2] as u32];
                        if let Some(&i) = map.get(&p) {
                            let t = ((kx * k[1] + ky) * k[2] + kz) as usize;
                            taps[t].insert([i, o as u32]);
                        }
                    }
                }
            }
        }
        taps
    }

    fn as_sets(rb: &Rulebook) -> Vec<BTreeSet<[u32; 2]>> {
        (0..rb.taps())
            .map(|t| {
                if rb.identity_tap() == Some(t) {
                    (0..rb.n_out() as u32).map(|i| [i, i]).collect()
                } else {
                    rb.pairs(t).iter().copied().collect()
                }
            })
            .collect()
    }

    /// The same cluster of sites in a grid indexed densely and, shifted by
    /// even offsets, in one too big for that (hashed): identical rulebooks.
    #[test]
    fn hashed_and_dense_grids_give_the_same_rulebooks() {
        let (small, big) = ([14, 14, 12], [1100, 1000, 12]);
        const { assert!(14 * 14 * 12 <= DENSE_MAX_CELLS && 1100 * 1000 * 12 > DENSE_MAX_CELLS) };
        let shift = [1000, 900, 0];
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (mut a, mut b) = (Sites::new(), Sites::new());
        for round in 0..2 {
            // Round 2 reuses the sets (reset clears the dense array).
            a.reset(small, 4);
            b.reset(big, 4);
            for _ in 0..400 {
                // Off the small grid's border, where k3 p1 outputs would fall
                // outside it but inside the big one.
                let c: [u32; 3] = std::array::from_fn(|d| rng.random_range(1..small[d] - 1));
                a.insert(c);
                b.insert(std::array::from_fn(|d| c[d] + shift[d]));
            }
            assert_eq!(a.len(), b.len());
            let (mut ra, mut rb) = (Rulebook::new(), Rulebook::new());
            build_subm(&a, [3; 3], &mut ra);
            build_subm(&b, [3; 3], &mut rb);
            assert_eq!(as_sets(&ra), as_sets(&rb), "subm, round {round}");
            for kernel in [2, 3] {
                let geom = ConvGeom {
                    kernel: [kernel; 3],
                    stride: [2; 3],
                    pad: [(kernel - 1) / 2; 3],
                };
                let (mut oa, mut ob) = (Sites::new(), Sites::new());
                build_strided(&a, &geom, &mut oa, &mut ra);
                build_strided(&b, &geom, &mut ob, &mut rb);
                assert_eq!(as_sets(&ra), as_sets(&rb), "k{kernel}, round {round}");
                for (ca, cb) in oa.coords().iter().zip(ob.coords()) {
                    assert_eq!(std::array::from_fn(|d| ca[d] + shift[d] / 2), *cb);
                }
            }
        }
    }

    #[test]
    fn subm_rulebook_equals_brute_force() {
        for (shape, kernel, seed) in [
            ([9, 11, 7], [3, 3, 3], 1),
            ([20, 17, 1], [3, 3, 1], 2),
            ([8, 8, 6], [5, 3, 3], 3),
        ] {
            let sites = random_sites(shape, 150, seed);
            let mut rb = Rulebook::new();
            build_subm(&sites, kernel, &mut rb);
            let pad = kernel.map(|k| k / 2);
            let geom = ConvGeom {
                kernel,
                stride: [1; 3],
                pad,
            };
            let want = brute_force(&sites, sites.coords(), &geom);
            assert_eq!(as_sets(&rb), want, "shape {shape:?} kernel {kernel:?}");
        }
    }

    #[test]
    fn strided_rulebook_equals_brute_force() {
        for (shape, geom, seed) in [
            (
                [13, 12, 9],
                ConvGeom {
                    kernel: [3; 3],
                    stride: [2; 3],
                    pad: [1; 3],
                },
                4,
            ),
            (
                [13, 12, 9],
                ConvGeom {
                    kernel: [3; 3],
                    stride: [2; 3],
                    pad: [1, 1, 0],
                },
                5,
            ),
            (
                [10, 10, 3],
                ConvGeom {
                    kernel: [1, 1, 3],
                    stride: [1, 1, 3],
                    pad: [0; 3],
                },
                6,
            ),
            (
                [15, 14, 1],
                ConvGeom {
                    kernel: [3, 3, 1],
                    stride: [1; 3],
                    pad: [1, 1, 0],
                },
                7,
            ),
            (
                [16, 9, 8],
                ConvGeom {
                    kernel: [2, 3, 3],
                    stride: [2, 3, 1],
                    pad: [0, 1, 2],
                },
                8,
            ),
        ] {
            let input = random_sites(shape, 120, seed);
            let mut out = Sites::new();
            let mut rb = Rulebook::new();
            build_strided(&input, &geom, &mut out, &mut rb);
            let out_shape = geom.out_shape(shape).unwrap();
            assert_eq!(out.shape(), out_shape);
            // Output set: every output position reached by some active input.
            let mut all = Vec::new();
            for x in 0..out_shape[0] {
                for y in 0..out_shape[1] {
                    for z in 0..out_shape[2] {
                        all.push([x, y, z]);
                    }
                }
            }
            let dense_pairs = brute_force(&input, &all, &geom);
            let reached: BTreeSet<[u32; 3]> = dense_pairs
                .iter()
                .flatten()
                .map(|p| all[p[1] as usize])
                .collect();
            let got: BTreeSet<[u32; 3]> = out.coords().iter().copied().collect();
            assert_eq!(got, reached, "{geom:?}");
            assert_eq!(got.len(), out.len(), "duplicate output sites");
            let want = brute_force(&input, out.coords(), &geom);
            assert_eq!(as_sets(&rb), want, "{geom:?}");
        }
    }
}
