//! A vehicle's EDFL labels on its own points, frame after frame: the refinement
//! ([`crate::refine`]), the discovery ([`crate::discover`]) and the size prior they share.

use crate::config::LearningConfig;
use crate::discover::{DiscoverParams, DiscoverScratch, discover_labels};
use crate::kd::DetectionRegion;
use crate::refine::{
    RefineParams, RefineScratch, RefineStats, SizePrior, complete_length, refine_labels,
};
use invs_geometry::{Box3d, Detection};

/// The labels of one frame after [`LabelRefiner::measure`]: which lengths the points
/// measured, and where the discovered labels begin.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MeasuredFrame {
    pub length_observed: Vec<bool>,
    pub first_discovered: usize,
    /// Candidate clusters the discovery made no label of (`kd_discover_ignore`).
    pub rejected: Vec<Box3d>,
}

/// What a [`LabelRefiner`] did, summed over its frames.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RefinerStats {
    pub refine: RefineStats,
    /// Labels discovered, and those kept by [`LabelRefiner::complete`].
    pub discovered: u32,
    pub discovered_kept: u32,
    /// Discovered clusters joined to the label of the vehicle they continue.
    pub discovered_merged: u32,
    /// Labels lengthened from the size prior.
    pub lengthened: u32,
    /// Boxes left out of the heatmap loss (`kd_discover_ignore`): candidate clusters that
    /// became no label, and discovered faces the prior could not lengthen.
    pub ignored: u32,
}

/// A vehicle's labels on its own points, frame after frame: refinement, discovery and the
/// size prior they share. Every frame is measured before any is completed, so the prior knows
/// the whole training phase: the offline experiment's prior is the fleet's (one refiner for
/// all vehicles), a live vehicle's its own (invs-learner's `refine_samples`, on its training
/// thread).
#[derive(Debug)]
pub struct LabelRefiner {
    refine: Option<RefineParams>,
    discover: Option<DiscoverParams>,
    region: DetectionRegion,
    sensor_height_m: f32,
    prior: SizePrior,
    refine_scratch: RefineScratch,
    scratch: DiscoverScratch,
    pub stats: RefinerStats,
}

impl LabelRefiner {
    /// From `[learning]`, for a sensor `sensor_height_m` above the road whose horizontal field
    /// of view is `fov_deg` wide around `fov_center_deg`; `None` when `kd_refine` and
    /// `kd_discover` are both off.
    pub fn new(
        lcfg: &LearningConfig,
        sensor_height_m: f32,
        fov_center_deg: f64,
        fov_deg: f64,
    ) -> Option<Self> {
        let refine = lcfg.refine(fov_center_deg, fov_deg);
        let discover = lcfg.discover(fov_center_deg, fov_deg);
        (refine.is_some() || discover.is_some()).then(|| Self {
            refine,
            discover,
            region: lcfg.region(),
            sensor_height_m,
            prior: SizePrior::default(),
            refine_scratch: RefineScratch::default(),
            scratch: DiscoverScratch::default(),
            stats: RefinerStats::default(),
        })
    }

    pub fn prior(&self) -> &SizePrior {
        &self.prior
    }

    /// Refines `labels` on `points` and appends the discovered ones; the lengths the points
    /// measured join the size prior.
    pub fn measure(&mut self, labels: &mut Vec<Detection>, points: &[[f32; 4]]) -> MeasuredFrame {
        let mut observed = Vec::with_capacity(labels.len());
        if let Some(rp) = &self.refine {
            let s = refine_labels(
                labels,
                points,
                self.sensor_height_m,
                rp,
                &mut self.refine_scratch,
                &mut observed,
            );
            self.stats.refine.add(s);
        }
        observed.resize(labels.len(), false);
        let first_discovered = labels.len();
        let mut rejected = Vec::new();
        if let Some(dp) = &self.discover {
            let found = discover_labels(
                points,
                labels,
                self.sensor_height_m,
                &self.region,
                dp,
                &mut self.scratch,
                &mut observed,
                &mut rejected,
            );
            self.stats.discovered += found.added;
            self.stats.discovered_merged += found.merged;
        }
        for (d, _) in labels.iter().zip(&observed).filter(|(_, o)| **o) {
            self.prior.observe(&d.bbox);
        }
        MeasuredFrame {
            length_observed: observed,
            first_discovered,
            rejected,
        }
    }

    /// Lengthens from the size prior the labels of `labels` (as [`Self::measure`] left them)
    /// whose length no point measured; drops a discovered face the prior cannot lengthen. With
    /// `kd_discover_ignore`, the dropped faces and the clusters `f` rejected go to `ignore`.
    pub fn complete(
        &mut self,
        labels: &mut Vec<Detection>,
        f: &MeasuredFrame,
        ignore: &mut Vec<Box3d>,
    ) {
        let keep_ignored = self.discover.is_some_and(|d| d.ignore_rejected);
        let before = ignore.len();
        // Empty unless `kd_discover_ignore` (the discovery fills it only then).
        ignore.extend_from_slice(&f.rejected);
        let mut i = 0;
        labels.retain_mut(|d| {
            let observed = f.length_observed.get(i).copied().unwrap_or(true);
            let discovered = i >= f.first_discovered;
            i += 1;
            if observed {
                self.stats.discovered_kept += discovered as u32;
                return true;
            }
            match self.prior.length_for(&d.bbox) {
                Some(l) => {
                    let b = complete_length(&d.bbox, l);
                    self.stats.lengthened += (b != d.bbox) as u32;
                    d.bbox = b;
                    self.stats.discovered_kept += discovered as u32;
                    true
                }
                // A discovered face whose length nobody measured is no box.
                None => {
                    if discovered && keep_ignored {
                        ignore.push(d.bbox);
                    }
                    !discovered
                }
            }
        });
        self.stats.ignored += (ignore.len() - before) as u32;
    }
}
