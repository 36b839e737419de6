//! The detector's network: voxelizer → SECOND-like sparse 3-D backbone →
//! height collapse to BEV → sparse 2-D stage → sparse centre head.
//! Not the multi-host `[network]` section (invs-scenario's `network`).
//!
//! What [`NetworkConfig::default`] builds ("R1" of `shared/notes/detector.md`
//! with `stage_kernel = 2`), `[x, y, z]` order, on the 800 × 800 × 20 grid of
//! 0.1 × 0.1 × 0.2 m voxels padded to 800 × 800 × 24 (a multiple of the total
//! stride 8):
//!
//! | layer      | op                                   | channels | cell (x,y) |
//! |------------|--------------------------------------|----------|------------|
//! | `conv1`    | SpConv3d k2 s2 p0                    | 7 → 16   | 0.2 m      |
//! | `conv2`    | SpConv3d k2 s2 p0                    | 16 → 32  | 0.4 m      |
//! | `subm2_0`  | SubMConv3d k3                        | 32 → 32  |            |
//! | `conv3`    | SpConv3d k2 s2 p0                    | 32 → 64  | 0.8 m      |
//! | `subm3_0`  | SubMConv3d k3                        | 64 → 64  |            |
//! | `collapse` | SpConv3d k(1,1,nz) s(1,1,nz): z → 1  | 64 → 64  | BEV, nz = 3 |
//! | `bev_dil0` | SparseConv2d k3 s1 p1 (dilating)     | 64 → 64  |            |
//! | `bev_subm0`| SubMConv2d k3                        | 64 → 64  |            |
//! | `head`     | SubM 1×1, no ReLU                    | 64 → 9 (10 with `iou_head`) |  |
//!
//! `stage_kernel = 3` makes the three stride-2 convs k3 s2 p1 as in SECOND
//! (27 taps instead of 8, about 3× the pairs, more output sites; the BEV
//! origin moves by −3.5 voxels). Every layer but the head is bias + ReLU (no
//! BatchNorm, so FedAvg averages plain tensors), He-initialised from a seed.
//!
//! **Parameters** ([`Network::params`]): for each layer `<name>.weight` of
//! shape `[taps, cin, cout]` (row-major; tap `(kx·Ky + ky)·Kz + kz` over the
//! kernel extent `[Kx, Ky, Kz]` in `[x, y, z]`, so `out[o] += x[o·s − p + k] ·
//! W[k]`, a cross-correlation like PyTorch/spconv) and `<name>.bias` of shape
//! `[cout]`, in layer order. (spconv 2.x stores `[cout, K0, K1, K2, cin]` in
//! the axis order of its indices; `docs/weights.md` gives the transpose.)
//!
//! **Head channels** ([`HEAD_CHANNELS`] = 9, raw pre-activation values):
//! `[heatmap logit, dx, dy (centre offset from the cell centre, in cells),
//! z (m), ln l, ln w, ln h, h0, h1]`, the heading `(h0, h1)` as
//! [`HeadingEncoding`] says: `(sin 2θ, cos 2θ)` (axial, the default) or
//! `(sin θ, cos θ)` (directed). With `iou_head` a tenth channel ([`CH_IOU`]) is
//! the logit of the box's predicted 3-D IoU with its object (AFDetV2 / CIA-SSD
//! IoU-aware scoring; [`NetworkConfig::head_channels`]). The heatmap bias starts at
//! [`HEATMAP_PRIOR_BIAS`] (CenterNet's prior 0.1).

use crate::sparse::{
    ConvGeom, ConvWorkspace, Real, Rulebook, Sites, Stopwatch, Timings, build_strided, build_subm,
    conv_backward, conv_forward,
};
use crate::targets::{BevGrid, HeadingEncoding};
use crate::voxel::{VOXEL_FEATURES, VoxelConfig, VoxelStats, Voxelizer};
use invs_config::{FieldError, Validate, check_range, join};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The head's channel layout (owned by the targets, which encode what the channels mean).
pub use crate::targets::{CH_IOU, HEAD_CHANNELS};
/// Initial bias of the heatmap logit: `−ln((1 − 0.1) / 0.1)`.
pub const HEATMAP_PRIOR_BIAS: f32 = -2.19;

/// `[detector.network]`: region, voxels and layer sizes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    pub voxel: VoxelConfig,
    /// Output channels of the three strided 3-D stages.
    pub stage_channels: [usize; 3],
    /// Kernel of the stride-2 stage convs: 2 (k2 s2, non-overlapping: each
    /// input feeds one output, so the active set does not dilate) or 3
    /// (k3 s2 p1 as in SECOND: about 3× the pairs and more output sites).
    pub stage_kernel: u32,
    /// Submanifold 3×3×3 layers after each stage's strided conv.
    pub stage_subm: [usize; 3],
    /// Channels of the BEV stage (the height collapse outputs these).
    pub bev_channels: usize,
    /// Dilating (regular, stride 1) 3×3 sparse 2-D convs: each grows the
    /// active BEV set by one cell, so object centres get cells.
    pub bev_dilate: usize,
    /// Submanifold 3×3 2-D convs after the dilating ones.
    pub bev_subm: usize,
    /// How the head's heading channels hold the yaw.
    pub heading: HeadingEncoding,
    /// A tenth head channel regressing the 3-D IoU of the cell's box with its object, so a
    /// score can say how well the box fits, not only that there is a car (weights files
    /// written before it existed have none).
    pub iou_head: bool,
}

impl NetworkConfig {
    /// Channels of the head: [`HEAD_CHANNELS`], plus one with `iou_head`.
    pub fn head_channels(&self) -> usize {
        HEAD_CHANNELS + usize::from(self.iou_head)
    }
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            voxel: VoxelConfig::default(),
            stage_channels: [16, 32, 64],
            stage_kernel: 2,
            stage_subm: [0, 1, 1],
            bev_channels: 64,
            bev_dilate: 1,
            bev_subm: 1,
            heading: HeadingEncoding::default(),
            iou_head: false,
        }
    }
}

impl NetworkConfig {
    /// A detector of a few thousand parameters over a 40 m × 40 m region (0.4 m voxels): fast
    /// enough for unit tests of what is built around the detector (training loops, FL rounds).
    pub fn tiny() -> Self {
        Self {
            voxel: VoxelConfig {
                range_min_m: [0.0, -20.0, -3.0],
                range_max_m: [40.0, 20.0, 1.0],
                voxel_size_m: [0.4, 0.4, 0.2],
                max_voxels: 20_000,
            },
            stage_channels: [4, 5, 6],
            stage_kernel: 2,
            stage_subm: [0, 1, 1],
            bev_channels: 6,
            bev_dilate: 1,
            bev_subm: 1,
            heading: HeadingEncoding::default(),
            iou_head: false,
        }
    }
}

impl Validate for NetworkConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        self.voxel.validate(&join(s, "voxel"))?;
        for (i, &c) in self.stage_channels.iter().enumerate() {
            check_range(s, &format!("stage_channels[{i}]"), c, 1, 1024)?;
        }
        for (i, &c) in self.stage_subm.iter().enumerate() {
            check_range(s, &format!("stage_subm[{i}]"), c, 0, 8)?;
        }
        check_range(s, "stage_kernel", self.stage_kernel, 2, 3)?;
        check_range(s, "bev_channels", self.bev_channels, 1, 1024)?;
        check_range(s, "bev_dilate", self.bev_dilate, 0, 4)?;
        check_range(s, "bev_subm", self.bev_subm, 0, 8)?;
        let shape = self
            .voxel
            .grid_shape()
            .map(|v| v.div_ceil(GRID_MULTIPLE) * GRID_MULTIPLE);
        // The voxel check counts the grid before padding; the network indexes the padded one
        // (up to 8× more cells along a short axis), and a sparse key must still fit.
        let cells = shape.iter().map(|&v| v as u64).product::<u64>();
        if cells > crate::sparse::hash::MAX_KEY as u64 + 1 {
            return Err(FieldError::new(
                join(s, "voxel.voxel_size_m"),
                format!(
                    "the grid padded to multiples of {GRID_MULTIPLE} is {shape:?}, {cells} cells; \
                     at most 2^32 − 1 fit the packed coordinate"
                ),
            ));
        }
        let mut sh = shape;
        for _ in 0..3 {
            sh = stage_geom(self.stage_kernel).out_shape(sh).ok_or_else(|| {
                FieldError::new(
                    join(s, "voxel"),
                    format!("voxel grid {shape:?} is too small for three stride-2 stages"),
                )
            })?;
        }
        if sh[2] > crate::sparse::rulebook::MAX_KERNEL {
            return Err(FieldError::new(
                join(s, "voxel.voxel_size_m"),
                format!(
                    "{} height cells remain after the 3-D stages (grid {shape:?}); at most {} can be \
                     collapsed to BEV — use taller voxels or a lower region",
                    sh[2],
                    crate::sparse::rulebook::MAX_KERNEL
                ),
            ));
        }
        Ok(())
    }
}

/// The voxel grid is padded to a multiple of the total 3-D stride.
const GRID_MULTIPLE: u32 = 8;

fn stage_geom(kernel: u32) -> ConvGeom {
    ConvGeom {
        kernel: [kernel; 3],
        stride: [2; 3],
        pad: [(kernel - 1) / 2; 3],
    }
}

/// One trainable tensor. `data` and `grad` have `shape.iter().product()`
/// elements, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Param<T = f32> {
    /// Stable name (`conv1.weight`, `conv1.bias`, …).
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<T>,
    pub grad: Vec<T>,
}

/// The head's output for the last forward pass.
#[derive(Debug, Clone, Copy)]
pub struct HeadOutput<'a, T = f32> {
    /// Active BEV cells `(ix, iy)`, one per row of `values`.
    pub cells: &'a [[i32; 2]],
    /// Cell extent in x and y (m).
    pub cell_size_m: [f32; 2],
    /// Sensor-frame xy of cell (0, 0)'s lower corner: cell `(ix, iy)` covers
    /// `origin + [ix, iy] · cell_size … + cell_size`.
    pub origin_m: [f32; 2],
    pub channels: usize,
    /// `cells.len() × channels`, row-major, raw (pre-activation).
    pub values: &'a [T],
    /// How the heading channels hold the yaw.
    pub heading: HeadingEncoding,
}

impl<T> HeadOutput<'_, T> {
    /// The cell geometry and channel encoding, for targets and decoding.
    pub fn grid(&self) -> BevGrid {
        BevGrid {
            cell_size_m: self.cell_size_m,
            origin_m: self.origin_m,
            heading: self.heading,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Op {
    Strided(ConvGeom),
    Subm([u32; 3]),
}

#[derive(Debug, Clone)]
struct Layer {
    op: Op,
    cin: usize,
    cout: usize,
    relu: bool,
    /// Site-set indices of input and output.
    sites_in: usize,
    sites_out: usize,
    rulebook: usize,
}

impl Layer {
    fn taps(&self) -> usize {
        match self.op {
            Op::Strided(g) => g.taps(),
            Op::Subm(k) => k.iter().map(|&v| v as usize).product(),
        }
    }
}

/// The detector network (`T = f32` for use; `f64` for gradient checks).
/// `Clone` copies the weights (and the workspaces).
#[derive(Debug, Clone)]
pub struct Network<T: Real = f32> {
    cfg: NetworkConfig,
    layers: Vec<Layer>,
    params: Vec<Param<T>>,
    voxelizer: Voxelizer,
    /// Site sets: `[0]` voxels, then one per strided layer.
    sites: Vec<Sites>,
    rulebooks: Vec<Rulebook>,
    /// `acts[0]` voxel features, `acts[l + 1]` output of layer `l`.
    acts: Vec<Vec<T>>,
    grads: Vec<Vec<T>>,
    ws: ConvWorkspace<T>,
    cells: Vec<[i32; 2]>,
    cell_size_m: [f32; 2],
    origin_m: [f32; 2],
    timing_enabled: bool,
    timings: Timings,
    backward_timings: Timings,
    voxel_stats: VoxelStats,
    /// Whether the activations belong to a completed forward pass.
    forward_done: bool,
    /// The frame this network sees: that of a sensor this high above the road
    /// ([`crate::frame`]); recorded in its weights file.
    sensor_height_m: f32,
}

fn he_normal(rng: &mut ChaCha8Rng, n: usize, std: f64) -> impl Iterator<Item = f64> + '_ {
    (0..n).map(move |_| {
        // Box–Muller; `1 − u` keeps the log argument in (0, 1].
        let u1: f64 = 1.0 - rng.random::<f64>();
        let u2: f64 = rng.random::<f64>();
        std * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    })
}

/// Assembles the layer list, tracking site sets, rulebooks and the
/// receptive-field centre of output index `o` (`a·o + b` voxels along x, y).
struct Builder {
    layers: Vec<Layer>,
    names: Vec<String>,
    n_sites: usize,
    n_rb: usize,
    shape: [u32; 3],
    a: [f64; 2],
    b: [f64; 2],
}

impl Builder {
    fn strided(&mut self, name: String, geom: ConvGeom, cin: usize, cout: usize) {
        self.layers.push(Layer {
            op: Op::Strided(geom),
            cin,
            cout,
            relu: true,
            sites_in: self.n_sites - 1,
            sites_out: self.n_sites,
            rulebook: self.n_rb,
        });
        self.names.push(name);
        self.n_sites += 1;
        self.n_rb += 1;
        self.shape = geom
            .out_shape(self.shape)
            .expect("validated network config");
        for d in 0..2 {
            // Output o reads inputs o·s − p + k: its centre is k = (K − 1)/2.
            self.b[d] += self.a[d] * ((geom.kernel[d] as f64 - 1.0) / 2.0 - geom.pad[d] as f64);
            self.a[d] *= geom.stride[d] as f64;
        }
    }

    /// The layer list of `cfg` (which must have passed [`Validate`]); allocates only the list.
    fn plan(cfg: &NetworkConfig) -> Self {
        let mut bl = Builder {
            layers: Vec::new(),
            names: Vec::new(),
            n_sites: 1,
            n_rb: 0,
            shape: cfg
                .voxel
                .grid_shape()
                .map(|v| v.div_ceil(GRID_MULTIPLE) * GRID_MULTIPLE),
            a: [1.0; 2],
            b: [0.0; 2],
        };
        let mut cin = VOXEL_FEATURES;
        for st in 0..3 {
            let c = cfg.stage_channels[st];
            bl.strided(
                format!("conv{}", st + 1),
                stage_geom(cfg.stage_kernel),
                cin,
                c,
            );
            cin = c;
            for j in 0..cfg.stage_subm[st] {
                bl.subm(format!("subm{}_{j}", st + 1), [3; 3], c, c, true);
            }
        }
        let nz = bl.shape[2];
        let collapse = ConvGeom {
            kernel: [1, 1, nz],
            stride: [1, 1, nz],
            pad: [0; 3],
        };
        bl.strided("collapse".into(), collapse, cin, cfg.bev_channels);
        cin = cfg.bev_channels;
        let dil = ConvGeom {
            kernel: [3, 3, 1],
            stride: [1; 3],
            pad: [1, 1, 0],
        };
        for j in 0..cfg.bev_dilate {
            bl.strided(format!("bev_dil{j}"), dil, cin, cin);
        }
        for j in 0..cfg.bev_subm {
            bl.subm(format!("bev_subm{j}"), [3, 3, 1], cin, cin, true);
        }
        bl.subm("head".into(), [1, 1, 1], cin, cfg.head_channels(), false);
        bl
    }

    /// SubM layers on one site set with one kernel share one rulebook.
    fn subm(&mut self, name: String, kernel: [u32; 3], cin: usize, cout: usize, relu: bool) {
        let site = self.layers.last().map_or(0, |l| l.sites_out);
        let shared = self
            .layers
            .iter()
            .find(|l| l.op == Op::Subm(kernel) && l.sites_out == site)
            .map(|l| l.rulebook);
        let rulebook = shared.unwrap_or_else(|| {
            self.n_rb += 1;
            self.n_rb - 1
        });
        self.layers.push(Layer {
            op: Op::Subm(kernel),
            cin,
            cout,
            relu,
            sites_in: site,
            sites_out: site,
            rulebook,
        });
        self.names.push(name);
    }
}

/// Name and shape of every parameter of the network `cfg` describes (which must have passed
/// [`Validate`]), in [`Network::params`] order, without allocating the network: a loader checks
/// them against a file before it builds anything (the detector's `network_from_weights`).
pub fn param_shapes(cfg: &NetworkConfig) -> Vec<(String, Vec<usize>)> {
    let bl = Builder::plan(cfg);
    let mut out = Vec::with_capacity(2 * bl.layers.len());
    for (l, name) in bl.layers.iter().zip(&bl.names) {
        out.push((format!("{name}.weight"), vec![l.taps(), l.cin, l.cout]));
        out.push((format!("{name}.bias"), vec![l.cout]));
    }
    out
}

impl Network<f32> {
    /// A freshly initialised network (He normal weights from `seed`). `cfg`
    /// should have passed [`Validate`].
    pub fn new(cfg: &NetworkConfig, seed: u64) -> Self {
        Self::with_scalar(cfg, seed)
    }
}

impl<T: Real> Network<T> {
    /// As [`Network::new`], for any scalar type.
    pub fn with_scalar(cfg: &NetworkConfig, seed: u64) -> Self {
        let voxelizer = Voxelizer::with_grid_multiple(&cfg.voxel, GRID_MULTIPLE);
        let Builder {
            layers,
            names,
            a,
            b,
            ..
        } = Builder::plan(cfg);

        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut params = Vec::with_capacity(2 * layers.len());
        let n_layers = layers.len();
        for (i, (l, name)) in layers.iter().zip(&names).enumerate() {
            let taps = l.taps();
            let fan_in = (taps * l.cin) as f64;
            let is_head = i + 1 == n_layers;
            // He for ReLU layers; a small linear init for the raw head.
            let std = if is_head {
                0.1 / fan_in.sqrt()
            } else {
                (2.0 / fan_in).sqrt()
            };
            let n = taps * l.cin * l.cout;
            let w: Vec<T> = he_normal(&mut rng, n, std).map(T::from_f64).collect();
            let mut bias = vec![T::ZERO; l.cout];
            if is_head {
                bias[0] = T::from_f32(HEATMAP_PRIOR_BIAS);
            }
            params.push(Param {
                name: format!("{name}.weight"),
                shape: vec![taps, l.cin, l.cout],
                grad: vec![T::ZERO; n],
                data: w,
            });
            params.push(Param {
                name: format!("{name}.bias"),
                shape: vec![l.cout],
                grad: vec![T::ZERO; l.cout],
                data: bias,
            });
        }
        let vs = cfg.voxel.voxel_size_m;
        let lo = cfg.voxel.range_min_m;
        let cell_size_m = [(a[0] * vs[0] as f64) as f32, (a[1] * vs[1] as f64) as f32];
        let origin_m = std::array::from_fn(|d| {
            (lo[d] as f64 + (b[d] + 0.5) * vs[d] as f64 - 0.5 * a[d] * vs[d] as f64) as f32
        });
        let n_sites_total = layers.iter().map(|l| l.sites_out).max().unwrap_or(0) + 1;
        let n_rb_total = layers.iter().map(|l| l.rulebook).max().unwrap_or(0) + 1;
        Self {
            cfg: cfg.clone(),
            acts: vec![Vec::new(); layers.len() + 1],
            grads: vec![Vec::new(); layers.len() + 1],
            layers,
            params,
            voxelizer,
            sites: (0..n_sites_total).map(|_| Sites::new()).collect(),
            rulebooks: (0..n_rb_total).map(|_| Rulebook::new()).collect(),
            ws: ConvWorkspace::new(),
            cells: Vec::new(),
            cell_size_m,
            origin_m,
            timing_enabled: false,
            timings: Timings::default(),
            backward_timings: Timings::default(),
            voxel_stats: VoxelStats::default(),
            forward_done: false,
            sensor_height_m: crate::frame::DEFAULT_SENSOR_HEIGHT_M,
        }
    }

    pub fn config(&self) -> &NetworkConfig {
        &self.cfg
    }

    pub fn params(&self) -> &[Param<T>] {
        &self.params
    }

    pub fn params_mut(&mut self) -> &mut [Param<T>] {
        &mut self.params
    }

    /// Total number of scalar parameters.
    pub fn num_parameters(&self) -> usize {
        self.params.iter().map(|p| p.data.len()).sum()
    }

    /// Height above the road of the sensor whose frame this network sees ([`crate::frame`]).
    pub fn sensor_height_m(&self) -> f32 {
        self.sensor_height_m
    }

    /// Sets the frame this network is trained in (before training from scratch: the training
    /// data's sensor height).
    pub fn set_sensor_height_m(&mut self, h: f32) {
        self.sensor_height_m = h;
    }

    /// Copies all parameter values from `other` (same config) and its frame, keeping this
    /// network's buffers. Panics on a layout mismatch.
    pub fn copy_weights_from(&mut self, other: &Network<T>) {
        self.sensor_height_m = other.sensor_height_m;
        assert_eq!(
            self.params.len(),
            other.params.len(),
            "networks have different layouts"
        );
        for (p, q) in self.params.iter_mut().zip(&other.params) {
            assert_eq!(
                p.shape, q.shape,
                "parameter {} has a different shape",
                p.name
            );
            p.data.copy_from_slice(&q.data);
        }
    }

    /// Records per-stage times from now on (off by default; costs nothing off).
    pub fn set_timing(&mut self, enabled: bool) {
        self.timing_enabled = enabled;
    }

    /// Stage times of the last forward pass (zero unless timing is enabled).
    pub fn last_timings(&self) -> &Timings {
        &self.timings
    }

    /// Stage times of the last backward pass (zero unless timing is enabled).
    pub fn last_backward_timings(&self) -> &Timings {
        &self.backward_timings
    }

    pub fn last_voxel_stats(&self) -> &VoxelStats {
        &self.voxel_stats
    }

    /// Active sites per site set in the last forward (voxels first).
    pub fn last_site_counts(&self) -> impl Iterator<Item = usize> + '_ {
        self.sites.iter().map(Sites::len)
    }

    /// Multiply-add FLOPs (2 per MAC) of the last forward's convolutions.
    pub fn last_forward_flops(&self) -> u64 {
        self.layers
            .iter()
            .map(|l| 2 * (self.rulebooks[l.rulebook].total_pairs() * l.cin * l.cout) as u64)
            .sum()
    }

    /// The forward GEMM shapes `[m, k, n]` (rows × cin · cin × cout) of the
    /// last forward, layer by layer and tap by tap (identity taps included),
    /// appended to `out`. For benchmarking GEMM efficiency.
    pub fn last_gemm_shapes(&self, out: &mut Vec<[usize; 3]>) {
        for l in &self.layers {
            let rb = &self.rulebooks[l.rulebook];
            if rb.identity_tap().is_some() {
                out.push([rb.n_out(), l.cin, l.cout]);
            }
            for t in 0..rb.taps() {
                let n = rb.pairs(t).len();
                if n > 0 {
                    out.push([n, l.cin, l.cout]);
                }
            }
        }
    }

    /// Zeroes every parameter gradient.
    pub fn zero_grad(&mut self) {
        for p in &mut self.params {
            p.grad.fill(T::ZERO);
        }
    }

    /// Runs voxelize → backbone → head on one cloud (`[x, y, z, intensity]`
    /// in the sensor frame). Allocation-free once the buffers have grown to
    /// the largest frame seen.
    pub fn forward(&mut self, points: &[[f32; 4]]) -> HeadOutput<'_, T> {
        let timed = self.timing_enabled;
        let mut tm = Timings::default();
        let t_all = Stopwatch::start(timed);
        let mut sw = t_all;
        self.voxel_stats = self
            .voxelizer
            .voxelize(points, &mut self.sites[0], &mut self.acts[0]);
        sw.lap(&mut tm.voxelize_ns);
        let n_layers = self.layers.len();
        let mut built_subm = [usize::MAX; 16];
        for li in 0..n_layers {
            let l = &self.layers[li];
            let rb = &mut self.rulebooks[l.rulebook];
            match l.op {
                Op::Strided(geom) => {
                    let (lo, hi) = self.sites.split_at_mut(l.sites_out);
                    build_strided(&lo[l.sites_in], &geom, &mut hi[0], rb);
                }
                Op::Subm(kernel) => {
                    // A shared rulebook is built once per frame, by its first layer.
                    if !built_subm.contains(&l.rulebook) {
                        build_subm(&self.sites[l.sites_in], kernel, rb);
                        if let Some(slot) = built_subm.iter_mut().find(|s| **s == usize::MAX) {
                            *slot = l.rulebook;
                        }
                    }
                }
            }
            sw.lap(&mut tm.rulebook_ns);
            let rb = &self.rulebooks[l.rulebook];
            let (xs, ys) = self.acts.split_at_mut(li + 1);
            let y = &mut ys[0];
            // No clear: `conv_forward` writes every row (bias first), so only
            // growth is zero-filled.
            y.resize(rb.n_out() * l.cout, T::ZERO);
            let is_head = li + 1 == n_layers;
            let w = &self.params[2 * li].data;
            let bias = &self.params[2 * li + 1].data;
            // Output buffer set-up counts as scatter (it initialises the output).
            if !is_head {
                sw.lap(&mut tm.scatter_ns);
            }
            let t = if timed && !is_head {
                Some(&mut tm)
            } else {
                None
            };
            conv_forward(
                rb,
                &xs[li],
                l.cin,
                w,
                bias,
                l.cout,
                l.relu,
                y,
                &mut self.ws,
                t,
            );
            if is_head {
                sw.lap(&mut tm.head_ns);
            } else {
                // Re-sync after the conv (its own stage times are in `tm`).
                sw = Stopwatch::start(timed);
            }
        }
        let out_sites = &self.sites[self.layers[n_layers - 1].sites_out];
        self.cells.clear();
        self.cells.extend(
            out_sites
                .coords()
                .iter()
                .map(|c| [c[0] as i32, c[1] as i32]),
        );
        sw.lap(&mut tm.head_ns);
        let mut total = t_all;
        total.lap(&mut tm.total_ns);
        self.timings = tm;
        self.forward_done = true;
        self.last_output()
    }

    /// The output of the last forward pass.
    pub fn last_output(&self) -> HeadOutput<'_, T> {
        HeadOutput {
            cells: &self.cells,
            cell_size_m: self.cell_size_m,
            origin_m: self.origin_m,
            channels: self.cfg.head_channels(),
            values: &self.acts[self.layers.len()],
            heading: self.cfg.heading,
        }
    }

    /// Back-propagates `d_head` (∂loss/∂[`HeadOutput::values`], same layout)
    /// through the last forward pass, accumulating into every `Param::grad`.
    /// The weights must not have changed since that forward.
    pub fn backward(&mut self, d_head: &[T]) {
        assert!(self.forward_done, "backward called before forward");
        let n_layers = self.layers.len();
        assert_eq!(
            d_head.len(),
            self.acts[n_layers].len(),
            "d_head: {} cells × {} values expected",
            self.cells.len(),
            self.cfg.head_channels()
        );
        let timed = self.timing_enabled;
        let mut tm = Timings::default();
        let mut t_all = Stopwatch::start(timed);
        let top = &mut self.grads[n_layers];
        top.clear();
        top.extend_from_slice(d_head);
        for li in (0..n_layers).rev() {
            let l = &self.layers[li];
            let rb = &self.rulebooks[l.rulebook];
            let (gx, gy) = self.grads.split_at_mut(li + 1);
            let dx = if li > 0 {
                let dx = &mut gx[li];
                dx.clear();
                dx.resize(self.acts[li].len(), T::ZERO);
                Some(dx.as_mut_slice())
            } else {
                None
            };
            let (pw, pb) = self.params[2 * li..2 * li + 2].split_at_mut(1);
            let (pw, pb) = (&mut pw[0], &mut pb[0]);
            let t = if timed { Some(&mut tm) } else { None };
            conv_backward(
                rb,
                &self.acts[li],
                l.cin,
                &pw.data,
                l.cout,
                l.relu,
                &self.acts[li + 1],
                &mut gy[0],
                dx,
                &mut pw.grad,
                &mut pb.grad,
                &mut self.ws,
                t,
            );
        }
        t_all.lap(&mut tm.total_ns);
        self.backward_timings = tm;
    }
}
