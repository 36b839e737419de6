//! invs-tests: end-to-end, fault-injection and soak tests of the real `invs-runtime` binary.
//!
//! Helpers: find (or build once) `target/release/invs-runtime`, write a test config next to a
//! unique iceoryx2 prefix, start runs and read their reports. Tests that start whole systems
//! take [`serial`] so they do not fight over the machine's two cores.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

/// The workspace root (this crate lives in `tests/`).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// `target/<profile>/invs-runtime` next to the test executable (`target/<profile>/deps/…`),
/// built with `cargo build --release -p invs-runtime` once if it is missing.
pub fn runtime_bin() -> PathBuf {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        let exe = std::env::current_exe().expect("test executable path");
        let profile_dir = exe
            .parent()
            .and_then(|d| d.parent())
            .expect("target/<profile>/deps/<test>")
            .to_path_buf();
        let bin = profile_dir.join("invs-runtime");
        if !bin.exists() {
            let st = Command::new(env!("CARGO"))
                .args(["build", "--release", "-p", "invs-runtime"])
                .current_dir(workspace_root())
                .status()
                .expect("running cargo build");
            assert!(st.success(), "cargo build --release -p invs-runtime failed");
        }
        let release = workspace_root().join("target/release/invs-runtime");
        if bin.exists() { bin } else { release }
    })
    .clone()
}

/// Whole-system tests run one at a time.
pub fn serial() -> MutexGuard<'static, ()> {
    static M: Mutex<()> = Mutex::new(());
    M.lock().unwrap_or_else(|e| e.into_inner())
}

/// A prefix no other test (or test run) uses.
pub fn unique_prefix(tag: &str) -> String {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_micros()
        % 1_000_000_000;
    format!("invst_{tag}_{}_{t}_", std::process::id())
}

/// A fresh folder under the system temp dir.
pub fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(unique_prefix(tag));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Which detector the vehicles of a test run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TestDetector {
    /// The real sparse-conv detector with seeded, untrained weights: the real compute path
    /// (AP is near zero, timing is real).
    LearnedUntrained,
    /// Empty lists (transport and fault tests).
    None,
}

/// `config/smoke.toml` plus a `[runtime]` section, written into `dir`.
pub fn smoke_config(dir: &Path, detector: TestDetector, extra_runtime: &str) -> PathBuf {
    let smoke = std::fs::read_to_string(workspace_root().join("config/smoke.toml"))
        .expect("config/smoke.toml");
    let mut text = String::new();
    let mut in_detector = false;
    for line in smoke.lines() {
        let t = line.trim();
        if t.starts_with('[') {
            in_detector = t == "[detector]";
        }
        // The weights path is replaced below for the learned detector.
        if in_detector && t.starts_with("weights") {
            continue;
        }
        text.push_str(line);
        text.push('\n');
    }
    let det = match detector {
        TestDetector::None => "none",
        TestDetector::LearnedUntrained => {
            let w = dir.join("untrained.safetensors");
            let d = invs_perception::Detector::new(
                &invs_perception::NetworkConfig::default(),
                7,
                invs_perception::DecodeParams::default(),
            );
            d.save(&w).expect("saving untrained weights");
            if !text.contains("[detector]") {
                text.push_str("\n[detector]\n");
            }
            text = text.replace(
                "[detector]\n",
                &format!("[detector]\nweights = {:?}\n", w.display().to_string()),
            );
            "learned"
        }
    };
    text.push_str(&format!(
        "\n[runtime]\ndetector = \"{det}\"\n{extra_runtime}\n"
    ));
    let p = dir.join("test.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// Replaces the `[learning]` section of a config written by [`smoke_config`] with `learning`
/// (TOML lines) and applies `(from, to)` text substitutions elsewhere (e.g. the frame count).
pub fn with_learning(cfg: &Path, learning: &str, subst: &[(&str, &str)]) {
    let text = std::fs::read_to_string(cfg).unwrap();
    let mut out = String::new();
    let mut in_learning = false;
    for line in text.lines() {
        let t = line.trim();
        if t.starts_with('[') {
            in_learning = t == "[learning]";
            if in_learning {
                continue;
            }
        }
        if !in_learning {
            out.push_str(line);
            out.push('\n');
        }
    }
    for (a, b) in subst {
        assert!(out.contains(a), "{a:?} not in the config");
        out = out.replacen(a, b, 1);
    }
    out.push_str(&format!("\n[learning]\n{learning}\n"));
    std::fs::write(cfg, out).unwrap();
}

/// Waits until `file` contains `needle`.
pub fn wait_for_text(file: &Path, needle: &str, limit: Duration) {
    let t0 = Instant::now();
    loop {
        if std::fs::read_to_string(file).is_ok_and(|t| t.contains(needle)) {
            return;
        }
        assert!(
            t0.elapsed() < limit,
            "{needle:?} not in {} after {limit:?}",
            file.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// `invs-runtime --config CFG` with `args`, stdout/stderr captured.
pub fn runtime(cfg: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(runtime_bin());
    c.arg("--config").arg(cfg).args(args);
    c.current_dir(workspace_root());
    c.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

/// A whole run: `invs-runtime --config CFG --out OUT_DIR --prefix PREFIX --quiet` with `extra`
/// after those, stdout/stderr captured.
pub fn system(cfg: &Path, out_dir: &Path, prefix: &str, extra: &[&str]) -> Command {
    let mut c = runtime(
        cfg,
        &[
            "--out",
            out_dir.to_str().unwrap(),
            "--prefix",
            prefix,
            "--quiet",
        ],
    );
    c.args(extra);
    c
}

/// Waits for a child with a limit; kills it (and fails) past the limit.
pub fn wait_with_limit(mut child: Child, limit: Duration) -> Output {
    let t0 = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "process ran past {limit:?}\nstdout:\n{}\nstderr:\n{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Reads a JSON file the runtime wrote; a repeated key in any object fails the test (a reader
/// would see one of the two values, and which one depends on the reader).
pub fn read_json(p: &Path) -> serde_json::Value {
    let t = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    invs_realtime::report::parse_json_unique_keys(&t)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The entry of `node` in a report's `nodes` list (fails the test if it is not there).
pub fn report_node<'r>(r: &'r serde_json::Value, node: &str) -> &'r serde_json::Value {
    r["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["node"] == node)
        .unwrap_or_else(|| panic!("no node {node}: {r:#}"))
}

/// Pid of `node` from the run's `nodes.json`, once it is listed and running.
pub fn node_pid(out: &Path, node: &str, limit: Duration) -> u32 {
    let t0 = Instant::now();
    loop {
        if let Ok(t) = std::fs::read_to_string(out.join("nodes.json"))
            && let Ok(v) = serde_json::from_str::<serde_json::Value>(&t)
            && let Some(n) = v
                .as_array()
                .and_then(|a| a.iter().find(|n| n["node"] == node && n["running"] == true))
        {
            return n["pid"].as_u64().unwrap() as u32;
        }
        assert!(
            t0.elapsed() < limit,
            "{node} not in nodes.json after {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

pub fn signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a pid this test started (directly or via the runtime).
    let r = unsafe { libc::kill(pid as i32, sig) };
    assert_eq!(r, 0, "kill({pid}, {sig}) failed");
}

pub fn text(out: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// The deadline figures of a normal smoke run: at most 1 frame in 20 misses its deadline (this
/// 2-core machine, shared with other work, misses a few; a broken or disturbed frame path misses
/// most) and the misses add up (`late_maps + unpublished_frames`).
pub fn assert_normal_deadlines(r: &serde_json::Value) {
    let get = |k: &str| {
        r[k].as_u64()
            .unwrap_or_else(|| panic!("{k} missing: {r:#}"))
    };
    let (frames, misses) = (get("frames"), get("deadline_misses"));
    assert!(frames > 0, "{r:#}");
    assert!(
        misses * 20 <= frames,
        "{misses} deadline misses in {frames} frames (a normal run: at most 5 %)"
    );
    assert_eq!(
        misses,
        get("late_maps") + get("unpublished_frames"),
        "{r:#}"
    );
}

/// Runs `program args`, returning its stdout, or fails the test saying how to install it: an
/// outside-client test never passes silently without its tool.
pub fn require_tool(program: &str, args: &[&str], want: &str, install: &str) -> String {
    let out = Command::new(program).args(args).output();
    let text = match &out {
        Ok(o) if o.status.success() => String::from_utf8_lossy(&o.stdout).trim().to_string(),
        Ok(o) => format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => e.to_string(),
    };
    assert!(
        text == want,
        "`{program} {}` gave {text:?}, not {want:?}: install it with `{install}` (.ci/run does)",
        args.join(" ")
    );
    text
}

/// The `iox2` CLI of iceoryx2 0.10.0 (with its `service` command) is installed.
pub fn require_iox2() {
    require_tool(
        "iox2",
        &["service", "--version"],
        "iox2 service 0.10.0",
        "cargo install iceoryx2-cli --version 0.10.0 --locked",
    );
}

/// `python3` with the `iceoryx2` 0.10.0 package.
pub fn require_python_iceoryx2() {
    require_tool(
        "python3",
        &[
            "-c",
            "import importlib.metadata as m, iceoryx2; print(m.version('iceoryx2'))",
        ],
        "0.10.0",
        "python3 -m pip install iceoryx2==0.10.0",
    );
}

/// `python3 -c "import IMPORTS"` works, or the test fails saying how to install what is
/// missing; with INVS_ALLOW_SKIP=1 a missing package skips it instead (loudly). False: skip.
/// `what` names the packages in the messages ("the ROS 2 bag readers").
pub fn python_imports_or_skip(imports: &str, what: &str, install: &str) -> bool {
    let probe = Command::new("python3")
        .args(["-c", &format!("import {imports}")])
        .output();
    let why = match &probe {
        Ok(o) if o.status.success() => return true,
        Ok(o) => String::from_utf8_lossy(&o.stderr).trim().to_string(),
        Err(e) => e.to_string(),
    };
    let install = format!("{install} (tests/run.sh does)");
    if std::env::var("INVS_ALLOW_SKIP").as_deref() == Ok("1") {
        eprintln!(
            "\n!!!!!!!! SKIPPED: {what} missing ({why}); INVS_ALLOW_SKIP=1 lets this test pass \
             without running. Install: {install}\n"
        );
        return false;
    }
    panic!("{what} missing ({why}): {install}");
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}
