//! The simulated frames the experiment works on, and the detectors run over them on all
//! cores (one job per model × vehicle, pulled by worker threads).

use anyhow::Context;
use invs_dataset::VehicleFrameMeta;
use invs_geometry::{Box3d, Detection};
use invs_perception::dataset::{PointSource, Sample};
use invs_perception::decode::DecodeParams;
use invs_perception::{Detector, Network, NetworkConfig};
use invs_sim::{SimError, World};
use std::sync::atomic::{AtomicUsize, Ordering};

/// One training frame (FL/KD phase): every intelligent vehicle's cloud and truth.
#[derive(Debug, Clone)]
pub struct TrainFrame {
    pub frame: u32,
    /// `clouds[k]`: vehicle k's scan, its own frame, x y z intensity.
    pub clouds: Vec<Vec<[f32; 4]>>,
    pub metas: Vec<VehicleFrameMeta>,
}

/// One test frame: truth, the vehicles' own boxes and every model's detections (clouds are
/// dropped once detected).
#[derive(Debug, Clone)]
pub struct TestFrame {
    pub frame: u32,
    pub metas: Vec<VehicleFrameMeta>,
    /// `ego[k]`: vehicle k's own body in its own frame (fused maps contain it; it is no truth).
    pub ego: Vec<Box3d>,
    /// Frame-wide HD rule over all vehicles' metadata.
    pub dense: bool,
    /// `dets[model][k]`: detections of `model` on vehicle k's cloud, its own frame.
    pub dets: Vec<Vec<Vec<Detection>>>,
}

/// Scans every intelligent vehicle of the current frame and reads its truth.
pub fn scan_frame(world: &mut World) -> (Vec<Vec<[f32; 4]>>, Vec<VehicleFrameMeta>) {
    let clouds = world.scan_all();
    let k_n = clouds.len();
    let metas = (0..k_n).map(|k| world.vehicle_meta(k)).collect();
    (clouds, metas)
}

/// The pretraining data of a scenario (`invs-runtime train` without `--data`): runs the
/// scenario and keeps every `stride`-th frame within `range` of every intelligent vehicle, its
/// cloud and the boxes of objects with at least `min_points` points in that cloud.
/// `on_frame(f, last)` is called after every simulated frame f (progress).
pub fn simulated_samples(
    cfg: &invs_scenario::Config,
    min_points: u32,
    stride: u32,
    range: Option<std::ops::RangeInclusive<u32>>,
    mut on_frame: impl FnMut(u32, u32),
) -> Result<Vec<Sample>, SimError> {
    let mut world = World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar)?;
    let frames = cfg.scenario.frames;
    let last = range
        .as_ref()
        .map_or(frames - 1, |r| (*r.end()).min(frames - 1));
    let mut out = Vec::new();
    loop {
        let f = world.frame();
        if f > last {
            break;
        }
        let wanted = f % stride.max(1) == 0 && range.as_ref().is_none_or(|r| r.contains(&f));
        if wanted {
            let clouds = world.scan_all();
            for (k, cloud) in clouds.into_iter().enumerate() {
                let meta = world.vehicle_meta(k);
                let boxes = meta
                    .objects
                    .iter()
                    .filter(|o| o.points >= min_points)
                    .map(|o| o.vehicle_box)
                    .collect();
                out.push(Sample {
                    id: format!("vehicle_{k}/{f:06}"),
                    frame: f,
                    points: PointSource::Memory(cloud),
                    sensor_height_m: cfg.lidar.mount_height_m as f32,
                    boxes,
                    ignore: Vec::new(),
                });
            }
        }
        on_frame(f, last);
        world.step();
    }
    Ok(out)
}

/// Each intelligent vehicle's body box in its own (true) frame.
pub fn ego_boxes(world: &World, metas: &[VehicleFrameMeta]) -> Vec<Box3d> {
    let truth = world.world_truth();
    metas.iter().map(|m| truth.ego_box(m)).collect()
}

/// Finished jobs of one worker: (job index, detections).
type Done = Vec<(usize, Vec<Detection>)>;

/// `threads` sets of detectors, one per model, so several clouds are detected at once.
pub struct DetectorPool {
    workers: Vec<Vec<Detector>>,
}

impl std::fmt::Debug for DetectorPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DetectorPool")
            .field("threads", &self.workers.len())
            .field("models", &self.workers.first().map_or(0, |w| w.len()))
            .finish()
    }
}

impl DetectorPool {
    pub fn new(
        models: &[&Network],
        ncfg: &NetworkConfig,
        decode: DecodeParams,
        threads: usize,
        source_sensor_height_m: f32,
    ) -> Self {
        let models: Vec<(&Network, &NetworkConfig)> = models.iter().map(|m| (*m, ncfg)).collect();
        Self::with_configs(&models, decode, threads, source_sensor_height_m)
    }

    /// [`DetectorPool::new`] for models of different layouts (the ladder's oracle).
    pub fn with_configs(
        models: &[(&Network, &NetworkConfig)],
        decode: DecodeParams,
        threads: usize,
        source_sensor_height_m: f32,
    ) -> Self {
        let workers = (0..threads.max(1))
            .map(|_| {
                models
                    .iter()
                    .map(|(net, ncfg)| {
                        let mut d = Detector::from_network((*net).clone(), (*ncfg).clone(), decode);
                        d.set_source_sensor_height_m(source_sensor_height_m);
                        d
                    })
                    .collect()
            })
            .collect();
        Self { workers }
    }

    pub fn num_models(&self) -> usize {
        self.workers.first().map_or(0, |w| w.len())
    }

    /// `out[model][k]`: every model on every cloud.
    pub fn detect(&mut self, clouds: &[Vec<[f32; 4]>]) -> anyhow::Result<Vec<Vec<Vec<Detection>>>> {
        let nm = self.num_models();
        let nk = clouds.len();
        let jobs = nm * nk;
        let next = AtomicUsize::new(0);
        let run = |dets: &mut Vec<Detector>| -> anyhow::Result<Done> {
            let mut done = Vec::new();
            loop {
                let j = next.fetch_add(1, Ordering::Relaxed);
                if j >= jobs {
                    return Ok(done);
                }
                let (m, k) = (j / nk, j % nk);
                let mut out = Vec::new();
                dets[m].detect(&clouds[k], &mut out).with_context(|| {
                    format!("detecting on vehicle {}'s cloud (vehicle_{k})", k + 1)
                })?;
                done.push((j, out));
            }
        };
        let parts: Vec<anyhow::Result<Done>> = if self.workers.len() == 1 || jobs <= 1 {
            vec![run(&mut self.workers[0])]
        } else {
            std::thread::scope(|s| {
                let handles: Vec<_> = self
                    .workers
                    .iter_mut()
                    .map(|w| s.spawn(|| run(w)))
                    .collect();
                handles
                    .into_iter()
                    .map(|h| {
                        h.join()
                            .unwrap_or_else(|_| Err(anyhow::anyhow!("a detector thread panicked")))
                    })
                    .collect()
            })
        };
        let mut out = vec![vec![Vec::new(); nk]; nm];
        for part in parts {
            for (j, d) in part? {
                out[j / nk][j % nk] = d;
            }
        }
        Ok(out)
    }
}
