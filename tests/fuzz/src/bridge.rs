//! Harness of what crosses hosts: the bridge's signed envelope and the decoders of its
//! header and payload bytes, as a bridge applies them to whatever zenoh delivers.
//! Not the bridge process itself (invs-bridge's `bridge`).

use crate::alloc::with_limit;
use crate::input::Input;
use crate::{Verdict, check_message};
use invs_bridge::codec;
use invs_bridge::envelope::{self, Channel, EDGE_SENDER, Keyring, Outgoing, Verifier};
use invs_msgs::{
    FrameHeader, FrameTick, GLOBAL_MAP_CAPACITY, MapObject, ModelHeader, OBJECT_LIST_CAPACITY,
    ObjectMsg, UploadAck, UploadHeader,
};

const CHANNELS: [Channel; 9] = [
    Channel::Objects,
    Channel::Tick,
    Channel::GlobalMap,
    Channel::Model,
    Channel::Upload,
    Channel::UploadAck,
    Channel::Alive,
    Channel::CloudUpload,
    Channel::CloudModel,
];

fn verifier() -> Verifier {
    let mut ring = Keyring::default();
    for s in [0, 1, EDGE_SENDER] {
        ring.insert(s, envelope::test_key(s).verifying_key());
    }
    Verifier::new(ring)
}

/// The decoders a bridge runs on a verified message of `channel`; whether they accepted it.
fn decode(channel: Channel, header: &[u8], payload: &[u8]) -> bool {
    let mut objects = vec![ObjectMsg::default(); OBJECT_LIST_CAPACITY];
    let mut map = vec![MapObject::default(); GLOBAL_MAP_CAPACITY];
    match channel {
        Channel::Objects => codec::read::<FrameHeader>(header)
            .and_then(|h| codec::read_objects(&h, payload, &mut objects))
            .is_some_and(|n| n <= OBJECT_LIST_CAPACITY),
        Channel::Tick => {
            codec::read::<FrameHeader>(header).is_some()
                && codec::read::<FrameTick>(payload).is_some()
        }
        Channel::GlobalMap => {
            codec::read_map_header(header).is_some()
                && codec::read_map_objects(payload, &mut map)
                    .is_some_and(|n| n <= GLOBAL_MAP_CAPACITY)
        }
        Channel::Model => codec::read::<ModelHeader>(header)
            .is_some_and(|h| h.num_bytes as usize == payload.len()),
        Channel::Upload => codec::read::<UploadHeader>(header).is_some() && !payload.is_empty(),
        Channel::UploadAck => {
            codec::read::<UploadHeader>(header).is_some()
                && codec::read::<UploadAck>(payload).is_some()
        }
        Channel::Alive => header.is_empty() && payload.len() == 1,
        // The cloud round (u32) + the edge's INVM update.
        Channel::CloudUpload => header.len() == 4 && !payload.is_empty(),
        Channel::CloudModel => invs_bridge::cloud::ModelAnswer::decode(header).is_some(),
    }
}

/// The bridge's envelope ([`invs_bridge::envelope::Verifier`]) and the decoders of what it
/// carries ([`invs_bridge::codec`]). Raw: the input as an envelope (random bytes do not verify;
/// the refusal must be counted and named). Structured: the input's fields (channel, sender,
/// counter, header and payload bytes) signed with a test key — the verifier must take it and
/// the decoders see arbitrary header and payload bytes — then the same envelope again
/// (a replay) and with one byte altered (forged or malformed) must both be refused. Bound:
/// 1 MiB + 4 × input.
pub fn bridge_envelope(data: &[u8]) -> Verdict {
    let (v, _) = with_limit(crate::parsers::FIXED_BOUND + 4 * data.len(), || {
        let mut ver = verifier();
        let raw = match ver.verify(data) {
            Ok(m) => {
                decode(m.channel, m.header, m.payload);
                Verdict::Accepted
            }
            Err(e) => {
                check_message("bridge_envelope", &e.to_string(), &[]);
                assert_eq!(ver.rejected.total(), 1, "a refusal is counted");
                Verdict::Rejected
            }
        };
        structured(data);
        raw
    });
    v
}

fn structured(data: &[u8]) {
    let mut inp = Input::new(data);
    let channel = CHANNELS[inp.u8() as usize % CHANNELS.len()];
    let sender = [0, 1, EDGE_SENDER][inp.u8() as usize % 3];
    let counter = inp.u64().max(1);
    let header_len = inp.u16() as usize % 512;
    let header = inp.take(header_len);
    let payload = inp.take(usize::MAX);
    let key = envelope::test_key(sender);
    let mut bytes = Vec::new();
    envelope::encode(
        &Outgoing {
            channel,
            sender,
            counter,
            sent_realtime_ns: 1,
            sent_mono_ns: 2,
            header,
            payload,
        },
        Some(&key),
        &mut bytes,
    );
    let mut ver = verifier();
    if bytes.len() > channel.max_envelope_bytes() {
        assert!(
            ver.verify(&bytes).is_err(),
            "bridge_envelope: oversized taken"
        );
        return;
    }
    let m = ver
        .verify(&bytes)
        .unwrap_or_else(|e| panic!("bridge_envelope: a signed envelope was refused: {e}"));
    assert_eq!(
        (m.channel, m.sender, m.counter, m.header, m.payload),
        (channel, sender, counter, header, payload),
        "bridge_envelope: the fields did not survive"
    );
    decode(channel, header, payload);
    assert!(
        ver.verify(&bytes).is_err(),
        "bridge_envelope: a replay was taken"
    );
    let at = (counter as usize) % bytes.len();
    bytes[at] ^= 0x01;
    let mut fresh = verifier();
    match fresh.verify(&bytes) {
        Ok(_) => panic!("bridge_envelope: an envelope altered at byte {at} verified"),
        Err(e) => check_message("bridge_envelope", &e.to_string(), &[]),
    }
}

/// A genuine signed object list of vehicle 0 (header and two objects), as a bridge puts it.
pub fn seed_list() -> Vec<u8> {
    let h = FrameHeader {
        count: 2,
        ..FrameHeader::new(7, 3, 1000)
    };
    let objects = [ObjectMsg::default(); 2];
    let mut out = Vec::new();
    envelope::encode(
        &Outgoing {
            channel: Channel::Objects,
            sender: 0,
            counter: 5,
            sent_realtime_ns: 1,
            sent_mono_ns: 2,
            header: codec::bytes_of(&[h]),
            payload: codec::bytes_of(&objects),
        },
        Some(&envelope::test_key(0)),
        &mut out,
    );
    out
}
