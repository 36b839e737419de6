//! Loads the simulator's sections of the repository's scenario files.
#![allow(dead_code)]

use invs_sim::World;
use invs_sim::config::{LidarConfig, ScenarioConfig, TrafficConfig};
use serde::Deserialize;

#[derive(Deserialize)]
pub struct Sections {
    pub scenario: ScenarioConfig,
    pub traffic: TrafficConfig,
    pub lidar: LidarConfig,
}

pub fn sections(name: &str) -> Sections {
    let path = format!("{}/../config/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap();
    toml::from_str(&text).unwrap()
}

pub fn world(name: &str) -> World {
    let s = sections(name);
    World::new(&s.scenario, &s.traffic, &s.lidar).unwrap()
}

pub fn world_with(name: &str, f: impl FnOnce(&mut Sections)) -> World {
    let mut s = sections(name);
    f(&mut s);
    World::new(&s.scenario, &s.traffic, &s.lidar).unwrap()
}
