//! The faults themselves: signals to a child, rogue lists on a vehicle's service, a dead node's
//! shared memory planted before the start, and the NaN upload (injected by the vehicle, its
//! outcome read from the FL rounds the edge reported).

use super::plan::*;
use invs_msgs::{LAYOUT_HASH, OBJECT_LIST_CAPACITY, ObjectMsg};
use invs_transport::clock::mono_now_ns;
use invs_transport::{self as transport, Domain};
use std::path::Path;
use std::time::Duration;

/// One malformed list on vehicle `v`'s service; false if it could not be sent.
pub(super) fn send_rogue(
    o: &transport::ObjectsOutlet,
    kind: Rogue,
    v: u32,
    run_id: u64,
    frame: u64,
    capture_ns: u64,
) -> bool {
    let mut s = match o.loan_zeroed() {
        Ok(s) => s,
        Err(e) => {
            tracing::warn!("chaos: the rogue cannot loan a list: {e}");
            return false;
        }
    };
    let now = mono_now_ns();
    let mut h = invs_msgs::FrameHeader::new(run_id, frame, capture_ns);
    h.send_ns = now;
    h.vehicle_id = v;
    let list = s.payload_mut();
    let count = match kind {
        Rogue::Nan => {
            for i in 0..NAN_OBJECTS as usize {
                list.objects[i] = ObjectMsg {
                    center_m: [f32::NAN, 1.0, 0.8],
                    size_m: [4.5, 1.8, 1.5],
                    yaw_rad: f32::NAN,
                    score: 0.9,
                    id: i as u32,
                    _reserved: 0,
                };
            }
            NAN_OBJECTS
        }
        Rogue::OverCapacity => OBJECT_LIST_CAPACITY as u32 + 7,
        Rogue::WrongRunId => {
            h.run_id = run_id ^ 0x5a5a_5a5a;
            0
        }
        Rogue::WrongLayoutHash => {
            h.layout_hash = LAYOUT_HASH ^ 0x5a5a;
            0
        }
    };
    list.count = count;
    h.count = count;
    *s.user_header_mut() = h;
    match s.send() {
        Ok(_) => true,
        Err(e) => {
            tracing::warn!("chaos: the rogue cannot send: {e}");
            false
        }
    }
}

/// Leaves a dead node's shared memory under `prefix`: starts vehicle 0 of `config` as a node
/// (the real binary), waits until it is up, SIGKILLs it. Returns its pid.
pub fn plant_stale_node(
    exe: &Path,
    config: &Path,
    prefix: &str,
    domain: &Domain,
) -> anyhow::Result<u32> {
    use anyhow::Context;
    use std::os::unix::process::CommandExt;
    let mut cmd = std::process::Command::new(exe);
    cmd.arg("--config")
        .arg(config)
        .args(["node", "--prefix", prefix, "--run-id", "1"])
        .args(["vehicle", "--id", "0"])
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        });
    }
    let mut child = cmd
        .spawn()
        .context("cannot start the node to leave stale")?;
    let pid = child.id();
    let t0 = mono_now_ns();
    loop {
        let up = domain
            .list_nodes()?
            .iter()
            .any(|(n, p, alive)| *alive && *p == pid as i32 && n == "vehicle_0");
        if up {
            // Its ports open after the node: let it create its services.
            std::thread::sleep(Duration::from_millis(300));
            break;
        }
        if let Some(st) = child.try_wait()? {
            anyhow::bail!("the node to leave stale ended first ({st})");
        }
        if mono_now_ns() - t0 > 20_000_000_000 {
            let _ = child.kill();
            let _ = child.wait();
            anyhow::bail!("the node to leave stale was not up after 20 s");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    signal(pid, libc::SIGKILL);
    let _ = child.wait();
    Ok(pid)
}

/// The NaN-upload fault: injected through the vehicle's `--inject-nan-upload` when live FL
/// runs, otherwise recorded as skipped.
pub fn nan_upload_event(fl_enabled: bool, vehicle: u32) -> FaultEvent {
    let mut e = FaultEvent::new(FaultKind::NanUpload, format!("vehicle_{vehicle}"));
    if fl_enabled {
        e.detail = Some(
            "the vehicle uploads a NaN model at the FL round; the edge's verdict is in \
             report.learning"
                .into(),
        );
    } else {
        e.skipped = Some("live FL off ([learning] enabled = false)".into());
    }
    e
}

/// The NaN upload's outcome, read from the FL rounds the edge reported: recovered when the
/// edge refused the vehicle's upload as non-finite and the round still closed (its duration is
/// the recovery: the fleet got a finite g without the poisoned upload).
pub fn resolve_nan_upload(
    events: &mut [FaultEvent],
    rounds: &[invs_realtime::report::RoundReport],
) {
    for e in events
        .iter_mut()
        .filter(|e| e.kind == FaultKind::NanUpload && e.skipped.is_none())
    {
        let Some(v) = e
            .target
            .strip_prefix("vehicle_")
            .and_then(|k| k.parse::<u32>().ok())
        else {
            continue;
        };
        let refused = rounds.iter().find(|r| {
            r.rejected
                .iter()
                .any(|(k, why)| *k == v && why == "non_finite")
        });
        match refused {
            Some(r) => {
                e.recovery_ms = Some(r.round_ms);
                e.detail = Some(format!(
                    "round {}: the upload was refused as non_finite; the round closed ({}) with {} accepted uploads",
                    r.round,
                    r.status,
                    r.accepted.len()
                ));
            }
            None => {
                e.detail = Some(
                    "no FL round refused this vehicle's upload (it uploaded nothing, or the phase never came)"
                        .into(),
                )
            }
        }
    }
}

/// The stale-memory fault: `reclaimed` dead nodes removed in `reclaim_ms` at the start.
pub fn stale_shm_event(
    planted: Result<u32, String>,
    reclaimed: usize,
    reclaim_ms: f64,
) -> FaultEvent {
    let mut e = FaultEvent::new(FaultKind::StaleShm, "vehicle_0".into());
    match planted {
        Ok(pid) => {
            e.detail = Some(format!(
                "node pid {pid} SIGKILLed before the start; {reclaimed} dead node(s) reclaimed"
            ));
            if reclaimed > 0 {
                e.recovery_ms = Some(reclaim_ms);
            }
        }
        Err(why) => e.skipped = Some(why),
    }
    e
}

/// Sends `sig` to `pid` (a child of the orchestrator).
pub(super) fn signal(pid: u32, sig: libc::c_int) {
    // SAFETY: plain kill(2) on a pid of our own child (from the supervisor).
    unsafe { libc::kill(pid as i32, sig) };
}
