//! Per-stage wall-time accounting that costs nothing when disabled.

use std::time::Instant;

/// Nanoseconds spent per stage during the last forward (or backward) pass.
/// All zero unless timing was enabled.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Timings {
    pub voxelize_ns: u64,
    pub rulebook_ns: u64,
    pub gather_ns: u64,
    pub gemm_ns: u64,
    /// Scatter-add plus the bias/ReLU epilogue (and the ReLU mask in backward).
    pub scatter_ns: u64,
    /// The head layer (its GEMM is counted here, not in `gemm_ns`).
    pub head_ns: u64,
    pub total_ns: u64,
}

impl Timings {
    /// Sum of the stage fields (should be close to `total_ns`).
    pub fn stages_sum_ns(&self) -> u64 {
        self.voxelize_ns
            + self.rulebook_ns
            + self.gather_ns
            + self.gemm_ns
            + self.scatter_ns
            + self.head_ns
    }
}

/// Optional start time: `Stopwatch::start(false)` reads no clock.
#[derive(Debug, Clone, Copy)]
pub struct Stopwatch(Option<Instant>);

impl Stopwatch {
    #[inline]
    pub fn start(enabled: bool) -> Self {
        Stopwatch(if enabled { Some(Instant::now()) } else { None })
    }

    /// Adds the time since the last lap to `acc` and restarts.
    #[inline]
    pub fn lap(&mut self, acc: &mut u64) {
        if let Some(t0) = self.0 {
            let now = Instant::now();
            *acc += now.duration_since(t0).as_nanos() as u64;
            self.0 = Some(now);
        }
    }
}
