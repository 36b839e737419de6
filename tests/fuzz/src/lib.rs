//! Fuzz harnesses: one function per parser of outside input, each taking arbitrary bytes.
//!
//! Every harness checks the same contract: no panic, no hang (libFuzzer's `-timeout` in the
//! long run), no single allocation above the bound it states ([`alloc`]), and every rejection an
//! error value whose message names what is wrong. A harness panics when the contract is broken
//! and returns a [`Verdict`] otherwise. The bounded proptest run (`tests/fuzz/tests/`) and the
//! cargo-fuzz targets (`fuzz/`) call the same functions; see `docs/fuzzing.md`.

pub mod alloc;
mod bridge;
pub mod input;
mod messages;
mod parsers;
pub mod seeds;

pub use bridge::bridge_envelope;
pub use messages::{msg_edge, msg_fl_upload, msg_learner, msg_vehicle};
pub use parsers::{
    config_toml, export_json, fuse_json, invm, kitti_calib, kitti_label, kitti_velodyne,
    mcap_recording, weights,
};

/// What a harness did with its input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Accepted,
    /// Refused with an error that passed the message check.
    Rejected,
}

/// A harness: arbitrary bytes in, a verdict out (or a panic when the contract is broken).
pub type Harness = fn(&[u8]) -> Verdict;

/// Every harness by its cargo-fuzz target name.
pub const TARGETS: &[(&str, Harness)] = &[
    ("config_toml", config_toml),
    ("kitti_label", kitti_label),
    ("kitti_calib", kitti_calib),
    ("kitti_velodyne", kitti_velodyne),
    ("fuse_json", fuse_json),
    ("export_json", export_json),
    ("weights", weights),
    ("invm", invm),
    ("msg_edge", msg_edge),
    ("msg_vehicle", msg_vehicle),
    ("msg_learner", msg_learner),
    ("msg_fl_upload", msg_fl_upload),
    ("mcap_recording", mcap_recording),
    ("bridge_envelope", bridge_envelope),
];

/// Panics unless `msg` is a clear rejection: non-empty and naming each of `must_name`.
pub(crate) fn check_message(target: &str, msg: &str, must_name: &[&str]) {
    assert!(
        !msg.trim().is_empty(),
        "{target}: rejection with an empty message"
    );
    for m in must_name {
        assert!(
            msg.contains(m),
            "{target}: rejection {msg:?} does not name {m:?}"
        );
    }
}

/// Bytes as text the way a reader of a text file sees them: invalid UTF-8 is an I/O error of
/// `read_to_string`, before the parser; the harnesses parse the valid prefix instead, so every
/// input reaches the parser.
pub(crate) fn text(data: &[u8]) -> &str {
    match std::str::from_utf8(data) {
        Ok(s) => s,
        // `valid_up_to` is a char boundary.
        Err(e) => std::str::from_utf8(&data[..e.valid_up_to()]).unwrap_or_default(),
    }
}
