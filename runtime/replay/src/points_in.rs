//! Real LiDAR in: the real vehicle node (`node --replay-clock vehicle --id K`, the process a
//! run starts) fed clouds that did not come from the simulator — a ROS 2 bag's PointCloud2
//! topic or a KITTI folder, read by the caller — one clock step per cloud, as a recording's
//! vehicle replay feeds its clouds ([`crate::driver`]).
//!
//! The sensor's height above the road is the one thing the node needs besides the points: its
//! detector moves each cloud into the weights' ground-aligned frame with it
//! (`invs_perception::frame`), and the node takes it from `lidar.mount_height_m` of its config,
//! so the config handed to the node carries the declared height.

use crate::driver::{Only, ReplayOptions, Session};
use anyhow::Context;
use invs_msgs::{FrameHeader, OBJECT_LIST_CAPACITY, ObjectMsg, Point};
use invs_transport as transport;
use invs_transport::replay_clock::Step;
use std::path::PathBuf;

#[derive(Debug, Clone)]
pub struct LidarOptions {
    /// The vehicle whose node runs (its services are `vehicle_K`'s).
    pub vehicle: u32,
    /// The sensor's height above the road, metres (checked by the caller:
    /// `invs_perception::frame::check_sensor_height_m`).
    pub sensor_height_m: f64,
    /// The `invs-runtime` executable that runs the node.
    pub exe: PathBuf,
    /// iceoryx2 prefix (None: a fresh one).
    pub prefix: Option<String>,
}

/// What the node made of the clouds.
#[derive(Debug, Clone, Default)]
pub struct LidarOutcome {
    /// Per cloud, in order: the node's object list, None if it sent none for that cloud.
    pub lists: Vec<Option<Vec<ObjectMsg>>>,
    /// `node vehicle_K (pid P) ran on prefix …`.
    pub note: String,
}

impl LidarOutcome {
    /// `N clouds read, M object lists made, objects per list: min a, mean b, max c`.
    pub fn summary_line(&self) -> String {
        let counts: Vec<usize> = self.lists.iter().flatten().map(|l| l.len()).collect();
        let per_list = match (counts.iter().min(), counts.iter().max()) {
            (Some(lo), Some(hi)) => format!(
                "min {lo}, mean {:.2}, max {hi}",
                counts.iter().sum::<usize>() as f64 / counts.len() as f64
            ),
            _ => "none".into(),
        };
        format!(
            "{} clouds read, {} object lists made, objects per list: {per_list}",
            self.lists.len(),
            counts.len()
        )
    }
}

/// Runs vehicle `opts.vehicle`'s node with `cfg` (its detector, weights and thresholds) at
/// the declared sensor height on `clouds`, one clock step per cloud. The node's clock and the
/// clouds' headers are its own (frame i at (i + 1) frame periods): a source's stamps may repeat,
/// go back or be zero, and the node needs none of them.
pub fn detect_clouds<C: AsRef<[Point]>>(
    cfg: &invs_scenario::Config,
    clouds: &[C],
    opts: &LidarOptions,
) -> anyhow::Result<LidarOutcome> {
    let k = opts.vehicle;
    let mut cfg = cfg.clone();
    anyhow::ensure!(
        cfg.runtime.detector == invs_scenario::VehicleDetector::Learned,
        "the config's [runtime] detector is \"none\": its vehicles send empty lists; real LiDAR \
         needs the learned detector"
    );
    let height = opts.sensor_height_m;
    anyhow::ensure!(
        height.is_finite() && height > 0.0,
        "sensor height {height} m: a positive height above the road is needed"
    );
    cfg.lidar.mount_height_m = height;
    // The node refuses an id outside the scenario's vehicles; a lone node on real clouds has
    // no scenario, so the id only names its services.
    cfg.traffic.intelligent_vehicles = cfg.traffic.intelligent_vehicles.max(k + 1);
    let replay_opts = ReplayOptions {
        only: Only::Vehicle(k),
        rate: None,
        weights: None,
        exe: opts.exe.clone(),
        prefix: opts.prefix.clone(),
        overrides: Vec::new(),
    };
    let run_id = invs_transport::clock::mono_now_ns() | 1;
    let mut s = Session::open(&replay_opts, &cfg, run_id)?;
    let max_points = clouds.iter().map(|c| c.as_ref().len()).max().unwrap_or(1);
    let cloud_out = transport::points_outlet(&s.node, k, max_points)?;
    let lists_in = transport::objects_inlet(&s.node, k)?;
    s.start()?;
    // The node's clock: one frame period per cloud, so each cloud is well inside its fusion
    // bound (the node sheds a cloud whose list could not make it).
    let period_ns = (1e9 / cfg.scenario.rate_hz).round().max(1.0) as u64;
    let mut o = LidarOutcome::default();
    for (i, c) in clouds.iter().map(AsRef::as_ref).enumerate() {
        let t_ns = (i as u64 + 1) * period_ns;
        let mut h = FrameHeader::new(run_id, i as u64, t_ns);
        h.send_ns = t_ns;
        h.vehicle_id = k;
        h.count = c.len() as u32;
        h.scenario_frame = i as u32;
        cloud_out.send_slice(c, h)?;
        s.step(Some((t_ns, Step::Wake)))?;
        let mut mine = None;
        lists_in
            .for_each(|smp| {
                let l = smp.payload();
                let n = (l.count as usize).min(OBJECT_LIST_CAPACITY);
                if smp.user_header().frame == i as u64 {
                    mine = Some(l.objects[..n].to_vec());
                }
            })
            .context("receiving the node's object lists")?;
        o.lists.push(mine);
    }
    let (pid, steps) = (s.child_pid(), s.driver_steps());
    s.stop()?;
    o.note = format!(
        "node {} (pid {pid}, `node --replay-clock`, sensor {height:.3} m above the road) ran on \
         iceoryx2 prefix {}: {} clouds published to it, {steps} clock steps",
        s.role,
        s.domain.prefix,
        clouds.len()
    );
    Ok(o)
}
