//! `invs-runtime replay --points BAG --topic /points --sensor-height M [--vehicle K] --out DIR`
//! (or `--points KITTI_DIR`): real LiDAR in. The clouds of a ROS 2 bag's PointCloud2 topic
//! (invs_record::pointcloud2) or of a KITTI folder's `velodyne/*.bin` go through the real
//! vehicle node (invs_replay::points_in), at the sensor height declared: `--sensor-height`, or
//! a KITTI folder's calibration. Writes `DIR/objects.jsonl`, one line per cloud: the node's
//! object list in the sensor's frame (`objects: null` when it sent none).

use anyhow::Context;
use invs_msgs::{ObjectMsg, Point};
use invs_replay::points_in::{self, LidarOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Name of the output file under `--out`.
pub const OBJECTS_FILE: &str = "objects.jsonl";

#[derive(Debug, Clone, clap::Args)]
pub struct PointsArgs {
    /// Real LiDAR instead of a recording: a ROS 2 bag (a rosbag2 folder with MCAP storage, or
    /// a .mcap file; needs --topic and --sensor-height) or a KITTI folder (DIR/velodyne/*.bin;
    /// its calib/ gives the sensor height). Runs vehicle K's node on each cloud, with the
    /// detector of --config/--set/--weights, and writes the object lists to --out. E.g.
    /// `replay --points BAG --topic /points --sensor-height 1.73 --out DIR`.
    #[arg(long, value_name = "BAG|KITTI_DIR", conflicts_with = "recording")]
    pub points: Option<PathBuf>,
    /// The bag's sensor_msgs/msg/PointCloud2 topic (with --points BAG).
    #[arg(long, requires = "points")]
    pub topic: Option<String>,
    /// The vehicle whose node runs on the clouds (with --points).
    #[arg(long, value_name = "K", default_value_t = 0, requires = "points")]
    pub vehicle: u32,
    /// Height of the LiDAR above the road, metres (with --points): required for a bag; for a
    /// KITTI folder it replaces what its calibration declares.
    #[arg(long, value_name = "M", requires = "points")]
    pub sensor_height: Option<f64>,
    /// Output folder of --points: `objects.jsonl`, one JSON line per cloud, in order:
    /// `{cloud, source, frame_id, points, objects}`, objects in the sensor's frame as
    /// `{center_m, size_m: [l, w, h], yaw_rad, score}` (null: the node sent no list).
    #[arg(long, value_name = "DIR", requires = "points")]
    pub out: Option<PathBuf>,
}

/// One cloud and where it came from.
struct Source {
    /// `stamp_ns` of a bag's header, or the KITTI frame's file stem.
    label: serde_json::Value,
    frame_id: String,
    dropped: usize,
    points: Vec<Point>,
}

/// `--points` (see the module docs). `config`: the `--config` given (None: the default).
pub fn run(
    p: &PointsArgs,
    points: &Path,
    weights: Option<&Path>,
    prefix: Option<String>,
    config: Option<&Path>,
) -> anyhow::Result<()> {
    let out = p
        .out
        .as_deref()
        .context("--points needs --out DIR (where the object lists go)")?;
    let forced = p
        .sensor_height
        .map(invs_perception::frame::check_sensor_height_m)
        .transpose()
        .map_err(|e| anyhow::anyhow!("--sensor-height: {e}"))?;
    let kitti = points.join(invs_dataset::layout::VELODYNE_DIR).is_dir();
    let (sources, height, what) = if kitti {
        anyhow::ensure!(
            p.topic.is_none(),
            "--topic names a bag's topic; {} is a KITTI folder (velodyne/*.bin)",
            points.display()
        );
        let declared = invs_dataset::read::declared_sensor_height_m(points)?;
        let (height, why) = match (forced, declared) {
            (Some(h), _) => (h as f64, "--sensor-height"),
            (None, Some(h)) => (h, "its calibration"),
            (None, None) => anyhow::bail!(
                "{} declares no sensor height (no calib/ or sensor.json): give --sensor-height M",
                points.display()
            ),
        };
        (
            kitti_clouds(points)?,
            height,
            format!("KITTI folder, sensor height from {why}"),
        )
    } else {
        let topic = p.topic.as_deref().with_context(|| {
            format!(
                "--points {}: a bag needs --topic (its sensor_msgs/msg/PointCloud2 topic); a \
                 KITTI folder has a velodyne/ folder",
                points.display()
            )
        })?;
        let height = forced.with_context(|| {
            format!(
                "--points {}: a ROS 2 bag does not say how high its LiDAR is above the road; give \
                 --sensor-height M (the detector moves the clouds into its ground-aligned frame \
                 with it)",
                points.display()
            )
        })?;
        let clouds = invs_record::pointcloud2::read_bag_clouds(points, topic)?;
        let sources = clouds
            .into_iter()
            .map(|c| Source {
                label: serde_json::json!({"stamp_ns": c.stamp_ns, "log_time_ns": c.log_time_ns}),
                frame_id: c.frame_id,
                dropped: c.dropped,
                points: c.points,
            })
            .collect();
        (sources, height as f64, format!("ROS 2 bag, topic {topic}"))
    };
    anyhow::ensure!(!sources.is_empty(), "{}: no clouds", points.display());
    let cfg_path = config.unwrap_or(Path::new(super::DEFAULT_CONFIG));
    let (mut cfg, _) = super::load_config(cfg_path)?;
    if let Some(w) = weights {
        cfg.detector.weights = w.to_path_buf();
    }
    // Borrowed: a KITTI sequence's clouds are hundreds of MB, not to be held twice.
    let clouds: Vec<&[Point]> = sources.iter().map(|s| s.points.as_slice()).collect();
    let o = points_in::detect_clouds(
        &cfg,
        &clouds,
        &LidarOptions {
            vehicle: p.vehicle,
            sensor_height_m: height,
            exe: std::env::current_exe().context("cannot find the invs-runtime executable")?,
            prefix,
        },
    )?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join(OBJECTS_FILE);
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?,
    );
    for (i, (s, list)) in sources.iter().zip(&o.lists).enumerate() {
        let line = serde_json::json!({
            "cloud": i,
            "source": s.label,
            "frame_id": s.frame_id,
            "points": s.points.len(),
            "dropped_non_finite": s.dropped,
            "vehicle": p.vehicle,
            "sensor_height_m": height,
            "objects": list.as_ref().map(|l| l.iter().map(object_json).collect::<Vec<_>>()),
        });
        writeln!(f, "{line}").with_context(|| format!("writing {}", path.display()))?;
    }
    f.flush()
        .with_context(|| format!("writing {}", path.display()))?;
    println!(
        "{}: {what}, {height:.3} m above the road, weights {}",
        points.display(),
        cfg.detector.weights.display()
    );
    println!("  note: {}", o.note);
    println!("{} -> {}", o.summary_line(), path.display());
    Ok(())
}

fn object_json(m: &ObjectMsg) -> serde_json::Value {
    serde_json::json!({
        "center_m": m.center_m,
        "size_m": m.size_m,
        "yaw_rad": m.yaw_rad,
        "score": m.score,
    })
}

/// A KITTI folder's clouds, in frame order, each labelled with its file stem.
fn kitti_clouds(dir: &Path) -> anyhow::Result<Vec<Source>> {
    let mut raw = Vec::new();
    let mut out = Vec::new();
    for (_, stem) in invs_dataset::frame_stems(dir)? {
        let bin = invs_dataset::layout::velodyne_path(dir, &stem);
        invs_kitti::read_velodyne_into(&bin, &mut raw)?;
        out.push(Source {
            label: serde_json::json!({ "frame": stem }),
            frame_id: "velodyne".into(),
            dropped: 0,
            points: raw
                .iter()
                .map(|q| Point::new(q[0], q[1], q[2], q[3]))
                .collect(),
        });
    }
    Ok(out)
}
