//! Replay: publishes the recorded inputs of one node into iceoryx2 and lets the real node run
//! on them — the same process the `node` subcommand starts (`invs-runtime node --replay-clock
//! edge` or `vehicle --id K`), under a fresh iceoryx2 prefix — with a manual clock the replayer
//! drives ([`invs_transport::replay_clock`]); it subscribes to the node's outputs on the real services
//! and compares them with the recorded ones.
//!
//! The edge's output depends on arrival timing through the fusion bound: a frame is fused when
//! all K lists are in or when the bound passes, whichever is first, so which lists went into a
//! map, whether it was fused at the bound, which lists were late and each list's transit time
//! all depend on *when* each list reached the edge. A replay that fed the lists as fast as it
//! can (or at the recorded pace on another machine's scheduler) would fuse other sets. The
//! recording holds what the edge saw: each map's header names the lists it fused
//! (`received_mask`), their transit (`list_transit_ns`: edge receive − vehicle send) and its
//! own send and fusion times. So the replay puts every fused list at the edge's own receive
//! time (`send_ns + list_transit_ns[k]`), every list the map did not take after the map's
//! fusion, and wakes the node exactly where the edge fused (`map.send_ns − map.fusion_ns`),
//! each as one step of the node's clock: the replayer publishes the step's input, moves the
//! clock to the step's time and waits until the node has handled it, so the node reads every
//! input at its recorded receive time and decides for itself, with the code of the live node.
//! Nothing of the comparison is relaxed except the two fields that are measurements of this
//! machine's speed (`fusion_ns`, `send_ns`). A vehicle gets each recorded cloud at its recorded
//! receive time (`cloud send_ns + list upstream_transit_ns`).
//!
//! With [`ReplayOptions::overrides`] (`fusion.*` only) the edge fuses the same inputs, woken at
//! the same times, with other fusion settings: a what-if, compared with the recorded maps like
//! any replay, its summary naming the settings that differ. Nothing else can be overridden:
//! the inputs and their timing are the recording's, so other settings would not act as live.

use anyhow::Context;
use invs_msgs::{
    FrameHeader, FrameTick, GLOBAL_MAP_CAPACITY, GlobalMap, MapHeader, MapObject,
    OBJECT_LIST_CAPACITY, ObjectList, ObjectMsg, PHASE_FL_PAUSE, PhaseMsg, Point,
};
use invs_record::reader::Recording;
use invs_record::{Stream, bytes_of, read_pod, read_pod_slice};
use invs_transport::replay_clock::{ClockDriver, DriveError, Step};
use invs_transport::{self as transport, Domain, my_layout_hash};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Which node to replay.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Only {
    Edge,
    Vehicle(u32),
}

impl std::str::FromStr for Only {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "edge" {
            return Ok(Only::Edge);
        }
        s.strip_prefix("vehicle_")
            .and_then(|k| k.parse().ok())
            .map(Only::Vehicle)
            .ok_or_else(|| format!("{s:?}: expected `edge` or `vehicle_K` (e.g. vehicle_0)"))
    }
}

#[derive(Debug, Clone)]
pub struct ReplayOptions {
    pub only: Only,
    /// Pace: Some(r) = r × the recorded pace, None = as fast as it goes.
    pub rate: Option<f64>,
    /// A vehicle's detector weights instead of the recorded config's.
    pub weights: Option<PathBuf>,
    /// The `invs-runtime` executable that runs the replayed node (`node --replay-clock`).
    pub exe: PathBuf,
    /// iceoryx2 prefix of the replay (None: a fresh one, so no running system is touched).
    pub prefix: Option<String>,
    /// `fusion.*` settings over the recorded config, for the edge only: a what-if (the inputs
    /// and their timing stay the recording's). Any other key, or a vehicle replay, is refused.
    pub overrides: Vec<invs_scenario::Override>,
}

/// What a replay produced and how it compares.
#[derive(Debug, Clone, Default)]
pub struct ReplayOutcome {
    /// "global maps" or "object lists".
    pub what: &'static str,
    /// Recorded outputs compared.
    pub frames: usize,
    /// Of them, identical.
    pub identical: usize,
    /// Recorded outputs left out (why in `notes`).
    pub skipped: usize,
    /// The first differences, one line each.
    pub differences: Vec<String>,
    pub notes: Vec<String>,
    /// Samples the replayer published into iceoryx2 for the node (ticks, lists, phases, clouds).
    pub published: usize,
    /// Outputs the replayer received from the node on iceoryx2 (maps, object lists).
    pub received: usize,
    /// The fusion settings that differ from the recorded ones (`prune_iou=0.9`), by name;
    /// empty when the replay ran on the recorded config.
    pub overridden: Vec<String>,
}

impl ReplayOutcome {
    pub fn summary_line(&self) -> String {
        format!(
            "replayed {} frames, {}/{} {} identical{}",
            self.frames,
            self.identical,
            self.frames,
            self.what,
            self.overridden_note()
        )
    }

    /// ` (fusion overridden: prune_iou=0.9)`, or nothing when no setting differs.
    pub fn overridden_note(&self) -> String {
        if self.overridden.is_empty() {
            String::new()
        } else {
            format!(" (fusion overridden: {})", self.overridden.join(", "))
        }
    }
}

const MAX_LISTED: usize = 10;

/// Replays `rec` (see the module docs).
pub fn replay(rec: &Recording, opts: &ReplayOptions) -> anyhow::Result<ReplayOutcome> {
    let meta = rec.require_replayable(my_layout_hash())?;
    let (mut cfg, overridden) = recorded_config(
        &meta.config_toml,
        Path::new(&format!("{} (as recorded)", meta.config_path)),
        opts,
    )?;
    if let Some(w) = &opts.weights {
        cfg.detector.weights = w.clone();
    }
    if let Only::Vehicle(k) = opts.only {
        anyhow::ensure!(
            k < meta.vehicles,
            "vehicle_{k}: the recording has vehicles 0..{}",
            meta.vehicles
        );
    }
    let mut s = Session::open(opts, &cfg, meta.run_id)?;
    let mut o = match opts.only {
        Only::Edge => replay_edge(rec, &cfg, &mut s, opts.rate)?,
        Only::Vehicle(k) => replay_vehicle(
            rec,
            k,
            &mut s,
            opts.rate,
            opts.weights.is_some(),
            meta.cloud_every,
        )?,
    };
    o.overridden = overridden;
    let (name, pid, steps) = (s.role.clone(), s.child_pid(), s.driver_steps());
    s.stop()?;
    o.notes.push(format!(
        "node {name} (pid {pid}, `node --replay-clock`) ran on iceoryx2 prefix {}: {} inputs \
         published to it, {steps} clock steps, {} outputs received from it",
        s.domain.prefix, o.published, o.received
    ));
    Ok(o)
}

/// The recording's config with `opts.overrides` applied, and the fusion settings that then
/// differ from the recorded ones (`field=value`).
fn recorded_config(
    text: &str,
    path: &Path,
    opts: &ReplayOptions,
) -> anyhow::Result<(invs_scenario::Config, Vec<String>)> {
    let recorded = invs_scenario::Config::from_toml_str(text, path)
        .context("the recording's scenario config")?;
    if opts.overrides.is_empty() {
        return Ok((recorded, Vec::new()));
    }
    if let Only::Vehicle(k) = opts.only {
        anyhow::bail!(
            "--set/--config cannot be honoured with --only vehicle_{k}: a vehicle replay reruns \
             its detector on the recorded clouds with the recorded settings, which fusion \
             settings do not reach (other weights: --weights W; other fusion settings: \
             --only edge --set fusion.FIELD=VALUE)"
        );
    }
    if let Some(o) = opts
        .overrides
        .iter()
        .find(|o| !o.key.starts_with("fusion."))
    {
        anyhow::bail!(
            "--set {}: a replay of the edge can change fusion.* settings only; it feeds the \
             recorded inputs at their recorded times, so other settings would not act as they \
             do live",
            o.key
        );
    }
    let cfg = invs_scenario::Config::from_toml_str_with(text, path, &opts.overrides)?;
    let changed = fusion_changes(&recorded.fusion, &cfg.fusion)?;
    Ok((cfg, changed))
}

/// The fields of `b` that differ from `a`, as `field=value` (TOML values).
fn fusion_changes(
    a: &invs_fusion::config::FusionConfig,
    b: &invs_fusion::config::FusionConfig,
) -> anyhow::Result<Vec<String>> {
    let table = |c| match toml::Value::try_from(c) {
        Ok(toml::Value::Table(t)) => Ok(t),
        Ok(v) => anyhow::bail!(
            "the fusion config serialises as {}, not a table",
            v.type_str()
        ),
        Err(e) => Err(e).context("cannot write the fusion config as TOML"),
    };
    let (ta, tb) = (table(a)?, table(b)?);
    Ok(tb
        .iter()
        .filter(|(k, v)| ta.get(*k) != Some(*v))
        .map(|(k, v)| format!("{k}={v}"))
        .collect())
}

/// One replay's iceoryx2 domain, the replayer's own iceoryx2 node and clock driver, and the
/// replayed node's process. Dropping it stops the process and removes its config.
pub(crate) struct Session {
    pub(crate) domain: Domain,
    pub(crate) node: iceoryx2::node::Node<transport::IpcService>,
    driver: Option<ClockDriver>,
    child: Option<Child>,
    pub(crate) role: String,
    dir: PathBuf,
    args: Vec<String>,
    exe: PathBuf,
}

impl Session {
    /// A fresh domain (or `opts.prefix`), the recorded config (with `--weights`) written for the
    /// node; the node process itself starts with [`Session::start`], after the replayer's
    /// ports exist.
    pub(crate) fn open(
        opts: &ReplayOptions,
        cfg: &invs_scenario::Config,
        run_id: u64,
    ) -> anyhow::Result<Self> {
        let prefix = opts.prefix.clone().unwrap_or_else(|| {
            format!(
                "invs-replay-{}-{:x}",
                std::process::id(),
                invs_transport::clock::mono_now_ns()
            )
        });
        let domain = Domain::new(&prefix)?;
        let role = match opts.only {
            Only::Edge => "edge".to_string(),
            Only::Vehicle(k) => format!("vehicle_{k}"),
        };
        domain.refuse_if_running(|n| n == role)?;
        domain.reclaim_stale()?;
        let dir = std::env::temp_dir().join("invs-replay").join(&prefix);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let config = dir.join("config.toml");
        std::fs::write(
            &config,
            cfg.to_toml().context("cannot write the config as TOML")?,
        )
        .with_context(|| format!("cannot write {}", config.display()))?;
        let node = domain.node("replayer", false)?;
        let driver = ClockDriver::open(&node)?;
        let mut args: Vec<String> = vec![
            "--config".into(),
            config.display().to_string(),
            "node".into(),
            "--prefix".into(),
            prefix,
            "--run-id".into(),
            run_id.to_string(),
            "--replay-clock".into(),
        ];
        match opts.only {
            Only::Edge => args.push("edge".into()),
            Only::Vehicle(k) => args.extend(["vehicle".into(), "--id".into(), k.to_string()]),
        }
        Ok(Self {
            domain,
            node,
            driver: Some(driver),
            child: None,
            role,
            dir,
            args,
            exe: opts.exe.clone(),
        })
    }

    /// Starts the node process and waits until its ports are open.
    pub(crate) fn start(&mut self) -> anyhow::Result<()> {
        let mut cmd = Command::new(&self.exe);
        cmd.args(&self.args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit());
        // SAFETY: prctl is a plain system call, async-signal-safe, touching no parent memory.
        unsafe {
            use std::os::unix::process::CommandExt;
            // The node dies with the replayer (Ctrl-C), as the supervisor's children do.
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        let child = cmd.spawn().with_context(|| {
            format!(
                "cannot start the replayed node ({} {})",
                self.exe.display(),
                self.args.join(" ")
            )
        })?;
        tracing::info!(node = %self.role, pid = child.id(), prefix = %self.domain.prefix, "replayed node started");
        self.child = Some(child);
        self.step(None)
    }

    pub(crate) fn child_pid(&self) -> u32 {
        self.child.as_ref().map_or(0, |c| c.id())
    }

    pub(crate) fn driver_steps(&self) -> u64 {
        self.driver.as_ref().map_or(0, |d| d.steps())
    }

    /// One clock step (None: the node's "ready"), waiting for the node.
    pub(crate) fn step(&mut self, step: Option<(u64, Step)>) -> anyhow::Result<()> {
        let (Some(driver), Some(child)) = (self.driver.as_mut(), self.child.as_mut()) else {
            anyhow::bail!("the replayed node is not running");
        };
        let mut alive = || match child.try_wait() {
            Ok(None) => Ok(()),
            Ok(Some(st)) => Err(st.to_string()),
            Err(e) => Err(e.to_string()),
        };
        let r: Result<(), DriveError> = match step {
            None => driver.wait_ready(&mut alive),
            Some((t, kind)) => driver.step(t, kind, &mut alive),
        };
        r.with_context(|| format!("replaying into node {}", self.role))
    }

    /// Stops the node (SIGTERM, as the supervisor does) and checks that it ended cleanly.
    pub(crate) fn stop(&mut self) -> anyhow::Result<()> {
        let Some(mut child) = self.child.take() else {
            return Ok(());
        };
        // SAFETY: kill(2) on the pid of our own child, which has not been waited for yet.
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        let t0 = Instant::now();
        loop {
            if let Some(st) = child.try_wait().context("waiting for the replayed node")? {
                anyhow::ensure!(
                    st.success(),
                    "the replayed node {} ended with {st}",
                    self.role
                );
                return Ok(());
            }
            if t0.elapsed() > Duration::from_secs(10) {
                let _ = child.kill();
                let _ = child.wait();
                anyhow::bail!("the replayed node {} did not stop within 10 s", self.role);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Sleeps so that recorded time `t_ns` (from `t0_ns`) is reached at `rate` × the recorded pace.
struct Pace {
    rate: Option<f64>,
    t0_ns: Option<u64>,
    wall0: Instant,
}

impl Pace {
    fn new(rate: Option<f64>) -> Self {
        Self {
            rate: rate.filter(|r| r.is_finite() && *r > 0.0),
            t0_ns: None,
            wall0: Instant::now(),
        }
    }
    fn wait(&mut self, t_ns: u64) {
        let Some(rate) = self.rate else { return };
        let t0 = *self.t0_ns.get_or_insert(t_ns);
        let due = Duration::from_secs_f64(t_ns.saturating_sub(t0) as f64 / 1e9 / rate);
        if let Some(d) = due.checked_sub(self.wall0.elapsed()) {
            std::thread::sleep(d);
        }
    }
}

enum Event {
    Tick(Box<FrameHeader>, FrameTick),
    List {
        k: usize,
        h: Box<FrameHeader>,
        list: Box<ObjectList>,
    },
    Pause(Box<FrameHeader>, PhaseMsg),
    /// The edge fused a recorded map here.
    Wake,
}

impl Event {
    /// At one instant, inputs come before the wake that reads them.
    fn order(&self) -> u8 {
        match self {
            Event::Tick(..) => 0,
            Event::List { .. } => 1,
            Event::Pause(..) => 2,
            Event::Wake => 3,
        }
    }
}

fn empty_map() -> Box<GlobalMap> {
    Box::new(GlobalMap {
        count: 0,
        _reserved: 0,
        objects: [MapObject::default(); GLOBAL_MAP_CAPACITY],
    })
}

/// The header fields a replay reproduces: all but the two timing measurements.
fn comparable(h: &MapHeader) -> MapHeader {
    MapHeader {
        fusion_ns: 0,
        send_ns: 0,
        ..*h
    }
}

fn describe_map_difference(
    rec: &MapHeader,
    got: &MapHeader,
    rm: &GlobalMap,
    gm: &GlobalMap,
) -> String {
    let (a, b) = (comparable(rec), comparable(got));
    let mut what = Vec::new();
    macro_rules! field {
        ($($f:ident),*) => {$(
            if a.$f != b.$f {
                what.push(format!("{} recorded {:?} replayed {:?}", stringify!($f), a.$f, b.$f));
            }
        )*};
    }
    field!(
        run_id,
        capture_ns,
        received_lists,
        received_mask,
        received,
        fused_at_bound,
        late_lists,
        rejected_objects,
        rejected_lists,
        skipped_frames,
        student_mask,
        list_transit_ns
    );
    if rm.count != gm.count {
        what.push(format!(
            "objects recorded {} replayed {}",
            rm.count, gm.count
        ));
    } else if bytes_of(rm) != bytes_of(gm) {
        what.push("object values differ".into());
    }
    format!("frame {}: {}", rec.frame, what.join(", "))
}

/// A list its frame's map did not take: (send_ns, vehicle, index of its frame's map, header,
/// list).
type LateList = (u64, usize, usize, Box<FrameHeader>, Box<ObjectList>);

/// The recorded maps, in recorded order.
type Maps = Vec<(Box<MapHeader>, Box<GlobalMap>)>;

/// When the edge fused a recorded map.
fn fused_at(h: &MapHeader) -> u64 {
    h.send_ns.saturating_sub(h.fusion_ns)
}

/// The replayed maps by frame, the frames the recording has no map for, and the samples
/// published to and received from the node.
#[derive(Default)]
struct EdgeRun {
    replayed: HashMap<u64, (MapHeader, Box<GlobalMap>)>,
    extra: Vec<u64>,
    published: usize,
    received: usize,
}

fn replay_edge(
    rec: &Recording,
    cfg: &invs_scenario::Config,
    session: &mut Session,
    rate: Option<f64>,
) -> anyhow::Result<ReplayOutcome> {
    let k = cfg.traffic.intelligent_vehicles as usize;
    let maps = recorded_maps(rec)?;
    let by_frame: HashMap<u64, usize> = maps
        .iter()
        .enumerate()
        .map(|(i, (h, _))| (h.frame, i))
        .collect();
    let (events, uncounted) = edge_events(rec, k, &maps, &by_frame);
    let run = drive_edge(session, k, events, rate, &by_frame)?;
    let mut o = compare_maps(&maps, run);
    if uncounted > 0 {
        o.notes.push(format!(
            "{uncounted} late lists the recording has were counted by no map (the edge's queue \
             dropped them, or they came after its last map); not replayed"
        ));
    }
    Ok(o)
}

/// The recorded maps; an error when there are none.
fn recorded_maps(rec: &Recording) -> anyhow::Result<Maps> {
    let mut maps: Maps = Vec::new();
    for m in rec.of(Stream::GlobalMap) {
        let (Some(h), Some(p)) = (
            read_pod::<MapHeader>(&m.header),
            read_pod::<GlobalMap>(&m.payload),
        ) else {
            anyhow::bail!("{}: a global-map message is too short", rec.path.display());
        };
        maps.push((h, p));
    }
    anyhow::ensure!(
        !maps.is_empty(),
        "{}: no global maps were recorded, nothing to compare",
        rec.path.display()
    );
    Ok(maps)
}

/// The edge's inputs and wakes at their recorded times, sorted, and how many late lists no
/// map counted (left out).
fn edge_events(
    rec: &Recording,
    k: usize,
    maps: &Maps,
    by_frame: &HashMap<u64, usize>,
) -> (Vec<(u64, Event)>, usize) {
    let mut events: Vec<(u64, Event)> = Vec::new();
    for m in rec.of(Stream::Tick) {
        if let (Some(h), Some(p)) = (
            read_pod::<FrameHeader>(&m.header),
            read_pod::<FrameTick>(&m.payload),
        ) {
            let t = if h.send_ns != 0 {
                h.send_ns
            } else {
                h.capture_ns
            };
            events.push((t, Event::Tick(h, *p)));
        }
    }
    let mut late: Vec<LateList> = Vec::new();
    for v in 0..k {
        for m in rec.of(Stream::Objects(v as u32)) {
            let (Some(h), Some(list)) = (
                read_pod::<FrameHeader>(&m.header),
                read_pod::<ObjectList>(&m.payload),
            ) else {
                continue;
            };
            let t = match by_frame.get(&h.frame).map(|&i| (i, &*maps[i].0)) {
                // Fused: at the edge's own receive time, which its map recorded.
                Some((_, mh)) if mh.received.contains(v) && mh.run_id == h.run_id => {
                    h.send_ns.saturating_add(mh.list_transit_ns[v])
                }
                // Not taken by its frame's map: late, placed below.
                Some((i, _)) => {
                    late.push((h.send_ns, v, i, h, list));
                    continue;
                }
                None => h.send_ns,
            };
            events.push((t, Event::List { k: v, h, list }));
        }
    }
    let uncounted = place_late_lists(late, maps, &mut events);
    for m in rec.of(Stream::Phase) {
        if let (Some(h), Some(p)) = (
            read_pod::<FrameHeader>(&m.header),
            read_pod::<PhaseMsg>(&m.payload),
        ) && p.phase == PHASE_FL_PAUSE
        {
            events.push((p.send_ns, Event::Pause(h, *p)));
        }
    }
    for (h, _) in maps {
        events.push((fused_at(h), Event::Wake));
    }
    events.sort_by_key(|(t, e)| (*t, e.order()));
    (events, uncounted)
}

/// A late list reached the edge after its frame's fusion, and the edge counted it into the
/// `late_lists` of the next map it published: each map's count says how many arrived in its
/// window (after the previous map, up to it). Late lists are handed out to those windows in
/// the order they were sent, never to a window before their own frame's map. Returns how many
/// no map counted.
fn place_late_lists(mut late: Vec<LateList>, maps: &Maps, events: &mut Vec<(u64, Event)>) -> usize {
    late.sort_by_key(|l| (l.0, l.1));
    let mut room: Vec<u32> = maps.iter().map(|(h, _)| h.late_lists).collect();
    let mut window = 0usize;
    let mut uncounted = 0usize;
    for (send_ns, v, own, h, list) in late {
        let mut i = window.max(own + 1);
        while i < room.len() && room[i] == 0 {
            i += 1;
        }
        if i >= room.len() {
            // Counted by no map: the edge never received it (its 2-sample queue overflowed,
            // or it came after the last map). A late list's content is never used, only
            // counted, so leaving it out is what the edge saw.
            uncounted += 1;
            continue;
        }
        room[i] -= 1;
        window = i;
        // Inside the window: after the previous map, at the latest with this one.
        let t = send_ns
            .max(fused_at(&maps[i - 1].0) + 1)
            .min(fused_at(&maps[i].0));
        events.push((t, Event::List { k: v, h, list }));
    }
    uncounted
}

/// Starts the edge and steps it through `events`, collecting the maps it publishes.
fn drive_edge(
    session: &mut Session,
    k: usize,
    events: Vec<(u64, Event)>,
    rate: Option<f64>,
    by_frame: &HashMap<u64, usize>,
) -> anyhow::Result<EdgeRun> {
    // The edge's inputs as the recorded world and vehicles published them, and its output.
    let node = &session.node;
    let tick_out = transport::tick_outlet(node)?;
    let phase_out = transport::phase_outlet(node)?;
    let list_outs = (0..k as u32)
        .map(|v| transport::objects_outlet(node, v))
        .collect::<Result<Vec<_>, _>>()?;
    // The deep queue: a pause may fuse several open frames in one step.
    let maps_in = transport::map_label_inlet(node)?;
    session.start()?;

    let mut run = EdgeRun::default();
    let mut pace = Pace::new(rate);
    for (t, e) in events {
        pace.wait(t);
        // The node takes the step's input at `t`; it decides (and publishes) only where the
        // recorded edge fused, as the live edge's check found nothing due anywhere else.
        let step = if matches!(e, Event::Wake) {
            Step::Wake
        } else {
            Step::Deliver
        };
        match e {
            Event::Tick(h, p) => {
                tick_out.send_value(p, *h)?;
                run.published += 1;
            }
            Event::List { k, h, list } => {
                let mut s = list_outs[k].loan_zeroed()?;
                *s.payload_mut() = *list;
                *s.user_header_mut() = *h;
                s.send()?;
                run.published += 1;
            }
            Event::Pause(h, p) => {
                phase_out.send_value(p, *h)?;
                run.published += 1;
            }
            // Nothing to send: the step itself wakes the edge where it fused.
            Event::Wake => {}
        }
        session.step(Some((t, step)))?;
        maps_in
            .for_each(|m| {
                run.received += 1;
                let h = *m.user_header();
                let mut g = empty_map();
                *g = *m.payload();
                if !by_frame.contains_key(&h.frame) {
                    run.extra.push(h.frame);
                }
                run.replayed.insert(h.frame, (h, g));
            })
            .context("receiving the replayed global maps")?;
    }
    Ok(run)
}

/// Each recorded map against the replayed one of its frame.
fn compare_maps(maps: &Maps, run: EdgeRun) -> ReplayOutcome {
    let mut o = ReplayOutcome {
        what: "global maps",
        frames: maps.len(),
        published: run.published,
        received: run.received,
        ..Default::default()
    };
    for (h, m) in maps {
        match run.replayed.get(&h.frame) {
            Some((gh, gm))
                if comparable(h) == comparable(gh) && bytes_of(&**m) == bytes_of(&**gm) =>
            {
                o.identical += 1
            }
            Some((gh, gm)) => o.differences.push(describe_map_difference(h, gh, m, gm)),
            None => o.differences.push(format!(
                "frame {}: recorded, but the replay fused no map for it",
                h.frame
            )),
        }
    }
    for f in run.extra {
        o.differences.push(format!(
            "frame {f}: the replay fused a map the recording does not have"
        ));
    }
    o.differences.truncate(MAX_LISTED);
    o
}

/// Counts over a vehicle replay that end up in its notes.
#[derive(Default)]
struct VehicleTally {
    /// Lists detected with a federated global model (not compared).
    later_models: usize,
    /// Lists whose cloud the recording left out by design (`--record-clouds N`).
    not_recorded: usize,
    objects_recorded: usize,
    objects_replayed: usize,
}

fn replay_vehicle(
    rec: &Recording,
    k: u32,
    session: &mut Session,
    rate: Option<f64>,
    other_weights: bool,
    cloud_every: u32,
) -> anyhow::Result<ReplayOutcome> {
    let clouds: HashMap<u64, (Box<FrameHeader>, Vec<Point>)> = rec
        .of(Stream::Points(k))
        .filter_map(|m| {
            let h = read_pod::<FrameHeader>(&m.header)?;
            Some((h.frame, (h, read_pod_slice::<Point>(&m.payload))))
        })
        .collect();
    // The vehicle's input as the recorded world published it, and its output.
    let max_points = clouds.values().map(|(_, p)| p.len()).max().unwrap_or(1);
    let cloud_out = transport::points_outlet(&session.node, k, max_points)?;
    let lists_in = transport::objects_inlet(&session.node, k)?;
    session.start()?;

    let mut o = ReplayOutcome {
        what: "object lists",
        ..Default::default()
    };
    let mut pace = Pace::new(rate);
    let mut tally = VehicleTally::default();
    for m in rec.of(Stream::Objects(k)) {
        let (Some(h), Some(list)) = (
            read_pod::<FrameHeader>(&m.header),
            read_pod::<ObjectList>(&m.payload),
        ) else {
            continue;
        };
        if h.model_version != 0 && !other_weights {
            // Detected with a federated global model: not the recorded config's weights.
            tally.later_models += 1;
            continue;
        }
        pace.wait(h.capture_ns);
        let Some((ch, pts)) = clouds.get(&h.frame) else {
            if cloud_every != 1 {
                // Recorded with --record-clouds N: this frame's cloud was left out by design.
                tally.not_recorded += 1;
                continue;
            }
            o.frames += 1;
            o.differences.push(format!(
                "frame {}: its cloud is not in the recording",
                h.frame
            ));
            continue;
        };
        o.frames += 1;
        cloud_out.send_slice(pts, **ch)?;
        o.published += 1;
        // At the vehicle's recorded receive time: the list's header has the cloud's transit.
        session.step(Some((
            ch.send_ns.saturating_add(h.upstream_transit_ns),
            Step::Wake,
        )))?;
        let mut mine: Option<Vec<ObjectMsg>> = None;
        lists_in
            .for_each(|s| {
                let l = s.payload();
                let n = (l.count as usize).min(OBJECT_LIST_CAPACITY);
                if s.user_header().frame == h.frame {
                    mine = Some(l.objects[..n].to_vec());
                }
            })
            .context("receiving the replayed object lists")?;
        compare_list(&mut o, &mut tally, h.frame, &list, mine);
    }
    tally.note(&mut o, other_weights, cloud_every);
    o.differences.truncate(MAX_LISTED);
    Ok(o)
}

/// The recorded list of `frame` against the replayed one (None: the vehicle sent none).
fn compare_list(
    o: &mut ReplayOutcome,
    tally: &mut VehicleTally,
    frame: u64,
    list: &ObjectList,
    mine: Option<Vec<ObjectMsg>>,
) {
    let Some(mine) = mine else {
        o.differences.push(format!(
            "frame {frame}: the replayed vehicle sent no list for it"
        ));
        return;
    };
    o.received += 1;
    let theirs = &list.objects[..(list.count as usize).min(OBJECT_LIST_CAPACITY)];
    tally.objects_recorded += theirs.len();
    tally.objects_replayed += mine.len();
    if mine.len() == theirs.len()
        && invs_record::bytes_of_slice(&mine) == invs_record::bytes_of_slice(theirs)
    {
        o.identical += 1;
    } else {
        o.differences.push(format!(
            "frame {frame}: recorded {} objects, replayed {}",
            theirs.len(),
            mine.len()
        ));
    }
}

impl VehicleTally {
    /// The tally's notes (and skipped lists) on `o`.
    fn note(self, o: &mut ReplayOutcome, other_weights: bool, cloud_every: u32) {
        let Self {
            later_models,
            not_recorded,
            objects_recorded,
            objects_replayed,
        } = self;
        if other_weights {
            // Comparing models on identical clouds: how many boxes each found.
            o.notes.push(format!(
                "objects over the compared lists: recorded {objects_recorded}, replayed with the \
                 other weights {objects_replayed}"
            ));
        }
        if not_recorded > 0 {
            o.skipped += not_recorded;
            o.notes.push(format!(
                "{not_recorded} lists have no recorded cloud (recorded with clouds of every \
                 {cloud_every}-th frame only)"
            ));
        }
        if later_models > 0 {
            o.skipped += later_models;
            o.notes.push(format!(
                "{later_models} lists were detected with a federated global model (model_version > 0) \
                 and are not compared; --weights W compares them against W"
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts(only: Only, sets: &[&str]) -> ReplayOptions {
        ReplayOptions {
            only,
            rate: None,
            weights: None,
            exe: PathBuf::new(),
            prefix: None,
            overrides: sets.iter().map(|s| s.parse().unwrap()).collect(),
        }
    }

    /// The smoke scenario as a recording keeps it (the config the run used, as TOML).
    fn recorded() -> (String, &'static Path) {
        let path = Path::new("smoke.toml (as recorded)");
        let cfg =
            invs_scenario::Config::from_toml_str(include_str!("../../../config/smoke.toml"), path)
                .unwrap();
        (cfg.to_toml().unwrap(), path)
    }

    #[test]
    fn fusion_overrides_apply_and_name_what_changed() {
        let (text, path) = recorded();
        let (cfg, changed) = recorded_config(&text, path, &opts(Only::Edge, &[])).unwrap();
        assert!(changed.is_empty());
        let prune = cfg.fusion.prune_iou;
        let (cfg, changed) = recorded_config(
            &text,
            path,
            &opts(
                Only::Edge,
                &[
                    "fusion.prune_iou=0.9",
                    &format!("fusion.eps_m={}", cfg.fusion.eps_m),
                ],
            ),
        )
        .unwrap();
        assert_ne!(prune, 0.9);
        assert_eq!(cfg.fusion.prune_iou, 0.9);
        // eps_m set to its recorded value: not a change.
        assert_eq!(changed, ["prune_iou=0.9"]);
    }

    #[test]
    fn unknown_fields_other_sections_and_vehicles_are_refused() {
        let (text, path) = recorded();
        let e = recorded_config(&text, path, &opts(Only::Edge, &["fusion.bogus=1"]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("bogus"), "{e}");
        let e = recorded_config(
            &text,
            path,
            &opts(Only::Edge, &["runtime.fusion_bound_ms=30"]),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("runtime.fusion_bound_ms") && e.contains("fusion.* settings only"),
            "{e}"
        );
        let e = recorded_config(
            &text,
            path,
            &opts(Only::Vehicle(0), &["fusion.prune_iou=0.9"]),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("--only vehicle_0"), "{e}");
    }
}
