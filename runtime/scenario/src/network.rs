//! `[network]` section: how this host joins a multi-host system (docs/multihost.md). The
//! default role `single` is the one-host system of shared memory only, unchanged; `edge` and
//! `vehicle` run a bridge (invs-bridge) that carries the object-level services between hosts
//! on zenoh, signed with ed25519.
//! Not the detector's neural network (invs-perception's `network`).

use invs_config::{FieldError, Validate, check_range, join};
use serde::{Deserialize, Serialize};

/// What this host is in a multi-host system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HostRole {
    /// Everything on one host over shared memory; no bridge.
    Single,
    /// The edge server's host: world (frame clock, truth), edge, bridge.
    Edge,
    /// One intelligent vehicle's host (`vehicle_id`): its world follower, its detector, bridge.
    Vehicle,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    pub role: HostRole,
    /// The vehicle this host runs (role `vehicle`).
    pub vehicle_id: u32,
    /// zenoh endpoints this host listens on (`tcp/0.0.0.0:7447`); the edge listens.
    pub listen: Vec<String>,
    /// zenoh endpoints this host connects to (a vehicle: the edge's `tcp/ADDR:7447`).
    pub connect: Vec<String>,
    /// Folder with the public keys of every host (`edge.pub`, `vehicle_<k>.pub`) and, unless
    /// `secret_key` names another file, this host's own secret key (`<name>.key`); written by
    /// `invs-runtime keygen`.
    pub keys_dir: String,
    /// This host's ed25519 secret key file ("" = `keys_dir/<edge|vehicle_K>.key`).
    pub secret_key: String,
    /// A zenoh configuration file (JSON5) the bridge starts from, e.g. for TLS certificates
    /// (`transport/link/tls/…`); the endpoints and discovery settings above replace its own.
    /// "" = zenoh's defaults.
    pub zenoh_config: String,
    /// First segment of every zenoh key expression (`<key_prefix>/vehicle_0/objects`), so
    /// two systems on one network do not see each other.
    pub key_prefix: String,
    /// Fault injection: delay added to every message this host receives from another (ms).
    pub delay_ms: f64,
    /// Fault injection: fraction of the messages this host receives that are dropped (0..1).
    pub loss: f64,
    /// `[network.ros2]`: the global map (and the lists) as ROS 2 topics by rmw_zenoh's
    /// conventions; off by default.
    pub ros2: Ros2Config,
}

/// `[network.ros2]`: the bridge publishes the global map (and optionally every vehicle's
/// object list) as ROS 2 topics the way rmw_zenoh does (key expressions, liveliness tokens,
/// CDR), on a zenoh session of its own, apart from the signed links between hosts. With role
/// `single` the bridge does only this (`invs-runtime node bridge --ros2`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Config {
    pub enabled: bool,
    /// `ROS_DOMAIN_ID` of the ROS 2 graph (0–232).
    pub domain_id: u32,
    /// The ROS 2 node the topics belong to (`ros2 node list` shows `/<node_name>`).
    pub node_name: String,
    /// Topic of the global map (`visualization_msgs/msg/MarkerArray`).
    pub global_map_topic: String,
    /// Also publish each vehicle's object list, on `vehicle_list_topic` with `{k}` replaced
    /// by the vehicle index.
    pub vehicle_lists: bool,
    pub vehicle_list_topic: String,
    /// zenoh endpoints of the ROS 2 side: by default the local rmw_zenoh router
    /// (`ros2 run rmw_zenoh_cpp rmw_zenohd`), as every rmw_zenoh node connects to it.
    pub connect: Vec<String>,
    /// zenoh endpoints the ROS 2 session listens on (none by default).
    pub listen: Vec<String>,
}

impl Default for Ros2Config {
    fn default() -> Self {
        Self {
            enabled: false,
            domain_id: 0,
            node_name: "invs_bridge".into(),
            global_map_topic: "/invs/global_map".into(),
            vehicle_lists: false,
            vehicle_list_topic: "/invs/vehicle_{k}/local_map".into(),
            connect: vec!["tcp/localhost:7447".into()],
            listen: Vec::new(),
        }
    }
}

/// A ROS 2 name: `/`-separated tokens of `[A-Za-z0-9_]`, not starting with a digit.
fn ros_name_ok(name: &str, absolute: bool) -> bool {
    let body = match name.strip_prefix('/') {
        Some(b) => b,
        None if absolute => return false,
        None => name,
    };
    !body.is_empty()
        && body.split('/').all(|t| {
            !t.is_empty()
                && !t.starts_with(|c: char| c.is_ascii_digit())
                && t.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
        })
}

impl Validate for Ros2Config {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        check_range(s, "domain_id", self.domain_id, 0, 232)?;
        if !ros_name_ok(&self.node_name, false) || self.node_name.contains('/') {
            return Err(FieldError::new(
                join(s, "node_name"),
                format!(
                    "{:?} is not a ROS 2 node name: use [A-Za-z0-9_]",
                    self.node_name
                ),
            ));
        }
        for (field, topic) in [
            ("global_map_topic", self.global_map_topic.as_str()),
            (
                "vehicle_list_topic",
                &self.vehicle_list_topic.replace("{k}", "0"),
            ),
        ] {
            if !ros_name_ok(topic, true) {
                return Err(FieldError::new(
                    join(s, field),
                    format!(
                        "{topic:?} is not an absolute ROS 2 topic name: use /word/word of \
                         [A-Za-z0-9_]"
                    ),
                ));
            }
        }
        if self.vehicle_lists && !self.vehicle_list_topic.contains("{k}") {
            return Err(FieldError::new(
                join(s, "vehicle_list_topic"),
                "needs {k} (the vehicle index) so each vehicle has its own topic",
            ));
        }
        for (i, e) in self.connect.iter().enumerate() {
            check_endpoint(s, "connect", i, e)?;
        }
        for (i, e) in self.listen.iter().enumerate() {
            check_endpoint(s, "listen", i, e)?;
        }
        Ok(())
    }
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            role: HostRole::Single,
            vehicle_id: 0,
            listen: Vec::new(),
            connect: Vec::new(),
            keys_dir: "keys".into(),
            secret_key: String::new(),
            zenoh_config: String::new(),
            key_prefix: "invs".into(),
            delay_ms: 0.0,
            loss: 0.0,
            ros2: Ros2Config::default(),
        }
    }
}

impl NetworkConfig {
    /// This host's name as its key files and the report call it: `edge` or `vehicle_<k>`.
    pub fn host_name(&self) -> String {
        match self.role {
            HostRole::Vehicle => format!("vehicle_{}", self.vehicle_id),
            HostRole::Edge | HostRole::Single => "edge".into(),
        }
    }
}

fn check_endpoint(section: &str, field: &str, i: usize, e: &str) -> Result<(), FieldError> {
    // zenoh locators are `<proto>/<address>`; only the transports this build has are accepted.
    let ok = e
        .split_once('/')
        .is_some_and(|(p, a)| matches!(p, "tcp" | "tls") && !a.is_empty());
    if ok {
        Ok(())
    } else {
        Err(FieldError::new(
            format!("{}[{i}]", join(section, field)),
            format!("{e:?} is not a zenoh endpoint: use tcp/ADDRESS:PORT (or tls/… with TLS)"),
        ))
    }
}

impl Validate for NetworkConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        check_range(s, "vehicle_id", self.vehicle_id, 0, 15)?;
        for (i, e) in self.listen.iter().enumerate() {
            check_endpoint(s, "listen", i, e)?;
        }
        for (i, e) in self.connect.iter().enumerate() {
            check_endpoint(s, "connect", i, e)?;
        }
        if self.key_prefix.is_empty()
            || !self.key_prefix.split('/').all(|p| {
                !p.is_empty()
                    && p.bytes()
                        .all(|b| b.is_ascii_alphanumeric() || b"_-.".contains(&b))
            })
        {
            return Err(FieldError::new(
                join(s, "key_prefix"),
                format!(
                    "{:?} is not a zenoh key prefix: use /-separated words of [A-Za-z0-9_.-]",
                    self.key_prefix
                ),
            ));
        }
        if self.role != HostRole::Single && self.keys_dir.is_empty() {
            return Err(FieldError::new(
                join(s, "keys_dir"),
                "a multi-host role needs the folder of the hosts' public keys",
            ));
        }
        check_range(s, "delay_ms", self.delay_ms, 0.0, 10_000.0)?;
        check_range(s, "loss", self.loss, 0.0, 1.0)?;
        self.ros2.validate(&join(s, "ros2"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_keep_one_host_and_bad_values_are_named() {
        let d = NetworkConfig::default();
        d.validate("network").unwrap();
        assert_eq!(d.role, HostRole::Single);
        let bad = |c: NetworkConfig| c.validate("network").unwrap_err().path;
        assert_eq!(
            bad(NetworkConfig {
                loss: 1.5,
                ..Default::default()
            }),
            "network.loss"
        );
        assert_eq!(
            bad(NetworkConfig {
                connect: vec!["tcp/10.0.0.1:7447".into(), "udp:1".into()],
                ..Default::default()
            }),
            "network.connect[1]"
        );
        assert_eq!(
            bad(NetworkConfig {
                key_prefix: "a//b".into(),
                ..Default::default()
            }),
            "network.key_prefix"
        );
        let t: NetworkConfig =
            toml::from_str("role = 'vehicle'\nvehicle_id = 3\nconnect = ['tcp/1.2.3.4:7447']")
                .unwrap();
        assert_eq!(t.host_name(), "vehicle_3");
        assert!(toml::from_str::<NetworkConfig>("roles = 'edge'").is_err());
    }

    #[test]
    fn ros2_is_off_by_default_and_its_names_are_checked() {
        let d = NetworkConfig::default();
        assert!(!d.ros2.enabled);
        let t: NetworkConfig =
            toml::from_str("[ros2]\nenabled = true\ndomain_id = 7\nvehicle_lists = true").unwrap();
        t.validate("network").unwrap();
        assert_eq!(
            (t.ros2.domain_id, t.ros2.global_map_topic.as_str()),
            (7, "/invs/global_map")
        );
        let bad = |r: Ros2Config| {
            NetworkConfig {
                ros2: r,
                ..Default::default()
            }
            .validate("network")
            .unwrap_err()
            .path
        };
        let r = Ros2Config::default;
        assert_eq!(
            bad(Ros2Config {
                domain_id: 233,
                ..r()
            }),
            "network.ros2.domain_id"
        );
        for topic in ["invs/map", "/invs//map", "/9map", "/invs/map-1"] {
            assert_eq!(
                bad(Ros2Config {
                    global_map_topic: topic.into(),
                    ..r()
                }),
                "network.ros2.global_map_topic",
                "{topic}"
            );
        }
        assert_eq!(
            bad(Ros2Config {
                vehicle_lists: true,
                vehicle_list_topic: "/invs/lists".into(),
                ..r()
            }),
            "network.ros2.vehicle_list_topic"
        );
        assert_eq!(
            bad(Ros2Config {
                node_name: "a/b".into(),
                ..r()
            }),
            "network.ros2.node_name"
        );
        assert_eq!(
            bad(Ros2Config {
                connect: vec!["udp/1:2".into()],
                ..r()
            }),
            "network.ros2.connect[0]"
        );
        assert!(toml::from_str::<NetworkConfig>("[ros2]\ndomain = 1").is_err());
    }
}
