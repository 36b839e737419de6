//! Sparse convolution on faer GEMM (forward of wide f32 layers: the fused
//! AVX-512 / AVX2 kernel in `fused`): coordinate hash, rulebooks, and the
//! gather → GEMM → scatter-add forward/backward kernels.
//!
//! Everything here is three-dimensional; a 2-D sparse convolution is a 3-D one
//! on a grid of depth 1 with a kernel of depth 1 (`[3, 3, 1]`), so a single set
//! of kernels serves both (and the height collapse to BEV is just a strided
//! convolution whose kernel covers the remaining depth).
//!
//! Coordinates are `[x, y, z]` grid indices (unsigned, inside the layer's
//! shape). Features are row-major `rows × channels` slices. Weights are
//! `[taps, cin, cout]` row-major with tap index `(kx * Ky + ky) * Kz + kz`.

pub mod conv;
mod fused;
pub mod hash;
pub mod rulebook;
pub mod scalar;
pub mod timing;

pub use conv::{ConvWorkspace, conv_backward, conv_forward};
pub use fused::{kernel_name as fused_kernel_name, set_enabled as set_fused_kernel};
pub use hash::CoordHash;
pub use rulebook::{ConvGeom, Rulebook, Sites, build_strided, build_subm};
pub use scalar::Real;
pub use timing::{Stopwatch, Timings};

#[cfg(test)]
mod tests;
