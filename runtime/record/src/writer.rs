//! The recording's two threads' ends: [`Capture`] (the receiving thread: wait-free copies into
//! an rtrb byte ring) and the writer thread (encodes, compresses, writes). A write error ends
//! the recording with a clear message; the capture side then drops everything it is handed,
//! and the run goes on.

use crate::{
    Profile, RAW_ENCODING, RecordError, RecordingMeta, Stream, mcap_error_text, ros2, view,
};
use std::collections::{BTreeMap, HashMap};
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Bytes of one record's prefix in the ring: length, code, log time, publish time, header len.
const PREFIX: usize = 4 + 2 + 2 + 8 + 8 + 4;

/// How a recording is made.
#[derive(Debug, Clone)]
pub struct Options {
    pub path: PathBuf,
    pub meta: RecordingMeta,
    /// Size of the hand-off ring (bytes): samples that find it full are dropped and counted.
    pub ring_bytes: usize,
    /// zstd level of the chunks (1: fastest).
    pub zstd_level: u32,
    /// Write the Foxglove view channels (protobuf, [`view`]) besides the raw ones (`invs`
    /// profile only).
    pub views: bool,
    /// `ros2`: ROS 2 channels instead of the Foxglove views, a rosbag2 folder at `path` minus
    /// `.mcap` ([`Profile::files`]).
    pub profile: Profile,
}

impl Options {
    pub fn new(path: &Path, meta: RecordingMeta) -> Self {
        Self {
            path: path.to_path_buf(),
            views: meta.views,
            meta,
            // About 4 s of a 5-vehicle crossroad's clouds: room for a slow disk or a stall.
            ring_bytes: 128 << 20,
            zstd_level: 1,
            profile: Profile::Invs,
        }
    }
}

#[derive(Debug, Default)]
struct Shared {
    failed: AtomicBool,
    error: Mutex<Option<String>>,
    dropped: AtomicU64,
}

/// The receiving thread's end: hands samples to the writer thread without blocking or
/// allocating.
pub struct Capture {
    ring: rtrb::Producer<u8>,
    shared: Arc<Shared>,
    pushed: u64,
}

impl core::fmt::Debug for Capture {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Capture")
            .field("pushed", &self.pushed)
            .finish()
    }
}

impl Capture {
    /// Hands one sample over: `header` and `payload` bytes as they were sent. False when it
    /// was dropped (the ring is full, or the recording has stopped).
    pub fn push(
        &mut self,
        stream: Stream,
        log_time_ns: u64,
        publish_time_ns: u64,
        header: &[u8],
        payload: &[u8],
    ) -> bool {
        if self.shared.failed.load(Ordering::Relaxed) {
            return false;
        }
        let total = PREFIX + header.len() + payload.len();
        // Clouds are dropped first: they leave an eighth of the ring to the small samples
        // (lists, maps, ticks), so a writer that cannot keep up loses clouds, not maps.
        let keep = match stream {
            Stream::Points(_) | Stream::Model => self.ring.buffer().capacity() / 8,
            _ => 0,
        };
        if total > self.ring.buffer().capacity() || self.ring.slots() < total + keep {
            self.shared.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        let mut pre = [0u8; PREFIX];
        pre[0..4].copy_from_slice(&(total as u32).to_le_bytes());
        pre[4..6].copy_from_slice(&stream.code().to_le_bytes());
        pre[8..16].copy_from_slice(&log_time_ns.to_le_bytes());
        pre[16..24].copy_from_slice(&publish_time_ns.to_le_bytes());
        pre[24..28].copy_from_slice(&(header.len() as u32).to_le_bytes());
        // One producer: the free slots checked above cannot shrink meanwhile.
        for part in [&pre[..], header, payload] {
            if self.ring.push_entire_slice(part).is_err() {
                // Unreachable with one producer; counted rather than trusted.
                self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                return false;
            }
        }
        self.pushed += 1;
        true
    }

    /// The reason the recording stopped, once it has.
    pub fn stopped(&self) -> Option<String> {
        if self.shared.failed.load(Ordering::Relaxed) {
            self.shared.error.lock().ok().and_then(|e| e.clone())
        } else {
            None
        }
    }
}

/// What a finished recording holds.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Summary {
    pub path: PathBuf,
    /// Messages per channel topic (raw and view).
    pub messages: BTreeMap<String, u64>,
    pub bytes: u64,
    /// Samples the capture could not hand over (ring full, or after a stop).
    pub dropped: u64,
    /// Why the recording stopped early (a write error), if it did.
    pub error: Option<String>,
}

/// The writer thread.
#[derive(Debug)]
pub struct WriterHandle {
    thread: std::thread::JoinHandle<Summary>,
    shared: Arc<Shared>,
}

impl WriterHandle {
    /// Waits for the writer to drain the ring (the [`Capture`] must be dropped first) and
    /// finish the file.
    pub fn finish(self) -> Summary {
        match self.thread.join() {
            Ok(mut s) => {
                s.dropped = self.shared.dropped.load(Ordering::Relaxed);
                s
            }
            Err(_) => Summary {
                error: Some("the recording's writer thread panicked".into()),
                ..Default::default()
            },
        }
    }
}

/// Creates the file (an error here is the caller's to report) and starts the writer thread.
pub fn start(mut opts: Options) -> Result<(Capture, WriterHandle), RecordError> {
    let (mcap_path, bag_yaml) = opts.profile.files(&opts.path);
    if let Some(dir) = bag_yaml.as_deref().and_then(Path::parent) {
        std::fs::create_dir_all(dir).map_err(|source| RecordError::Create {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    opts.path = mcap_path;
    let file = std::fs::File::create(&opts.path).map_err(|source| RecordError::Create {
        path: opts.path.clone(),
        source,
    })?;
    let (ring, rx) = rtrb::RingBuffer::<u8>::new(opts.ring_bytes);
    let shared = Arc::new(Shared::default());
    let sh = Arc::clone(&shared);
    let thread = std::thread::Builder::new()
        .name("recorder-writer".into())
        .spawn(move || writer_loop(file, rx, opts, bag_yaml, sh))
        .map_err(|e| RecordError::Start {
            path: PathBuf::new(),
            detail: format!("cannot spawn the writer thread: {e}"),
        })?;
    Ok((
        Capture {
            ring,
            shared: Arc::clone(&shared),
            pushed: 0,
        },
        WriterHandle { thread, shared },
    ))
}

type McapWriter = mcap::Writer<BufWriter<std::fs::File>>;

/// Channel ids by topic, registered on first use.
struct Channels {
    ids: HashMap<String, u16>,
    seq: HashMap<u16, u32>,
    counts: BTreeMap<String, u64>,
    /// `ros2msg` schema ids by type name.
    ros2_schemas: HashMap<&'static str, u16>,
    /// View schema ids by kind (one schema record each).
    view_schemas: HashMap<view::ViewKind, u16>,
    /// The ROS 2 topics (for the bag's metadata.yaml).
    ros2_topics: ros2::BagTopics,
}

impl Channels {
    fn raw(&mut self, w: &mut McapWriter, s: Stream, layout: &str) -> Result<u16, mcap::McapError> {
        let topic = s.service();
        if let Some(&id) = self.ids.get(&topic) {
            return Ok(id);
        }
        let (payload, header, header_bytes) = s.types();
        let mut md = BTreeMap::new();
        md.insert("invs.service".to_string(), topic.clone());
        md.insert("invs.type".to_string(), payload.to_string());
        md.insert("invs.header_type".to_string(), header.to_string());
        md.insert("invs.header_bytes".to_string(), header_bytes.to_string());
        // The recording build's layout (the recorder stamps what its peers use).
        md.insert(invs_msgs::LAYOUT_ATTRIBUTE.to_string(), layout.to_string());
        let id = w.add_channel(0, &topic, RAW_ENCODING, &md)?;
        self.ids.insert(topic, id);
        Ok(id)
    }

    fn view(
        &mut self,
        w: &mut McapWriter,
        topic: &str,
        kind: view::ViewKind,
    ) -> Result<u16, mcap::McapError> {
        if let Some(&id) = self.ids.get(topic) {
            return Ok(id);
        }
        let sid = match self.view_schemas.get(&kind) {
            Some(&sid) => sid,
            None => {
                let s = kind.schema();
                let sid = w.add_schema(&s.name, &s.encoding, &s.data)?;
                self.view_schemas.insert(kind, sid);
                sid
            }
        };
        let id = w.add_channel(sid, topic, kind.message_encoding(), &BTreeMap::new())?;
        self.ids.insert(topic.to_string(), id);
        Ok(id)
    }

    fn ros2(
        &mut self,
        w: &mut McapWriter,
        topic: &str,
        ty: &ros2::Ros2Type,
    ) -> Result<u16, mcap::McapError> {
        if let Some(&id) = self.ids.get(topic) {
            return Ok(id);
        }
        let sid = match self.ros2_schemas.get(ty.name) {
            Some(&sid) => sid,
            None => {
                let sid = w.add_schema(ty.name, "ros2msg", ty.definition.as_bytes())?;
                self.ros2_schemas.insert(ty.name, sid);
                sid
            }
        };
        // rosbag2 reads the QoS the topic was offered with from here; none to say.
        let md = BTreeMap::from([("offered_qos_profiles".to_string(), String::new())]);
        let id = w.add_channel(sid, topic, "cdr", &md)?;
        self.ids.insert(topic.to_string(), id);
        Ok(id)
    }

    fn write(
        &mut self,
        w: &mut McapWriter,
        id: u16,
        topic: &str,
        log: u64,
        publish: u64,
        data: &[u8],
    ) -> Result<(), mcap::McapError> {
        let seq = self.seq.entry(id).or_insert(0);
        *seq += 1;
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: id,
                sequence: *seq,
                log_time: log,
                publish_time: publish,
            },
            data,
        )?;
        match self.counts.get_mut(topic) {
            Some(n) => *n += 1,
            None => {
                self.counts.insert(topic.to_string(), 1);
            }
        }
        Ok(())
    }
}

/// Lowers this thread's priority: the recording yields the CPU to the real-time nodes.
fn nice_this_thread() {
    // SAFETY: plain syscalls on this thread's own id.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, 10);
    }
}

/// The MCAP writer on `file`, with the run's metadata record.
fn open_mcap(file: std::fs::File, opts: &Options) -> Result<McapWriter, mcap::McapError> {
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(opts.zstd_level)
        // No zstd worker threads: compression stays on the (niced) writer thread.
        .compression_threads(0)
        .chunk_size(Some(4 << 20))
        .profile(opts.profile.name())
        .library(format!("invs-record/{}", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::with_capacity(1 << 20, file))?;
    w.write_metadata(&mcap::records::Metadata {
        name: crate::META_NAME.into(),
        metadata: opts.meta.to_map(),
    })?;
    Ok(w)
}

fn fail(shared: &Shared, opts: &Options, e: &mcap::McapError, written: u64) -> String {
    let msg = format!(
        "recording stopped: cannot write {}: {} ({written} messages written); the run goes on \
         without it",
        opts.path.display(),
        mcap_error_text(e),
    );
    tracing::error!("{msg}");
    *shared.error.lock().unwrap_or_else(|e| e.into_inner()) = Some(msg.clone());
    shared.failed.store(true, Ordering::SeqCst);
    msg
}

/// Ends the file (unless it failed before) and writes the rosbag2 folder's `metadata.yaml`;
/// the first error, if any.
fn finish(
    mut w: Option<McapWriter>,
    mut failed: Option<String>,
    opts: &Options,
    bag_yaml: Option<&Path>,
    topics: &ros2::BagTopics,
) -> Option<String> {
    if failed.is_none()
        && let Some(Err(e)) = w.as_mut().map(|w| w.finish())
    {
        let msg = format!(
            "recording {} could not be finished: {}",
            opts.path.display(),
            mcap_error_text(&e)
        );
        tracing::error!("{msg}");
        failed = Some(msg);
    }
    // After a failure the writer refuses further writes; dropping it tries no more.
    drop(w);
    // The rosbag2 folder's index, also after a failure: what reached the file is readable.
    if let Some(yaml) = bag_yaml {
        let file = opts
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned());
        let text = topics.metadata_yaml(file.as_deref().unwrap_or_default());
        if let Err(e) = std::fs::write(yaml, text) {
            let msg = format!("cannot write the bag's {}: {e}", yaml.display());
            tracing::error!("{msg}");
            failed.get_or_insert(msg);
        }
    }
    failed
}

fn writer_loop(
    file: std::fs::File,
    mut rx: rtrb::Consumer<u8>,
    opts: Options,
    bag_yaml: Option<PathBuf>,
    shared: Arc<Shared>,
) -> Summary {
    nice_this_thread();
    let (mut w, mut failed) = match open_mcap(file, &opts) {
        Ok(w) => (Some(w), None),
        Err(e) => (None, Some(fail(&shared, &opts, &e, 0))),
    };
    let mut ch = Channels {
        ids: HashMap::new(),
        seq: HashMap::new(),
        counts: BTreeMap::new(),
        ros2_schemas: HashMap::new(),
        view_schemas: HashMap::new(),
        ros2_topics: ros2::BagTopics::default(),
    };
    let mut views = view::Views::new(opts.meta.rate_hz);
    let ros2_types = ros2::Types::new();
    let mut ros2_enc = (opts.profile == Profile::Ros2).then(|| ros2::Ros2::new(&opts.meta));
    let mut buf: Vec<u8> = Vec::with_capacity(1 << 20);
    loop {
        let avail = rx.slots();
        if avail < PREFIX {
            if rx.is_abandoned() && rx.slots() < PREFIX {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
            continue;
        }
        let mut pre = [0u8; PREFIX];
        if let Ok(c) = rx.read_chunk(PREFIX) {
            let (a, b) = c.as_slices();
            pre[..a.len()].copy_from_slice(a);
            pre[a.len()..].copy_from_slice(b);
            // Not consumed yet: the whole record is read below.
        }
        let total = u32::from_le_bytes(pre[0..4].try_into().unwrap_or_default()) as usize;
        // The producer pushes a record's parts back to back; wait for the rest of it.
        while rx.slots() < total {
            std::thread::sleep(Duration::from_micros(200));
        }
        buf.clear();
        buf.resize(total, 0);
        if rx.pop_entire_slice(&mut buf).is_err() {
            continue;
        }
        let Some(mw) = w.as_mut() else {
            continue; // failed: drain only
        };
        let code = u16::from_le_bytes([buf[4], buf[5]]);
        let log = u64::from_le_bytes(buf[8..16].try_into().unwrap_or_default());
        let publish = u64::from_le_bytes(buf[16..24].try_into().unwrap_or_default());
        let hlen = u32::from_le_bytes(buf[24..28].try_into().unwrap_or_default()) as usize;
        let Some(stream) = Stream::from_code(code) else {
            continue;
        };
        let body = &buf[PREFIX..];
        let r = (|| -> Result<(), mcap::McapError> {
            let id = ch.raw(mw, stream, &opts.meta.layout)?;
            ch.write(mw, id, &stream.service(), log, publish, body)?;
            if let Some(enc) = ros2_enc.as_mut() {
                enc.encode(stream, &body[..hlen], &body[hlen..], |m| {
                    let ty = ros2_types.of(m.kind);
                    let id = ch.ros2(mw, m.topic, ty)?;
                    ch.write(mw, id, m.topic, log, publish, m.cdr)?;
                    ch.ros2_topics.add(m.topic, ty.name, log);
                    Ok::<(), mcap::McapError>(())
                })?;
            } else if opts.views {
                for m in views.encode(stream, &body[..hlen], &body[hlen..]) {
                    let id = ch.view(mw, &m.topic, m.kind)?;
                    ch.write(mw, id, &m.topic, log, publish, &m.data)?;
                }
            }
            Ok(())
        })();
        if let Err(e) = r {
            let written = ch.counts.values().sum::<u64>();
            failed = Some(fail(&shared, &opts, &e, written));
            // The writer refuses every write after a failure; what reached the file stays.
            w = None;
        }
    }
    let failed = finish(w, failed, &opts, bag_yaml.as_deref(), &ch.ros2_topics);
    Summary {
        bytes: std::fs::metadata(&opts.path).map(|m| m.len()).unwrap_or(0),
        path: opts.path,
        messages: ch.counts,
        dropped: 0,
        error: failed,
    }
}
