//! rmw_zenoh's conventions (ros2/rmw_zenoh `docs/design.md`, `liveliness_utils.cpp`,
//! `attachment_helpers.cpp`, `qos.cpp`), so a ROS 2 node on `rmw_zenoh_cpp` sees what the
//! bridge publishes as an ordinary topic:
//! - data on `<domain_id>/<topic without its leading />/<DDS type name>/<RIHS01 type hash>`;
//! - a liveliness token per entity: the node
//!   `@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>` and each publisher
//!   `@ros2_lv/<domain>/<zid>/<nid>/<eid>/MP/<enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>`,
//!   names mangled (`/` → `%`), so `ros2 topic list` and `ros2 node list` show them;
//! - each message's attachment: sequence number (i64 LE, from 1), source timestamp (i64 LE, ns
//!   since the UNIX epoch), the GID's length (LEB128, 16) and the 16-byte GID — 33 bytes;
//! - the GID of an entity: XXH3-128 of its liveliness key expression, low 64 bits then high,
//!   each little-endian.

/// Entity kinds of the liveliness tokens.
pub const NODE: &str = "NN";
pub const PUBLISHER: &str = "MP";

/// The DDS type name of a ROS 2 message type: `visualization_msgs/msg/MarkerArray` →
/// `visualization_msgs::msg::dds_::MarkerArray_`.
pub fn dds_type_name(ros_type: &str) -> String {
    match ros_type.rsplit_once('/') {
        Some((pkg_msg, name)) => format!("{}::dds_::{name}_", pkg_msg.replace('/', "::")),
        None => format!("{ros_type}_"),
    }
}

/// `/` → `%`: a name as one chunk of a liveliness key expression.
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// The key expression a topic's messages are put on.
pub fn topic_key_expr(domain_id: u32, topic: &str, dds_type: &str, type_hash: &str) -> String {
    format!(
        "{domain_id}/{}/{dds_type}/{type_hash}",
        topic.trim_start_matches('/').trim_end_matches('/')
    )
}

/// The QoS of a publisher, as far as its liveliness token carries it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    pub reliable: bool,
    pub transient_local: bool,
    /// KEEP_LAST depth.
    pub depth: u32,
}

/// rmw_zenoh's default QoS: reliable, volatile, keep last 42; a token names only what
/// differs from it.
const DEFAULT_DEPTH: u32 = 42;

impl Qos {
    /// `reliability:durability:history,depth:deadline:lifespan:liveliness` with the values
    /// equal to rmw_zenoh's defaults left empty (`qos_to_keyexpr`); the numbers are
    /// rmw_qos_profile_t's enums (BEST_EFFORT 2, TRANSIENT_LOCAL 1). Deadline, lifespan and
    /// liveliness stay the defaults (infinite, automatic).
    pub fn key(&self) -> String {
        let reliability = if self.reliable { "" } else { "2" };
        let durability = if self.transient_local { "1" } else { "" };
        let depth = if self.depth == DEFAULT_DEPTH {
            String::new()
        } else {
            self.depth.to_string()
        };
        format!("{reliability}:{durability}:,{depth}:,:,:,,")
    }
}

/// The liveliness token of a node (root namespace, no enclave: both `%`).
pub fn node_token(domain_id: u32, zid: &str, node_id: u32, node: &str) -> String {
    format!("@ros2_lv/{domain_id}/{zid}/{node_id}/{node_id}/{NODE}/%/%/{node}")
}

/// What a publisher's liveliness token names.
#[derive(Debug, Clone)]
pub struct PublisherEntity<'a> {
    pub domain_id: u32,
    pub zid: &'a str,
    pub node_id: u32,
    pub entity_id: u32,
    pub node: &'a str,
    pub topic: &'a str,
    pub dds_type: &'a str,
    pub type_hash: &'a str,
    pub qos: Qos,
}

impl PublisherEntity<'_> {
    pub fn token(&self) -> String {
        format!(
            "@ros2_lv/{}/{}/{}/{}/{PUBLISHER}/%/%/{}/{}/{}/{}/{}",
            self.domain_id,
            self.zid,
            self.node_id,
            self.entity_id,
            mangle(self.node),
            mangle(self.topic),
            mangle(self.dds_type),
            mangle(self.type_hash),
            self.qos.key()
        )
    }
}

/// An entity's GID: XXH3-128 of its liveliness key expression (`simplified_XXH3_128bits`),
/// stored low 64 bits first, little-endian as on the hosts rmw_zenoh runs on.
pub fn gid(token: &str) -> [u8; 16] {
    let h = xxhash_rust::xxh3::xxh3_128(token.as_bytes());
    let mut g = [0u8; 16];
    g[..8].copy_from_slice(&(h as u64).to_le_bytes());
    g[8..].copy_from_slice(&((h >> 64) as u64).to_le_bytes());
    g
}

/// Bytes of a message attachment.
pub const ATTACHMENT_BYTES: usize = 33;

/// A message's attachment as rmw_zenoh's `AttachmentData::serialize_to_zbytes` writes it
/// (zenoh-ext serialization: two i64, then the GID as a sequence — its length as LEB128).
pub fn attachment(
    sequence: i64,
    source_timestamp_ns: i64,
    gid: &[u8; 16],
) -> [u8; ATTACHMENT_BYTES] {
    let mut a = [0u8; ATTACHMENT_BYTES];
    a[..8].copy_from_slice(&sequence.to_le_bytes());
    a[8..16].copy_from_slice(&source_timestamp_ns.to_le_bytes());
    a[16] = 16;
    a[17..].copy_from_slice(gid);
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    // The examples of rmw_zenoh's docs/design.md.
    const STRING_HASH: &str =
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18";

    #[test]
    fn key_expressions_and_tokens_are_design_md_examples() {
        let t = dds_type_name("std_msgs/msg/String");
        assert_eq!(t, "std_msgs::msg::dds_::String_");
        assert_eq!(
            topic_key_expr(0, "/chatter", &t, STRING_HASH),
            format!("0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}")
        );
        assert_eq!(
            topic_key_expr(0, "/robot1/chatter", &t, STRING_HASH),
            format!("0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}")
        );
        assert_eq!(
            node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "listener"),
            "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
        );
        // The talker's publisher: keep last 7, otherwise rmw_zenoh's defaults.
        let p = PublisherEntity {
            domain_id: 2,
            zid: "8b20917502ee955ac4476e0266340d5c",
            node_id: 0,
            entity_id: 10,
            node: "talker",
            topic: "/chatter",
            dds_type: &t,
            type_hash: STRING_HASH,
            qos: Qos {
                reliable: true,
                transient_local: false,
                depth: 7,
            },
        };
        assert_eq!(
            p.token(),
            format!(
                "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/\
                 std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
            )
        );
        let q = |reliable, transient_local, depth| {
            Qos {
                reliable,
                transient_local,
                depth,
            }
            .key()
        };
        assert_eq!(q(true, false, 42), "::,:,:,:,,");
        assert_eq!(q(false, true, 1), "2:1:,1:,:,:,,");
        assert_eq!(
            dds_type_name("visualization_msgs/msg/MarkerArray"),
            "visualization_msgs::msg::dds_::MarkerArray_"
        );
    }

    #[test]
    fn the_gid_is_xxh3_128_low_half_first_and_the_attachment_is_33_bytes() {
        // XXH3-128 of "" is 99aa06d3014798d8 6001c324468d497f (high, low).
        let g = gid("");
        assert_eq!(&g[..8], &0x6001_c324_468d_497fu64.to_le_bytes());
        assert_eq!(&g[8..], &0x99aa_06d3_0147_98d8u64.to_le_bytes());
        let a = attachment(1, 1_700_000_000_123_456_789, &g);
        assert_eq!(&a[..8], &[1, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(
            i64::from_le_bytes(a[8..16].try_into().unwrap()),
            1_700_000_000_123_456_789
        );
        assert_eq!(a[16], 16);
        assert_eq!(&a[17..], &g);
    }
}
