//! The paper's breakdown bins (DESIGN.md §8) and the per-vehicle truth rule.
//!
//! - distance to the evaluating vehicle: SR < 20 m ≤ MR < 40 m ≤ LR;
//! - visibility v = points / points unoccluded: NO v ≥ 0.7, PO 0.3 ≤ v < 0.7, LO v < 0.3;
//! - density: a frame is HD when some object in it is seen (≥ 5 points) by ≥ 3 intelligent
//!   vehicles, else LD.
//!
//! Truth for vehicle k in frame t: every object of its metadata (centre in k's detection
//! region); it counts when at least one intelligent vehicle has ≥ 5 points on it
//! ([`ObjectView::fleet_seen`]), so fusion is credited for objects k could not see itself. Objects
//! nobody saw, and objects outside the bin, are ignored truth: a detection matched to one is
//! neither TP nor FP. For the distance bins a detection that matches nothing is dropped (not a
//! FP) when its own distance lies outside the bin; visibility is unknown for a detection, so in
//! the NO/PO/LO bins an unmatched detection is a FP. LD/HD select whole frames.

use crate::ap::{ApResult, EvalFrame, IouKind, average_precision};
use invs_dataset::truth::{ObjectView, VehicleFrameMeta};
use invs_geometry::{Box3d, Detection};
use serde::{Deserialize, Serialize};

/// Breakdown bins; `All` is no breakdown.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum Bin {
    All,
    Sr,
    Mr,
    Lr,
    No,
    Po,
    Lo,
    Ld,
    Hd,
}

/// Short range ends here (m).
pub const SR_MAX_M: f32 = 20.0;
/// Middle range ends here (m).
pub const MR_MAX_M: f32 = 40.0;
/// Visibility at or above which an object is not occluded.
pub const NO_MIN_VIS: f32 = 0.7;
/// Visibility below which an object is largely occluded.
pub const LO_MAX_VIS: f32 = 0.3;
/// Intelligent vehicles that must see one object for its frame to be high-density.
pub const HD_MIN_VIEWERS: usize = 3;

impl Bin {
    /// The paper's eight breakdown bins, in the order of its radar figure.
    pub const BREAKDOWN: [Bin; 8] = [
        Bin::Sr,
        Bin::Mr,
        Bin::Lr,
        Bin::No,
        Bin::Po,
        Bin::Lo,
        Bin::Ld,
        Bin::Hd,
    ];

    /// No breakdown, then [`Bin::BREAKDOWN`].
    pub const ALL: [Bin; 9] = {
        let mut all = [Bin::All; 9];
        let mut i = 0;
        while i < Bin::BREAKDOWN.len() {
            all[i + 1] = Bin::BREAKDOWN[i];
            i += 1;
        }
        all
    };

    pub fn name(self) -> &'static str {
        match self {
            Bin::All => "all",
            Bin::Sr => "SR",
            Bin::Mr => "MR",
            Bin::Lr => "LR",
            Bin::No => "NO",
            Bin::Po => "PO",
            Bin::Lo => "LO",
            Bin::Ld => "LD",
            Bin::Hd => "HD",
        }
    }

    fn distance_ok(self, d: f32) -> Option<bool> {
        match self {
            Bin::Sr => Some(d < SR_MAX_M),
            Bin::Mr => Some((SR_MAX_M..MR_MAX_M).contains(&d)),
            Bin::Lr => Some(d >= MR_MAX_M),
            _ => None,
        }
    }

    fn visibility_ok(self, v: f32) -> Option<bool> {
        match self {
            Bin::No => Some(v >= NO_MIN_VIS),
            Bin::Po => Some((LO_MAX_VIS..NO_MIN_VIS).contains(&v)),
            Bin::Lo => Some(v < LO_MAX_VIS),
            _ => None,
        }
    }
}

/// One truth object for one vehicle, as scoring needs it (the simulator's full record is
/// [`ObjectView`]; this one is also built from bare label boxes and from the live wire, which
/// know less — see `invs_dataset::truth` for why both exist).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthObject {
    /// In the evaluating vehicle's frame.
    pub bbox: Box3d,
    pub distance_m: f32,
    pub visibility: f32,
    /// Counts as truth (some intelligent vehicle has ≥ 5 points on it).
    pub counts: bool,
}

impl TruthObject {
    /// The simulator's view of the object, under the per-vehicle truth rule.
    pub fn from_view(o: &ObjectView) -> Self {
        TruthObject {
            bbox: o.vehicle_box,
            distance_m: o.distance_m,
            visibility: o.visibility,
            counts: o.fleet_seen(),
        }
    }
}

/// Truth and detections of one vehicle in one frame, in that vehicle's frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VehicleFrame {
    pub frame: u32,
    pub vehicle: u32,
    pub truth: Vec<TruthObject>,
    pub dets: Vec<Detection>,
    /// High-density frame (see the module docs).
    pub dense: bool,
}

/// BEV distance of a box centre from the vehicle's origin.
pub fn bev_distance_m(b: &Box3d) -> f32 {
    b.center_m.x.hypot(b.center_m.y)
}

impl VehicleFrame {
    /// Truth from the simulator's metadata; `dense` from the same metadata (objects in this
    /// vehicle's region — pass [`frame_is_dense`] over all vehicles' metadata for the frame-wide
    /// rule).
    pub fn from_meta(meta: &VehicleFrameMeta, dets: Vec<Detection>) -> Self {
        VehicleFrame {
            frame: meta.frame,
            vehicle: meta.vehicle_index,
            truth: meta.objects.iter().map(TruthObject::from_view).collect(),
            dets,
            dense: frame_is_dense(std::slice::from_ref(meta)),
        }
    }

    /// Truth from label boxes only (no metadata): every box counts; distance from the box;
    /// visibility unknown (treated as 1), so only the `All` and distance bins are meaningful.
    pub fn from_boxes(frame: u32, vehicle: u32, gt: &[Box3d], dets: Vec<Detection>) -> Self {
        VehicleFrame {
            frame,
            vehicle,
            truth: gt
                .iter()
                .map(|b| TruthObject {
                    bbox: *b,
                    distance_m: bev_distance_m(b),
                    visibility: 1.0,
                    counts: true,
                })
                .collect(),
            dets,
            dense: false,
        }
    }

    /// This frame's truth and detections with the bin's ignore flags; `None` when the bin
    /// excludes the whole frame (LD/HD).
    pub fn to_eval_frame(&self, bin: Bin) -> Option<EvalFrame> {
        match bin {
            Bin::Ld if self.dense => return None,
            Bin::Hd if !self.dense => return None,
            _ => {}
        }
        let gt = self.truth.iter().map(|t| t.bbox).collect();
        let gt_ignore = self
            .truth
            .iter()
            .map(|t| {
                let in_bin = bin
                    .distance_ok(t.distance_m)
                    .or(bin.visibility_ok(t.visibility))
                    .unwrap_or(true);
                !t.counts || !in_bin
            })
            .collect();
        let det_ignore = self
            .dets
            .iter()
            .map(|d| {
                bin.distance_ok(bev_distance_m(&d.bbox))
                    .is_some_and(|ok| !ok)
            })
            .collect();
        Some(EvalFrame {
            gt,
            gt_ignore,
            dets: self.dets.clone(),
            det_ignore,
        })
    }
}

/// The frame-wide density rule over the metadata of every vehicle for one frame.
pub fn frame_is_dense(metas: &[VehicleFrameMeta]) -> bool {
    metas
        .iter()
        .flat_map(|m| &m.objects)
        .any(|o| o.seen_by.len() >= HD_MIN_VIEWERS)
}

/// AP_BEV and AP_3D (R40) of one set of frames in one bin, and the counts behind them — the
/// figure the experiment's `results.json` and the live report give per scheme and vehicle.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ApPair {
    pub bev_r40: Option<f64>,
    #[serde(rename = "3d_r40")]
    pub three_d_r40: Option<f64>,
    pub num_gt: usize,
    pub num_det: usize,
    pub tp_bev: usize,
    pub tp_3d: usize,
}

impl ApPair {
    /// [`evaluate_bin`] in BEV and 3D.
    pub fn of(frames: &[VehicleFrame], bin: Bin, iou_threshold: f32) -> Self {
        let b = evaluate_bin(frames, bin, IouKind::Bev, iou_threshold);
        let t = evaluate_bin(frames, bin, IouKind::ThreeD, iou_threshold);
        ApPair {
            bev_r40: b.r40,
            three_d_r40: t.r40,
            num_gt: b.num_gt,
            num_det: b.num_det,
            tp_bev: b.tp,
            tp_3d: t.tp,
        }
    }
}

/// AP of `frames` (any mix of vehicles: pooling them is the "all vehicles" figure) in `bin`.
pub fn evaluate_bin(
    frames: &[VehicleFrame],
    bin: Bin,
    kind: IouKind,
    iou_threshold: f32,
) -> ApResult {
    let eval: Vec<EvalFrame> = frames.iter().filter_map(|f| f.to_eval_frame(bin)).collect();
    average_precision(&eval, kind, iou_threshold)
}

/// BEV and 3D AP of one bin.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BinReport {
    pub bev: ApResult,
    #[serde(rename = "3d")]
    pub three_d: ApResult,
}

/// Every bin, BEV and 3D, at one threshold.
pub fn evaluate_all_bins(frames: &[VehicleFrame], iou_threshold: f32) -> Vec<(Bin, BinReport)> {
    Bin::ALL
        .iter()
        .map(|&b| {
            (
                b,
                BinReport {
                    bev: evaluate_bin(frames, b, IouKind::Bev, iou_threshold),
                    three_d: evaluate_bin(frames, b, IouKind::ThreeD, iou_threshold),
                },
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;
    use invs_dataset::truth::{VehicleKind, Viewers};
    use invs_geometry::Pose;

    fn view(id: u32, x: f32, vis: f32, seen_by: Vec<u32>) -> ObjectView {
        ObjectView {
            id,
            kind: VehicleKind::Sedan,
            vehicle_box: Box3d::new(Vec3::new(x, 0.0, -1.7), Vec3::new(4.5, 1.8, 1.6), 0.0),
            points: 100,
            points_unoccluded: 100,
            distance_m: x,
            visibility: vis,
            seen_by: seen_by.into_iter().collect::<Viewers>(),
        }
    }

    fn meta(objects: Vec<ObjectView>) -> VehicleFrameMeta {
        VehicleFrameMeta {
            frame: 0,
            vehicle_index: 0,
            object_id: 99,
            world_from_vehicle: Pose::IDENTITY,
            reported_world_from_vehicle: Pose::IDENTITY,
            objects,
        }
    }

    #[test]
    fn bins_select_truth_and_unseen_truth_is_ignored() {
        let m = meta(vec![
            view(1, 10.0, 0.9, vec![0]),
            view(2, 30.0, 0.5, vec![1]),
            view(3, 50.0, 0.1, vec![0, 1]),
            view(4, 15.0, 0.0, vec![]), // nobody saw it
        ]);
        // Detect 1 and 3 perfectly, plus the unseen 4 (dropped, not FP), plus a FP at 25 m.
        let dets = vec![
            Detection::new(m.objects[0].vehicle_box, 0.9),
            Detection::new(m.objects[2].vehicle_box, 0.8),
            Detection::new(m.objects[3].vehicle_box, 0.7),
            Detection::new(
                Box3d::new(Vec3::new(25.0, 10.0, -1.7), Vec3::new(4.5, 1.8, 1.6), 0.0),
                0.6,
            ),
        ];
        let vf = VehicleFrame::from_meta(&m, dets);
        assert!(!vf.dense);
        let r = |b| evaluate_bin(std::slice::from_ref(&vf), b, IouKind::ThreeD, 0.7);
        let all = r(Bin::All);
        assert_eq!((all.num_gt, all.tp, all.fp), (3, 2, 1));
        // SR: truth 1 only; the 25 m FP is outside SR → dropped; the 50 m TP is on ignored truth.
        let sr = r(Bin::Sr);
        assert_eq!((sr.num_gt, sr.tp, sr.fp, sr.r40), (1, 1, 0, Some(1.0)));
        let mr = r(Bin::Mr);
        assert_eq!((mr.num_gt, mr.tp, mr.fp, mr.r40), (1, 0, 1, Some(0.0)));
        let lr = r(Bin::Lr);
        assert_eq!((lr.num_gt, lr.tp, lr.fp), (1, 1, 0));
        // LO: truth 3 only; the FP counts (visibility of a detection is unknown).
        let lo = r(Bin::Lo);
        assert_eq!((lo.num_gt, lo.tp, lo.fp), (1, 1, 1));
        assert_eq!(r(Bin::No).num_gt, 1);
        assert_eq!(r(Bin::Po).num_gt, 1);
        assert_eq!(r(Bin::Ld).num_gt, 3);
        assert_eq!(r(Bin::Hd).num_gt, 0);
    }

    #[test]
    fn all_is_no_breakdown_then_the_paper_bins() {
        assert_eq!(Bin::ALL[0], Bin::All);
        assert_eq!(Bin::ALL[1..], Bin::BREAKDOWN);
        let names: Vec<&str> = Bin::BREAKDOWN.iter().map(|b| b.name()).collect();
        assert_eq!(names, ["SR", "MR", "LR", "NO", "PO", "LO", "LD", "HD"]);
    }

    #[test]
    fn ap_pair_is_bev_and_3d_of_one_bin() {
        let m = meta(vec![
            view(1, 10.0, 0.9, vec![0]),
            view(2, 30.0, 0.5, vec![0]),
        ]);
        let vf = VehicleFrame::from_meta(&m, vec![Detection::new(m.objects[0].vehicle_box, 0.9)]);
        let p = ApPair::of(std::slice::from_ref(&vf), Bin::All, 0.7);
        assert_eq!((p.num_gt, p.num_det, p.tp_bev, p.tp_3d), (2, 1, 1, 1));
        assert_eq!(p.bev_r40, Some(0.5));
        assert_eq!(p.three_d_r40, Some(0.5));
        let sr = ApPair::of(&[vf], Bin::Sr, 0.7);
        assert_eq!((sr.num_gt, sr.bev_r40), (1, Some(1.0)));
    }

    #[test]
    fn density_needs_three_viewers() {
        assert!(!frame_is_dense(&[meta(vec![view(
            1,
            10.0,
            1.0,
            vec![0, 1]
        )])]));
        assert!(frame_is_dense(&[meta(vec![view(
            1,
            10.0,
            1.0,
            vec![0, 1, 2]
        )])]));
    }
}
