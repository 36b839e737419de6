//! The supervisor: starts every node as a child process (a re-exec of this binary), restarts a
//! node that dies (per `[runtime] restart`), and stops them all cleanly (SIGTERM, then SIGKILL
//! after a grace period). Children die with the supervisor (PR_SET_PDEATHSIG), so a killed
//! runtime leaves no orphans behind.

use crate::observe::monitor::{EDGE_SLOT, Liveness};
use crate::run::procfs::{nice_of, rt_priority_of};
use anyhow::Context;
use invs_transport::clock::Clock;
use invs_transport::node_names::NodeKind;
use serde::Serialize;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

/// One host of a multi-host run on this machine: its network namespace and iceoryx2 prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostSlot {
    pub netns: String,
    pub prefix: String,
    /// Appended to this host's bridge command line (its zenoh endpoints, link faults).
    pub bridge_args: Vec<String>,
}

/// Where each node of a multi-host run runs: the edge host (world, edge, its bridge) and
/// one host per vehicle (its world follower, the vehicle, its bridge). Nodes are started
/// with `ip netns exec NETNS` and their host's prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostPlan {
    pub edge: HostSlot,
    pub vehicles: Vec<HostSlot>,
    /// Where the bridges write their stats (`bridge_<host>.json`).
    pub stats_dir: PathBuf,
}

impl HostPlan {
    /// The host a node runs on.
    pub fn slot(&self, kind: NodeKind) -> &HostSlot {
        match kind {
            NodeKind::Vehicle(k) | NodeKind::HostWorld(k) | NodeKind::Bridge(Some(k)) => {
                &self.vehicles[k as usize]
            }
            // Noise-model fleets are a one-host load (multihost runs real vehicles).
            NodeKind::World | NodeKind::Edge | NodeKind::Bridge(None) | NodeKind::Fleet { .. } => {
                &self.edge
            }
        }
    }
}

/// What every child gets on its command line besides its role.
#[derive(Debug, Clone)]
pub struct LaunchSpec {
    pub exe: PathBuf,
    pub config: PathBuf,
    pub prefix: String,
    pub run_id: u64,
    pub log_dir: PathBuf,
    pub repeat_world: bool,
    /// Vehicles that run with the malformed-list fault (tests).
    pub malformed: Vec<u32>,
    /// Vehicles that upload NaN models (tests).
    pub nan_upload: Vec<u32>,
    /// Vehicles whose detector is slowed down (tests).
    pub slow_detector: Vec<u32>,
    /// `[runtime] world_edge_nice`, `world_edge_rt_priority` and `vehicle_nice`.
    pub world_edge_nice: i32,
    pub world_edge_rt_priority: u32,
    pub vehicle_nice: i32,
    /// A multi-host run on this machine (`invs-runtime multihost`); `None`: one host.
    pub hosts: Option<HostPlan>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct NodeRecord {
    pub node: String,
    pub pid: u32,
    pub restarts: u32,
    /// Deaths the supervisor saw (exit status or signal, as text).
    pub deaths: Vec<String>,
    pub running: bool,
    /// Its nice value as the kernel reports it, read right after its (latest) start.
    pub nice: Option<i32>,
    /// Its real-time (SCHED_FIFO) priority as the kernel reports it; 0: normal scheduler.
    pub rt_priority: Option<u32>,
}

struct Slot {
    kind: NodeKind,
    child: Option<Child>,
    pid: u32,
    restarts: u32,
    deaths: Vec<String>,
    /// When to restart it (ns of the supervisor's clock).
    restart_at: Option<u64>,
    /// The node ended on its own with success (the world at the end of the scenario).
    finished: bool,
    gave_up: bool,
    nice: Option<i32>,
    rt_priority: Option<u32>,
}

pub struct Supervisor {
    spec: LaunchSpec,
    slots: Vec<Slot>,
    restart: bool,
    restart_delay: Duration,
    max_restarts: u32,
    live: Arc<Liveness>,
    /// The clock the monitor reads: deaths are compared with the nodes' send times.
    clock: Arc<dyn Clock>,
}

fn describe(st: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (st.code(), st.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(s)) => format!("signal {s}"),
        _ => "unknown".into(),
    }
}

impl Supervisor {
    pub fn new(
        spec: LaunchSpec,
        rt: &invs_scenario::runtime::RuntimeConfig,
        live: Arc<Liveness>,
        clock: Arc<dyn Clock>,
    ) -> Self {
        Self {
            spec,
            slots: Vec::new(),
            restart: rt.restart,
            restart_delay: Duration::from_millis(rt.restart_delay_ms),
            max_restarts: rt.max_restarts,
            live,
            clock,
        }
    }

    fn args(&self, kind: NodeKind) -> Vec<OsString> {
        let prefix = match &self.spec.hosts {
            Some(h) => h.slot(kind).prefix.clone(),
            None => self.spec.prefix.clone(),
        };
        let mut a: Vec<OsString> = vec![
            "--config".into(),
            self.spec.config.clone().into(),
            "node".into(),
            "--prefix".into(),
            prefix.into(),
            "--run-id".into(),
            self.spec.run_id.to_string().into(),
        ];
        match kind {
            NodeKind::World => {
                a.push("world".into());
                let last = self.live.last_frame.load(Ordering::Relaxed);
                let frames = self.live.frames.load(Ordering::Relaxed);
                if last > 0 || frames > 0 {
                    // A restarted world continues the frame count, so nothing looks stale.
                    a.push("--first-seq".into());
                    a.push((last + 1).to_string().into());
                }
                if self.spec.repeat_world {
                    a.push("--repeat".into());
                }
                if self.spec.hosts.is_some() {
                    // Clouds are made on each vehicle's own host.
                    a.push("--no-clouds".into());
                }
            }
            NodeKind::Vehicle(k) => {
                a.push("vehicle".into());
                a.push("--id".into());
                a.push(k.to_string().into());
                if self.spec.malformed.contains(&k) {
                    a.push("--inject-malformed".into());
                }
                if self.spec.nan_upload.contains(&k) {
                    a.push("--inject-nan-upload".into());
                }
                if self.spec.slow_detector.contains(&k) {
                    a.push("--inject-slow-detector".into());
                }
            }
            NodeKind::Edge => a.push("edge".into()),
            NodeKind::Fleet { first, count } => a.extend([
                "fleet".into(),
                "--vehicles".into(),
                format!("{first}..{}", first + count).into(),
            ]),
            NodeKind::HostWorld(k) => {
                a.extend(["world".into(), "--follow".into(), k.to_string().into()]);
            }
            NodeKind::Bridge(v) => {
                a.push("bridge".into());
                match v {
                    Some(k) => a.extend([
                        "--role".into(),
                        "vehicle".into(),
                        "--id".into(),
                        k.to_string().into(),
                    ]),
                    None => a.extend(["--role".into(), "edge".into()]),
                }
                if let Some(h) = &self.spec.hosts {
                    let host = match v {
                        Some(k) => format!("vehicle_{k}"),
                        None => "edge".into(),
                    };
                    a.push("--stats".into());
                    a.push(h.stats_dir.join(format!("bridge_{host}.json")).into());
                    a.extend(h.slot(kind).bridge_args.iter().map(OsString::from));
                }
            }
        }
        a
    }

    fn spawn_slot(&mut self, i: usize) -> anyhow::Result<()> {
        let kind = self.slots[i].kind;
        let name = kind.name();
        let log_path = self.spec.log_dir.join(format!("{name}.log"));
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .with_context(|| format!("cannot open {}", log_path.display()))?;
        // A multi-host run: the node runs in its host's network namespace (`ip netns exec`
        // execs it in place, so the pid, the death signal and the nice value are its own).
        let mut cmd = match &self.spec.hosts {
            Some(h) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", &h.slot(kind).netns])
                    .arg(&self.spec.exe);
                c
            }
            None => Command::new(&self.spec.exe),
        };
        cmd.args(self.args(kind))
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log);
        if std::env::var_os("RUST_LOG").is_none() {
            cmd.env("RUST_LOG", "info");
        }
        let (nice, rt_priority) = match kind {
            NodeKind::Vehicle(_) | NodeKind::Fleet { .. } => (self.spec.vehicle_nice, 0),
            // The bridges and host worlds carry the frame's deadline path as the world does.
            NodeKind::World | NodeKind::Edge | NodeKind::HostWorld(_) | NodeKind::Bridge(_) => (
                self.spec.world_edge_nice,
                self.spec.world_edge_rt_priority as i32,
            ),
        };
        // SAFETY: prctl, setpriority and sched_setscheduler are plain system calls,
        // async-signal-safe, and touch no memory of the parent (`param` is on this stack).
        unsafe {
            use std::os::unix::process::CommandExt;
            cmd.pre_exec(move || {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                if nice != 0 {
                    // Relative to the runtime's own nice. A raise the process may not make
                    // (EPERM) only costs the scheduling preference, never the node; the
                    // value that took is read back into nodes.json.
                    *libc::__errno_location() = 0;
                    let own = libc::getpriority(libc::PRIO_PROCESS, 0);
                    if *libc::__errno_location() == 0 {
                        libc::setpriority(libc::PRIO_PROCESS, 0, (own + nice).clamp(-20, 19));
                    }
                }
                if rt_priority > 0 {
                    // Likewise: without the privilege the node runs under the normal
                    // scheduler, and nodes.json shows rt_priority 0.
                    let param = libc::sched_param {
                        sched_priority: rt_priority,
                    };
                    libc::sched_setscheduler(0, libc::SCHED_FIFO, &param);
                }
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("cannot start node {name} ({})", self.spec.exe.display()))?;
        tracing::info!(node = %name, pid = child.id(), "node started");
        let s = &mut self.slots[i];
        s.pid = child.id();
        // spawn returns after the exec, so the pre-exec priority is in place.
        s.nice = nice_of(s.pid);
        s.rt_priority = rt_priority_of(s.pid);
        s.child = Some(child);
        s.restart_at = None;
        Ok(())
    }

    /// Starts a node.
    pub fn start(&mut self, kind: NodeKind) -> anyhow::Result<()> {
        self.slots.push(Slot {
            kind,
            child: None,
            pid: 0,
            restarts: 0,
            deaths: Vec::new(),
            restart_at: None,
            finished: false,
            gave_up: false,
            nice: None,
            rt_priority: None,
        });
        self.spawn_slot(self.slots.len() - 1)
    }

    /// The monitor's liveness slots of a node: its vehicle, a fleet's vehicles (the fleet
    /// process's death is each of its vehicles' death, restarted by the same rules), the edge.
    fn liveness_slots(kind: NodeKind) -> std::ops::Range<usize> {
        match kind {
            NodeKind::Edge => EDGE_SLOT..EDGE_SLOT + 1,
            k => {
                let v = k.vehicles();
                v.start as usize..v.end as usize
            }
        }
    }

    /// Reaps dead children and restarts them when due. Call every few milliseconds.
    pub fn poll(&mut self, stopping: bool) -> anyhow::Result<()> {
        let now = self.clock.now_ns();
        for i in 0..self.slots.len() {
            let s = &mut self.slots[i];
            if let Some(child) = s.child.as_mut()
                && let Some(st) = child.try_wait()?
            {
                s.child = None;
                let kind = s.kind;
                if st.success() && (kind == NodeKind::World || stopping) {
                    s.finished = true;
                    tracing::info!(node = %kind.name(), "node finished");
                    continue;
                }
                if stopping {
                    continue;
                }
                let what = describe(&st);
                tracing::warn!(node = %kind.name(), pid = s.pid, "node died ({what})");
                s.deaths.push(what);
                let died = self.clock.now_ns();
                for l in Self::liveness_slots(kind) {
                    if let Some(d) = self.live.death_ns.get(l) {
                        d.store(died, Ordering::Relaxed);
                    }
                }
                let s = &mut self.slots[i];
                if self.restart && s.restarts < self.max_restarts {
                    s.restart_at = Some(now + self.restart_delay.as_nanos() as u64);
                } else {
                    s.gave_up = true;
                }
            }
            let s = &mut self.slots[i];
            if !stopping && s.child.is_none() && s.restart_at.is_some_and(|t| now >= t) {
                s.restarts += 1;
                self.spawn_slot(i)?;
            }
        }
        Ok(())
    }

    /// The world ended the scenario on its own.
    pub fn world_finished(&self) -> bool {
        self.slots
            .iter()
            .any(|s| s.kind == NodeKind::World && s.finished)
    }

    /// A node died and will not be restarted.
    pub fn gave_up(&self) -> Option<String> {
        self.slots.iter().find(|s| s.gave_up).map(|s| s.kind.name())
    }

    pub fn total_restarts(&self) -> u32 {
        self.slots.iter().map(|s| s.restarts).sum()
    }

    /// Pids of the running children, by node name.
    pub fn pids(&self) -> Vec<(String, u32)> {
        self.slots
            .iter()
            .filter(|s| s.child.is_some())
            .map(|s| (s.kind.name(), s.pid))
            .collect()
    }

    pub fn records(&self) -> Vec<NodeRecord> {
        self.slots
            .iter()
            .map(|s| NodeRecord {
                node: s.kind.name(),
                pid: s.pid,
                restarts: s.restarts,
                deaths: s.deaths.clone(),
                running: s.child.is_some(),
                nice: s.nice,
                rt_priority: s.rt_priority,
            })
            .collect()
    }

    /// Writes `nodes.json` (name, pid, restarts): lets an operator or a test find a node.
    pub fn write_nodes(&self, path: &Path) -> anyhow::Result<()> {
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, serde_json::to_vec_pretty(&self.records())?)?;
        std::fs::rename(&tmp, path)?;
        Ok(())
    }

    /// SIGTERM to every child, then SIGKILL to those still alive after `grace`.
    pub fn shutdown(&mut self, grace: Duration) {
        for s in &self.slots {
            if let Some(c) = &s.child {
                // SAFETY: plain kill(2) on our own child's pid.
                unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
            }
        }
        let t0 = self.clock.now_ns();
        while self.clock.elapsed(t0) < grace && self.slots.iter().any(|s| s.child.is_some()) {
            let _ = self.poll(true);
            // A real pause: the children stop in real time, whatever the clock.
            std::thread::sleep(Duration::from_millis(5));
        }
        for s in &mut self.slots {
            if let Some(mut c) = s.child.take() {
                tracing::warn!(node = %s.kind.name(), "node did not stop in time; killing it");
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_is_read_from_proc() {
        // SAFETY: getpriority has no preconditions.
        let own = unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) };
        assert_eq!(nice_of(std::process::id()), Some(own));
        assert_eq!(nice_of(u32::MAX), None);
        // The test runs under the normal scheduler.
        assert_eq!(rt_priority_of(std::process::id()), Some(0));
        assert_eq!(rt_priority_of(u32::MAX), None);
    }

    #[test]
    fn a_host_plan_puts_each_node_in_its_hosts_namespace_and_prefix() {
        let slot = |n: &str, extra: &[&str]| HostSlot {
            netns: format!("ns_{n}"),
            prefix: format!("p_{n}_"),
            bridge_args: extra.iter().map(|s| s.to_string()).collect(),
        };
        let plan = HostPlan {
            edge: slot("edge", &["--listen", "tcp/10.0.0.1:7447"]),
            vehicles: vec![slot("v0", &[]), slot("v1", &["--delay-ms", "10"])],
            stats_dir: PathBuf::from("/out/network"),
        };
        let spec = LaunchSpec {
            exe: PathBuf::from("/bin/invs-runtime"),
            config: PathBuf::from("/out/config.toml"),
            prefix: "p_edge_".into(),
            run_id: 7,
            log_dir: PathBuf::from("/out/logs"),
            repeat_world: false,
            malformed: Vec::new(),
            nan_upload: Vec::new(),
            slow_detector: Vec::new(),
            world_edge_nice: 0,
            world_edge_rt_priority: 0,
            vehicle_nice: 0,
            hosts: Some(plan.clone()),
        };
        let sup = Supervisor::new(
            spec,
            &invs_scenario::RuntimeConfig::default(),
            Arc::new(Liveness::default()),
            invs_transport::clock::SystemClock::shared(),
        );
        let args = |k: NodeKind| -> Vec<String> {
            sup.args(k)
                .into_iter()
                .map(|a| a.to_string_lossy().into_owned())
                .collect()
        };
        let has = |a: &[String], w: &[&str]| a.windows(w.len()).any(|x| x == w);
        let b1 = args(NodeKind::Bridge(Some(1)));
        assert!(has(&b1, &["--prefix", "p_v1_"]), "{b1:?}");
        assert!(
            has(&b1, &["bridge", "--role", "vehicle", "--id", "1"]),
            "{b1:?}"
        );
        assert!(
            has(&b1, &["--stats", "/out/network/bridge_vehicle_1.json"]),
            "{b1:?}"
        );
        assert!(has(&b1, &["--delay-ms", "10"]), "{b1:?}");
        let be = args(NodeKind::Bridge(None));
        assert!(has(&be, &["--role", "edge"]) && has(&be, &["--listen", "tcp/10.0.0.1:7447"]));
        let w = args(NodeKind::World);
        assert!(has(&w, &["--prefix", "p_edge_"]) && w.contains(&"--no-clouds".to_string()));
        let f = args(NodeKind::HostWorld(0));
        assert!(has(&f, &["--prefix", "p_v0_"]) && has(&f, &["world", "--follow", "0"]));
        assert!(has(&args(NodeKind::Vehicle(1)), &["--prefix", "p_v1_"]));
        let fleet = NodeKind::Fleet {
            first: 0,
            count: 16,
        };
        assert!(has(&args(fleet), &["fleet", "--vehicles", "0..16"]));
        assert_eq!(Supervisor::liveness_slots(fleet), 0..16);
        assert_eq!(
            Supervisor::liveness_slots(NodeKind::Edge),
            EDGE_SLOT..EDGE_SLOT + 1
        );
        assert!(Supervisor::liveness_slots(NodeKind::World).is_empty());
        assert_eq!(plan.slot(NodeKind::Vehicle(1)).netns, "ns_v1");
        assert_eq!(plan.slot(NodeKind::Edge).netns, "ns_edge");
        assert_eq!(NodeKind::HostWorld(3).name(), "vehicle_3_world");
        assert_eq!(NodeKind::Bridge(None).name(), "bridge_edge");
    }
}
