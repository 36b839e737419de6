//! Training labels of the FL phase (paper Alg. 3): perfect labels from a teacher that knows
//! the truth, and EDFL labels from the three-stage global map of the pretrained detectors,
//! brought back into each vehicle's frame; plus the student-set rule and how good the EDFL
//! labels are against the perfect ones.

use super::data::TrainFrame;
use invs_fusion::{FusedMap, Fuser, FusionConfig, Method};
use invs_geometry::{Box3d, Detection, bev_iou, iou_3d};
use invs_learning::{
    LabelRefiner, LabelStats, LearningConfig, MeasuredFrame, TruthView, edfl_labels, student_mask,
    teacher_labels,
};
use invs_perception::dataset::{PointSource, Sample};
use invs_sim::config::LidarConfig;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Per-vehicle training sets of both label kinds.
#[derive(Debug)]
pub struct LabelSets {
    /// `perfect[k]`: every training frame of vehicle k with the teacher's labels.
    pub perfect: Vec<Vec<Sample>>,
    /// `edfl[k]`: vehicle k's EDFL frames (all of them, or only those where it is a student).
    pub edfl: Vec<Vec<Sample>>,
    pub report: LabelReport,
    /// Every perfect label against its best EDFL label, in frame order.
    pub pairs: Vec<LabelPair>,
}

/// One perfect label and the EDFL label that overlaps it most in BEV, none if no EDFL label
/// overlaps it (`experiment --labels-only` writes them to `label_pairs.jsonl`): the errors
/// behind the report's rates, e.g. how far off a van's label lies in heading or length.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelPair {
    /// The vehicle (0-based) and frame the label is for; boxes in that vehicle's frame.
    pub vehicle: usize,
    pub frame: u32,
    /// The object's body type.
    pub kind: String,
    /// The object's points in the vehicle's own cloud.
    pub own_points: u32,
    pub perfect: Box3d,
    pub edfl: Option<Box3d>,
    /// BEV IoU of the two (0 without an EDFL label).
    pub bev_iou: f32,
}

/// What the labels look like (summed over vehicles and frames unless per vehicle).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LabelReport {
    pub frames_per_vehicle: u32,
    pub perfect_labels: u64,
    pub edfl_labels: u64,
    /// Boxes left out of the heatmap loss (`kd_ignore_uncertain`): EDFL's uncertain band and
    /// few-point boxes, the teacher's few-point objects.
    #[serde(default)]
    pub edfl_ignored: u64,
    #[serde(default)]
    pub perfect_ignored: u64,
    /// EDFL labels refined on the vehicle's points (`kd_refine`), left as they were for too
    /// few seed points, and left for a cluster that is no single vehicle.
    #[serde(default)]
    pub edfl_refined: u64,
    /// Of the refined, those first turned to the heading their points show
    /// (`kd_refine_reorient`).
    #[serde(default)]
    pub edfl_reoriented: u64,
    #[serde(default)]
    pub edfl_refine_few_points: u64,
    #[serde(default)]
    pub edfl_refine_not_one_object: u64,
    /// Objects whose length the vehicles' points measured (the size prior), and labels
    /// lengthened from it.
    #[serde(default)]
    pub edfl_size_prior_shapes: u64,
    #[serde(default)]
    pub edfl_lengthened: u64,
    /// Labels discovered on clusters no label explained (`kd_discover`), and those kept (a
    /// single face whose length the size prior cannot give is dropped).
    #[serde(default)]
    pub edfl_discovered: u64,
    #[serde(default)]
    pub edfl_discovered_kept: u64,
    /// Discovered clusters joined to the label of the vehicle they continue instead.
    #[serde(default)]
    pub edfl_discovered_merged: u64,
    /// Global-map objects dropped for scoring below `kd_min_score`.
    pub edfl_low_score_dropped: u64,
    /// EDFL candidates outside the vehicle's region / with too few of its points.
    pub edfl_outside_region: u64,
    pub edfl_too_few_points: u64,
    /// EDFL labels that match a perfect label (BEV IoU > 0.7) / share of all EDFL labels.
    pub edfl_matching_perfect_07: u64,
    pub edfl_label_precision_07: f64,
    /// Perfect labels covered by an EDFL label (BEV IoU > 0.7) / share of all perfect labels.
    pub edfl_label_recall_07: f64,
    /// The same at BEV IoU > 0.5.
    pub edfl_label_precision_05: f64,
    pub edfl_label_recall_05: f64,
    /// The same at 3D IoU > 0.7.
    #[serde(default)]
    pub edfl_label_precision_3d_07: f64,
    #[serde(default)]
    pub edfl_label_recall_3d_07: f64,
    /// Per body type (`sedan`, `suv`, …): the perfect labels of that type and those some EDFL
    /// label covers — where across a size gap the labels fail.
    #[serde(default)]
    pub edfl_recall_by_kind: BTreeMap<String, KindRecall>,
    /// Frames in which vehicle k is a student (its map differs from the global map).
    pub student_frames: Vec<u32>,
    /// Frames vehicle k trains on in EDFL.
    pub edfl_frames: Vec<u32>,
}

/// One body type's perfect labels and how many of them an EDFL label covers.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct KindRecall {
    pub perfect: u64,
    /// Perfect labels of that type with an EDFL label at BEV IoU > 0.5 / > 0.7 / > 0.1 (the
    /// last: found at all, however badly sized).
    pub covered_05: u64,
    pub covered_07: u64,
    #[serde(default)]
    pub covered_01: u64,
}

fn add(a: &mut LabelStats, b: LabelStats) {
    a.candidates += b.candidates;
    a.kept += b.kept;
    a.outside_region += b.outside_region;
    a.too_few_points += b.too_few_points;
    a.ignored += b.ignored;
    a.low_score += b.low_score;
    a.invalid += b.invalid;
}

/// One vehicle-frame's labels, kept for the second pass (lengths from the size prior).
struct Pending {
    k: usize,
    frame: u32,
    /// Index of its sample in `edfl[k]`, if it trains on it.
    sample: Option<usize>,
    kd: Vec<Detection>,
    /// What the label refiner measured, to be completed.
    measured: Option<MeasuredFrame>,
    teach: Vec<Detection>,
    /// Body type and own points of each perfect label.
    teach_kinds: Vec<(&'static str, u32)>,
}

/// Greedy one-to-one matches of `a` against `b` at BEV IoU > `thr`.
fn matches(a: &[Detection], b: &[Detection], thr: f32) -> u64 {
    matches_by(a, b, thr, bev_iou)
}

fn matches_by(a: &[Detection], b: &[Detection], thr: f32, iou: fn(&Box3d, &Box3d) -> f32) -> u64 {
    let mut used = vec![false; b.len()];
    let mut n = 0;
    for x in a {
        let best = b
            .iter()
            .enumerate()
            .filter(|(j, _)| !used[*j])
            .map(|(j, y)| (j, iou(&x.bbox, &y.bbox)))
            .max_by(|p, q| p.1.total_cmp(&q.1));
        if let Some((j, iou)) = best
            && iou > thr
        {
            used[j] = true;
            n += 1;
        }
    }
    n
}

/// Which label sets [`build`] makes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sets {
    /// Perfect and EDFL.
    Both,
    /// EDFL only (`perfect` comes back empty): relabelling before an FL round.
    EdflOnly,
}

/// How the EDFL labels agree with the perfect ones, summed over vehicles and frames.
#[derive(Debug, Default)]
struct Agreement {
    matched07: u64,
    matched05: u64,
    covered07: u64,
    covered05: u64,
    matched3d: u64,
    covered3d: u64,
    by_kind: BTreeMap<String, KindRecall>,
}

impl Agreement {
    fn add(&mut self, kd: &[Detection], teach: &[Detection]) {
        self.matched07 += matches(kd, teach, 0.7);
        self.matched05 += matches(kd, teach, 0.5);
        self.covered07 += matches(teach, kd, 0.7);
        self.covered05 += matches(teach, kd, 0.5);
        self.matched3d += matches_by(kd, teach, 0.7, iou_3d);
        self.covered3d += matches_by(teach, kd, 0.7, iou_3d);
    }

    /// One perfect label of body type `kind` whose best EDFL label (any of them, not
    /// one-to-one: a per-type diagnosis, not the precision/recall above) overlaps it by
    /// `best` in BEV.
    fn add_kind(&mut self, kind: &'static str, best: f32) {
        let e = self.by_kind.entry(kind.to_string()).or_default();
        e.perfect += 1;
        e.covered_05 += u64::from(best > 0.5);
        e.covered_01 += u64::from(best > 0.1);
        e.covered_07 += u64::from(best > 0.7);
    }

    /// Precision and recall into `r`, whose label counts are complete.
    fn finish(self, r: &mut LabelReport) {
        r.edfl_recall_by_kind = self.by_kind;
        let ratio = |a: u64, b: u64| if b == 0 { 0.0 } else { a as f64 / b as f64 };
        r.edfl_matching_perfect_07 = self.matched07;
        r.edfl_label_precision_07 = ratio(self.matched07, r.edfl_labels);
        r.edfl_label_precision_05 = ratio(self.matched05, r.edfl_labels);
        r.edfl_label_recall_07 = ratio(self.covered07, r.perfect_labels);
        r.edfl_label_recall_05 = ratio(self.covered05, r.perfect_labels);
        r.edfl_label_precision_3d_07 = ratio(self.matched3d, r.edfl_labels);
        r.edfl_label_recall_3d_07 = ratio(self.covered3d, r.perfect_labels);
    }
}

/// The edge's view of one frame: every vehicle's map (`d[k]`) fused with the pose it reports
/// into `global`; returns the student mask (bit k: some local box of vehicle k lies far from
/// the fused box of its cluster).
fn edge_view(
    fuser: &mut Fuser,
    map: &mut FusedMap,
    tf: &TrainFrame,
    d: &[Vec<Detection>],
    lcfg: &LearningConfig,
    global: &mut Vec<Detection>,
) -> u32 {
    fuser.begin();
    for (k, m) in tf.metas.iter().enumerate() {
        fuser.add_vehicle(k as u32, &m.reported_world_from_vehicle, &d[k]);
    }
    fuser.finish(Method::ThreeStage, map);
    global.clear();
    global.extend(map.objects().iter().map(|o| o.detection));
    student_mask(
        map,
        tf.metas
            .iter()
            .zip(d)
            .map(|(m, dk)| (&m.reported_world_from_vehicle, dk.as_slice())),
        lcfg.student_l2_threshold,
    )
}

/// Builds the label sets from the training frames and the detections the EDFL labels come from
/// (`dets[i][k]` for frame i, vehicle k: w⁰'s, or g's when relabelling). The clouds are copied
/// into the samples; the report compares the EDFL labels with the perfect ones either way.
pub fn build(
    frames: &[TrainFrame],
    dets: &[Vec<Vec<Detection>>],
    lcfg: &LearningConfig,
    fcfg: &FusionConfig,
    lidar: &LidarConfig,
    sets: Sets,
) -> anyhow::Result<LabelSets> {
    let sensor_height_m = lidar.mount_height_m as f32;
    let k_n = frames.first().map_or(0, |f| f.clouds.len());
    let mut fuser = Fuser::new(fcfg)?;
    let mut map = FusedMap::new();
    let edfl_p = lcfg.edfl();
    // Measured over every frame first, so that the size prior knows the whole phase.
    let mut refiner = LabelRefiner::new(
        lcfg,
        sensor_height_m,
        lidar.horizontal_center_deg,
        lidar.horizontal_fov_deg,
    );
    let mut pending: Vec<Pending> = Vec::new();
    let teacher_p = lcfg.teacher();
    let mut report = LabelReport {
        frames_per_vehicle: frames.len() as u32,
        student_frames: vec![0; k_n],
        edfl_frames: vec![0; k_n],
        ..Default::default()
    };
    let mut edfl_stats = LabelStats::default();
    let mut agreement = Agreement::default();
    let mut perfect: Vec<Vec<Sample>> = (0..k_n).map(|_| Vec::new()).collect();
    let mut edfl: Vec<Vec<Sample>> = (0..k_n).map(|_| Vec::new()).collect();
    let mut global = Vec::new();
    for (i, tf) in frames.iter().enumerate() {
        let students = edge_view(&mut fuser, &mut map, tf, &dets[i], lcfg, &mut global);
        report.edfl_low_score_dropped += global
            .iter()
            .filter(|d| d.score.is_nan() || d.score < lcfg.kd_min_score)
            .count() as u64;
        let is_student = |k: usize| students & (1 << k) != 0;

        for (k, cloud) in tf.clouds.iter().enumerate() {
            let meta = &tf.metas[k];
            let (mut teach, mut teach_ignore) = (Vec::new(), Vec::new());
            // One object at a time, so that each label keeps its body type for the report.
            let mut teach_kinds = Vec::new();
            for o in &meta.objects {
                let before = teach.len();
                let view = TruthView {
                    vehicle_box: o.vehicle_box,
                    own_points: o.points,
                    fleet_seen: !o.seen_by.is_empty(),
                };
                teacher_labels([view], &teacher_p, &mut teach, &mut teach_ignore);
                teach_kinds.extend((before..teach.len()).map(|_| (o.kind.name(), o.points)));
            }
            let (mut kd, mut kd_ignore) = (Vec::new(), Vec::new());
            add(
                &mut edfl_stats,
                edfl_labels(
                    &global,
                    &meta.reported_world_from_vehicle,
                    cloud,
                    &edfl_p,
                    &mut kd,
                    &mut kd_ignore,
                ),
            );
            let measured = refiner.as_mut().map(|r| r.measure(&mut kd, cloud));
            report.perfect_labels += teach.len() as u64;
            report.edfl_ignored += kd_ignore.len() as u64;
            report.perfect_ignored += teach_ignore.len() as u64;
            if is_student(k) {
                report.student_frames[k] += 1;
            }
            let id = format!("vehicle_{k}/{:06}", tf.frame);
            let use_edfl = is_student(k) || !lcfg.students_only;
            pending.push(Pending {
                k,
                frame: tf.frame,
                sample: use_edfl.then_some(edfl[k].len()),
                kd: kd.clone(),
                measured,
                teach: teach.clone(),
                teach_kinds,
            });
            if use_edfl {
                report.edfl_frames[k] += 1;
                edfl[k].push(Sample {
                    id: id.clone(),
                    frame: tf.frame,
                    points: PointSource::Memory(cloud.clone()),
                    sensor_height_m,
                    boxes: kd.iter().map(|x| x.bbox).collect(),
                    ignore: kd_ignore,
                });
            }
            if sets == Sets::EdflOnly {
                continue;
            }
            perfect[k].push(Sample {
                id,
                frame: tf.frame,
                points: PointSource::Memory(cloud.clone()),
                sensor_height_m,
                boxes: teach.iter().map(|x| x.bbox).collect(),
                ignore: teach_ignore,
            });
        }
    }
    let mut pairs = Vec::with_capacity(report.perfect_labels as usize);
    // Second pass: the lengths no point measured, from the lengths the fleet measured.
    for p in &mut pending {
        if let (Some(r), Some(m)) = (refiner.as_mut(), &p.measured) {
            let mut ignore = Vec::new();
            r.complete(&mut p.kd, m, &mut ignore);
            report.edfl_ignored += ignore.len() as u64;
            if let Some(i) = p.sample {
                edfl[p.k][i].boxes = p.kd.iter().map(|x| x.bbox).collect();
                edfl[p.k][i].ignore.extend(ignore);
            }
        }
        report.edfl_labels += p.kd.len() as u64;
        agreement.add(&p.kd, &p.teach);
        for (t, &(kind, own_points)) in p.teach.iter().zip(&p.teach_kinds) {
            let best =
                p.kd.iter()
                    .map(|x| (bev_iou(&t.bbox, &x.bbox), x.bbox))
                    .filter(|(iou, _)| *iou > 0.0)
                    .max_by(|a, b| a.0.total_cmp(&b.0));
            let iou = best.map_or(0.0, |b| b.0);
            agreement.add_kind(kind, iou);
            pairs.push(LabelPair {
                vehicle: p.k,
                frame: p.frame,
                kind: kind.to_string(),
                own_points,
                perfect: t.bbox,
                edfl: best.map(|b| b.1),
                bev_iou: iou,
            });
        }
    }
    if let Some(r) = &refiner {
        let st = r.stats;
        tracing::info!(?st, "labels refined on the vehicles' points");
        report.edfl_size_prior_shapes = r.prior().len() as u64;
        report.edfl_refined = st.refine.refined as u64;
        report.edfl_reoriented = st.refine.reoriented as u64;
        report.edfl_refine_few_points = st.refine.few_points as u64;
        report.edfl_refine_not_one_object = st.refine.not_one_object as u64;
        report.edfl_lengthened = st.lengthened as u64;
        report.edfl_discovered = st.discovered as u64;
        report.edfl_discovered_kept = st.discovered_kept as u64;
        report.edfl_discovered_merged = st.discovered_merged as u64;
    }
    report.edfl_outside_region = edfl_stats.outside_region as u64;
    report.edfl_too_few_points = edfl_stats.too_few_points as u64;
    agreement.finish(&mut report);
    Ok(LabelSets {
        perfect,
        edfl,
        report,
        pairs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    fn det(x: f32, y: f32) -> Detection {
        Detection::new(
            Box3d::new(Vec3::new(x, y, -1.5), Vec3::new(4.5, 1.8, 1.5), 0.0),
            0.9,
        )
    }

    #[test]
    fn matches_are_one_to_one() {
        let truth = [det(10.0, 0.0), det(20.0, 0.0)];
        // Two labels on the first car, one slightly off the second, one on nothing.
        let labels = [
            det(10.0, 0.0),
            det(10.05, 0.0),
            det(20.1, 0.0),
            det(40.0, 5.0),
        ];
        assert_eq!(matches(&labels, &truth, 0.7), 2);
        assert_eq!(matches(&truth, &labels, 0.7), 2);
        assert_eq!(matches_by(&labels, &truth, 0.7, iou_3d), 2);
        assert_eq!(matches(&labels[3..], &truth, 0.1), 0);
    }

    /// The student mask gives the verdicts of the rule as it was written here before it moved
    /// to `invs_learning::student_mask` (every clustered member against its fused box), on
    /// random frames of five vehicles: the EDFL training sets cannot change.
    #[test]
    fn the_student_mask_agrees_with_the_member_rule() {
        use invs_fusion::Assignment;
        use invs_geometry::Pose;
        use invs_learning::box_l2_diff;
        use invs_sim::lidar::splitmix64;
        let mut state = 11u64;
        let mut u = |lo: f32, hi: f32| {
            state = splitmix64(state);
            lo + (hi - lo) * ((state >> 40) as f32 / (1u64 << 24) as f32)
        };
        let mut fuser = Fuser::new(&FusionConfig::default()).unwrap();
        let mut map = FusedMap::new();
        let (mut students_seen, mut frames) = (0, 0);
        for _ in 0..200 {
            let poses: Vec<Pose> = (0..5)
                .map(|_| {
                    Pose::new(
                        u(-5.0, 5.0) as f64,
                        u(-5.0, 5.0) as f64,
                        2.5,
                        u(-0.2, 0.2) as f64,
                    )
                })
                .collect();
            let dets: Vec<Vec<Detection>> = (0..5)
                .map(|_| {
                    (0..(u(0.0, 6.0) as usize))
                        .map(|_| {
                            let b = Box3d::new(
                                Vec3::new(u(0.0, 30.0), u(-3.0, 3.0), u(-2.0, -1.5)),
                                Vec3::new(u(3.8, 5.0), u(1.7, 2.1), u(1.4, 1.8)),
                                u(-0.3, 0.3),
                            );
                            Detection::new(b, u(0.2, 0.95))
                        })
                        .collect()
                })
                .collect();
            fuser.begin();
            for k in 0..5 {
                fuser.add_vehicle(k as u32, &poses[k], &dets[k]);
            }
            fuser.finish(Method::ThreeStage, &mut map);
            let mut old = [false; 5];
            for (k, dk) in dets.iter().enumerate() {
                for (n, a) in map.assignments(k).iter().enumerate() {
                    if let Assignment::Clustered { fused: Some(j), .. } = a {
                        let l = poses[k].transform_box(&dk[n].bbox);
                        let f = map.objects()[*j as usize].detection.bbox;
                        old[k] |= box_l2_diff(&l, &f) > 0.5;
                    }
                }
            }
            let mask = student_mask(
                &map,
                poses.iter().zip(dets.iter().map(|d| d.as_slice())),
                0.5,
            );
            for (k, &o) in old.iter().enumerate() {
                assert_eq!(mask & (1 << k) != 0, o, "vehicle {k}");
            }
            students_seen += mask.count_ones();
            frames += 1;
        }
        assert!(
            students_seen > 20 && students_seen < 5 * frames,
            "{students_seen}"
        );
    }
}
