//! `[runtime] detector = "recorded"`: the object lists a recording holds, by vehicle and
//! scenario frame, for fleet-hosted vehicles that publish them again (synthetic load with a
//! real detector's — or a noise model's — lists, frame for frame).
//!
//! The lists are in each vehicle's frame, so they only fit a world whose vehicles drive where
//! they drove: the recording's scenario and traffic (the config it ran with, K included) must
//! be this run's, its `frames` aside; anything else is refused at start, naming what differs.

use crate::detection_from_msg;
use anyhow::Context;
use invs_geometry::Detection;
use invs_msgs::{FrameHeader, ObjectList};
use invs_record::Stream;
use invs_record::reader::Recording;
use std::collections::HashMap;
use std::ops::Range;
use std::path::Path;

/// The lists of vehicles `first..first + n` of one recording.
#[derive(Debug, Default)]
pub struct RecordedLists {
    first: u32,
    /// Per hosted vehicle: scenario frame → its list (the first the recording holds of that
    /// scenario frame: a `--repeat` run's later laps are the same frames again).
    lists: Vec<HashMap<u32, Vec<Detection>>>,
}

impl RecordedLists {
    /// Reads `path` and keeps the lists of `vehicles`. `cfg` is this run's config: the
    /// recording must be of the same scenario and traffic.
    pub fn load(
        path: &Path,
        cfg: &invs_scenario::Config,
        vehicles: Range<u32>,
    ) -> anyhow::Result<Self> {
        let what = || format!("recording {} (`[runtime] recorded_lists`)", path.display());
        let n = vehicles.len();
        let mut out = RecordedLists {
            first: vehicles.start,
            lists: vec![HashMap::new(); n],
        };
        // Kept as they stream past, trimmed to their counts: a city's recording holds K lists
        // of 10 KB a frame, and this fleet needs its own vehicles' few objects.
        let mut malformed = None;
        let rec = Recording::read_with(path, &mut |m| {
            let Stream::Objects(k) = m.stream else {
                return;
            };
            if !vehicles.contains(&k) {
                return;
            }
            let (Some(h), Some(l)) = (
                invs_record::read_pod::<FrameHeader>(&m.header),
                invs_record::read_pod::<ObjectList>(&m.payload),
            ) else {
                malformed.get_or_insert((k, m.log_time_ns));
                return;
            };
            let count = (l.count as usize).min(l.objects.len());
            out.lists[(k - vehicles.start) as usize]
                .entry(h.scenario_frame)
                .or_insert_with(|| l.objects[..count].iter().map(detection_from_msg).collect());
        })
        .with_context(|| format!("cannot read the {}", what()))?;
        let meta = rec
            .require_replayable(invs_transport::my_layout_hash())
            .with_context(|| format!("cannot take lists from the {}", what()))?;
        let theirs = invs_scenario::Config::from_toml_str(&meta.config_toml, path)
            .with_context(|| format!("the {} holds a config this build cannot read", what()))?;
        same_world(cfg, &theirs).with_context(|| {
            format!(
                "the {} is of another world than this run's: its lists are in the frames of \
                 vehicles that drove elsewhere",
                what()
            )
        })?;
        if let Some((k, t)) = malformed {
            anyhow::bail!(
                "the {} has a malformed list of vehicle {k} (log time {t} ns)",
                what()
            );
        }
        if let Some(i) = out.lists.iter().position(HashMap::is_empty) {
            anyhow::bail!(
                "the {} holds no list of vehicle {} (was the run recorded with its object \
                 lists?)",
                what(),
                vehicles.start + i as u32
            );
        }
        Ok(out)
    }

    /// Vehicle `k`'s recorded list of `scenario_frame`, if the recording holds it.
    pub fn get(&self, k: u32, scenario_frame: u32) -> Option<&[Detection]> {
        self.lists
            .get(k.checked_sub(self.first)? as usize)?
            .get(&scenario_frame)
            .map(Vec::as_slice)
    }

    /// Lists held, over every hosted vehicle.
    pub fn len(&self) -> usize {
        self.lists.iter().map(HashMap::len).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Whether two configs drive the same vehicles the same way: equal `[scenario]` (but for the
/// number of frames) and `[traffic]`, and the same LiDAR mount (the lists' frame).
fn same_world(ours: &invs_scenario::Config, theirs: &invs_scenario::Config) -> anyhow::Result<()> {
    let mut s = theirs.scenario.clone();
    s.frames = ours.scenario.frames;
    anyhow::ensure!(
        s == ours.scenario,
        "[scenario] differs (recorded: {:?} seed {}, this run: {:?} seed {})",
        theirs.scenario.name,
        theirs.scenario.seed,
        ours.scenario.name,
        ours.scenario.seed
    );
    anyhow::ensure!(
        theirs.traffic == ours.traffic,
        "[traffic] differs (recorded: {} intelligent and {} ordinary vehicles, this run: {} and \
         {})",
        theirs.traffic.intelligent_vehicles,
        theirs.traffic.ordinary_vehicles,
        ours.traffic.intelligent_vehicles,
        ours.traffic.ordinary_vehicles
    );
    anyhow::ensure!(
        theirs.lidar.mount_height_m == ours.lidar.mount_height_m,
        "[lidar] mount_height_m differs (recorded {} m, this run {} m)",
        theirs.lidar.mount_height_m,
        ours.lidar.mount_height_m
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn crossroad() -> invs_scenario::Config {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/crossroad.toml");
        invs_scenario::Config::load(&p).unwrap().0
    }

    #[test]
    fn another_world_is_named() {
        let a = crossroad();
        let mut b = a.clone();
        b.scenario.frames += 100;
        same_world(&a, &b).unwrap();
        b.scenario.seed += 1;
        let e = same_world(&a, &b).unwrap_err().to_string();
        assert!(
            e.contains("[scenario] differs") && e.contains("seed"),
            "{e}"
        );
        let mut c = a.clone();
        c.traffic.intelligent_vehicles -= 1;
        let e = same_world(&a, &c).unwrap_err().to_string();
        assert!(e.contains("[traffic] differs"), "{e}");
        let mut d = a.clone();
        d.lidar.mount_height_m = 1.73;
        assert!(
            same_world(&a, &d)
                .unwrap_err()
                .to_string()
                .contains("mount_height_m")
        );
    }

    #[test]
    fn lookups_outside_the_hosted_range_are_none() {
        let mut r = RecordedLists {
            first: 4,
            lists: vec![HashMap::new(); 2],
        };
        r.lists[1].insert(7, vec![]);
        assert_eq!(r.get(5, 7), Some(&[][..]));
        assert_eq!(r.get(5, 8), None);
        assert_eq!(r.get(3, 7), None);
        assert_eq!(r.get(6, 7), None);
        assert_eq!(r.len(), 1);
    }
}
