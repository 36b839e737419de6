//! Reading a recording back: the raw samples in file order, the run's metadata, per-channel
//! counts. A truncated or damaged file is read up to the damage (every complete chunk before
//! it), and [`Recording::damage`] says where and why; [`Recording::require_replayable`]
//! refuses it for replay, and refuses another message layout naming both hashes.

use crate::{META_NAME, RAW_ENCODING, RecordError, RecordingMeta, Stream};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// One raw sample.
#[derive(Debug, Clone, PartialEq)]
pub struct RawMessage {
    pub stream: Stream,
    /// The frame's capture time (ns; CLOCK_MONOTONIC of the recording host).
    pub log_time_ns: u64,
    /// The sample's `send_ns`.
    pub publish_time_ns: u64,
    /// The user header's bytes.
    pub header: Vec<u8>,
    /// The payload's bytes.
    pub payload: Vec<u8>,
}

/// A channel as the file declares it.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelInfo {
    pub topic: String,
    pub message_encoding: String,
    /// The schema's name (e.g. `foxglove.PointCloud`), empty for the raw channels.
    pub schema: String,
    pub metadata: BTreeMap<String, String>,
}

#[derive(Debug, Clone)]
pub struct Recording {
    pub path: PathBuf,
    pub meta: Option<RecordingMeta>,
    pub channels: Vec<ChannelInfo>,
    /// Raw samples in file order.
    pub raw: Vec<RawMessage>,
    /// Messages per topic (raw and view), as read.
    pub counts: BTreeMap<String, u64>,
    /// Where and why reading stopped early (None: the file is complete).
    pub damage: Option<String>,
}

/// Chunks larger than this (uncompressed) are refused: the writer makes 4 MiB chunks, and one
/// message (a cloud, a model) is at most a few MB.
pub const MAX_CHUNK_BYTES: u64 = 64 << 20;

#[derive(Default)]
struct ReadState {
    schemas: HashMap<u16, String>,
    /// Channel id → (topic, raw stream).
    chans: HashMap<u16, (String, Option<Stream>)>,
    header_len: HashMap<u16, usize>,
    saw_footer: bool,
    messages: usize,
    damage_text: Option<String>,
    stopped: bool,
}

impl ReadState {
    fn damage(&mut self, d: String) {
        self.damage_text = Some(d);
        self.stopped = true;
    }

    /// Takes one record; false when reading must stop (damage).
    fn record(
        &mut self,
        r: mcap::records::Record<'_>,
        rec: &mut Recording,
        sink: &mut dyn FnMut(RawMessage),
    ) -> bool {
        use mcap::records::Record;
        match r {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name.clone());
            }
            Record::Channel(c) => {
                let stream = (c.message_encoding == RAW_ENCODING)
                    .then(|| c.metadata.get("invs.service"))
                    .flatten()
                    .and_then(|s| Stream::from_service(s));
                if let Some(n) = c
                    .metadata
                    .get("invs.header_bytes")
                    .and_then(|v| v.parse().ok())
                {
                    self.header_len.insert(c.id, n);
                }
                if !self.chans.contains_key(&c.id) {
                    rec.channels.push(ChannelInfo {
                        topic: c.topic.clone(),
                        message_encoding: c.message_encoding.clone(),
                        schema: self.schemas.get(&c.schema_id).cloned().unwrap_or_default(),
                        metadata: c.metadata.clone(),
                    });
                }
                self.chans.insert(c.id, (c.topic, stream));
            }
            Record::Metadata(m) if m.name == META_NAME => {
                rec.meta = RecordingMeta::from_map(&m.metadata);
            }
            Record::Message { header, data } => {
                self.messages += 1;
                let n = self.messages;
                let Some((topic, stream)) = self.chans.get(&header.channel_id) else {
                    self.damage(format!(
                        "message {n} names channel {} that was never declared",
                        header.channel_id
                    ));
                    return false;
                };
                *rec.counts.entry(topic.clone()).or_insert(0) += 1;
                if let Some(s) = stream {
                    let hl = self
                        .header_len
                        .get(&header.channel_id)
                        .copied()
                        .unwrap_or(0);
                    if data.len() < hl {
                        let t = topic.clone();
                        self.damage(format!("message {n} on {t} is shorter than its header"));
                        return false;
                    }
                    sink(RawMessage {
                        stream: *s,
                        log_time_ns: header.log_time,
                        publish_time_ns: header.publish_time,
                        header: data[..hl].to_vec(),
                        payload: data[hl..].to_vec(),
                    });
                }
            }
            Record::Footer(_) => self.saw_footer = true,
            _ => {}
        }
        true
    }

    /// Takes one chunk, whole or not at all: a damaged one ends the reading with only the
    /// complete chunks before it. false when reading must stop (damage).
    fn chunk(
        &mut self,
        header: &mcap::records::ChunkHeader,
        data: std::borrow::Cow<'_, [u8]>,
        rec: &mut Recording,
        sink: &mut dyn FnMut(RawMessage),
    ) -> bool {
        if header.uncompressed_size > MAX_CHUNK_BYTES {
            self.damage(format!(
                "a chunk after {} messages declares {} bytes uncompressed (at most {} \
                 are read)",
                self.messages, header.uncompressed_size, MAX_CHUNK_BYTES
            ));
            return false;
        }
        // Decompressed here, to the declared (checked) size, and its records read with
        // their lengths bounded by the chunk: mcap's own chunk reader trusts a record
        // length inside a chunk and resizes a buffer to it (a crash at 2^63).
        let plain = match header.compression.as_str() {
            "" => Ok(data.into_owned()),
            "zstd" => zstd::bulk::decompress(&data, header.uncompressed_size as usize)
                .map_err(|e| e.to_string()),
            other => Err(format!("unsupported compression {other:?}")),
        };
        let plain = match plain {
            Ok(p) if p.len() as u64 == header.uncompressed_size => p,
            Ok(p) => {
                self.damage(format!(
                    "a chunk after {} messages holds {} bytes, not the {} it declares",
                    self.messages,
                    p.len(),
                    header.uncompressed_size
                ));
                return false;
            }
            Err(e) => {
                self.damage(format!(
                    "a chunk after {} messages cannot be decompressed: {e}",
                    self.messages
                ));
                return false;
            }
        };
        if let Some(off) = first_bad_attachment(&plain) {
            self.damage(format!(
                "a chunk after {} messages holds a malformed attachment record at its \
                 byte {off}",
                self.messages
            ));
            return false;
        }
        let mut inner = Vec::new();
        for r in mcap::read::LinearReader::sans_magic(&plain) {
            match r {
                Ok(r) => inner.push(r.into_owned()),
                Err(e) => {
                    let e = damage_text(&e);
                    self.damage(format!(
                        "a chunk after {} messages is damaged: {e}",
                        self.messages
                    ));
                    return false;
                }
            }
        }
        for r in inner {
            if !self.record(r, rec, sink) {
                return false;
            }
        }
        true
    }
}

impl Recording {
    /// Reads `path`; fails only when it cannot be read or is no MCAP file at all.
    pub fn read(path: &Path) -> Result<Recording, RecordError> {
        let buf = std::fs::read(path).map_err(|source| RecordError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&buf, path)
    }

    /// As [`Recording::read`], but each raw sample goes to `sink` in file order instead of
    /// into [`Recording::raw`] (left empty): for a reader that keeps only part of a long
    /// recording (one fleet's object lists) without holding all of it.
    pub fn read_with(
        path: &Path,
        sink: &mut dyn FnMut(RawMessage),
    ) -> Result<Recording, RecordError> {
        let buf = std::fs::read(path).map_err(|source| RecordError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes_with(&buf, path, sink)
    }

    /// As [`Recording::read`], from bytes (`path` names them in messages).
    pub fn from_bytes(buf: &[u8], path: &Path) -> Result<Recording, RecordError> {
        let mut raw = Vec::new();
        let mut rec = Self::from_bytes_with(buf, path, &mut |m| raw.push(m))?;
        rec.raw = raw;
        Ok(rec)
    }

    /// As [`Recording::read_with`], from bytes.
    pub fn from_bytes_with(
        buf: &[u8],
        path: &Path,
        sink: &mut dyn FnMut(RawMessage),
    ) -> Result<Recording, RecordError> {
        if !buf.starts_with(mcap::MAGIC) {
            return Err(RecordError::NotMcap {
                path: path.to_path_buf(),
                detail: "it does not start with the MCAP magic bytes".into(),
            });
        }
        let mut rec = Recording {
            path: path.to_path_buf(),
            meta: None,
            channels: Vec::new(),
            raw: Vec::new(),
            counts: BTreeMap::new(),
            damage: None,
        };
        // Records one by one, chunks whole (the outer records are bounded by the file's size),
        // so a chunk's declared uncompressed size is checked before anything is allocated
        // for it: a hostile header could otherwise ask for terabytes.
        // mcap 0.26 panics on an attachment record too short for its own fields: such a
        // record ends the readable part of the file.
        let magic = mcap::MAGIC.len();
        let bad_attachment = first_bad_attachment(&buf[magic..]).map(|off| magic + off);
        let buf = &buf[..bad_attachment.unwrap_or(buf.len())];
        let reader = mcap::read::LinearReader::new_with_options(
            buf,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
        .map_err(|e| RecordError::NotMcap {
            path: path.to_path_buf(),
            detail: damage_text(&e),
        })?;
        let mut st = ReadState::default();
        for r in reader {
            let r = match r {
                Ok(r) => r,
                Err(e) => {
                    // A record that runs past the end is told as such (where, how long),
                    // whichever of its errors mcap gives for it.
                    let what = match (&e, first_overrun(buf, magic)) {
                        (
                            mcap::McapError::RecordTooLarge { .. } | mcap::McapError::UnexpectedEof,
                            Some(o),
                        ) => o.to_string(),
                        _ => damage_text(&e),
                    };
                    st.damage(format!(
                        "reading stopped after {} messages: {what}",
                        st.messages
                    ));
                    break;
                }
            };
            let go_on = match r {
                mcap::records::Record::Chunk { header, data } => {
                    st.chunk(&header, data, &mut rec, sink)
                }
                r => st.record(r, &mut rec, sink),
            };
            if !go_on {
                break;
            }
        }
        if let Some(off) = bad_attachment {
            st.damage(format!(
                "reading stopped after {} messages at byte {off}: a malformed attachment record",
                st.messages
            ));
        }
        if let Some(d) = st.damage_text.take() {
            rec.damage = Some(d);
        }
        let (saw_footer, messages) = (st.saw_footer, st.messages);
        if rec.damage.is_none() && !saw_footer {
            rec.damage = Some(format!(
                "it ends after {messages} messages without the MCAP footer (the recorder did \
                 not finish: killed, or the disk filled)"
            ));
        }
        Ok(rec)
    }

    /// Refuses a damaged recording, one without the run's metadata, and one of another
    /// message layout than `ours`.
    pub fn require_replayable(&self, ours: u64) -> Result<&RecordingMeta, RecordError> {
        if let Some(d) = &self.damage {
            return Err(RecordError::Truncated {
                path: self.path.clone(),
                detail: d.clone(),
                readable: self.counts.values().sum::<u64>() as usize,
            });
        }
        let ours = invs_msgs::layout_attribute_value(ours);
        let meta = self.meta.as_ref().ok_or_else(|| RecordError::NoMeta {
            path: self.path.clone(),
        })?;
        let theirs = self
            .channels
            .iter()
            .filter_map(|c| c.metadata.get(invs_msgs::LAYOUT_ATTRIBUTE))
            .chain(std::iter::once(&meta.layout))
            .find(|l| **l != ours);
        if let Some(t) = theirs {
            return Err(RecordError::LayoutMismatch {
                path: self.path.clone(),
                recording: t.clone(),
                ours,
            });
        }
        Ok(meta)
    }

    /// The raw samples of one stream, in file order.
    pub fn of(&self, s: Stream) -> impl Iterator<Item = &RawMessage> {
        self.raw.iter().filter(move |m| m.stream == s)
    }
}

/// What a recording holds of one frame, for pictures: world-frame truth and fused map, each
/// vehicle's local map and cloud in its own frame with its pose.
#[derive(Debug, Clone, Default)]
pub struct FrameData {
    pub truth: Vec<invs_msgs::TruthObject>,
    /// (vehicle, world_from_vehicle, objects).
    pub local_maps: Vec<(u32, invs_msgs::PoseMsg, Vec<invs_msgs::ObjectMsg>)>,
    pub global_map: Vec<invs_msgs::MapObject>,
    /// (vehicle, world_from_vehicle, points).
    pub clouds: Vec<(u32, invs_msgs::PoseMsg, Vec<invs_msgs::Point>)>,
}

impl Recording {
    /// Per frame sequence number, what the recording holds of it.
    pub fn frames(&self) -> BTreeMap<u64, FrameData> {
        use crate::{read_pod, read_pod_slice};
        use invs_msgs::{FrameHeader, GlobalMap, MapHeader, ObjectList, Point, TruthList};
        let mut out: BTreeMap<u64, FrameData> = BTreeMap::new();
        for m in &self.raw {
            match m.stream {
                Stream::Truth => {
                    if let (Some(h), Some(t)) = (
                        read_pod::<FrameHeader>(&m.header),
                        read_pod::<TruthList>(&m.payload),
                    ) {
                        let n = (t.count as usize).min(t.objects.len());
                        out.entry(h.frame).or_default().truth = t.objects[..n].to_vec();
                    }
                }
                Stream::Objects(k) => {
                    if let (Some(h), Some(l)) = (
                        read_pod::<FrameHeader>(&m.header),
                        read_pod::<ObjectList>(&m.payload),
                    ) {
                        let n = (l.count as usize).min(l.objects.len());
                        out.entry(h.frame).or_default().local_maps.push((
                            k,
                            h.world_from_vehicle,
                            l.objects[..n].to_vec(),
                        ));
                    }
                }
                Stream::GlobalMap => {
                    if let (Some(h), Some(g)) = (
                        read_pod::<MapHeader>(&m.header),
                        read_pod::<GlobalMap>(&m.payload),
                    ) {
                        let n = (g.count as usize).min(g.objects.len());
                        out.entry(h.frame).or_default().global_map = g.objects[..n].to_vec();
                    }
                }
                Stream::Points(k) => {
                    if let Some(h) = read_pod::<FrameHeader>(&m.header) {
                        out.entry(h.frame).or_default().clouds.push((
                            k,
                            h.world_from_vehicle,
                            read_pod_slice::<Point>(&m.payload),
                        ));
                    }
                }
                _ => {}
            }
        }
        out
    }
}

/// What an MCAP record of type `opcode` is, in words.
fn record_name(opcode: u8) -> String {
    match opcode {
        0x01 => "header",
        0x02 => "footer",
        0x03 => "schema",
        0x04 => "channel",
        0x05 => "message",
        0x06 => "chunk",
        0x07 => "message index",
        0x08 => "chunk index",
        0x09 => "attachment",
        0x0a => "attachment index",
        0x0b => "statistics",
        0x0c => "metadata",
        0x0d => "metadata index",
        0x0e => "summary offset",
        0x0f => "data end",
        0x80.. => return format!("private (type {opcode:#04x})"),
        _ => return format!("unknown (type {opcode:#04x})"),
    }
    .to_string()
}

/// An MCAP error in plain words: which record and what is wrong with it, with the record's
/// name rather than its opcode (mcap's own text says "opcode 06").
fn damage_text(e: &mcap::McapError) -> String {
    use mcap::McapError as E;
    match e {
        E::Io(io) => io.to_string(),
        E::BadMagic => "it does not start with the MCAP magic bytes".into(),
        E::RecordTooLarge { opcode, len } => format!(
            "a {} record declares {len} bytes, more than the file or chunk that holds it \
             (truncated, or its length is damaged)",
            record_name(*opcode)
        ),
        E::UnexpectedEof => "the file ends in the middle of a record (truncated)".into(),
        E::UnexpectedEoc => "a chunk ends in the middle of a record".into(),
        E::Parse(_) => "a record is malformed: its fields do not fit in its length".into(),
        E::BadChunkLength { header, available } => format!(
            "a chunk record says it holds {header} bytes of data but has room for {available}"
        ),
        E::BadSchemaLength { header, available } => format!(
            "a schema record says it holds {header} bytes of data but has room for {available}"
        ),
        E::BadAttachmentLength { header, available } => format!(
            "an attachment record says it holds {header} bytes of data but has room for \
             {available}"
        ),
        E::BadAttachmentCrc { .. } => {
            "an attachment's checksum does not match its bytes (they are damaged)".into()
        }
        E::BadChunkCrc { .. } => {
            "a chunk's checksum does not match its bytes (they are damaged)".into()
        }
        E::InvalidSchemaId => "a schema record has id 0, which MCAP reserves".into(),
        E::UnknownChannel(message, channel) => {
            format!("message {message} names channel {channel}, which was never declared")
        }
        E::UnknownSchema(topic, schema) => {
            format!("channel `{topic}` names schema {schema}, which was never declared")
        }
        E::UnsupportedCompression(c) => {
            format!("a chunk is compressed with `{c}`, which this reader cannot decompress")
        }
        E::DecompressionError(d) => format!("a chunk cannot be decompressed: {d}"),
        other => other.to_string(),
    }
}

/// The first record after byte `from` of `buf` (whole records: opcode, u64 length, body) that
/// runs past the end of `buf`.
fn first_overrun(buf: &[u8], from: usize) -> Option<Overrun> {
    let mut at = from;
    while buf.len().saturating_sub(at) >= 9 {
        let len = u64::from_le_bytes(buf[at + 1..at + 9].try_into().expect("8 bytes"));
        let present = (buf.len() - at - 9) as u64;
        if len > present {
            return Some(Overrun {
                at,
                opcode: buf[at],
                declared: len,
                present,
            });
        }
        at += 9 + len as usize;
    }
    None
}

/// A record that runs past the end of the file.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Overrun {
    /// Byte offset of the record in the file.
    at: usize,
    opcode: u8,
    /// The length its header declares, and the bytes after its header that the file holds.
    declared: u64,
    present: u64,
}

impl std::fmt::Display for Overrun {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the file ends inside a {} record at byte {} that declares {} bytes, of which only \
             {} are there (the file is truncated, or that length is damaged)",
            record_name(self.opcode),
            self.at,
            self.declared,
            self.present
        )
    }
}

/// The offset in `records` (a sequence of MCAP records, no magic) of the first attachment
/// record whose fields do not fit its body, if any: mcap 0.26 slices such a body before it
/// checks the lengths, and panics. Stops at a record that runs past the end (mcap reports it).
fn first_bad_attachment(records: &[u8]) -> Option<usize> {
    const ATTACHMENT: u8 = 0x09;
    let mut at = 0usize;
    while records.len().saturating_sub(at) >= 9 {
        let len = u64::from_le_bytes(records[at + 1..at + 9].try_into().expect("8 bytes"));
        let start = at + 9;
        let end = usize::try_from(len)
            .ok()
            .and_then(|l| start.checked_add(l))
            .filter(|&e| e <= records.len())?;
        if records[at] == ATTACHMENT && !attachment_fits(&records[start..end]) {
            return Some(at);
        }
        at = end;
    }
    None
}

/// An attachment body holds log and create time, two length-prefixed strings, the data length
/// and a 4-byte CRC.
fn attachment_fits(body: &[u8]) -> bool {
    let mut p = 16usize;
    for _ in 0..2 {
        let Some(l) = body.get(p..p + 4) else {
            return false;
        };
        let l = u32::from_le_bytes(l.try_into().expect("4 bytes")) as usize;
        match p.checked_add(4 + l) {
            Some(next) => p = next,
            None => return false,
        }
    }
    p.checked_add(12).is_some_and(|e| e <= body.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::writer;
    use crate::{bytes_of, bytes_of_slice};
    use invs_msgs::{FrameHeader, LAYOUT_HASH, ObjectList, ObjectMsg, Point};

    fn meta(layout: u64) -> RecordingMeta {
        RecordingMeta {
            layout: invs_msgs::layout_attribute_value(layout),
            vehicles: 1,
            rate_hz: 20.0,
            fusion_bound_ms: 35.0,
            mount_height_m: 2.5,
            config_toml: String::new(),
            config_path: "test".into(),
            prefix: "p".into(),
            run_id: 1,
            views: true,
            cloud_every: 1,
        }
    }

    #[test]
    fn a_short_attachment_ends_the_file_instead_of_panicking() {
        // Found by the mcap_recording fuzz target: an attachment whose body is shorter than its
        // own header made mcap 0.26 slice out of range.
        let crash = include_bytes!(
            "../../../tests/fuzz/regressions/mcap_recording/crash-5acd8799dc375a5ed4129de58e25b6d54866a137"
        );
        let r = Recording::from_bytes(crash, Path::new("crash.mcap")).expect("an MCAP file");
        assert!(
            r.damage.as_ref().unwrap().contains("attachment"),
            "{:?}",
            r.damage
        );
        // A well-formed attachment body is accepted by the check.
        let mut body = vec![0u8; 16];
        for s in ["a.txt", "text/plain"] {
            body.extend((s.len() as u32).to_le_bytes());
            body.extend(s.as_bytes());
        }
        body.extend(2u64.to_le_bytes());
        assert!(!attachment_fits(&body), "no room for the data and the CRC");
        body.extend([7, 7, 0, 0, 0, 0]);
        assert!(attachment_fits(&body));
        let mut rec = vec![0x09];
        rec.extend((body.len() as u64).to_le_bytes());
        rec.extend(&body);
        assert_eq!(first_bad_attachment(&rec), None);
        rec[9 + 17] = 0xff; // the name's length now runs past the body
        assert_eq!(first_bad_attachment(&rec), Some(0));
    }

    fn write_sample(path: &Path, frames: u64) -> writer::Summary {
        write_sample_as(path, frames, crate::Profile::Invs)
    }

    fn write_sample_as(path: &Path, frames: u64, profile: crate::Profile) -> writer::Summary {
        let mut opts = writer::Options::new(path, meta(LAYOUT_HASH));
        opts.profile = profile;
        let (mut cap, w) = writer::start(opts).unwrap();
        let pts: Vec<Point> = (0..1000)
            .map(|i| Point::new(i as f32 * 0.1, (i % 7) as f32, -2.0, 0.5))
            .collect();
        for f in 0..frames {
            let h = FrameHeader {
                count: pts.len() as u32,
                vehicle_id: 0,
                send_ns: 1_000 + f * 50,
                ..FrameHeader::new(1, f, 1_000 + f * 50)
            };
            assert!(cap.push(
                Stream::Points(0),
                h.capture_ns,
                h.send_ns,
                bytes_of(&h),
                bytes_of_slice(&pts)
            ));
            let mut l = Box::new(ObjectList {
                count: 1,
                _reserved: 0,
                objects: [ObjectMsg::default(); invs_msgs::OBJECT_LIST_CAPACITY],
            });
            l.objects[0].size_m = [4.0, 2.0, 1.5];
            l.objects[0].center_m = [f as f32, 0.0, 0.8];
            let h = FrameHeader { count: 1, ..h };
            assert!(cap.push(
                Stream::Objects(0),
                h.capture_ns,
                h.send_ns,
                bytes_of(&h),
                bytes_of(&*l)
            ));
        }
        drop(cap);
        w.finish()
    }

    fn tmp(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("invs_record_{}_{name}.mcap", std::process::id()))
    }

    #[test]
    fn a_recording_reads_back_with_raw_bytes_and_view_channels() {
        let p = tmp("round");
        let s = write_sample(&p, 40);
        assert!(s.error.is_none(), "{:?}", s.error);
        assert_eq!(s.messages["invs/vehicle_0/objects"], 40);
        let r = Recording::read(&p).unwrap();
        assert!(r.damage.is_none(), "{:?}", r.damage);
        assert_eq!(r.meta.as_ref().unwrap().vehicles, 1);
        assert_eq!(r.of(Stream::Points(0)).count(), 40);
        let m = r.of(Stream::Objects(0)).nth(7).unwrap();
        let l = crate::read_pod::<ObjectList>(&m.payload).unwrap();
        assert_eq!(l.objects[0].center_m[0], 7.0);
        assert_eq!(m.log_time_ns, 1_000 + 7 * 50);
        let schemas: Vec<&str> = r.channels.iter().map(|c| c.schema.as_str()).collect();
        assert!(schemas.contains(&"foxglove.PointCloud"), "{schemas:?}");
        assert!(schemas.contains(&"foxglove.SceneUpdate"), "{schemas:?}");
        assert!(schemas.contains(&"foxglove.FrameTransforms"), "{schemas:?}");
        assert_eq!(r.counts["/view/vehicle_0/points"], 40);
        r.require_replayable(LAYOUT_HASH).unwrap();
        let e = r
            .require_replayable(LAYOUT_HASH ^ 1)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&invs_msgs::layout_attribute_value(LAYOUT_HASH)),
            "{e}"
        );
        assert!(
            e.contains(&invs_msgs::layout_attribute_value(LAYOUT_HASH ^ 1)),
            "{e}"
        );
        let _ = std::fs::remove_file(&p);
    }

    #[test]
    fn a_ros2_recording_is_a_bag_folder_with_cdr_channels_and_the_raw_ones() {
        let dir = std::env::temp_dir().join(format!("invs_record_{}_ros2", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let s = write_sample_as(&dir.with_extension("mcap"), 10, crate::Profile::Ros2);
        assert!(s.error.is_none(), "{:?}", s.error);
        let file = dir.join(format!(
            "{}_0.mcap",
            dir.file_name().unwrap().to_string_lossy()
        ));
        assert_eq!(s.path, file);
        let r = Recording::read(&file).unwrap();
        r.require_replayable(LAYOUT_HASH).unwrap();
        assert_eq!(r.of(Stream::Objects(0)).count(), 10);
        let by_topic = |t: &str| r.channels.iter().find(|c| c.topic == t).unwrap();
        let pc = by_topic("/invs/vehicle_0/points");
        assert_eq!(
            (pc.schema.as_str(), pc.message_encoding.as_str()),
            ("sensor_msgs/msg/PointCloud2", "cdr")
        );
        assert_eq!(pc.metadata["offered_qos_profiles"], "");
        assert_eq!(by_topic("/tf").schema, "tf2_msgs/msg/TFMessage");
        assert_eq!(
            by_topic("/invs/vehicle_0/local_map").schema,
            "visualization_msgs/msg/MarkerArray"
        );
        assert!(!r.channels.iter().any(|c| c.topic.starts_with("/view/")));
        assert_eq!(
            (r.counts["/tf"], r.counts["/invs/vehicle_0/points"]),
            (10, 10)
        );
        // A cloud's points are the recorded bytes, after the fixed fields.
        let bytes = std::fs::read(&file).unwrap();
        let cloud = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .find(|m| m.channel.topic == "/invs/vehicle_0/points")
            .unwrap();
        let pts: Vec<Point> = (0..1000)
            .map(|i| Point::new(i as f32 * 0.1, (i % 7) as f32, -2.0, 0.5))
            .collect();
        let raw = bytes_of_slice(&pts);
        let d = &cloud.data;
        assert_eq!(&d[..4], &[0, 1, 0, 0]);
        assert_eq!(&d[d.len() - 1 - raw.len()..d.len() - 1], raw);
        assert_eq!(d[d.len() - 1], 1, "is_dense");
        let yaml = std::fs::read_to_string(dir.join("metadata.yaml")).unwrap();
        assert!(yaml.contains("storage_identifier: mcap"), "{yaml}");
        assert!(yaml.contains("  message_count: 30\n"), "{yaml}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_truncated_recording_keeps_its_complete_chunks_and_is_refused() {
        let p = tmp("trunc");
        // ~2.3 MB of raw messages: several 4 MB chunks? No: make enough for 3+ chunks.
        write_sample(&p, 400);
        let full = Recording::read(&p).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let cut = &bytes[..bytes.len() * 2 / 3];
        let r = Recording::from_bytes(cut, &p).unwrap();
        let d = r.damage.clone().expect("damage reported");
        assert!(
            !r.raw.is_empty(),
            "complete chunks before the cut are kept: {d}"
        );
        assert!(r.raw.len() < full.raw.len());
        // What was readable is exactly the start of the full recording.
        assert_eq!(r.raw[..], full.raw[..r.raw.len()]);
        let e = r.require_replayable(LAYOUT_HASH).unwrap_err().to_string();
        assert!(e.contains("truncated"), "{e}");
        assert!(e.contains("readable"), "{e}");
        let _ = std::fs::remove_file(&p);
    }

    #[test]
    fn a_failed_write_stops_the_recording_with_a_clear_message() {
        // /dev/full: every write fails with ENOSPC, as on a full disk.
        let (mut cap, w) = writer::start(writer::Options::new(
            Path::new("/dev/full"),
            meta(LAYOUT_HASH),
        ))
        .unwrap();
        let big = vec![0u8; 2 << 20];
        let h = FrameHeader::new(1, 0, 0);
        let mut stopped = None;
        for _ in 0..200 {
            cap.push(Stream::Points(0), 0, 0, bytes_of(&h), &big);
            if let Some(s) = cap.stopped() {
                stopped = Some(s);
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let s = stopped.expect("the writer reports the failure");
        assert!(s.contains("recording stopped"), "{s}");
        assert!(s.contains("No space left"), "{s}");
        assert!(!cap.push(Stream::Points(0), 0, 0, bytes_of(&h), &big));
        drop(cap);
        assert!(w.finish().error.is_some());
    }

    #[test]
    fn a_chunk_declaring_a_huge_size_is_refused_before_it_is_allocated() {
        let p = tmp("huge");
        write_sample(&p, 10);
        let mut bytes = std::fs::read(&p).unwrap();
        // Walk the records (opcode, u64 length, body) to the first chunk (opcode 0x06).
        let mut at = mcap::MAGIC.len();
        while bytes[at] != 0x06 {
            at += 9 + u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        }
        // Body: message start time, end time, then the uncompressed size.
        let size_at = at + 9 + 16;
        bytes[size_at..size_at + 8].copy_from_slice(&(1u64 << 42).to_le_bytes());
        let r = Recording::from_bytes(&bytes, &p).unwrap();
        let d = r.damage.expect("refused");
        assert!(d.contains("declares 4398046511104 bytes"), "{d}");
        let _ = std::fs::remove_file(&p);
    }

    #[test]
    fn damage_is_told_in_plain_words() {
        let p = tmp("plain");
        write_sample(&p, 400);
        let bytes = std::fs::read(&p).unwrap();
        let full = Recording::from_bytes(&bytes, &p).unwrap();
        let first_chunk = {
            let mut at = mcap::MAGIC.len();
            while bytes[at] != 0x06 {
                at += 9 + u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
            }
            at
        };
        let chunk_len =
            u64::from_le_bytes(bytes[first_chunk + 1..first_chunk + 9].try_into().unwrap());
        let jargon = |d: &str| d.contains("opcode") || d.contains("0x06") || d.contains(" 06");

        // Cut inside the first chunk: a truncated chunk record, where and how much is there.
        let cut = &bytes[..first_chunk + 9 + 1000];
        let d = Recording::from_bytes(cut, &p).unwrap().damage.unwrap();
        assert!(!jargon(&d), "{d}");
        assert!(
            d.contains(&format!(
                "the file ends inside a chunk record at byte {first_chunk} that declares \
                 {chunk_len} bytes, of which only 1000 are there"
            )) && d.contains("truncated"),
            "{d}"
        );

        // A chunk length damaged to more than the whole file: the same words, the reading keeps
        // what came before (nothing here: it is the first chunk).
        let mut big = bytes.clone();
        big[first_chunk + 1..first_chunk + 9].copy_from_slice(&(1u64 << 40).to_le_bytes());
        let r = Recording::from_bytes(&big, &p).unwrap();
        let d = r.damage.unwrap();
        assert!(!jargon(&d), "{d}");
        assert!(
            d.contains("chunk record") && d.contains("1099511627776"),
            "{d}"
        );
        assert!(r.raw.is_empty());

        // Cut after the first chunk: its messages are kept, the damage is named.
        let cut = &bytes[..first_chunk + 9 + chunk_len as usize + 20];
        let r = Recording::from_bytes(cut, &p).unwrap();
        let d = r.damage.clone().unwrap();
        assert!(!jargon(&d), "{d}");
        assert!(d.contains("truncated"), "{d}");
        assert!(!r.raw.is_empty() && r.raw[..] == full.raw[..r.raw.len()]);

        // Every mcap error the reader may pass on reads without opcodes.
        for e in [
            mcap::McapError::RecordTooLarge {
                opcode: 0x06,
                len: 99,
            },
            mcap::McapError::RecordTooLarge {
                opcode: 0x42,
                len: 99,
            },
            mcap::McapError::UnexpectedEof,
            mcap::McapError::UnexpectedEoc,
            mcap::McapError::UnknownChannel(3, 9),
        ] {
            let t = damage_text(&e);
            assert!(!t.contains("opcode"), "{t}");
        }
        assert_eq!(
            damage_text(&mcap::McapError::RecordTooLarge {
                opcode: 0x05,
                len: 7
            }),
            "a message record declares 7 bytes, more than the file or chunk that holds it \
             (truncated, or its length is damaged)"
        );
        let _ = std::fs::remove_file(&p);
    }

    #[test]
    fn not_an_mcap_file_is_named() {
        let e = Recording::from_bytes(b"hello", Path::new("x.mcap")).unwrap_err();
        assert!(e.to_string().contains("x.mcap is not an MCAP file"), "{e}");
    }
}
