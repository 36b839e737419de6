//! A user's clone has nothing beside it: no source, script or config may read a path that
//! climbs above the workspace root (as tests once read `../shared/data/kitti`; that frame now
//! lives in `tests/data/kitti`).
//!
//! The check walks every `.rs`, `.toml`, `.py` and `.sh` file of the workspace (and `.ci/run`),
//! takes each relative path that starts with `..` and counts its leading `..` components against
//! the depth of the directory it is resolved from: the crate's directory for Rust (what
//! `env!("CARGO_MANIFEST_DIR")` joins and where `cargo test` runs), the file's own directory for
//! `include_str!`/`include_bytes!` and for scripts.

use std::path::{Path, PathBuf};

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// Files to scan: sources, configs and scripts; build outputs and VCS data are not the product.
fn scanned_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.expect("a directory entry").path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if path.is_dir() {
            if !matches!(name, "target" | ".git" | "runs" | "node_modules") {
                scanned_files(&path, out);
            }
        } else if matches!(
            path.extension().and_then(|e| e.to_str()),
            Some("rs" | "toml" | "py" | "sh")
        ) || path.ends_with(".ci/run")
        {
            out.push(path);
        }
    }
}

/// The nearest ancestor of `file` (inside `root`) that holds a Cargo.toml.
fn crate_dir(file: &Path, root: &Path) -> PathBuf {
    let mut dir = file.parent().expect("a file has a parent");
    while dir != root && !dir.join("Cargo.toml").is_file() {
        dir = dir.parent().expect("inside the root");
    }
    dir.to_path_buf()
}

fn depth(dir: &Path, root: &Path) -> usize {
    dir.strip_prefix(root)
        .expect("inside the root")
        .components()
        .count()
}

/// Relative paths in `line` that begin with `..`: (byte offset, count of leading `..`).
fn climbing_paths(line: &str) -> Vec<(usize, usize)> {
    let bytes = line.as_bytes();
    let is_path = |b: u8| b.is_ascii_alphanumeric() || b"_./-".contains(&b);
    let mut found = Vec::new();
    let mut i = 0;
    while i + 1 < bytes.len() {
        let starts_token = i == 0 || !is_path(bytes[i - 1]) || bytes[i - 1] == b'/';
        if bytes[i] == b'.' && bytes[i + 1] == b'.' && starts_token {
            let end = (i..bytes.len())
                .find(|&j| !is_path(bytes[j]))
                .unwrap_or(bytes.len());
            let ups = line[i..end].split('/').take_while(|c| *c == "..").count();
            if ups > 0 {
                found.push((i, ups));
            }
            i = end.max(i + 1);
        } else {
            i += 1;
        }
    }
    found
}

/// Every path in the workspace's files that leaves the root, as `file:line: text`.
fn escapes(root: &Path) -> Vec<String> {
    let mut files = Vec::new();
    scanned_files(root, &mut files);
    assert!(files.len() > 50, "scanned only {} files", files.len());
    let this_file = Path::new(file!()).file_name().expect("a file name");
    let mut bad = Vec::new();
    for file in &files {
        // This file names the old path in its documentation and tests.
        if file.ends_with(Path::new("tests/tests").join(this_file)) {
            continue;
        }
        let Ok(text) = std::fs::read_to_string(file) else {
            continue;
        };
        let rust = file.extension().is_some_and(|e| e == "rs");
        let crate_depth = depth(&crate_dir(file, root), root);
        let file_depth = depth(file.parent().expect("a parent"), root);
        let mut previous = "";
        for (n, line) in text.lines().enumerate() {
            let include = |l: &str| l.contains("include_str!(") || l.contains("include_bytes!(");
            let base = if rust && !include(line) && !include(previous) {
                crate_depth
            } else {
                file_depth
            };
            let climbs = climbing_paths(line).into_iter().any(|(_, ups)| ups > base);
            if climbs || line.contains("shared/data") {
                bad.push(format!("{}:{}: {}", file.display(), n + 1, line.trim()));
            }
            previous = line;
        }
    }
    bad
}

#[test]
fn no_file_reads_a_path_above_the_workspace_root() {
    let bad = escapes(&workspace_root());
    assert!(
        bad.is_empty(),
        "paths that climb above the workspace root (a fresh clone has nothing there):\n{}",
        bad.join("\n")
    );
}

#[test]
fn the_check_catches_the_old_kitti_path() {
    // The line services/kitti/tests/real_frame.rs held before the frame moved in: crate depth 2,
    // three `..`.
    let line =
        r#"PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/kitti/training")"#;
    assert_eq!(
        climbing_paths(line).iter().map(|p| p.1).collect::<Vec<_>>(),
        [3]
    );
    let concat = r#"concat!(env!("CARGO_MANIFEST_DIR"), "/../config/crossroad.toml")"#;
    assert_eq!(
        climbing_paths(concat)
            .iter()
            .map(|p| p.1)
            .collect::<Vec<_>>(),
        [1]
    );
    assert!(climbing_paths("let a = b..c; x[1..]").is_empty());
    // And the walk finds such a line in a real tree.
    let dir = std::env::temp_dir().join(format!("invs-self-contained-{}", std::process::id()));
    let krate = dir.join("services/kitti");
    std::fs::create_dir_all(krate.join("tests")).unwrap();
    std::fs::write(krate.join("Cargo.toml"), "[package]\n").unwrap();
    std::fs::write(krate.join("tests/real_frame.rs"), format!("{line}\n")).unwrap();
    for i in 0..60 {
        std::fs::write(dir.join(format!("f{i}.toml")), "a = 1\n").unwrap();
    }
    let found = escapes(&dir);
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(found.len(), 1, "{found:?}");
    assert!(found[0].contains("real_frame.rs:1:"), "{found:?}");
}
