//! Noise-model vehicles (`[runtime] detector = "noise-model"`, synthetic load) end to end: the
//! real binary, 24 vehicles hosted in fleet processes, the world sending what each could see,
//! the edge fusing their lists. Every vehicle's lists reach the edge, the maps are published
//! in time, the report says it is synthetic load, and a killed fleet process is restarted.

use invs_geometry::{Box3d, Detection};
use invs_perception::noise_model::{FitOptions, NoiseModelFit, Provenance, SeenTruth};
use invs_tests::*;
use std::path::{Path, PathBuf};
use std::time::Duration;

const K: u32 = 24;

/// A small error model fitted on made-up frames (the fleet's plumbing is under test here, not
/// the shipped model's fit): detections 0.3 m off the truth, every third object missed.
fn toy_noise_model(dir: &Path) -> PathBuf {
    toy_noise_model_named(dir, "noise_model.json", 0.3)
}

/// As [`toy_noise_model`], with detections `offset_m` off, into `dir`/`name`.
fn toy_noise_model_named(dir: &Path, name: &str, offset_m: f32) -> PathBuf {
    let mut fit = NoiseModelFit::new(FitOptions::default());
    for f in 0..200u32 {
        let seen: Vec<SeenTruth> = (0..10u32)
            .map(|i| {
                let x = 5.0 + 7.0 * i as f32 + (f % 5) as f32;
                let y = -8.0 + 1.7 * i as f32;
                SeenTruth {
                    box_m: Box3d::new([x, y, -1.7].into(), [4.5, 1.9, 1.6].into(), 0.1),
                    range_m: (x * x + y * y).sqrt(),
                    visible_fraction: 0.2 + 0.08 * i as f32,
                }
            })
            .collect();
        let dets: Vec<Detection> = seen
            .iter()
            .enumerate()
            .filter(|(i, _)| !(*i as u32 + f).is_multiple_of(3))
            .map(|(_, s)| {
                let mut b = s.box_m;
                b.center_m.x += offset_m;
                Detection::new(b, 0.8)
            })
            .collect();
        fit.add_frame(&seen, &[], &dets);
    }
    let p = dir.join(name);
    fit.finish(Provenance::default(), "synthetic load (test)")
        .save(&p)
        .expect("saving the toy noise model");
    p
}

/// config/city_grid.toml cut short (60 frames, 60 ordinary vehicles) with K noise-model
/// vehicles, 8 per fleet process (the crossroad keeps its 16 spawn points).
fn fleet_config(dir: &Path) -> PathBuf {
    let model = toy_noise_model(dir);
    let grid = std::fs::read_to_string(workspace_root().join("config/city_grid.toml"))
        .expect("config/city_grid.toml");
    let mut text = String::new();
    for line in grid.lines() {
        let t = line.trim_start();
        let line = if t.starts_with("frames =") {
            "frames = 60".to_string()
        } else if t.starts_with("ordinary_vehicles =") {
            "ordinary_vehicles = 60".to_string()
        } else if t.starts_with("intelligent_vehicles =") {
            format!("intelligent_vehicles = {K}")
        } else if t.starts_with("weights =") {
            // No detector runs; the noise model stands in for it.
            continue;
        } else {
            line.to_string()
        };
        text.push_str(&line);
        text.push('\n');
    }
    text.push_str(&format!(
        "\n[runtime]\ndetector = \"noise-model\"\nnoise_model = {:?}\nfleet_vehicles_per_process = 8\n",
        model.display().to_string()
    ));
    let p = dir.join("grid.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn run(tag: &str, extra: &[&str]) -> (PathBuf, std::process::Child) {
    let dir = temp_dir(tag);
    let cfg = fleet_config(&dir);
    let out_dir = dir.join("out");
    let prefix = unique_prefix(tag);
    let child = system(&cfg, &out_dir, &prefix, extra).spawn().unwrap();
    (out_dir, child)
}

#[test]
fn noise_model_vehicles_in_fleet_processes_reach_the_edge_in_time() {
    let _g = serial();
    let (out_dir, child) = run("noisefleet", &["--set", "runtime.world_edge_rt_priority=3"]);
    let out = wait_with_limit(child, Duration::from_secs(120));
    assert!(out.status.success(), "{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("synthetic load (noise-model)"),
        "the text report says so: {stdout}"
    );
    let r = read_json(&out_dir.join("report.json"));
    assert_eq!(r["synthetic_load"], "synthetic load (noise-model)", "{r:#}");
    assert_eq!(r["detector"], "noise-model");
    assert_eq!(r["vehicles"], K);
    assert_eq!(r["ended"], "scenario complete", "{r:#}");
    // Three fleet processes of 8, no vehicle processes.
    let nodes: Vec<String> = r["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n["node"].as_str().unwrap().to_string())
        .collect();
    for f in ["fleet_0-8", "fleet_8-16", "fleet_16-24"] {
        assert!(nodes.contains(&f.to_string()), "{nodes:?}");
    }
    assert!(
        !nodes.iter().any(|n| n.starts_with("vehicle_")),
        "{nodes:?}"
    );
    // The world and the edge run SCHED_FIFO at 3 where permitted (root), the fleets never.
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    for n in r["nodes"].as_array().unwrap() {
        let name = n["node"].as_str().unwrap();
        let rt = n["rt_priority"].as_u64().unwrap_or_else(|| panic!("{n}"));
        let want = if name == "world" || name == "edge" {
            3
        } else {
            0
        };
        assert!(rt == want || (!root && rt == 0), "{n}");
    }
    // Every frame's map, in time, with every vehicle's list.
    let frames = r["frames"].as_u64().unwrap();
    assert!((58..=60).contains(&frames), "frames {frames}");
    assert_eq!(r["maps_published"].as_u64().unwrap(), frames, "{r:#}");
    assert_eq!(r["deadline_misses"], 0, "{r:#}");
    let expected = r["lists_expected"].as_u64().unwrap();
    assert_eq!(expected, frames * K as u64, "{r:#}");
    let lost = r["lists_late_or_missing"].as_u64().unwrap();
    assert!(
        lost * 100 <= expected,
        "lists late or missing {lost} of {expected}"
    );
    // Every vehicle's lists reached the edge: per vehicle, nearly every frame's.
    let received: Vec<u64> = r["lists_received"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_u64().unwrap())
        .collect();
    assert_eq!(received.len(), K as usize, "{r:#}");
    assert!(
        received.iter().all(|&n| n * 10 >= frames * 9),
        "lists received per vehicle {received:?} of {frames} frames"
    );
    // The lists carry detections (the toy model detects two of three seen objects), and the
    // truth comes from the same visibility cast: the live AP has something to score.
    let ap = &r["ap"]["global_map"];
    assert!(ap["num_det"].as_u64().unwrap() > 0, "{ap:#}");
    assert!(ap["num_gt"].as_u64().unwrap() > 0, "{ap:#}");
    assert!(ap["tp_bev"].as_u64().unwrap() > 0, "{ap:#}");
    // No cloud was cast: the ray-cast stage is empty.
    assert_eq!(r["stages"]["ray_cast"]["count"], 0, "{r:#}");
}

/// SIGKILL one fleet process mid-run: the edge goes on with the others, the supervisor
/// restarts the fleet and its 8 vehicles' lists come back.
#[test]
fn a_killed_fleet_process_is_restarted_and_its_vehicles_return() {
    let _g = serial();
    let (out_dir, child) = run("noisekill", &["--repeat", "--duration", "6s"]);
    let pid = node_pid(&out_dir, "fleet_8-16", Duration::from_secs(30));
    // The frame clock runs once the world is listed.
    node_pid(&out_dir, "world", Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(1500));
    signal(pid, libc::SIGKILL);
    let out = wait_with_limit(child, Duration::from_secs(90));
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&out_dir.join("report.json"));
    let fleet = report_node(&r, "fleet_8-16");
    assert_eq!(fleet["restarts"], 1, "{fleet:#}");
    assert_eq!(fleet["running"], false, "stopped at the end: {fleet:#}");
    // Its vehicles came back: each of them was seen again after the death.
    let recovered: Vec<&str> = r["recoveries"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|x| x["node"].as_str())
        .collect();
    for v in 8..16 {
        let name = format!("vehicle_{v}");
        assert!(recovered.contains(&name.as_str()), "{name}: {recovered:?}");
    }
    assert!(r["frames"].as_u64().unwrap() > 60, "{r:#}");
}

/// Per (vehicle, scenario frame), the first list a recording holds; per scenario frame, the
/// first global map with every vehicle's list in it.
type Lists = std::collections::BTreeMap<(u32, u32), Vec<invs_msgs::ObjectMsg>>;
type Maps = std::collections::BTreeMap<u32, Vec<invs_msgs::MapObject>>;

fn lists_and_full_maps(path: &Path) -> (Lists, Maps) {
    use invs_msgs::{FrameHeader, GlobalMap, MapHeader, ObjectList};
    use invs_record::{Stream, read_pod, reader::Recording};
    let rec = Recording::read(path).unwrap();
    assert!(rec.damage.is_none(), "{:?}", rec.damage);
    let (mut lists, mut maps) = (Lists::new(), Maps::new());
    for m in &rec.raw {
        match m.stream {
            Stream::Objects(k) => {
                let h = read_pod::<FrameHeader>(&m.header).unwrap();
                let l = read_pod::<ObjectList>(&m.payload).unwrap();
                lists
                    .entry((k, h.scenario_frame))
                    .or_insert_with(|| l.objects[..l.count as usize].to_vec());
            }
            Stream::GlobalMap => {
                let h = read_pod::<MapHeader>(&m.header).unwrap();
                let g = read_pod::<GlobalMap>(&m.payload).unwrap();
                if h.received_lists == K {
                    maps.entry(h.scenario_frame)
                        .or_insert_with(|| g.objects[..g.count as usize].to_vec());
                }
            }
            _ => {}
        }
    }
    (lists, maps)
}

/// `detector = "recorded"`: a noise-model run recorded, then run again from its recording.
/// Every vehicle publishes, frame for frame, the list it published then, the edge fuses the
/// same maps from them, and the report says which synthetic load it was. The recorded run
/// used another error model than the config's (2 m off, not 0.3 m), so lists equal to the
/// recording's cannot come from the config's model. A recording of another scenario seed is
/// refused, naming the difference.
#[test]
fn recorded_lists_are_published_again_frame_for_frame() {
    let _g = serial();
    let dir = temp_dir("recorded");
    let cfg = fleet_config(&dir);
    let first = dir.join("first.mcap");
    let run = |out: &str, tag: &str, extra: &[&str]| {
        let child = system(&cfg, &dir.join(out), &unique_prefix(tag), extra)
            .spawn()
            .unwrap();
        wait_with_limit(child, Duration::from_secs(120))
    };
    let other_model = toy_noise_model_named(&dir, "other_model.json", 2.0);
    let other = format!("runtime.noise_model={}", other_model.display());
    let out = run(
        "out1",
        "recorded1",
        &["--record", first.to_str().unwrap(), "--set", &other],
    );
    assert!(out.status.success(), "{}", text(&out));

    let second = dir.join("second.mcap");
    let from = format!("runtime.recorded_lists={}", first.display());
    let out = run(
        "out2",
        "recorded2",
        &[
            "--record",
            second.to_str().unwrap(),
            "--set",
            "runtime.detector=recorded",
            "--set",
            &from,
        ],
    );
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&dir.join("out2/report.json"));
    assert_eq!(r["detector"], "recorded", "{r:#}");
    assert_eq!(r["synthetic_load"], "synthetic load (recorded lists)");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("synthetic load (recorded lists): the vehicles' lists are published again"),
        "the text report says so: {stdout}"
    );
    assert_eq!(r["deadline_misses"], 0, "{r:#}");

    let (lists1, maps1) = lists_and_full_maps(&first);
    let (lists2, maps2) = lists_and_full_maps(&second);
    // Every list of the second run is the first run's list of that vehicle and frame.
    assert!(
        lists2.len() * 10 >= lists1.len() * 9,
        "{} of {}",
        lists2.len(),
        lists1.len()
    );
    let objects: usize = lists2.values().map(Vec::len).sum();
    assert!(objects > 0, "the toy model's lists carry detections");
    for (key, l) in &lists2 {
        assert_eq!(Some(l), lists1.get(key), "vehicle, scenario frame {key:?}");
    }
    // Frames fused from all K lists in both runs gave the same map.
    let both: Vec<u32> = maps2
        .keys()
        .filter(|f| maps1.contains_key(f))
        .copied()
        .collect();
    assert!(
        both.len() >= 40,
        "frames fused whole in both runs: {}",
        both.len()
    );
    for f in both {
        assert_eq!(maps1[&f], maps2[&f], "scenario frame {f}");
    }

    // Another seed's world: the fleet refuses the recording and names why.
    let seed = "scenario.seed=9";
    let out = run(
        "out3",
        "recorded3",
        &[
            "--set",
            "runtime.detector=recorded",
            "--set",
            &from,
            "--set",
            seed,
        ],
    );
    assert!(!out.status.success(), "{}", text(&out));
    let log = std::fs::read_to_string(dir.join("out3/logs/fleet_0-8.log")).unwrap_or_default();
    let all = format!("{}{log}", text(&out));
    assert!(all.contains("[scenario] differs"), "{all}");
}
