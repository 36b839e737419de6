//! The names of the runtime's nodes (`world`, `vehicle_<k>`, `edge`, the multi-host stand-ins),
//! which the supervisor gives, the edge's FL rounds look for and the bridge holds. Service names
//! are in [`invs_msgs::names`].

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeKind {
    World,
    Vehicle(u32),
    Edge,
    /// Multi-host: vehicle k's host's world, following the edge host's frame ticks.
    HostWorld(u32),
    /// Multi-host: the bridge of the edge host (`None`) or of vehicle k's host.
    Bridge(Option<u32>),
    /// A fleet process of noise-model vehicles `first .. first + count` (each hosted vehicle
    /// is its own iceoryx2 node `vehicle_<k>`; this names the process).
    Fleet {
        first: u32,
        count: u32,
    },
}

/// The node the edge host's bridge holds while vehicle `k`, on its own host, is alive (its
/// signed heartbeats arrive): the edge's FL rounds judge a vehicle's liveness by
/// [`vehicle_present`], whichever host it runs on.
pub fn remote_vehicle_node_name(k: u32) -> String {
    format!("remote_vehicle_{k}")
}

/// Whether the node list of the edge's prefix (names of live nodes) shows vehicle `k`: its
/// own node (one host) or the bridge's stand-in (multi-host).
pub fn vehicle_present<'a>(alive: impl IntoIterator<Item = &'a str>, k: u32) -> bool {
    let own = NodeKind::Vehicle(k).name();
    let remote = remote_vehicle_node_name(k);
    alive.into_iter().any(|n| n == own || n == remote)
}

/// Whether `name` is a node name the runtime itself gives (`world`, `edge`, `monitor`,
/// `vehicle_<k>`): only those say "a runtime is running"; outside clients of any other name
/// come and go freely.
pub fn is_runtime_node_name(name: &str) -> bool {
    matches!(name, "world" | "edge" | "monitor")
        || name
            .strip_prefix("vehicle_")
            .is_some_and(|k| !k.is_empty() && k.bytes().all(|b| b.is_ascii_digit()))
}

impl NodeKind {
    pub fn name(self) -> String {
        match self {
            NodeKind::World => "world".into(),
            NodeKind::Vehicle(k) => format!("vehicle_{k}"),
            NodeKind::Edge => "edge".into(),
            NodeKind::HostWorld(k) => format!("vehicle_{k}_world"),
            NodeKind::Bridge(None) => "bridge_edge".into(),
            NodeKind::Bridge(Some(k)) => format!("bridge_vehicle_{k}"),
            NodeKind::Fleet { first, count } => format!("fleet_{first}-{}", first + count),
        }
    }

    /// The vehicles this node's process is: one for a vehicle, a fleet's range, none else.
    pub fn vehicles(self) -> std::ops::Range<u32> {
        match self {
            NodeKind::Vehicle(k) => k..k + 1,
            NodeKind::Fleet { first, count } => first..first + count,
            _ => 0..0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_runtimes_own_node_names_count() {
        for n in ["world", "edge", "monitor", "vehicle_0", "vehicle_15"] {
            assert!(is_runtime_node_name(n), "{n}");
        }
        for n in [
            "py_client",
            "vehicle_",
            "vehicle_x",
            "edge2",
            "iox2_listener",
            "",
        ] {
            assert!(!is_runtime_node_name(n), "{n}");
        }
        for k in [NodeKind::World, NodeKind::Edge, NodeKind::Vehicle(7)] {
            assert!(is_runtime_node_name(&k.name()));
        }
        // The bridge's stand-in is not a runtime node: it does not block a start.
        assert!(!is_runtime_node_name(&remote_vehicle_node_name(2)));
        // A fleet process is named for the supervisor; its vehicles are `vehicle_<k>` nodes.
        let f = NodeKind::Fleet {
            first: 128,
            count: 128,
        };
        assert_eq!(f.name(), "fleet_128-256");
        assert_eq!(f.vehicles(), 128..256);
        assert_eq!(NodeKind::Vehicle(3).vehicles(), 3..4);
        assert!(NodeKind::Edge.vehicles().is_empty());
    }

    #[test]
    fn a_vehicle_is_present_by_its_own_node_or_the_bridges_stand_in() {
        let alive = ["edge", "vehicle_0", "remote_vehicle_2", "vehicle_30"];
        assert!(vehicle_present(alive, 0));
        assert!(vehicle_present(alive, 2));
        assert!(!vehicle_present(alive, 1));
        assert!(!vehicle_present(alive, 3), "vehicle_30 is not vehicle_3");
    }
}
