//! No two source files of a crate import each other: a file that needs another's items and is
//! needed by it is one concern in two files, or a shared type in the wrong one (issue 30).
//!
//! For every package of the workspace the check builds the module tree from each crate root
//! (`src/lib.rs`, `src/main.rs`, `src/bin/*.rs`) by following `mod name;` declarations (to
//! `name.rs` or `name/mod.rs`, beside a `mod.rs`/root file or in the folder named after any other
//! file, inline `mod x { … }` blocks included), then reads every path that names a module of the
//! crate: `crate::…`, `super::…`, `self::…` (in code and in `use` trees, groups such as
//! `use crate::{a, b::{c, d}}` expanded; in a `use`, also a first segment naming a child module).
//! A path belongs to the file of its longest module prefix, following `pub use` re-exports (so
//! `crate::World` is the file that defines `World`, not `lib.rs`). Comments, string literals and
//! `#[cfg(test)]` items are not read: a doc link or a test's `use super::*` is no import. A
//! module and its own submodules are one unit (the parent declares them), so only files neither
//! of which contains the other count.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Ident(String),
    PathSep,
    Open(char),
    Close(char),
    Comma,
    Semi,
    Star,
    Pound,
    Other,
}

fn ident(t: Option<&Tok>) -> Option<&str> {
    match t {
        Some(Tok::Ident(s)) => Some(s.as_str()),
        _ => None,
    }
}

/// Rust tokens that matter for paths; comments, literals and lifetimes dropped.
fn lex(src: &str) -> Vec<Tok> {
    let c: Vec<char> = src.chars().collect();
    let n = c.len();
    let mut out = Vec::new();
    let mut i = 0;
    // Skips a quoted string starting at c[i] == '"' (escapes honoured); returns the index past it.
    let skip_str = |mut i: usize| {
        i += 1;
        while i < n && c[i] != '"' {
            i += if c[i] == '\\' { 2 } else { 1 };
        }
        i + 1
    };
    // Skips a raw string whose `#`s start at c[i]; returns the index past it.
    let skip_raw = |mut i: usize| {
        let hashes = c[i..].iter().take_while(|&&h| h == '#').count();
        i += hashes + 1; // the hashes and the opening quote
        while i < n {
            if c[i] == '"'
                && c[i + 1..]
                    .iter()
                    .take(hashes)
                    .filter(|&&h| h == '#')
                    .count()
                    == hashes
            {
                return i + 1 + hashes;
            }
            i += 1;
        }
        n
    };
    while i < n {
        let ch = c[i];
        let next = c.get(i + 1).copied().unwrap_or('\0');
        if ch.is_whitespace() {
            i += 1;
        } else if ch == '/' && next == '/' {
            while i < n && c[i] != '\n' {
                i += 1;
            }
        } else if ch == '/' && next == '*' {
            let mut depth = 0;
            while i < n {
                if c[i] == '/' && c.get(i + 1) == Some(&'*') {
                    depth += 1;
                    i += 2;
                } else if c[i] == '*' && c.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    i += 1;
                }
            }
        } else if ch == '"' {
            i = skip_str(i);
        } else if ch == '\'' {
            // A char literal ('a', '\n', '\u{1F}') or a lifetime ('a).
            if next == '\\' {
                i += 2;
                while i < n && c[i] != '\'' {
                    i += 1;
                }
                i += 1;
            } else if c.get(i + 2) == Some(&'\'') {
                i += 3;
            } else {
                i += 1;
                while i < n && (c[i].is_alphanumeric() || c[i] == '_') {
                    i += 1;
                }
            }
        } else if ch.is_alphabetic() || ch == '_' {
            let start = i;
            while i < n && (c[i].is_alphanumeric() || c[i] == '_') {
                i += 1;
            }
            let word: String = c[start..i].iter().collect();
            let at = c.get(i).copied().unwrap_or('\0');
            match (word.as_str(), at) {
                ("r" | "br" | "cr", '#') if c.get(i + 1).is_some_and(|&h| h == '#' || h == '"') => {
                    i = skip_raw(i)
                }
                ("r" | "br" | "cr", '"') => i = skip_raw(i),
                ("b" | "c", '"') => i = skip_str(i),
                ("b", '\'') => {
                    // A byte literal b'x' / b'\n'.
                    i += 1;
                    i += if c.get(i) == Some(&'\\') { 2 } else { 1 };
                    while i < n && c[i] != '\'' {
                        i += 1;
                    }
                    i += 1;
                }
                ("r", '#') => {
                    // A raw identifier r#name.
                    let s = i + 1;
                    i = s;
                    while i < n && (c[i].is_alphanumeric() || c[i] == '_') {
                        i += 1;
                    }
                    out.push(Tok::Ident(c[s..i].iter().collect()));
                }
                _ => out.push(Tok::Ident(word)),
            }
        } else if ch.is_ascii_digit() {
            while i < n && (c[i].is_alphanumeric() || c[i] == '_') {
                i += 1;
            }
            out.push(Tok::Other);
        } else {
            i += 1;
            out.push(match ch {
                ':' if next == ':' => {
                    i += 1;
                    Tok::PathSep
                }
                '{' | '(' | '[' => Tok::Open(ch),
                '}' | ')' | ']' => Tok::Close(ch),
                ',' => Tok::Comma,
                ';' => Tok::Semi,
                '*' => Tok::Star,
                '#' => Tok::Pound,
                _ => Tok::Other,
            });
        }
    }
    out
}

/// Index past the balanced group opening at `toks[i]`.
fn skip_group(toks: &[Tok], mut i: usize) -> usize {
    let mut depth = 0usize;
    while i < toks.len() {
        match toks[i] {
            Tok::Open(_) => depth += 1,
            Tok::Close(_) => {
                depth = depth.saturating_sub(1);
                if depth == 0 {
                    return i + 1;
                }
            }
            _ => {}
        }
        i += 1;
    }
    i
}

/// The tokens without the items (or statements) under `#[cfg(test)]`.
fn without_test_items(toks: Vec<Tok>) -> Vec<Tok> {
    let is_cfg_test = |t: &[Tok]| {
        let id = |s: &str| Tok::Ident(s.into());
        t.len() >= 7
            && t[..7]
                == [
                    Tok::Pound,
                    Tok::Open('['),
                    id("cfg"),
                    Tok::Open('('),
                    id("test"),
                    Tok::Close(')'),
                    Tok::Close(']'),
                ]
    };
    let mut out = Vec::with_capacity(toks.len());
    let mut i = 0;
    while i < toks.len() {
        if !is_cfg_test(&toks[i..]) {
            out.push(toks[i].clone());
            i += 1;
            continue;
        }
        i += 7;
        // Further attributes, then the item up to its `;` or through its `{ … }` body.
        while toks.get(i) == Some(&Tok::Pound) && toks.get(i + 1) == Some(&Tok::Open('[')) {
            i = skip_group(&toks, i + 1);
        }
        while i < toks.len() {
            match toks[i] {
                Tok::Semi => {
                    i += 1;
                    break;
                }
                Tok::Open('{') => {
                    i = skip_group(&toks, i);
                    break;
                }
                Tok::Open(_) => i = skip_group(&toks, i),
                _ => i += 1,
            }
        }
    }
    out
}

/// A path read from a file, as written: `base` is the module it was written in.
#[derive(Debug, Clone)]
struct RawPath {
    base: Vec<String>,
    segs: Vec<String>,
}

/// Paths of a `use` tree (or of a plain path) starting at `toks[i]`, prefixed by `prefix`; each
/// with the name it binds (`as` renames honoured; `None` for globs). Returns the index past it.
fn parse_tree(
    toks: &[Tok],
    mut i: usize,
    mut prefix: Vec<String>,
    out: &mut Vec<(Vec<String>, Option<String>)>,
) -> usize {
    loop {
        match toks.get(i) {
            Some(Tok::Ident(s)) => {
                prefix.push(s.clone());
                i += 1;
                if toks.get(i) == Some(&Tok::PathSep) {
                    i += 1;
                    continue;
                }
                let mut name = prefix.last().cloned();
                if name.as_deref() == Some("self") {
                    prefix.pop();
                    name = prefix.last().cloned();
                }
                if ident(toks.get(i)) == Some("as") {
                    name = ident(toks.get(i + 1)).map(str::to_string);
                    i += 2;
                }
                out.push((prefix, name));
                return i;
            }
            Some(Tok::Star) => {
                out.push((prefix, None));
                return i + 1;
            }
            Some(Tok::Open('{')) => {
                i += 1;
                while i < toks.len() && toks[i] != Tok::Close('}') {
                    if toks[i] == Tok::Comma {
                        i += 1;
                        continue;
                    }
                    let before = i;
                    i = parse_tree(toks, i, prefix.clone(), out);
                    if i == before {
                        i += 1;
                    }
                }
                return i + 1;
            }
            _ => {
                // `crate::a::Foo::<T>` or a trailing `::`: the path so far.
                if !prefix.is_empty() {
                    out.push((prefix, None));
                }
                return i;
            }
        }
    }
}

/// What one file declares and refers to.
#[derive(Debug, Default)]
struct FileScan {
    /// `mod name;`: (the module path it declares, the inline modules it sits in).
    file_mods: Vec<(Vec<String>, Vec<String>)>,
    /// Inline `mod name { … }` modules (absolute paths).
    inline_mods: Vec<Vec<String>>,
    paths: Vec<RawPath>,
    /// `pub use`: (module, bound name, target).
    reexports: Vec<(Vec<String>, String, RawPath)>,
}

/// Reads one file (module path `module`).
fn scan(src: &str, module: &[String]) -> FileScan {
    let toks = without_test_items(lex(src));
    let mut fs = FileScan::default();
    // Inline modules open around the cursor: (name, brace depth inside it).
    let mut inline: Vec<(String, usize)> = Vec::new();
    let mut depth = 0usize;
    let here = |inline: &[(String, usize)]| -> Vec<String> {
        module
            .iter()
            .cloned()
            .chain(inline.iter().map(|(m, _)| m.clone()))
            .collect()
    };
    let mut i = 0;
    while i < toks.len() {
        match &toks[i] {
            Tok::Open('{') => depth += 1,
            Tok::Close('}') => {
                if inline.last().is_some_and(|(_, d)| *d == depth) {
                    inline.pop();
                }
                depth = depth.saturating_sub(1);
            }
            Tok::Ident(kw) if kw == "mod" => {
                if let Some(name) = ident(toks.get(i + 1)) {
                    let mut path = here(&inline);
                    path.push(name.to_string());
                    match toks.get(i + 2) {
                        Some(Tok::Semi) => fs
                            .file_mods
                            .push((path, inline.iter().map(|(m, _)| m.clone()).collect())),
                        Some(Tok::Open('{')) => {
                            fs.inline_mods.push(path);
                            depth += 1;
                            inline.push((name.to_string(), depth));
                            i += 3;
                            continue;
                        }
                        _ => {}
                    }
                }
            }
            Tok::Ident(kw) if kw == "use" => {
                let public = i > 0
                    && (ident(toks.get(i - 1)) == Some("pub")
                        || (toks[i - 1] == Tok::Close(')')
                            && toks[..i - 1]
                                .iter()
                                .rposition(|t| *t == Tok::Open('('))
                                .is_some_and(|o| o > 0 && ident(toks.get(o - 1)) == Some("pub"))));
                let mut leaves = Vec::new();
                i = parse_tree(&toks, i + 1, Vec::new(), &mut leaves);
                let base = here(&inline);
                for (segs, name) in leaves {
                    let raw = RawPath {
                        base: base.clone(),
                        segs,
                    };
                    if public && let Some(name) = name {
                        fs.reexports.push((base.clone(), name, raw.clone()));
                    }
                    fs.paths.push(raw);
                }
                continue;
            }
            Tok::Ident(kw)
                if matches!(kw.as_str(), "crate" | "super" | "self")
                    && toks.get(i + 1) == Some(&Tok::PathSep) =>
            {
                let mut leaves = Vec::new();
                i = parse_tree(&toks, i, Vec::new(), &mut leaves);
                let base = here(&inline);
                fs.paths.extend(leaves.into_iter().map(|(segs, _)| RawPath {
                    base: base.clone(),
                    segs,
                }));
                continue;
            }
            _ => {}
        }
        i += 1;
    }
    fs
}

/// One crate: its files (path, module path) and what they refer to.
struct CrateTree {
    files: Vec<(PathBuf, Vec<String>)>,
    /// Module path → index into `files` (inline modules map to their file).
    modules: BTreeMap<Vec<String>, usize>,
    reexports: BTreeMap<(Vec<String>, String), RawPath>,
    paths: Vec<(usize, RawPath)>,
}

/// The crate rooted at `root`, its files read through `read` (`None`: no such file).
fn crate_tree(root: &Path, read: &dyn Fn(&Path) -> Option<String>) -> CrateTree {
    let mut tree = CrateTree {
        files: Vec::new(),
        modules: BTreeMap::new(),
        reexports: BTreeMap::new(),
        paths: Vec::new(),
    };
    let mut todo = vec![(root.to_path_buf(), Vec::<String>::new())];
    while let Some((file, module)) = todo.pop() {
        let Some(src) = read(&file) else { continue };
        let idx = tree.files.len();
        tree.files.push((file.clone(), module.clone()));
        tree.modules.insert(module.clone(), idx);
        let fs = scan(&src, &module);
        // `mod x;` in lib.rs, main.rs or a mod.rs looks beside the file; in `a.rs`, in `a/`.
        let owns_dir = module.is_empty() || file.file_name().is_some_and(|n| n == "mod.rs");
        let dir = if owns_dir {
            file.parent().expect("a file has a folder").to_path_buf()
        } else {
            file.with_extension("")
        };
        for (child, inline) in fs.file_mods {
            let name = child.last().expect("a module name");
            let sub = inline.iter().fold(dir.clone(), |d, m| d.join(m));
            let flat = sub.join(format!("{name}.rs"));
            let nested = sub.join(name).join("mod.rs");
            let path = if read(&flat).is_some() { flat } else { nested };
            todo.push((path, child));
        }
        for m in fs.inline_mods {
            tree.modules.insert(m, idx);
        }
        for (module, name, target) in fs.reexports {
            tree.reexports.insert((module, name), target);
        }
        tree.paths.extend(fs.paths.into_iter().map(|p| (idx, p)));
    }
    tree
}

impl CrateTree {
    /// The absolute module path of `p`, or `None` for a path outside the crate (`std::…`).
    fn absolute(&self, p: &RawPath) -> Option<Vec<String>> {
        let mut out = match p.segs.first().map(String::as_str) {
            Some("crate") => Vec::new(),
            Some("self" | "super") => p.base.clone(),
            Some(first) => {
                // A `use` of a child module by its bare name (else an outside crate).
                let mut child = p.base.clone();
                child.push(first.to_string());
                if !self.modules.contains_key(&child) {
                    return None;
                }
                p.base.clone()
            }
            None => return None,
        };
        let skip = usize::from(matches!(p.segs[0].as_str(), "crate" | "self"));
        for s in &p.segs[skip..] {
            match s.as_str() {
                "super" => {
                    out.pop();
                }
                "self" => {}
                _ => out.push(s.clone()),
            }
        }
        Some(out)
    }

    /// The file that holds what `abs` names.
    fn file_of(&self, abs: &[String], hops: usize) -> usize {
        let len = (0..=abs.len())
            .rev()
            .find(|&k| self.modules.contains_key(&abs[..k]))
            .expect("the root module is known");
        let module = abs[..len].to_vec();
        if len < abs.len() && hops < 8 {
            let key = (module.clone(), abs[len].clone());
            if let Some(target) = self.reexports.get(&key).and_then(|t| self.absolute(t)) {
                let mut next = target;
                next.extend_from_slice(&abs[len + 1..]);
                if next != abs {
                    return self.file_of(&next, hops + 1);
                }
            }
        }
        self.modules[&module]
    }

    /// Pairs of files that import each other, neither containing the other.
    fn circles(&self) -> Vec<(PathBuf, PathBuf)> {
        let mut deps: BTreeSet<(usize, usize)> = BTreeSet::new();
        for (from, p) in &self.paths {
            if let Some(abs) = self.absolute(p) {
                deps.insert((*from, self.file_of(&abs, 0)));
            }
        }
        let nested = |a: &[String], b: &[String]| a.starts_with(b) || b.starts_with(a);
        deps.iter()
            .filter(|&&(a, b)| {
                a < b && deps.contains(&(b, a)) && !nested(&self.files[a].1, &self.files[b].1)
            })
            .map(|&(a, b)| {
                let (a, b) = (self.files[a].0.clone(), self.files[b].0.clone());
                if a < b { (a, b) } else { (b, a) }
            })
            .collect()
    }
}

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// Folders holding a package's Cargo.toml.
fn packages(dir: &Path, out: &mut Vec<PathBuf>) {
    let manifest = dir.join("Cargo.toml");
    if std::fs::read_to_string(&manifest).is_ok_and(|t| t.contains("[package]")) {
        out.push(dir.to_path_buf());
    }
    for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.expect("a directory entry").path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if path.is_dir() && !matches!(name, "target" | ".git" | "runs" | "node_modules") {
            packages(&path, out);
        }
    }
}

/// A package's crate roots: the library, the binary, `src/bin/*.rs` and `src/bin/*/main.rs`.
fn crate_roots(package: &Path) -> Vec<PathBuf> {
    let src = package.join("src");
    let mut roots: Vec<PathBuf> = ["lib.rs", "main.rs"]
        .iter()
        .map(|f| src.join(f))
        .filter(|p| p.is_file())
        .collect();
    if let Ok(bins) = std::fs::read_dir(src.join("bin")) {
        for entry in bins.flatten() {
            let p = entry.path();
            if p.extension().is_some_and(|e| e == "rs") {
                roots.push(p);
            } else if p.join("main.rs").is_file() {
                roots.push(p.join("main.rs"));
            }
        }
    }
    roots.sort();
    roots
}

#[test]
fn no_two_files_import_each_other() {
    let root = workspace_root();
    let mut pkgs = Vec::new();
    packages(&root, &mut pkgs);
    let read = |p: &Path| std::fs::read_to_string(p).ok();
    let (mut files, mut bad) = (0, Vec::new());
    for pkg in &pkgs {
        for krate in crate_roots(pkg) {
            let tree = crate_tree(&krate, &read);
            files += tree.files.len();
            for (a, b) in tree.circles() {
                let rel = |p: &Path| p.strip_prefix(&root).unwrap_or(p).display().to_string();
                bad.push(format!("{} <-> {}", rel(&a), rel(&b)));
            }
        }
    }
    // The walk must have found the workspace (20-odd packages, a few hundred files).
    assert!(
        pkgs.len() >= 20 && files >= 150,
        "{} packages, {files} files",
        pkgs.len()
    );
    assert!(
        bad.is_empty(),
        "files that import each other (move what both need into its own module, or into the \
         lower file):\n{}",
        bad.join("\n")
    );
}

/// A crate of in-memory files, as `crate_tree` reads it.
fn circles_in(files: &[(&str, &str)]) -> Vec<(String, String)> {
    let files: BTreeMap<PathBuf, String> = files
        .iter()
        .map(|(p, t)| (PathBuf::from(p), t.to_string()))
        .collect();
    let read = |p: &Path| files.get(p).cloned();
    crate_tree(Path::new("src/lib.rs"), &read)
        .circles()
        .into_iter()
        .map(|(a, b)| (a.display().to_string(), b.display().to_string()))
        .collect()
}

#[test]
fn the_check_catches_two_files_that_import_each_other() {
    let pair = |a: &str, b: &str| vec![(a.to_string(), b.to_string())];
    let lib = "pub mod config;\npub mod map;\n";
    let map = "use crate::config::{Layout, ScenarioConfig};\npub fn new() {}\n";
    // The circle the simulator had: config calls into map, map uses config's types.
    let config = "pub struct ScenarioConfig;\nfn check() { crate::map::new(); }\n";
    assert_eq!(
        circles_in(&[
            ("src/lib.rs", lib),
            ("src/map.rs", map),
            ("src/config.rs", config)
        ]),
        pair("src/config.rs", "src/map.rs")
    );
    // Broken: config no longer reaches map.
    assert!(
        circles_in(&[
            ("src/lib.rs", lib),
            ("src/map.rs", map),
            ("src/config.rs", "pub struct ScenarioConfig;\n")
        ])
        .is_empty()
    );
    // Comments, strings and test items are no imports.
    let quiet = "//! See [`crate::map`].\npub struct ScenarioConfig;\n\
                 const S: &str = \"crate::map::new\";\n\
                 #[cfg(test)]\nmod tests { use crate::map::new; }\n";
    assert!(
        circles_in(&[
            ("src/lib.rs", lib),
            ("src/map.rs", map),
            ("src/config.rs", quiet)
        ])
        .is_empty()
    );
}

#[test]
fn the_check_reads_mod_rs_nested_modules_groups_and_reexports() {
    let pair = |a: &str, b: &str| vec![(a.to_string(), b.to_string())];
    // A group (`use crate::{a, net::{b, c}}`) and `super::super` out of a nested `mod.rs` tree.
    let lib = "pub mod detector;\npub mod net;\n";
    let net = "pub mod layers;\npub use layers::Layer;\n";
    let layers = "pub struct Layer;\nfn f() { super::super::detector::run(); }\n";
    let detector = "use crate::{frame_len, net::{self, Layer}};\npub fn run() {}\n";
    let files = [
        ("src/lib.rs", lib),
        ("src/net/mod.rs", net),
        ("src/net/layers.rs", layers),
        ("src/detector.rs", detector),
    ];
    // `net::Layer` is re-exported: the file that defines it is layers.rs, not net/mod.rs.
    assert_eq!(
        circles_in(&files),
        pair("src/detector.rs", "src/net/layers.rs")
    );
    // `mod x;` inside `a.rs` lives in `a/x.rs`; `super` inside an inline module climbs from it.
    let lib = "mod a;\nmod b;\n";
    let a = "mod x;\nmod inner { fn f() { super::super::b::g(); } }\n";
    let x = "pub fn h() {}\n";
    let b = "pub fn g() { crate::a::x::h(); }\n";
    assert_eq!(
        circles_in(&[
            ("src/lib.rs", lib),
            ("src/a.rs", a),
            ("src/a/x.rs", x),
            ("src/b.rs", b)
        ]),
        Vec::<(String, String)>::new(),
        "a reaches b, b reaches a/x: no pair"
    );
    let x = "pub fn h() { crate::b::g(); }\n";
    assert_eq!(
        circles_in(&[
            ("src/lib.rs", lib),
            ("src/a.rs", a),
            ("src/a/x.rs", x),
            ("src/b.rs", b)
        ]),
        pair("src/a/x.rs", "src/b.rs")
    );
    // A parent and its own submodule are one unit.
    let lib = "mod a;\npub struct E;\n";
    let a = "use crate::E;\nuse self::sub::S;\nmod sub;\npub struct T;\n";
    let sub = "pub struct S;\nfn f(_: super::T) -> super::super::E { E }\n";
    assert!(circles_in(&[("src/lib.rs", lib), ("src/a.rs", a), ("src/a/sub.rs", sub)]).is_empty());
}
