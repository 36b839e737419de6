//! Reading a recording back: the raw samples in file order, the run's metadata, per-channel
//! counts. A truncated or damaged file is read up to the damage (every complete chunk before
//! it), and [`Recording::damage`] says where and why; [`Recording::require_replayable`]
//! refuses it for replay, and refuses another message layout naming both hashes.

use crate::{META_NAME, RAW_ENCODING, RecordError, RecordingMeta, Stream, mcap_error_text};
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

impl Recording {
    /// Reads `path`; fails only when it cannot be read or is no MCAP file at all.
    pub fn read(path: &Path) -> Result<Recording, RecordError> {
        let buf = std::fs::read(path).map_err(|source| RecordError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&buf, path)
    }

    /// As [`Recording::read`], from bytes (`path` names them in messages).
    pub fn from_bytes(buf: &[u8], path: &Path) -> Result<Recording, RecordError> {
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
        let reader = mcap::read::ChunkFlattener::new_with_options(
            buf,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
        .map_err(|e| RecordError::NotMcap {
            path: path.to_path_buf(),
            detail: mcap_error_text(&e),
        })?;
        let mut schemas: HashMap<u16, String> = HashMap::new();
        // Channel id → (topic, raw stream).
        let mut chans: HashMap<u16, (String, Option<Stream>)> = HashMap::new();
        let mut header_len: HashMap<u16, usize> = HashMap::new();
        let mut saw_footer = false;
        let mut messages = 0usize;
        for r in reader {
            let r = match r {
                Ok(r) => r,
                Err(e) => {
                    rec.damage = Some(format!(
                        "reading stopped after {messages} messages: {}",
                        mcap_error_text(&e)
                    ));
                    break;
                }
            };
            use mcap::records::Record;
            match r {
                Record::Schema { header, .. } => {
                    schemas.insert(header.id, header.name.clone());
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
                        header_len.insert(c.id, n);
                    }
                    if !chans.contains_key(&c.id) {
                        rec.channels.push(ChannelInfo {
                            topic: c.topic.clone(),
                            message_encoding: c.message_encoding.clone(),
                            schema: schemas.get(&c.schema_id).cloned().unwrap_or_default(),
                            metadata: c.metadata.clone(),
                        });
                    }
                    chans.insert(c.id, (c.topic, stream));
                }
                Record::Metadata(m) if m.name == META_NAME => {
                    rec.meta = RecordingMeta::from_map(&m.metadata);
                }
                Record::Message { header, data } => {
                    messages += 1;
                    let Some((topic, stream)) = chans.get(&header.channel_id) else {
                        rec.damage = Some(format!(
                            "message {messages} names channel {} that was never declared",
                            header.channel_id
                        ));
                        break;
                    };
                    *rec.counts.entry(topic.clone()).or_insert(0) += 1;
                    if let Some(s) = stream {
                        let hl = header_len.get(&header.channel_id).copied().unwrap_or(0);
                        if data.len() < hl {
                            rec.damage = Some(format!(
                                "message {messages} on {topic} is shorter than its header"
                            ));
                            break;
                        }
                        rec.raw.push(RawMessage {
                            stream: *s,
                            log_time_ns: header.log_time,
                            publish_time_ns: header.publish_time,
                            header: data[..hl].to_vec(),
                            payload: data[hl..].to_vec(),
                        });
                    }
                }
                Record::Footer(_) => saw_footer = true,
                _ => {}
            }
        }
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

    fn write_sample(path: &Path, frames: u64) -> writer::Summary {
        let (mut cap, w) = writer::start(writer::Options::new(path, meta(LAYOUT_HASH))).unwrap();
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
        assert!(schemas.contains(&"foxglove.FrameTransform"), "{schemas:?}");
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
    fn not_an_mcap_file_is_named() {
        let e = Recording::from_bytes(b"hello", Path::new("x.mcap")).unwrap_err();
        assert!(e.to_string().contains("x.mcap is not an MCAP file"), "{e}");
    }
}
