//! The recorder: an outside client of a run's services (one more subscriber per service, as
//! `iox2` or Python would be) that copies every sample it receives into an MCAP recording
//! (invs-record). The receiving thread only copies bytes into the writer's rtrb ring; the
//! writer thread (niced) encodes, compresses and writes. A write error stops the recording
//! with a clear message and never the run.
//!
//! Used by `invs-runtime --config FILE --record R.mcap` (a thread of the orchestrator, started
//! before the nodes) and `invs-runtime record --prefix P --out R.mcap` (attaching to a running
//! system).

use anyhow::Context;
use iceoryx2::prelude::*;
pub use invs_record::Profile;
use invs_record::view::log_time_ns;
use invs_record::{RecordingMeta, Stream, bytes_of, bytes_of_slice, writer};
use invs_transport::{self as transport, Domain, WaitSetContext};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// What to record.
#[derive(Debug, Clone)]
pub struct RecorderOptions {
    pub path: PathBuf,
    pub meta: RecordingMeta,
    /// Also record the global-model broadcasts (~1.2 MB each, a few per run).
    pub models: bool,
    /// `ros2`: ROS 2 channels instead of the Foxglove views, as a rosbag2 folder.
    pub profile: Profile,
}

impl RecorderOptions {
    /// The recording of a run of `cfg` (read from `config_path`) on `prefix`.
    pub fn new(
        path: &Path,
        cfg: &invs_scenario::Config,
        config_path: &Path,
        prefix: &str,
        run_id: u64,
    ) -> Self {
        Self {
            path: path.to_path_buf(),
            meta: RecordingMeta {
                layout: invs_msgs::layout_attribute_value(transport::my_layout_hash()),
                vehicles: cfg.traffic.intelligent_vehicles,
                rate_hz: cfg.scenario.rate_hz,
                fusion_bound_ms: cfg.runtime.fusion_bound_ms,
                mount_height_m: cfg.lidar.mount_height_m,
                // The config the run used (`--set` and `--vehicles` included), not the file's
                // text: a replay runs the node on it (a run with `--set
                // runtime.fusion_bound_ms=4` replayed with the file's 35 ms fused other sets).
                config_toml: cfg
                    .to_toml()
                    .unwrap_or_else(|_| std::fs::read_to_string(config_path).unwrap_or_default()),
                config_path: config_path.display().to_string(),
                prefix: prefix.to_string(),
                run_id,
                views: true,
                cloud_every: 1,
            },
            models: true,
            profile: Profile::Invs,
        }
    }
}

impl RecorderOptions {
    /// The recording's profile; `ros2` writes no Foxglove view channels (its ROS 2 ones replace
    /// them).
    pub fn with_profile(mut self, p: Profile) -> Self {
        self.profile = p;
        if p == Profile::Ros2 {
            self.meta.views = false;
        }
        self
    }

    /// Clouds of every n-th frame only (0: none).
    pub fn with_clouds_every(mut self, n: u32) -> Self {
        self.meta.cloud_every = n;
        self
    }
}

/// A running recorder.
#[derive(Debug)]
pub struct Recorder {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<anyhow::Result<writer::Summary>>,
}

/// The recording's outcome, for the report.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RecordingReport {
    pub path: String,
    pub bytes: u64,
    /// Messages per channel (raw and view).
    pub messages: std::collections::BTreeMap<String, u64>,
    /// Samples received but not recorded (the hand-off ring was full).
    pub dropped: u64,
    /// Why the recording stopped early, if it did.
    pub error: Option<String>,
}

impl From<writer::Summary> for RecordingReport {
    fn from(s: writer::Summary) -> Self {
        Self {
            path: s.path.display().to_string(),
            bytes: s.bytes,
            messages: s.messages,
            dropped: s.dropped,
            error: s.error,
        }
    }
}

impl Recorder {
    /// Starts recording `domain`'s services; returns once every subscriber is connected, so
    /// a run started after this loses nothing of its first frame.
    pub fn spawn(domain: Domain, opts: RecorderOptions) -> anyhow::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = crossbeam::channel::bounded::<Result<(), String>>(1);
        let s = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || capture_loop(&domain, &opts, &s, false, Some(ready_tx)))
            .context("cannot spawn the recorder thread")?;
        match ready_rx.recv_timeout(Duration::from_secs(10)) {
            Ok(Ok(())) => Ok(Self { stop, thread }),
            Ok(Err(e)) => {
                let _ = thread.join();
                anyhow::bail!("{e}")
            }
            Err(_) => match thread.join() {
                Ok(Err(e)) => Err(e),
                _ => anyhow::bail!("the recorder did not start within 10 s"),
            },
        }
    }

    /// Stops receiving, lets the writer drain and finish the file.
    pub fn stop(self) -> RecordingReport {
        self.stop.store(true, Ordering::SeqCst);
        match self.thread.join() {
            Ok(Ok(s)) => s.into(),
            Ok(Err(e)) => RecordingReport {
                error: Some(format!("{e:#}")),
                ..Default::default()
            },
            Err(_) => RecordingReport {
                error: Some("the recorder thread panicked".into()),
                ..Default::default()
            },
        }
    }
}

/// `invs-runtime record`: records in this thread until SIGINT/SIGTERM or `until` returns true.
pub fn record_foreground(
    domain: &Domain,
    opts: &RecorderOptions,
    stop: &AtomicBool,
) -> anyhow::Result<RecordingReport> {
    Ok(capture_loop(domain, opts, stop, true, None)?.into())
}

struct Ports {
    points: Vec<transport::PointsInlet>,
    objects: Vec<transport::ObjectsInlet>,
    tick: transport::TickInlet,
    truth: transport::TruthInlet,
    map: transport::MapInlet,
    phase: transport::PhaseInlet,
    fl_status: transport::FlStatusInlet,
    model: Option<transport::ModelInlet>,
}

fn open_ports(node: &Node<transport::IpcService>, k: u32, models: bool) -> anyhow::Result<Ports> {
    Ok(Ports {
        points: (0..k)
            .map(|v| transport::points_inlet(node, v))
            .collect::<Result<_, _>>()?,
        objects: (0..k)
            .map(|v| transport::objects_inlet(node, v))
            .collect::<Result<_, _>>()?,
        tick: transport::tick_inlet(node)?,
        truth: transport::truth_inlet(node)?,
        // The deep queue (as an EDFL vehicle's): no map is lost while this thread waits.
        map: transport::map_label_inlet(node)?,
        phase: transport::phase_inlet(node)?,
        fl_status: transport::fl_status_inlet(node)?,
        model: if models {
            Some(transport::model_inlet(node)?)
        } else {
            None
        },
    })
}

fn capture_loop(
    domain: &Domain,
    opts: &RecorderOptions,
    stop: &AtomicBool,
    handle_signals: bool,
    ready: Option<crossbeam::channel::Sender<Result<(), String>>>,
) -> anyhow::Result<writer::Summary> {
    let fail = |e: String| {
        if let Some(r) = &ready {
            let _ = r.send(Err(e.clone()));
        }
        anyhow::anyhow!(e)
    };
    let k = opts.meta.vehicles;
    let node = domain
        .node("recorder", handle_signals)
        .map_err(|e| fail(format!("{e}")))?;
    let ports = open_ports(&node, k, opts.models).map_err(|e| fail(format!("{e:#}")))?;
    let ws = transport::waitset(handle_signals).map_err(|e| fail(format!("{e}")))?;
    let mut listeners: Vec<&iceoryx2::port::listener::Listener<transport::IpcService>> = Vec::new();
    listeners.extend(ports.points.iter().map(|p| p.listener()));
    listeners.extend(ports.objects.iter().map(|p| p.listener()));
    listeners.extend([
        ports.tick.listener(),
        ports.truth.listener(),
        ports.map.listener(),
        ports.phase.listener(),
        ports.fl_status.listener(),
    ]);
    if let Some(m) = &ports.model {
        listeners.push(m.listener());
    }
    let _guards = listeners
        .iter()
        .map(|l| ws.attach_notification(*l))
        .collect::<Result<Vec<_>, _>>()
        .or_ws("cannot attach a recorder listener")
        .map_err(|e| fail(format!("{e}")))?;
    let mut wopts = writer::Options::new(&opts.path, opts.meta.clone());
    wopts.views = opts.meta.views;
    wopts.profile = opts.profile;
    let (mut cap, w) = writer::start(wopts).map_err(|e| fail(format!("{e}")))?;
    if let Some(r) = ready {
        let _ = r.send(Ok(()));
    }
    tracing::info!(path = %opts.path.display(), "recording");
    let mut reported = false;
    while !stop.load(Ordering::Relaxed) {
        let r = ws
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(20),
            )
            .or_ws("recorder WaitSet failed");
        match r {
            Ok(r) if invs_transport::should_stop(&r) => break,
            Ok(_) => {}
            Err(e) => {
                tracing::warn!("{e}");
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        drain(&ports, &mut cap, opts.meta.cloud_every);
        if let Some(why) = cap.stopped()
            && !reported
        {
            // Said once on stderr; the run goes on, the report carries it too.
            eprintln!("\nwarning: {why}");
            reported = true;
        }
    }
    // What arrived before the stop still goes in.
    drain(&ports, &mut cap, opts.meta.cloud_every);
    drop(cap);
    Ok(w.finish())
}

fn drain(p: &Ports, cap: &mut writer::Capture, cloud_every: u32) {
    for (k, inlet) in p.points.iter().enumerate() {
        let _ = inlet.for_each(|s| {
            let h = s.user_header();
            if cloud_every == 0 || !h.frame.is_multiple_of(cloud_every as u64) {
                return;
            }
            let pts = s.payload();
            let n = (h.count as usize).min(pts.len());
            cap.push(
                Stream::Points(k as u32),
                log_time_ns(h.capture_ns, h.send_ns),
                h.send_ns,
                bytes_of(h),
                bytes_of_slice(&pts[..n]),
            );
        });
    }
    for (k, inlet) in p.objects.iter().enumerate() {
        let _ = inlet.for_each(|s| {
            let h = s.user_header();
            cap.push(
                Stream::Objects(k as u32),
                log_time_ns(h.capture_ns, h.send_ns),
                h.send_ns,
                bytes_of(h),
                bytes_of(s.payload()),
            );
        });
    }
    macro_rules! fixed {
        ($inlet:expr, $stream:expr, |$s:ident| $send:expr) => {
            let _ = $inlet.for_each(|$s| {
                let h = $s.user_header();
                let send: u64 = $send;
                cap.push(
                    $stream,
                    log_time_ns(h.capture_ns, send),
                    send,
                    bytes_of(h),
                    bytes_of($s.payload()),
                );
            });
        };
    }
    fixed!(p.tick, Stream::Tick, |s| s.user_header().send_ns);
    fixed!(p.truth, Stream::Truth, |s| s.user_header().send_ns);
    fixed!(p.map, Stream::GlobalMap, |s| s.user_header().send_ns);
    fixed!(p.phase, Stream::Phase, |s| s.payload().send_ns);
    fixed!(p.fl_status, Stream::FlStatus, |s| s.payload().send_ns);
    if let Some(m) = &p.model {
        let _ = m.for_each(|s| {
            let h = s.user_header();
            let b = s.payload();
            let n = (h.num_bytes as usize).min(b.len());
            cap.push(Stream::Model, h.send_ns, h.send_ns, bytes_of(h), &b[..n]);
        });
    }
}
