//! The bounded fuzz run of every harness (`docs/fuzzing.md`): seeded proptest inputs, raw random
//! bytes and mutated valid documents, with the allocation bound enforced by the global
//! allocator. Deterministic: a fixed seed per target.

use invs_fuzz::{TARGETS, Verdict, alloc, seeds::seeds};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use std::cell::Cell;

#[global_allocator]
static A: alloc::BoundedAlloc = alloc::BoundedAlloc;

/// Tokens a mutation may insert: numbers at and past the limits of f32/u32/u64, non-finite
/// spellings and the structural characters of TOML, JSON and the KITTI formats.
const TOKENS: &[&str] = &[
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e39",
    "-1e39",
    "0",
    "-0",
    "-1",
    "4294967296",
    "18446744073709551616",
    "1e308",
    "0.0000001",
    "\"\"",
    "[",
    "]",
    "{",
    "}",
    ",",
    ":",
    "=",
    "\n",
    "\"x\"",
    "[[a]]",
    "true",
    "P2:",
    "Car ",
];

/// One edit of a document.
#[derive(Debug, Clone)]
enum Edit {
    Flip(usize, u8),
    Insert(usize, u8),
    Delete(usize, usize),
    Duplicate(usize, usize),
    Token(usize, usize),
    Truncate(usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    let pos = any::<usize>();
    prop_oneof![
        (pos, 1u8..).prop_map(|(p, x)| Edit::Flip(p, x)),
        (pos, any::<u8>()).prop_map(|(p, x)| Edit::Insert(p, x)),
        (pos, 1usize..64).prop_map(|(p, n)| Edit::Delete(p, n)),
        (pos, 1usize..64).prop_map(|(p, n)| Edit::Duplicate(p, n)),
        (pos, 0..TOKENS.len()).prop_map(|(p, t)| Edit::Token(p, t)),
        pos.prop_map(Edit::Truncate),
    ]
}

fn apply(doc: &mut Vec<u8>, e: &Edit) {
    let at = |p: usize, len: usize| if len == 0 { 0 } else { p % len };
    match *e {
        Edit::Flip(p, x) if !doc.is_empty() => {
            let i = at(p, doc.len());
            doc[i] ^= x;
        }
        Edit::Insert(p, x) => {
            let i = at(p, doc.len() + 1);
            doc.insert(i, x);
        }
        Edit::Delete(p, n) if !doc.is_empty() => {
            let i = at(p, doc.len());
            doc.drain(i..(i + n).min(doc.len()));
        }
        Edit::Duplicate(p, n) if !doc.is_empty() => {
            let i = at(p, doc.len());
            let piece = doc[i..(i + n).min(doc.len())].to_vec();
            doc.splice(i..i, piece);
        }
        Edit::Token(p, t) => {
            // Replaces the whitespace-delimited word at `p` (or inserts at the end).
            let i = at(p, doc.len() + 1);
            let end = doc[i..]
                .iter()
                .position(|b| b.is_ascii_whitespace())
                .map_or(doc.len(), |e| i + e);
            doc.splice(i..end, TOKENS[t].bytes());
        }
        Edit::Truncate(p) => {
            let i = at(p, doc.len() + 1);
            doc.truncate(i);
        }
        _ => {}
    }
}

/// Runs `target`'s harness on `raw` random inputs and `mutated` edited seeds; returns the
/// (accepted, rejected) counts of the mutated ones.
fn run(target: &str, seed: u8, raw: u32, mutated: u32) -> (u32, u32) {
    let harness = TARGETS.iter().find(|t| t.0 == target).expect("target").1;
    let config = |cases| Config {
        cases,
        failure_persistence: None,
        rng_algorithm: RngAlgorithm::ChaCha,
        ..Config::default()
    };
    let rng = |s: u8| TestRng::from_seed(RngAlgorithm::ChaCha, &[s; 32]);
    let mut runner = TestRunner::new_with_rng(config(raw), rng(seed));
    runner
        .run(&proptest::collection::vec(any::<u8>(), 0..2048), |data| {
            harness(&data);
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{target} (raw bytes): {e}"));

    let docs = seeds(target);
    assert!(!docs.is_empty(), "{target} has no seeds");
    let counts = (Cell::new(0u32), Cell::new(0u32));
    let mut runner = TestRunner::new_with_rng(config(mutated), rng(seed.wrapping_add(1)));
    let strategy = (0..docs.len(), proptest::collection::vec(edit(), 0..6));
    runner
        .run(&strategy, |(i, edits)| {
            let mut doc = docs[i].clone();
            for e in &edits {
                apply(&mut doc, e);
            }
            match harness(&doc) {
                Verdict::Accepted => counts.0.set(counts.0.get() + 1),
                Verdict::Rejected => counts.1.set(counts.1.get() + 1),
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{target} (mutated seeds): {e}"));
    // A structured run that never gets past the parser (or never fails it) tests little.
    let (a, r) = (counts.0.get(), counts.1.get());
    eprintln!("{target}: {raw} raw inputs; {mutated} mutated seeds: {a} accepted, {r} rejected");
    assert!(
        a > 0 && r > 0,
        "{target}: {a} accepted, {r} rejected of the mutated seeds"
    );
    (a, r)
}

#[test]
fn the_bounded_allocator_is_installed() {
    assert!(alloc::installed());
    let (_, largest) = alloc::with_limit(1 << 20, || std::hint::black_box(vec![0u8; 1000]));
    assert!((1000..1 << 20).contains(&largest), "{largest}");
}

#[test]
fn every_seed_is_accepted() {
    for (name, harness) in TARGETS {
        for (i, s) in seeds(name).iter().enumerate() {
            // The invalid configs, the fuzz-style message streams and the raw INVM seeds are
            // there to be mutated; the others are valid documents.
            let mutate_only = matches!(*name, "invm" | "msg_vehicle" | "msg_learner")
                || (*name == "config_toml" && i >= 3)
                || (*name == "msg_edge" && i > 0)
                || (*name == "bridge_envelope" && i > 0);
            let v = harness(s);
            if !mutate_only {
                assert_eq!(v, Verdict::Accepted, "{name} seed {i}");
            }
        }
    }
}

/// Every crasher the long runs found (`tests/fuzz/regressions/<target>/`), through its harness.
#[test]
fn the_crashers_found_stay_fixed() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("regressions");
    let mut n = 0;
    for (name, harness) in TARGETS {
        let Ok(dir) = std::fs::read_dir(root.join(name)) else {
            continue;
        };
        for f in dir {
            let path = f.expect("readable directory").path();
            harness(&std::fs::read(&path).expect("readable crasher"));
            n += 1;
        }
    }
    assert!(n >= 3, "only {n} crashers under {}", root.display());
}

macro_rules! bounded {
    ($($name:ident: $seed:literal, $raw:literal, $mutated:literal;)*) => {$(
        #[test]
        fn $name() {
            run(stringify!($name), $seed, $raw, $mutated);
        }
    )*};
}

bounded! {
    config_toml: 1, 10_000, 40_000;
    kitti_label: 2, 20_000, 80_000;
    kitti_calib: 3, 20_000, 80_000;
    kitti_velodyne: 4, 20_000, 40_000;
    fuse_json: 5, 20_000, 80_000;
    weights: 6, 10_000, 40_000;
    invm: 7, 20_000, 80_000;
    msg_edge: 8, 10_000, 40_000;
    msg_vehicle: 9, 5_000, 20_000;
    msg_learner: 10, 10_000, 40_000;
    export_json: 11, 20_000, 80_000;
    msg_fl_upload: 12, 10_000, 40_000;
    mcap_recording: 13, 10_000, 20_000;
    // Each input is signed once and verified three times (ed25519): fewer of them.
    bridge_envelope: 14, 5_000, 10_000;
}
