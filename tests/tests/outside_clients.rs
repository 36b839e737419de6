//! Outside clients against a live run: the commands of docs/messages.md's "Looking at a live
//! run" (the Python example and the `iox2` CLI), run as the docs write them, with this test's
//! prefix and folders. Without `iox2` 0.10.0 or the Python `iceoryx2` 0.10.0 the test fails and
//! says how to install them (.ci/run does).

use invs_tests::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

/// The commands of the `sh` block under "## Looking at a live run", one per line.
fn documented_commands() -> Vec<String> {
    let doc = std::fs::read_to_string(workspace_root().join("docs/messages.md")).unwrap();
    let section = doc
        .split_once("## Looking at a live run")
        .expect("docs/messages.md has \"## Looking at a live run\"")
        .1;
    let block = section
        .split_once("```sh\n")
        .and_then(|(_, b)| b.split_once("```"))
        .expect("a ```sh block in \"Looking at a live run\"")
        .0;
    block
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(String::from)
        .collect()
}

/// `bash -c line` in `cwd`: (exit success, stdout, stderr).
fn sh(line: &str, cwd: &Path) -> (bool, String, String) {
    let child = Command::new("bash")
        .args(["-c", line])
        .current_dir(cwd)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = wait_with_limit(child, Duration::from_secs(60));
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// What each documented command must print; the kinds of command a run went through.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Python,
    Setup,
    Cd,
    List,
    Details,
    Hz,
}

fn check(line: &str, stdout: &str, prefix: &str) -> Kind {
    if line.starts_with("python3 examples/python/global_map_subscriber.py") {
        let want: usize = line
            .split_once("--count ")
            .and_then(|(_, c)| c.split_whitespace().next())
            .and_then(|c| c.parse().ok())
            .expect("the Python command has --count N");
        let frames: Vec<u64> = stdout
            .lines()
            .filter_map(|l| l.strip_prefix("frame "))
            .map(|l| l.split_whitespace().next().unwrap().parse().unwrap())
            .collect();
        assert_eq!(frames.len(), want, "one line per map: {stdout}");
        assert!(
            frames.windows(2).all(|w| w[0] < w[1]),
            "maps in frame order: {frames:?}"
        );
        assert!(stdout.contains("lists "), "{stdout}");
        return Kind::Python;
    }
    if line.starts_with("mkdir ") {
        return Kind::Setup;
    }
    if line.starts_with("iox2 service list") {
        for s in [
            "PublishSubscribe(\"invs/edge/global_map\")",
            "Event(\"invs/edge/global_map\")",
            "PublishSubscribe(\"invs/world/tick\")",
            "PublishSubscribe(\"invs/world/vehicle_1/points\")",
            "PublishSubscribe(\"invs/vehicle_0/objects\")",
        ] {
            assert!(
                stdout.contains(s),
                "{s} not listed (prefix {prefix}):\n{stdout}"
            );
        }
        return Kind::List;
    }
    if line.starts_with("iox2 service details invs/edge/global_map") {
        let layout = format!("value: \"{:016x}\"", invs_transport::my_layout_hash());
        for s in [
            "key: \"invs.layout\"",
            layout.as_str(),
            "type_name: \"invs::GlobalMap\"",
            "type_name: \"invs::MapHeader\"",
            "size: 98312",
            "size: 8408",
            "history_size: 1",
            "max_subscribers: 19",
            "name: Some(\"edge\")",
        ] {
            assert!(stdout.contains(s), "{s} not in the details:\n{stdout}");
        }
        return Kind::Details;
    }
    if line.starts_with("iox2 service hz invs/edge/global_map") {
        let rates: Vec<f64> = stdout
            .lines()
            .filter_map(|l| l.trim().strip_prefix("rate_hz: "))
            .map(|r| r.trim_end_matches(',').parse().unwrap())
            .collect();
        let last = *rates
            .last()
            .unwrap_or_else(|| panic!("no rate_hz:\n{stdout}"));
        // The smoke scenario runs at 20 Hz.
        assert!((15.0..=25.0).contains(&last), "rate {last} Hz:\n{stdout}");
        return Kind::Hz;
    }
    panic!("docs/messages.md has a command this test does not check: {line}");
}

#[test]
fn the_documented_live_run_commands_work() {
    require_iox2();
    require_python_iceoryx2();
    let _g = serial();
    let dir = temp_dir("docs");
    let prefix = unique_prefix("docs");
    let out_dir = dir.join("out");
    let iox2_dir = dir.join("iox2");
    let cmds = documented_commands();

    // The first line starts the runtime in the background: here with the binary the tests use,
    // this test's prefix and output folder; it is stopped (Ctrl-C) once the clients are done.
    let rt = cmds[0]
        .strip_prefix("target/release/invs-runtime ")
        .and_then(|l| l.strip_suffix(" &"))
        .unwrap_or_else(|| {
            panic!(
                "the block starts with the runtime in the background: {}",
                cmds[0]
            )
        });
    let args: Vec<String> = rt
        .split_whitespace()
        .map(|a| a.replace("invs_", &prefix))
        .collect();
    assert_eq!(args[0], "soak", "a soak outlasts the commands: {rt}");
    let child = Command::new(runtime_bin())
        .args(&args)
        .arg("--out")
        .arg(&out_dir)
        .current_dir(workspace_root())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();

    let mut cwd: PathBuf = workspace_root();
    let mut kinds = Vec::new();
    for line in &cmds[1..] {
        let line = line
            .replace("/tmp/invs_iox2", iox2_dir.to_str().unwrap())
            .replace("invs_", &prefix);
        if let Some(d) = line.strip_prefix("cd ") {
            cwd = PathBuf::from(d.trim());
            assert!(cwd.is_dir(), "{line}");
            kinds.push(Kind::Cd);
            continue;
        }
        let (ok, stdout, stderr) = sh(&line, &cwd);
        assert!(ok, "{line}\nstdout:\n{stdout}\nstderr:\n{stderr}");
        kinds.push(check(&line, &stdout, &prefix));
    }
    for k in [
        Kind::Python,
        Kind::Setup,
        Kind::Cd,
        Kind::List,
        Kind::Details,
        Kind::Hz,
    ] {
        assert!(kinds.contains(&k), "no {k:?} command in the docs: {cmds:?}");
    }

    signal(child.id(), libc::SIGINT);
    let out = wait_with_limit(child, Duration::from_secs(30));
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&out_dir.join("report.json"));
    assert_eq!(r["ended"], "interrupted", "{r:#}");
    assert_eq!(r["prefix"], prefix.as_str());
    // The clients did not disturb the run.
    assert_normal_deadlines(&r);
    let _ = std::fs::remove_dir_all(&dir);
}
