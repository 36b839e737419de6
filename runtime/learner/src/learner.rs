//! A vehicle's side of federated learning (paper Alg. 2 and 3), without iceoryx2:
//!
//! - [`Learner`] keeps every `train_every_nth_frame`-th cloud of the training phase in buffers
//!   allocated at start-up (the 20 Hz loop only copies into them) and labels it: `perfect` from
//!   the world's teacher list of that frame, `edfl` from the edge's global map of that frame
//!   brought back into the vehicle's frame (kept where the vehicle has more than
//!   `kd_min_points` points in the box grown by `kd_margin_m`); whether the vehicle is a
//!   student in that frame is the edge's verdict (`MapHeader::student_mask`).
//! - [`TrainWorker`] trains E local epochs from the broadcast global model on a thread of its
//!   own, so the vehicle's loop stays responsive (signals, broadcasts) while it trains; it
//!   hands back the encoded upload w_k.

use invs_geometry::{Box3d, Detection, Pose};
use invs_learning::local::LocalTrainer;
use invs_learning::{
    GlobalModel, KdMode, LabelRefiner, LearningConfig, Manifest, RefinerStats, TruthView,
    edfl_labels, teacher_labels, wire,
};
use invs_msgs::{FrameHeader, GLOBAL_MAP_CAPACITY, GlobalMap, MapHeader, TeacherList};
use invs_perception::config::TrainConfig;
use invs_perception::dataset::{PointSource, Sample};
use invs_perception::{Network, NetworkConfig};
use std::sync::Arc;

/// One kept training frame.
#[derive(Debug)]
struct KeptFrame {
    seq: u64,
    scenario_frame: u32,
    /// The pose the vehicle reported with the cloud (what the edge fused with).
    world_from_vehicle: Pose,
    points: Vec<[f32; 4]>,
    labels: Vec<Box3d>,
    /// Boxes the label rule is unsure of (left out of the heatmap loss).
    ignore: Vec<Box3d>,
    labelled: bool,
    student: bool,
}

/// What the learner kept and labelled.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct LearnerStats {
    /// Training frames of the schedule (every n-th of the training phase).
    pub scheduled_frames: u32,
    pub kept_frames: u32,
    pub labelled_frames: u32,
    pub labels: u64,
    pub student_frames: u32,
    /// Training frames that found every buffer in use (more frames than the schedule said).
    pub dropped_frames: u32,
}

impl LearnerStats {
    /// Scheduled training frames whose cloud never reached the learner.
    pub fn lost_frames(&self) -> u32 {
        self.scheduled_frames.saturating_sub(self.kept_frames)
    }

    /// Kept training frames that never got their labels.
    pub fn unlabelled_frames(&self) -> u32 {
        self.kept_frames.saturating_sub(self.labelled_frames)
    }
}

/// Labels (teacher lists, global maps) that arrived before the cloud of their frame, a few
/// frames deep, in buffers allocated at start-up.
struct Pending<T: Copy> {
    slots: Vec<(Option<u64>, Box<T>)>,
    next: usize,
}

impl<T: Copy> Pending<T> {
    const DEPTH: usize = 4;

    fn new(empty: impl Fn() -> Box<T>) -> Self {
        Self {
            slots: (0..Self::DEPTH).map(|_| (None, empty())).collect(),
            next: 0,
        }
    }

    /// No slots: for the label kind this learner's KD mode never receives.
    fn none() -> Self {
        Self {
            slots: Vec::new(),
            next: 0,
        }
    }

    fn store(&mut self, seq: u64, write: impl FnOnce(&mut T)) {
        let Some(slot) = self.slots.get_mut(self.next) else {
            return;
        };
        slot.0 = Some(seq);
        write(&mut slot.1);
        self.next = (self.next + 1) % self.slots.len();
    }

    /// The stored value of frame `seq`, handed out once.
    fn take(&mut self, seq: u64) -> Option<&T> {
        let slot = self.slots.iter_mut().find(|s| s.0 == Some(seq))?;
        slot.0 = None;
        Some(&*slot.1)
    }
}

/// A global map kept for a cloud still queued, with the edge's student verdict of its frame.
#[derive(Clone, Copy)]
struct MapLabel {
    student: bool,
    map: GlobalMap,
}

/// Keeps and labels the training frames of one vehicle.
pub struct Learner {
    cfg: LearningConfig,
    vehicle: u32,
    frames: Vec<KeptFrame>,
    used: usize,
    collecting: bool,
    /// Teacher lists and maps that arrived before their cloud was kept.
    teachers: Pending<TeacherList>,
    maps: Pending<MapLabel>,
    global: Vec<Detection>,
    scratch: Vec<Detection>,
    pub stats: LearnerStats,
}

/// Number of training frames the schedule keeps of a scenario of `frames` frames.
pub fn training_frames(cfg: &LearningConfig, frames: u32) -> usize {
    (0..cfg.train_frames_end.min(frames))
        .filter(|&f| cfg.is_training_frame(f))
        .count()
}

impl Learner {
    /// Buffers for every training frame of the schedule, each for `max_points` points (the
    /// LiDAR's rays); reserved, not touched, so unused capacity costs no memory.
    pub fn new(
        cfg: &LearningConfig,
        vehicle: u32,
        scenario_frames: u32,
        max_points: usize,
    ) -> Self {
        let n = training_frames(cfg, scenario_frames);
        let frames = (0..n)
            .map(|_| KeptFrame {
                seq: 0,
                scenario_frame: 0,
                world_from_vehicle: Pose::IDENTITY,
                points: Vec::with_capacity(max_points),
                labels: Vec::with_capacity(GLOBAL_MAP_CAPACITY),
                // Only the ignore rule fills it; reserved so labelling never allocates.
                ignore: Vec::with_capacity(if cfg.kd_ignore_uncertain {
                    GLOBAL_MAP_CAPACITY
                } else {
                    0
                }),
                labelled: false,
                student: false,
            })
            .collect();
        let (teachers, maps) = match cfg.kd_mode {
            KdMode::Perfect => (Pending::new(empty_teacher), Pending::none()),
            KdMode::Edfl => (
                Pending::none(),
                Pending::new(|| {
                    Box::new(MapLabel {
                        student: false,
                        map: *empty_map(),
                    })
                }),
            ),
        };
        Self {
            cfg: cfg.clone(),
            vehicle,
            frames,
            used: 0,
            collecting: true,
            teachers,
            maps,
            global: Vec::with_capacity(GLOBAL_MAP_CAPACITY),
            scratch: Vec::with_capacity(GLOBAL_MAP_CAPACITY),
            stats: LearnerStats {
                scheduled_frames: n as u32,
                ..Default::default()
            },
        }
    }

    /// Whether the cloud of `scenario_frame` is to be kept.
    pub fn wants(&self, scenario_frame: u32) -> bool {
        self.collecting && self.cfg.is_training_frame(scenario_frame)
    }

    pub fn is_collecting(&self) -> bool {
        self.collecting
    }

    /// Copies the cloud of a training frame (no allocation: the buffer was reserved).
    pub fn keep(&mut self, h: &FrameHeader, points: &[[f32; 4]]) {
        if !self.wants(h.scenario_frame) {
            return;
        }
        if self.frames[..self.used].iter().any(|f| f.seq == h.frame) {
            return;
        }
        let Some(f) = self.frames.get_mut(self.used) else {
            self.stats.dropped_frames += 1;
            return;
        };
        self.used += 1;
        self.stats.kept_frames += 1;
        f.seq = h.frame;
        f.scenario_frame = h.scenario_frame;
        f.world_from_vehicle = crate::convert::pose_from_msg(&h.world_from_vehicle);
        f.points.clear();
        // Within the reserved capacity unless the cloud is larger than the LiDAR's rays.
        f.points.extend_from_slice(points);
        f.labels.clear();
        f.labelled = false;
        f.student = false;
        let i = self.used - 1;
        match self.cfg.kd_mode {
            KdMode::Perfect => {
                if let Some(t) = self.teachers.take(h.frame) {
                    label_from_teacher(
                        &self.cfg,
                        &mut self.frames[i],
                        t,
                        &mut self.scratch,
                        &mut self.stats,
                    );
                }
            }
            KdMode::Edfl => {
                if let Some(m) = self.maps.take(h.frame) {
                    self.frames[i].student = m.student;
                    label_from_map(
                        &self.cfg,
                        &mut self.frames[i],
                        &m.map,
                        &mut self.global,
                        &mut self.scratch,
                        &mut self.stats,
                    );
                }
            }
        }
    }

    /// The world's teacher list (perfect FL) for vehicle k.
    pub fn on_teacher(&mut self, h: &FrameHeader, list: &TeacherList) {
        if self.cfg.kd_mode != KdMode::Perfect || !self.collecting || h.vehicle_id != self.vehicle {
            return;
        }
        match self.frames[..self.used]
            .iter()
            .rposition(|f| f.seq == h.frame && !f.labelled)
        {
            Some(i) => label_from_teacher(
                &self.cfg,
                &mut self.frames[i],
                list,
                &mut self.scratch,
                &mut self.stats,
            ),
            // Sent before its cloud: labels the cloud when it is kept.
            None => self.teachers.store(h.frame, |t| *t = *list),
        }
    }

    /// The edge's global map (EDFL): labels the kept frame of the same sequence number.
    pub fn on_map(&mut self, h: &MapHeader, map: &GlobalMap) {
        if self.cfg.kd_mode != KdMode::Edfl || !self.collecting {
            return;
        }
        // The student rule is the edge's: it knows which cluster each of our boxes joined.
        let student = h.student_mask & (1u32 << (self.vehicle & 31)) != 0;
        match self.frames[..self.used]
            .iter()
            .rposition(|f| f.seq == h.frame && !f.labelled)
        {
            Some(i) => {
                self.frames[i].student = student;
                label_from_map(
                    &self.cfg,
                    &mut self.frames[i],
                    map,
                    &mut self.global,
                    &mut self.scratch,
                    &mut self.stats,
                )
            }
            None if self.cfg.is_training_frame(h.scenario_frame) => {
                // Its cloud is still queued (or lost): label it when it is kept.
                self.maps.store(h.frame, |m| {
                    m.student = student;
                    m.map = *map;
                })
            }
            None => {}
        }
    }

    /// Ends collection and hands over the training set (frames with labels; with EDFL and
    /// `students_only`, only the frames where this vehicle was a student), in the frame of this
    /// vehicle's LiDAR, `sensor_height_m` above the road. Frees the buffers.
    pub fn take_samples(&mut self, sensor_height_m: f32) -> Vec<Sample> {
        self.collecting = false;
        let edfl_students = self.cfg.kd_mode == KdMode::Edfl && self.cfg.students_only;
        let k = self.vehicle;
        let samples = self.frames[..self.used]
            .iter_mut()
            .filter(|f| f.labelled && (!edfl_students || f.student))
            .map(|f| Sample {
                id: format!("vehicle_{k}/{:06}", f.scenario_frame),
                frame: f.scenario_frame,
                points: PointSource::Memory(std::mem::take(&mut f.points)),
                sensor_height_m,
                boxes: std::mem::take(&mut f.labels),
                ignore: std::mem::take(&mut f.ignore),
            })
            .collect();
        self.frames = Vec::new();
        self.used = 0;
        samples
    }
}

fn empty_teacher() -> Box<TeacherList> {
    Box::new(TeacherList {
        count: 0,
        _reserved: 0,
        objects: [invs_msgs::TeacherObject::default(); invs_msgs::TRUTH_CAPACITY],
    })
}

fn empty_map() -> Box<GlobalMap> {
    Box::new(GlobalMap {
        count: 0,
        _reserved: 0,
        objects: [invs_msgs::MapObject::default(); GLOBAL_MAP_CAPACITY],
    })
}

fn label_from_teacher(
    cfg: &LearningConfig,
    f: &mut KeptFrame,
    list: &TeacherList,
    scratch: &mut Vec<Detection>,
    stats: &mut LearnerStats,
) {
    let n = (list.count as usize).min(list.objects.len());
    scratch.clear();
    f.ignore.clear();
    let s = teacher_labels(
        list.objects[..n].iter().map(|o| TruthView {
            vehicle_box: Box3d::new(o.center_m.into(), o.size_m.into(), o.yaw_rad),
            own_points: o.own_points,
            fleet_seen: o.fleet_seen != 0,
        }),
        &cfg.teacher(),
        scratch,
        &mut f.ignore,
    );
    f.labels.clear();
    f.labels.extend(scratch.iter().map(|d| d.bbox));
    f.labelled = true;
    stats.labelled_frames += 1;
    stats.labels += s.kept as u64;
}

/// Labels `f` from the edge's map; `f.student` holds the edge's verdict of its frame.
fn label_from_map(
    cfg: &LearningConfig,
    f: &mut KeptFrame,
    map: &GlobalMap,
    global: &mut Vec<Detection>,
    scratch: &mut Vec<Detection>,
    stats: &mut LearnerStats,
) {
    let n = (map.count as usize).min(map.objects.len());
    let objs = &map.objects[..n];
    global.clear();
    global.extend(objs.iter().map(crate::convert::detection_from_map));
    scratch.clear();
    f.ignore.clear();
    edfl_labels(
        global,
        &f.world_from_vehicle,
        &f.points,
        &cfg.edfl(),
        scratch,
        &mut f.ignore,
    );
    f.labels.clear();
    f.labels.extend(scratch.iter().map(|d| d.bbox));
    f.labelled = true;
    stats.labelled_frames += 1;
    stats.labels += scratch.len() as u64;
    stats.student_frames += f.student as u32;
}

/// Refines and discovers the EDFL labels of a vehicle's training set on its own points
/// (`kd_refine`, `kd_discover`): every frame is measured first, then each is completed with the
/// size prior of the vehicle's whole training phase (offline, the prior is the fleet's). The
/// training thread runs it before its first round, so the 20 Hz loop never clusters a cloud.
pub fn refine_samples(
    refiner: &mut LabelRefiner,
    samples: &mut [Sample],
) -> Result<RefinerStats, invs_perception::dataset::DatasetError> {
    let mut points = Vec::new();
    let mut labels: Vec<Vec<Detection>> = Vec::with_capacity(samples.len());
    let mut measured = Vec::with_capacity(samples.len());
    for s in samples.iter() {
        s.points_into(&mut points)?;
        // The refinement reads boxes only; a discovered label carries its own score.
        let mut l: Vec<Detection> = s.boxes.iter().map(|&b| Detection::new(b, 1.0)).collect();
        measured.push(refiner.measure(&mut l, &points));
        labels.push(l);
    }
    for ((s, mut l), m) in samples.iter_mut().zip(labels).zip(&measured) {
        refiner.complete(&mut l, m, &mut s.ignore);
        s.boxes = l.into_iter().map(|d| d.bbox).collect();
    }
    Ok(refiner.stats)
}

/// One round of local training.
#[derive(Debug, Clone)]
pub struct TrainJob {
    pub session: u64,
    pub round: u32,
    pub lr: f32,
    /// The global model g (flat, manifest order).
    pub global: Vec<f32>,
}

/// What a round of local training produced.
#[derive(Debug)]
pub struct TrainOutcome {
    pub session: u64,
    pub round: u32,
    pub num_samples: u32,
    /// w_k in the `INVM` wire format, or why training failed.
    pub upload: Result<Vec<u8>, String>,
    pub mean_loss: f64,
    pub train_s: f64,
}

/// The training thread of a vehicle.
pub struct TrainWorker {
    jobs: crossbeam::channel::Sender<TrainJob>,
    results: crossbeam::channel::Receiver<TrainOutcome>,
    handle: Option<std::thread::JoinHandle<()>>,
    pub busy: bool,
}

/// What the worker needs besides its samples.
pub struct WorkerSetup {
    pub vehicle: u32,
    /// A copy of the detector's network (its layout; the weights are replaced by g each round).
    pub network: Network,
    pub network_config: NetworkConfig,
    pub train: TrainConfig,
    pub learning: LearningConfig,
    pub manifest: Arc<Manifest>,
    /// Fault injection (tests): upload the trained model with every 1000th value NaN.
    pub nan_upload: bool,
    /// EDFL labels refined and discovered on the vehicle's points ([`refine_samples`]) before
    /// the first round; `None` trains on the labels as the edge's map gave them.
    pub refiner: Option<LabelRefiner>,
}

impl TrainWorker {
    pub fn spawn(setup: WorkerSetup, samples: Vec<Sample>) -> std::io::Result<Self> {
        let (jobs, job_rx) = crossbeam::channel::unbounded::<TrainJob>();
        let (res_tx, results) = crossbeam::channel::unbounded::<TrainOutcome>();
        let handle = std::thread::Builder::new()
            .name(format!("invs-train-{}", setup.vehicle))
            .spawn(move || worker_loop(setup, samples, job_rx, res_tx))?;
        Ok(Self {
            jobs,
            results,
            handle: Some(handle),
            busy: false,
        })
    }

    pub fn submit(&mut self, job: TrainJob) {
        if self.jobs.send(job).is_ok() {
            self.busy = true;
        }
    }

    pub fn try_result(&mut self) -> Option<TrainOutcome> {
        let r = self.results.try_recv().ok();
        if r.is_some() && self.results.is_empty() {
            self.busy = false;
        }
        r
    }
}

impl Drop for TrainWorker {
    fn drop(&mut self) {
        // Closing the job channel ends the loop after the current round.
        let (dead, _) = crossbeam::channel::bounded(0);
        drop(std::mem::replace(&mut self.jobs, dead));
        if let Some(h) = self.handle.take()
            && h.is_finished()
        {
            let _ = h.join();
        }
    }
}

fn worker_loop(
    mut setup: WorkerSetup,
    mut samples: Vec<Sample>,
    jobs: crossbeam::channel::Receiver<TrainJob>,
    results: crossbeam::channel::Sender<TrainOutcome>,
) {
    let k = setup.vehicle;
    if let Some(r) = setup.refiner.as_mut() {
        let t0 = std::time::Instant::now();
        match refine_samples(r, &mut samples) {
            Ok(st) => tracing::info!(
                vehicle = k,
                ms = t0.elapsed().as_millis() as u64,
                stats = ?st,
                "EDFL labels refined on the vehicle's points"
            ),
            // In-memory clouds cannot fail to read; train on the labels as they came.
            Err(e) => tracing::warn!(vehicle = k, error = %e, "label refinement skipped"),
        }
    }
    let mut client = LocalTrainer::new(
        k,
        setup.network,
        &setup.network_config,
        &setup.train,
        &setup.learning,
    );
    let n = samples.len();
    let mut bytes = Vec::new();
    while let Ok(job) = jobs.recv() {
        let t0 = std::time::Instant::now();
        let mut mean_loss = 0.0;
        let upload = (|| -> Result<Vec<u8>, String> {
            let g = GlobalModel {
                round: job.round,
                ..GlobalModel::new(Arc::clone(&setup.manifest), job.global)
                    .map_err(|e| e.to_string())?
            };
            let local = client
                .run_round(&g, job.round, job.lr, &samples, |_| {})
                .map_err(|e| e.to_string())?;
            mean_loss = local.mean_loss;
            let mut u = local.update;
            if setup.nan_upload {
                u.params
                    .iter_mut()
                    .step_by(1000)
                    .for_each(|v| *v = f32::NAN);
            }
            wire::encode_update_into(&u, &mut bytes);
            Ok(bytes.clone())
        })();
        let out = TrainOutcome {
            session: job.session,
            round: job.round,
            num_samples: n as u32,
            upload,
            mean_loss,
            train_s: t0.elapsed().as_secs_f64(),
        };
        if results.send(out).is_err() {
            break;
        }
    }
    // The rounds are over: give the training set's ~80 MB back to the system (glibc keeps freed
    // heap pages of this thread's arena otherwise, and the vehicle runs on for hours).
    drop(samples);
    drop(client);
    drop(bytes);
    // SAFETY: malloc_trim only releases free memory; it is safe to call at any time.
    unsafe {
        libc::malloc_trim(0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use invs_msgs::{MapObject, TeacherObject};

    fn cfg(mode: KdMode) -> LearningConfig {
        LearningConfig {
            enabled: true,
            kd_mode: mode,
            train_every_nth_frame: 3,
            train_frames_end: 9,
            students_only: false,
            kd_min_points: 2,
            ..Default::default()
        }
    }

    fn header(seq: u64, frame: u32) -> FrameHeader {
        FrameHeader {
            scenario_frame: frame,
            vehicle_id: 0,
            world_from_vehicle: crate::convert::pose_to_msg(&Pose::new(100.0, 0.0, 0.0, 0.0)),
            ..FrameHeader::new(1, seq, 0)
        }
    }

    /// Points on a car-sized box at (10, 0) in the vehicle frame.
    fn cloud() -> Vec<[f32; 4]> {
        (0..20)
            .map(|i| [9.0 + 0.1 * i as f32, 0.3, 0.5, 1.0])
            .collect()
    }

    #[test]
    fn keeps_the_scheduled_frames_and_labels_them_from_the_map() {
        let c = cfg(KdMode::Edfl);
        assert_eq!(training_frames(&c, 60), 3);
        let mut l = Learner::new(&c, 0, 60, 64);
        let pts = cloud();
        for f in 0..12u32 {
            if l.wants(f) {
                l.keep(&header(f as u64 + 100, f), &pts);
            }
        }
        assert_eq!(l.stats.kept_frames, 3);
        let mut map = empty_map();
        map.count = 2;
        // World frame: the vehicle is at x = 100, so the car at vehicle x = 10 is world x = 110.
        map.objects[0] = MapObject {
            center_m: [110.0, 0.0, 0.8],
            size_m: [4.0, 1.8, 1.5],
            score: 0.9,
            support_mask: 1,
            ..Default::default()
        };
        // No points of ours on this one: not a label.
        map.objects[1] = MapObject {
            center_m: [130.0, 5.0, 0.8],
            size_m: [4.0, 1.8, 1.5],
            score: 0.9,
            ..Default::default()
        };
        let mh = MapHeader {
            frame: 103,
            ..Default::default()
        };
        l.on_map(&mh, &map);
        assert_eq!(l.stats.labelled_frames, 1);
        assert_eq!(l.stats.labels, 1);
        let s = l.take_samples(invs_perception::frame::DEFAULT_SENSOR_HEIGHT_M);
        assert_eq!(s.len(), 1, "only the labelled frame trains");
        assert_eq!(s[0].frame, 3);
        assert!((s[0].boxes[0].center_m.x - 10.0).abs() < 1e-4);
        assert!(!l.wants(0), "collection ends with the hand-over");
    }

    /// With `kd_refine`, a car-sized label on a van grows to the van's points before training
    /// (on the training thread, from the samples the learner hands over).
    #[test]
    fn a_refiner_grows_the_labels_to_the_points_they_sit_on() {
        // A van 5.2 m long ahead on the left (vehicle frame, road at z = -2.5): its right
        // side and its rear face, every 0.2 m.
        let mut pts = Vec::new();
        for i in 0..=26 {
            for j in 0..=8 {
                let z = -2.1 + 0.2 * j as f32;
                pts.push([9.4 + 0.2 * i as f32, 3.0, z, 1.0]);
                if i <= 10 {
                    pts.push([9.4, 3.0 + 0.2 * i as f32, z, 1.0]);
                }
            }
        }
        let label_length = |refine: bool| {
            let c = LearningConfig {
                kd_refine: refine,
                ..cfg(KdMode::Edfl)
            };
            let mut refiner = LabelRefiner::new(&c, 2.5, 0.0, 90.0);
            assert_eq!(refiner.is_some(), refine);
            let mut l = Learner::new(&c, 0, 60, pts.len());
            l.keep(&header(103, 3), &pts);
            let mut map = empty_map();
            map.count = 1;
            map.objects[0] = MapObject {
                center_m: [110.9, 4.0, -1.7],
                size_m: [4.0, 1.8, 1.5],
                score: 0.9,
                ..Default::default()
            };
            l.on_map(
                &MapHeader {
                    frame: 103,
                    scenario_frame: 3,
                    ..Default::default()
                },
                &map,
            );
            assert_eq!(l.stats.labels, 1);
            let mut s = l.take_samples(2.5);
            if let Some(r) = refiner.as_mut() {
                let st = refine_samples(r, &mut s).unwrap();
                assert_eq!(st.refine.refined, 1);
            }
            let b = s[0].boxes[0];
            (b.center_m.x + 0.5 * b.size_m.x, b.size_m.x)
        };
        let (front, length) = label_length(false);
        assert!(
            (front - 12.9).abs() < 1e-4 && length == 4.0,
            "{front} {length}"
        );
        let (front, length) = label_length(true);
        assert!((front - 14.6).abs() < 0.05, "{front}");
        assert!(length > 5.2, "{length}");
    }

    #[test]
    fn a_map_before_its_cloud_labels_the_cloud_when_kept_and_losses_are_counted() {
        let c = cfg(KdMode::Edfl);
        let mut l = Learner::new(&c, 0, 60, 64);
        let mut map = empty_map();
        map.count = 1;
        map.objects[0] = MapObject {
            center_m: [110.0, 0.0, 0.8],
            size_m: [4.0, 1.8, 1.5],
            score: 0.9,
            ..Default::default()
        };
        // Frame 0: its map comes first (the cloud still queued); frame 3: cloud, no map ever;
        // frame 6: never kept (lost).
        l.on_map(
            &MapHeader {
                frame: 100,
                scenario_frame: 0,
                ..Default::default()
            },
            &map,
        );
        assert_eq!(l.stats.labelled_frames, 0);
        l.keep(&header(100, 0), &cloud());
        l.keep(&header(103, 3), &cloud());
        let st = l.stats;
        assert_eq!(
            (st.scheduled_frames, st.kept_frames, st.labelled_frames),
            (3, 2, 1)
        );
        assert_eq!((st.lost_frames(), st.unlabelled_frames()), (1, 1));
        let s = l.take_samples(invs_perception::frame::DEFAULT_SENSOR_HEIGHT_M);
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].frame, 0);
    }

    #[test]
    fn teacher_labels_work_in_either_order() {
        let c = cfg(KdMode::Perfect);
        let mut l = Learner::new(&c, 0, 60, 64);
        let mut t = Box::new(TeacherList {
            count: 0,
            _reserved: 0,
            objects: [TeacherObject::default(); invs_msgs::TRUTH_CAPACITY],
        });
        t.count = 2;
        t.objects[0] = TeacherObject {
            center_m: [10.0, 0.0, 0.8],
            size_m: [4.0, 1.8, 1.5],
            own_points: 20,
            ..Default::default()
        };
        t.objects[1] = TeacherObject {
            center_m: [30.0, 0.0, 0.8],
            size_m: [4.0, 1.8, 1.5],
            own_points: 1,
            ..Default::default()
        };
        // Teacher before the cloud (frame 0), cloud before the teacher (frame 3).
        l.on_teacher(&header(10, 0), &t);
        l.keep(&header(10, 0), &cloud());
        l.keep(&header(13, 3), &cloud());
        l.on_teacher(&header(13, 3), &t);
        assert_eq!(l.stats.labelled_frames, 2);
        assert_eq!(l.stats.labels, 2, "the object with 1 point is not a label");
        let s = l.take_samples(invs_perception::frame::DEFAULT_SENSOR_HEIGHT_M);
        assert_eq!(s.len(), 2);
    }

    #[test]
    fn students_only_keeps_the_frames_the_edge_names() {
        let c = LearningConfig {
            students_only: true,
            ..cfg(KdMode::Edfl)
        };
        // Vehicle 2: its bit in the map header's student mask is 0b100.
        let mut l = Learner::new(&c, 2, 60, 64);
        let mut map = empty_map();
        map.count = 1;
        map.objects[0] = MapObject {
            center_m: [110.0, 0.0, 0.8],
            size_m: [4.0, 1.8, 1.5],
            score: 0.9,
            support_mask: 0b100,
            ..Default::default()
        };
        let mh = |seq: u64, frame: u32, student_mask: u32| MapHeader {
            frame: seq,
            scenario_frame: frame,
            student_mask,
            ..Default::default()
        };
        let hdr = |seq: u64, frame: u32| FrameHeader {
            vehicle_id: 2,
            ..header(seq, frame)
        };
        // Frame 0: another vehicle is the student. Frame 3: we are. Frame 6: we are, and the
        // map comes before the cloud (the verdict waits with the map).
        l.keep(&hdr(1, 0), &cloud());
        l.on_map(&mh(1, 0, 0b001), &map);
        l.keep(&hdr(4, 3), &cloud());
        l.on_map(&mh(4, 3, 0b101), &map);
        l.on_map(&mh(7, 6, 0b100), &map);
        l.keep(&hdr(7, 6), &cloud());
        assert_eq!(l.stats.labelled_frames, 3);
        assert_eq!(l.stats.student_frames, 2);
        let s = l.take_samples(invs_perception::frame::DEFAULT_SENSOR_HEIGHT_M);
        assert_eq!(s.iter().map(|s| s.frame).collect::<Vec<_>>(), [3, 6]);
    }

    fn fnv(h: u64, bits: u64) -> u64 {
        bits.to_le_bytes()
            .iter()
            .fold(h, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3))
    }

    /// Pins two rounds of the worker's local training (upload bytes and mean loss), so that
    /// moving the local round into a library cannot change what a vehicle uploads.
    #[test]
    fn local_training_gives_pinned_uploads() {
        use invs_perception::voxel::synthetic;
        let ncfg = NetworkConfig::tiny();
        let net = Network::new(&ncfg, 3);
        let manifest = Arc::new(invs_learning::perception::manifest_of(net.params()).unwrap());
        let global = invs_learning::perception::global_from_params(net.params()).unwrap();
        let samples: Vec<Sample> = (0..3)
            .map(|i| {
                let (points, boxes) = synthetic::scan(60 + i, 6);
                Sample {
                    id: format!("vehicle_2/{i:06}"),
                    frame: 3 * i as u32,
                    points: PointSource::Memory(points),
                    sensor_height_m: invs_perception::frame::DEFAULT_SENSOR_HEIGHT_M,
                    boxes,
                    ignore: Vec::new(),
                }
            })
            .collect();
        let mut got = Vec::new();
        for (mu, expected) in [
            (0.0f32, 8630657691795193783u64),
            (0.01, 4114893479621571182),
        ] {
            let setup = WorkerSetup {
                vehicle: 2,
                network: net.clone(),
                network_config: ncfg.clone(),
                train: TrainConfig {
                    batch_size: 2,
                    ..TrainConfig::default()
                },
                learning: LearningConfig {
                    local_epochs: 2,
                    fedprox_mu: mu,
                    ..LearningConfig::default()
                },
                manifest: Arc::clone(&manifest),
                nan_upload: false,
                refiner: None,
            };
            let mut w = TrainWorker::spawn(setup, samples.clone()).unwrap();
            let mut h = 0xcbf2_9ce4_8422_2325u64;
            let mut g = global.params.clone();
            for round in 0..2 {
                w.submit(TrainJob {
                    session: 7,
                    round,
                    lr: 3e-3 / (round + 1) as f32,
                    global: g.clone(),
                });
                let o = loop {
                    if let Some(o) = w.try_result() {
                        break o;
                    }
                    std::thread::sleep(std::time::Duration::from_millis(5));
                };
                assert_eq!((o.session, o.round, o.num_samples), (7, round, 3));
                let bytes = o.upload.unwrap();
                for b in &bytes {
                    h = fnv(h, *b as u64);
                }
                h = fnv(h, o.mean_loss.to_bits());
                // The next round starts from this upload (as if it were the only client).
                g = wire::decode_update(&bytes, &manifest).unwrap().params;
            }
            got.push((mu, h, expected));
        }
        assert!(
            got.iter().all(|&(_, h, e)| h == e),
            "(mu, got, expected): {got:?}"
        );
    }
}
