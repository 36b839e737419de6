//! The signed envelope every message that crosses hosts travels in, and its verifier.
//!
//! Layout (little-endian), then a 64-byte ed25519 signature over every byte before it:
//!
//! ```text
//!  0  magic "INVB"          4
//!  4  version u8, channel u8, flags u16 (bit 0: signed)
//!  8  sender u32            (vehicle k, or EDGE_SENDER)
//! 12  reserved u32
//! 16  counter u64           per sender and channel, strictly increasing
//! 24  sent_realtime_ns u64  CLOCK_REALTIME at the sending bridge (cross-host latency)
//! 32  sent_mono_ns u64      CLOCK_MONOTONIC at the same moment (maps the sender's stamps)
//! 40  header_len u32, payload_len u32
//! 48  header bytes, payload bytes, signature [u8; 64] (zeros and flag 0: unsigned)
//! ```
//!
//! The signature covers the sender id, the counter and the payload bytes (and every other
//! field), so a message cannot be altered, attributed to another host, moved to another
//! channel or replayed with a new counter without the sender's key. The receiver rejects
//! unsigned, unknown-sender, forged, replayed (counter ≤ the last one seen on that sender's
//! channel) and malformed messages, counts each kind, and goes on.

use ed25519_dalek::{Signature, Signer, SigningKey, Verifier as _, VerifyingKey};
use serde::Serialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub const MAGIC: [u8; 4] = *b"INVB";
pub const VERSION: u8 = 1;
/// The fixed part before the header bytes.
pub const FIXED_BYTES: usize = 48;
pub const SIGNATURE_BYTES: usize = 64;
/// Sender id of the edge host (vehicles are 0..16).
pub const EDGE_SENDER: u32 = u32::MAX;
/// Sender id of the cloud host of a multi-edge run (on the cloud link, edge e is sender e).
pub const CLOUD_SENDER: u32 = u32::MAX - 1;
/// Largest envelope accepted on the per-frame channels (the global map with 512 objects is
/// ~25 KB).
pub const MAX_ENVELOPE_BYTES: usize = 1 << 20;
/// Largest envelope accepted on the model channels (g and w_k: today's detector is ~1 MB in
/// the INVM format; room for a network 60 times larger).
pub const MAX_MODEL_ENVELOPE_BYTES: usize = 64 << 20;
const FLAG_SIGNED: u16 = 1;

/// What a message is; part of the signed bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[repr(u8)]
pub enum Channel {
    /// A vehicle's object list with its pose (FrameHeader + count × ObjectMsg).
    Objects = 1,
    /// The world's frame tick (FrameHeader + FrameTick).
    Tick = 2,
    /// The global map (MapHeader + count × MapObject).
    GlobalMap = 3,
    /// The global model g (ModelHeader + the INVM bytes).
    Model = 4,
    /// A vehicle's upload w_k (UploadHeader + the INVM bytes, or one byte when it declines).
    Upload = 5,
    /// The edge's answer to an upload (UploadHeader of the upload answered + UploadAck).
    UploadAck = 6,
    /// A vehicle host's heartbeat (one byte: 1 while its vehicle node is alive); on the cloud
    /// link an edge host's (1 while its edge node is alive).
    Alive = 7,
    /// An edge's model for a cloud round (cloud round u32 + the `INVM` update with its samples).
    CloudUpload = 8,
    /// The cloud's answer to a cloud round (round u32, aggregated u32, accepted edges u32 + the
    /// `INVM` global model, empty when the round kept the previous model).
    CloudModel = 9,
}

impl Channel {
    fn from_u8(v: u8) -> Option<Self> {
        match v {
            1 => Some(Self::Objects),
            2 => Some(Self::Tick),
            3 => Some(Self::GlobalMap),
            4 => Some(Self::Model),
            5 => Some(Self::Upload),
            6 => Some(Self::UploadAck),
            7 => Some(Self::Alive),
            8 => Some(Self::CloudUpload),
            9 => Some(Self::CloudModel),
            _ => None,
        }
    }

    /// The largest envelope this channel accepts.
    pub fn max_envelope_bytes(self) -> usize {
        match self {
            Self::Model | Self::Upload | Self::CloudUpload | Self::CloudModel => {
                MAX_MODEL_ENVELOPE_BYTES
            }
            _ => MAX_ENVELOPE_BYTES,
        }
    }
}

/// Name of a host as the key files and reports call it.
pub fn sender_name(sender: u32) -> String {
    if sender == EDGE_SENDER {
        "edge".into()
    } else if sender == CLOUD_SENDER {
        "cloud".into()
    } else {
        format!("vehicle_{sender}")
    }
}

#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("cannot read key file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("key file {path} does not hold 64 hex digits (32 bytes)")]
    Format { path: PathBuf },
    #[error("public key file {path} is not a valid ed25519 key")]
    Invalid { path: PathBuf },
    #[error("cannot write key file {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot get random bytes for a key: {0}")]
    Random(std::io::Error),
}

fn read_hex32(path: &Path) -> Result<[u8; 32], KeyError> {
    let text = std::fs::read_to_string(path).map_err(|source| KeyError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let t = text.trim();
    let bad = || KeyError::Format {
        path: path.to_path_buf(),
    };
    if t.len() != 64 {
        return Err(bad());
    }
    let mut out = [0u8; 32];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(&t[2 * i..2 * i + 2], 16).map_err(|_| bad())?;
    }
    Ok(out)
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// This host's secret key from its file (64 hex digits).
pub fn load_secret(path: &Path) -> Result<SigningKey, KeyError> {
    Ok(SigningKey::from_bytes(&read_hex32(path)?))
}

pub fn load_public(path: &Path) -> Result<VerifyingKey, KeyError> {
    VerifyingKey::from_bytes(&read_hex32(path)?).map_err(|_| KeyError::Invalid {
        path: path.to_path_buf(),
    })
}

/// Writes `DIR/<name>.key` (mode 0600) and `DIR/<name>.pub` for the edge and vehicles
/// 0..k from the system's random source. Returns the files written.
pub fn keygen(dir: &Path, k: u32) -> Result<Vec<PathBuf>, KeyError> {
    use std::io::Read;
    use std::os::unix::fs::OpenOptionsExt;
    let write = |path: PathBuf, text: String, mode: u32| -> Result<PathBuf, KeyError> {
        use std::io::Write;
        let err = |source| KeyError::Write {
            path: path.clone(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(err)?;
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .mode(mode)
            .open(&path)
            .map_err(err)?;
        f.write_all(text.as_bytes()).map_err(err)?;
        Ok(path)
    };
    let mut rng = std::fs::File::open("/dev/urandom").map_err(KeyError::Random)?;
    let mut out = Vec::new();
    for sender in std::iter::once(EDGE_SENDER).chain(0..k) {
        let mut secret = [0u8; 32];
        rng.read_exact(&mut secret).map_err(KeyError::Random)?;
        let key = SigningKey::from_bytes(&secret);
        let name = sender_name(sender);
        out.push(write(
            dir.join(format!("{name}.key")),
            hex(&secret) + "\n",
            0o600,
        )?);
        out.push(write(
            dir.join(format!("{name}.pub")),
            hex(key.verifying_key().as_bytes()) + "\n",
            0o644,
        )?);
    }
    Ok(out)
}

/// A deterministic key for tests only (never for a deployment: anyone can derive it).
pub fn test_key(sender: u32) -> SigningKey {
    let mut seed = [0x5au8; 32];
    seed[..4].copy_from_slice(&sender.to_le_bytes());
    SigningKey::from_bytes(&seed)
}

/// The public keys of the hosts this one accepts messages from.
#[derive(Debug, Default, Clone)]
pub struct Keyring {
    keys: HashMap<u32, VerifyingKey>,
}

impl Keyring {
    pub fn insert(&mut self, sender: u32, key: VerifyingKey) {
        self.keys.insert(sender, key);
    }

    /// `DIR/<name>.pub` of each sender in `senders`; a missing file is an error (a peer this
    /// host expects must have a key).
    pub fn load(dir: &Path, senders: impl IntoIterator<Item = u32>) -> Result<Self, KeyError> {
        let mut r = Self::default();
        for s in senders {
            r.insert(
                s,
                load_public(&dir.join(format!("{}.pub", sender_name(s))))?,
            );
        }
        Ok(r)
    }
}

/// One envelope's fields: what the sending bridge fills ([`Outgoing`]) and what a receiver
/// gets back once every check passed ([`Verified`]).
#[derive(Debug, Clone, Copy)]
pub struct Message<'a> {
    pub channel: Channel,
    pub sender: u32,
    pub counter: u64,
    pub sent_realtime_ns: u64,
    pub sent_mono_ns: u64,
    pub header: &'a [u8],
    pub payload: &'a [u8],
}

/// Encodes `m` into `out` (cleared first), signed with `key` (`None`: unsigned, which every
/// receiver rejects; only fault-injection tests send such).
pub fn encode(m: &Outgoing<'_>, key: Option<&SigningKey>, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&MAGIC);
    out.push(VERSION);
    out.push(m.channel as u8);
    let flags = if key.is_some() { FLAG_SIGNED } else { 0 };
    out.extend_from_slice(&flags.to_le_bytes());
    out.extend_from_slice(&m.sender.to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&m.counter.to_le_bytes());
    out.extend_from_slice(&m.sent_realtime_ns.to_le_bytes());
    out.extend_from_slice(&m.sent_mono_ns.to_le_bytes());
    out.extend_from_slice(&(m.header.len() as u32).to_le_bytes());
    out.extend_from_slice(&(m.payload.len() as u32).to_le_bytes());
    out.extend_from_slice(m.header);
    out.extend_from_slice(m.payload);
    match key {
        Some(k) => {
            let sig = k.sign(out);
            out.extend_from_slice(&sig.to_bytes());
        }
        None => out.extend_from_slice(&[0u8; SIGNATURE_BYTES]),
    }
}

/// A message ready to sign.
pub type Outgoing<'a> = Message<'a>;

/// A message that passed every check.
pub type Verified<'a> = Message<'a>;

/// Why a message was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Reject {
    #[error("malformed envelope")]
    Malformed,
    #[error("unsigned message")]
    Unsigned,
    #[error("sender without a known key")]
    UnknownSender,
    #[error("signature does not verify (forged or altered)")]
    Forged,
    #[error("replayed message (counter not above the last one seen)")]
    Replayed,
}

/// Refused messages by kind (report.json `network.rejected`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct RejectCounts {
    pub malformed: u64,
    pub unsigned: u64,
    pub unknown_sender: u64,
    pub forged: u64,
    pub replayed: u64,
}

impl RejectCounts {
    /// Both counts summed, kind by kind.
    pub fn plus(&self, o: &Self) -> Self {
        Self {
            malformed: self.malformed + o.malformed,
            unsigned: self.unsigned + o.unsigned,
            unknown_sender: self.unknown_sender + o.unknown_sender,
            forged: self.forged + o.forged,
            replayed: self.replayed + o.replayed,
        }
    }

    pub fn total(&self) -> u64 {
        self.malformed + self.unsigned + self.unknown_sender + self.forged + self.replayed
    }
    fn count(&mut self, r: Reject) {
        match r {
            Reject::Malformed => self.malformed += 1,
            Reject::Unsigned => self.unsigned += 1,
            Reject::UnknownSender => self.unknown_sender += 1,
            Reject::Forged => self.forged += 1,
            Reject::Replayed => self.replayed += 1,
        }
    }
}

/// Checks envelopes against a keyring and the last counter per (sender, channel).
#[derive(Debug)]
pub struct Verifier {
    keys: Keyring,
    last: HashMap<(u32, Channel), u64>,
    pub rejected: RejectCounts,
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

impl Verifier {
    pub fn new(keys: Keyring) -> Self {
        Self {
            keys,
            last: HashMap::new(),
            rejected: RejectCounts::default(),
        }
    }

    /// Verifies `bytes`; a refusal is counted before it is returned.
    pub fn verify<'a>(&mut self, bytes: &'a [u8]) -> Result<Verified<'a>, Reject> {
        let r = self.check(bytes);
        if let Err(e) = r {
            self.rejected.count(e);
        }
        r
    }

    fn check<'a>(&mut self, b: &'a [u8]) -> Result<Verified<'a>, Reject> {
        if b.len() < FIXED_BYTES + SIGNATURE_BYTES
            || b.len() > MAX_MODEL_ENVELOPE_BYTES
            || b[..4] != MAGIC
            || b[4] != VERSION
        {
            return Err(Reject::Malformed);
        }
        let channel = Channel::from_u8(b[5]).ok_or(Reject::Malformed)?;
        if b.len() > channel.max_envelope_bytes() {
            return Err(Reject::Malformed);
        }
        let flags = u16::from_le_bytes([b[6], b[7]]);
        let header_len = u32_at(b, 40) as usize;
        let payload_len = u32_at(b, 44) as usize;
        let body_end = FIXED_BYTES
            .checked_add(header_len)
            .and_then(|n| n.checked_add(payload_len))
            .ok_or(Reject::Malformed)?;
        if body_end + SIGNATURE_BYTES != b.len() {
            return Err(Reject::Malformed);
        }
        if flags & FLAG_SIGNED == 0 {
            return Err(Reject::Unsigned);
        }
        let sender = u32_at(b, 8);
        let key = self.keys.keys.get(&sender).ok_or(Reject::UnknownSender)?;
        let sig = Signature::from_bytes(
            b[body_end..]
                .try_into()
                .expect("exactly SIGNATURE_BYTES remain"),
        );
        key.verify(&b[..body_end], &sig)
            .map_err(|_| Reject::Forged)?;
        // Only a verified counter moves the window: a forger cannot push it ahead.
        let counter = u64_at(b, 16);
        let last = self.last.entry((sender, channel)).or_insert(0);
        if counter <= *last {
            return Err(Reject::Replayed);
        }
        *last = counter;
        Ok(Verified {
            channel,
            sender,
            counter,
            sent_realtime_ns: u64_at(b, 24),
            sent_mono_ns: u64_at(b, 32),
            header: &b[FIXED_BYTES..FIXED_BYTES + header_len],
            payload: &b[FIXED_BYTES + header_len..body_end],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn msg(counter: u64, payload: &[u8]) -> Outgoing<'_> {
        Outgoing {
            channel: Channel::Objects,
            sender: 2,
            counter,
            sent_realtime_ns: 10,
            sent_mono_ns: 20,
            header: b"hdr",
            payload,
        }
    }

    fn verifier() -> Verifier {
        let mut ring = Keyring::default();
        ring.insert(2, test_key(2).verifying_key());
        ring.insert(EDGE_SENDER, test_key(EDGE_SENDER).verifying_key());
        Verifier::new(ring)
    }

    fn enc(m: &Outgoing<'_>, key: Option<&SigningKey>) -> Vec<u8> {
        let mut v = Vec::new();
        encode(m, key, &mut v);
        v
    }

    #[test]
    fn a_signed_message_verifies_and_carries_its_fields() {
        let mut v = verifier();
        let k = test_key(2);
        let bytes = enc(&msg(5, b"payload"), Some(&k));
        let got = v.verify(&bytes).unwrap();
        assert_eq!(
            (got.sender, got.counter, got.channel),
            (2, 5, Channel::Objects)
        );
        assert_eq!((got.header, got.payload), (&b"hdr"[..], &b"payload"[..]));
        assert_eq!((got.sent_realtime_ns, got.sent_mono_ns), (10, 20));
        assert_eq!(v.rejected.total(), 0);
    }

    #[test]
    fn forged_replayed_unsigned_unknown_and_malformed_are_rejected_and_counted() {
        let mut v = verifier();
        let k = test_key(2);
        let good = enc(&msg(7, b"list"), Some(&k));
        v.verify(&good).unwrap();
        // Replayed: the same bytes again, and an older counter properly signed.
        assert_eq!(v.verify(&good).unwrap_err(), Reject::Replayed);
        let old = enc(&msg(6, b"list"), Some(&k));
        assert_eq!(v.verify(&old).unwrap_err(), Reject::Replayed);
        // Forged: a payload byte altered, the sender id changed, a counter bumped without
        // the key, another host's key.
        let mut altered = enc(&msg(8, b"list"), Some(&k));
        altered[FIXED_BYTES + 3] ^= 1;
        assert_eq!(v.verify(&altered).unwrap_err(), Reject::Forged);
        let mut bumped = good.clone();
        bumped[16..24].copy_from_slice(&100u64.to_le_bytes());
        assert_eq!(v.verify(&bumped).unwrap_err(), Reject::Forged);
        let wrong_key = enc(&msg(9, b"list"), Some(&test_key(3)));
        assert_eq!(v.verify(&wrong_key).unwrap_err(), Reject::Forged);
        // A forged counter did not move the window: the genuine next message still passes.
        v.verify(&enc(&msg(8, b"list"), Some(&k))).unwrap();
        // Unsigned, unknown sender, malformed.
        assert_eq!(
            v.verify(&enc(&msg(20, b"x"), None)).unwrap_err(),
            Reject::Unsigned
        );
        let stranger = Outgoing {
            sender: 9,
            ..msg(21, b"x")
        };
        assert_eq!(
            v.verify(&enc(&stranger, Some(&test_key(9)))).unwrap_err(),
            Reject::UnknownSender
        );
        assert_eq!(v.verify(b"INVB").unwrap_err(), Reject::Malformed);
        let mut short = enc(&msg(22, b"list"), Some(&k));
        short.pop();
        assert_eq!(v.verify(&short).unwrap_err(), Reject::Malformed);
        let mut lying_len = enc(&msg(23, b"list"), Some(&k));
        lying_len[44..48].copy_from_slice(&u32::MAX.to_le_bytes());
        assert_eq!(v.verify(&lying_len).unwrap_err(), Reject::Malformed);
        assert_eq!(
            v.rejected,
            RejectCounts {
                malformed: 3,
                unsigned: 1,
                unknown_sender: 1,
                forged: 3,
                replayed: 2,
            }
        );
    }

    #[test]
    fn a_model_sized_envelope_passes_only_on_the_model_channels() {
        let mut v = verifier();
        let k = test_key(2);
        let model = vec![7u8; 2 << 20];
        for (channel, ok) in [
            (Channel::Upload, true),
            (Channel::Objects, false),
            (Channel::Alive, false),
        ] {
            let m = Outgoing {
                channel,
                ..msg(1, &model)
            };
            let bytes = enc(&m, Some(&k));
            let r = v.verify(&bytes).map(|_| ());
            assert_eq!(r.is_ok(), ok, "{channel:?}: {r:?}");
        }
        let too_big = vec![0u8; MAX_MODEL_ENVELOPE_BYTES];
        let m = Outgoing {
            channel: Channel::Upload,
            ..msg(2, &too_big)
        };
        assert_eq!(v.verify(&enc(&m, Some(&k))).unwrap_err(), Reject::Malformed);
    }

    #[test]
    fn counters_are_per_sender_and_channel() {
        let mut v = verifier();
        let k = test_key(2);
        v.verify(&enc(&msg(5, b"a"), Some(&k))).unwrap();
        let tick = Outgoing {
            channel: Channel::Tick,
            ..msg(3, b"a")
        };
        v.verify(&enc(&tick, Some(&k))).unwrap();
        let e = test_key(EDGE_SENDER);
        let from_edge = Outgoing {
            sender: EDGE_SENDER,
            ..msg(1, b"a")
        };
        v.verify(&enc(&from_edge, Some(&e))).unwrap();
    }

    #[test]
    fn keygen_writes_keys_that_load_and_match() {
        let dir = std::env::temp_dir().join(format!("invs_keygen_{}", std::process::id()));
        let files = keygen(&dir, 2).unwrap();
        assert_eq!(files.len(), 6, "edge + 2 vehicles, .key and .pub each");
        let ring = Keyring::load(&dir, [EDGE_SENDER, 0, 1]).unwrap();
        let sk = load_secret(&dir.join("vehicle_1.key")).unwrap();
        let mut v = Verifier::new(ring);
        let m = Outgoing {
            sender: 1,
            ..msg(1, b"p")
        };
        v.verify(&enc(&m, Some(&sk))).unwrap();
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(dir.join("edge.key"))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600);
        std::fs::write(dir.join("bad.pub"), "zz\n").unwrap();
        assert!(matches!(
            load_public(&dir.join("bad.pub")),
            Err(KeyError::Format { .. })
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
