//! Byte format of a model on the wire (uploads w_k over request-response, the broadcast of g),
//! all little-endian:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0  | 4 | magic `b"INVM"` |
//! | 4  | 2 | version (1) |
//! | 6  | 2 | kind: 0 = client update, 1 = global model |
//! | 8  | 8 | manifest hash ([`crate::Manifest::hash`]) |
//! | 16 | 4 | client id (`u32::MAX` for the global model) |
//! | 20 | 4 | round |
//! | 24 | 8 | sample count n_k (0 for the global model) |
//! | 32 | 8 | number of f32 values N |
//! | 40 | 8 | checksum over bytes 0..40 and the payload |
//! | 48 | 4N | parameters, f32 LE, manifest order |
//!
//! The checksum is a multiply-xor hash over 8-byte words; each step is a bijection of the
//! state, so any change confined to one word always changes it. Decoding never panics: a short,
//! oversized or corrupt buffer is a typed [`DecodeError`].

use crate::model::{GlobalModel, Manifest, ModelUpdate};
use std::sync::Arc;

pub const MAGIC: [u8; 4] = *b"INVM";
pub const VERSION: u16 = 1;
pub const HEADER_LEN: usize = 48;
/// Client id written for a global-model broadcast.
pub const GLOBAL_SENDER: u32 = u32::MAX;

/// What a buffer carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PayloadKind {
    ClientUpdate,
    GlobalModel,
}

/// The decoded header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WireHeader {
    pub kind: PayloadKind,
    pub manifest_hash: u64,
    pub client_id: u32,
    pub round: u32,
    pub num_samples: u64,
    pub num_values: u64,
}

/// Why a buffer is not a valid model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("buffer of {got} bytes is shorter than the {HEADER_LEN}-byte header")]
    TooShort { got: usize },
    #[error("bad magic (not an INVS model buffer)")]
    BadMagic,
    #[error("unsupported version {0} (this build reads {VERSION})")]
    UnsupportedVersion(u16),
    #[error("unknown payload kind {0}")]
    UnknownKind(u16),
    #[error("header says {values} values, so {expected} bytes, but the buffer has {got}")]
    LengthMismatch {
        values: u64,
        expected: u64,
        got: usize,
    },
    #[error("checksum mismatch (buffer corrupted)")]
    ChecksumMismatch,
    #[error("manifest hash {got:#018x} differs from the expected model's {expected:#018x}")]
    ManifestMismatch { expected: u64, got: u64 },
    #[error("{got} values for a manifest of {expected}")]
    ValueCount { expected: usize, got: u64 },
    #[error("expected a {expected:?} buffer, got a {got:?}")]
    WrongKind {
        expected: PayloadKind,
        got: PayloadKind,
    },
    /// A global model is loaded as it is: one NaN or ∞ would poison the detector.
    #[error("global model value {index} is {} (not finite)", f32::from_bits(*bits))]
    NonFinite { index: usize, bits: u32 },
}

/// Buffer size for a model of `num_values` parameters.
pub fn encoded_len(num_values: usize) -> usize {
    HEADER_LEN + 4 * num_values
}

const K0: u64 = 0x9e37_79b9_7f4a_7c15;
const K1: u64 = 0xff51_afd7_ed55_8ccd;

#[inline]
fn mix(h: u64, w: u64) -> u64 {
    let h = (h ^ w).wrapping_mul(K1);
    h ^ (h >> 29)
}

/// Hash over 8-byte words (zero-padded tail) and the length. Four independent lanes (word i
/// goes to lane i mod 4) so the multiply chains overlap; every step, and the final combine,
/// is a bijection of the lane that changed, so a change confined to one word always shows.
fn checksum(head: &[u8], payload: &[u8]) -> u64 {
    let mut lanes = [K0 ^ (payload.len() as u64), K0 ^ 1, K0 ^ 2, K0 ^ 3];
    for c in head.chunks(8) {
        let mut w = [0u8; 8];
        w[..c.len()].copy_from_slice(c);
        lanes[0] = mix(lanes[0], u64::from_le_bytes(w));
    }
    let mut it = payload.chunks_exact(32);
    for c in &mut it {
        for (j, l) in lanes.iter_mut().enumerate() {
            *l = mix(
                *l,
                u64::from_le_bytes(c[8 * j..8 * j + 8].try_into().unwrap()),
            );
        }
    }
    let r = it.remainder();
    for (j, c) in r.chunks(8).enumerate() {
        let mut w = [0u8; 8];
        w[..c.len()].copy_from_slice(c);
        lanes[j] = mix(lanes[j], u64::from_le_bytes(w));
    }
    let mut h = lanes[0];
    for &l in &lanes[1..] {
        h = mix(h, l);
    }
    h
}

fn encode_into(hdr: &WireHeader, params: &[f32], out: &mut Vec<u8>) {
    out.clear();
    out.reserve(encoded_len(params.len()));
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    let kind: u16 = match hdr.kind {
        PayloadKind::ClientUpdate => 0,
        PayloadKind::GlobalModel => 1,
    };
    out.extend_from_slice(&kind.to_le_bytes());
    out.extend_from_slice(&hdr.manifest_hash.to_le_bytes());
    out.extend_from_slice(&hdr.client_id.to_le_bytes());
    out.extend_from_slice(&hdr.round.to_le_bytes());
    out.extend_from_slice(&hdr.num_samples.to_le_bytes());
    out.extend_from_slice(&(params.len() as u64).to_le_bytes());
    out.extend_from_slice(&[0u8; 8]);
    out.resize(encoded_len(params.len()), 0);
    for (dst, v) in out[HEADER_LEN..].chunks_exact_mut(4).zip(params) {
        dst.copy_from_slice(&v.to_le_bytes());
    }
    let sum = checksum(&out[..40], &out[HEADER_LEN..]);
    out[40..48].copy_from_slice(&sum.to_le_bytes());
}

/// Encodes a client's upload into `out` (cleared first; reuse it to avoid reallocating).
pub fn encode_update_into(u: &ModelUpdate, out: &mut Vec<u8>) {
    let hdr = WireHeader {
        kind: PayloadKind::ClientUpdate,
        manifest_hash: u.manifest.hash(),
        client_id: u.client_id,
        round: u.round,
        num_samples: u.num_samples,
        num_values: u.params.len() as u64,
    };
    encode_into(&hdr, &u.params, out);
}

pub fn encode_update(u: &ModelUpdate) -> Vec<u8> {
    let mut v = Vec::new();
    encode_update_into(u, &mut v);
    v
}

/// Encodes the global model for the broadcast.
pub fn encode_global_into(g: &GlobalModel, out: &mut Vec<u8>) {
    let hdr = WireHeader {
        kind: PayloadKind::GlobalModel,
        manifest_hash: g.manifest.hash(),
        client_id: GLOBAL_SENDER,
        round: g.round,
        num_samples: 0,
        num_values: g.params.len() as u64,
    };
    encode_into(&hdr, &g.params, out);
}

pub fn encode_global(g: &GlobalModel) -> Vec<u8> {
    let mut v = Vec::new();
    encode_global_into(g, &mut v);
    v
}

fn u16_at(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}
fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes(b[o..o + 4].try_into().unwrap())
}
fn u64_at(b: &[u8], o: usize) -> u64 {
    u64::from_le_bytes(b[o..o + 8].try_into().unwrap())
}

/// Reads and checks the header, the length and the checksum (not the manifest).
pub fn decode_header(buf: &[u8]) -> Result<WireHeader, DecodeError> {
    if buf.len() < HEADER_LEN {
        return Err(DecodeError::TooShort { got: buf.len() });
    }
    if buf[0..4] != MAGIC {
        return Err(DecodeError::BadMagic);
    }
    let version = u16_at(buf, 4);
    if version != VERSION {
        return Err(DecodeError::UnsupportedVersion(version));
    }
    let kind = match u16_at(buf, 6) {
        0 => PayloadKind::ClientUpdate,
        1 => PayloadKind::GlobalModel,
        k => return Err(DecodeError::UnknownKind(k)),
    };
    let num_values = u64_at(buf, 32);
    // checked: a corrupt count must not overflow into a plausible length.
    let expected = num_values
        .checked_mul(4)
        .and_then(|b| b.checked_add(HEADER_LEN as u64));
    if expected != Some(buf.len() as u64) {
        return Err(DecodeError::LengthMismatch {
            values: num_values,
            expected: expected.unwrap_or(u64::MAX),
            got: buf.len(),
        });
    }
    if checksum(&buf[..40], &buf[HEADER_LEN..]) != u64_at(buf, 40) {
        return Err(DecodeError::ChecksumMismatch);
    }
    Ok(WireHeader {
        kind,
        manifest_hash: u64_at(buf, 8),
        client_id: u32_at(buf, 16),
        round: u32_at(buf, 20),
        num_samples: u64_at(buf, 24),
        num_values,
    })
}

fn decode_params(
    buf: &[u8],
    manifest: &Manifest,
    want: PayloadKind,
    out: &mut Vec<f32>,
) -> Result<WireHeader, DecodeError> {
    let hdr = decode_header(buf)?;
    if hdr.kind != want {
        return Err(DecodeError::WrongKind {
            expected: want,
            got: hdr.kind,
        });
    }
    if hdr.manifest_hash != manifest.hash() {
        return Err(DecodeError::ManifestMismatch {
            expected: manifest.hash(),
            got: hdr.manifest_hash,
        });
    }
    if hdr.num_values != manifest.total_len() as u64 {
        return Err(DecodeError::ValueCount {
            expected: manifest.total_len(),
            got: hdr.num_values,
        });
    }
    out.clear();
    out.extend(
        buf[HEADER_LEN..]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap())),
    );
    Ok(hdr)
}

/// Decodes a client's upload for the global model described by `manifest`. The values are not
/// validated here (finite, norm): [`crate::FlServer::submit`] does that.
pub fn decode_update(buf: &[u8], manifest: &Arc<Manifest>) -> Result<ModelUpdate, DecodeError> {
    let mut params = Vec::new();
    let hdr = decode_params(buf, manifest, PayloadKind::ClientUpdate, &mut params)?;
    Ok(ModelUpdate {
        client_id: hdr.client_id,
        round: hdr.round,
        num_samples: hdr.num_samples,
        manifest: Arc::clone(manifest),
        params,
    })
}

/// Decodes a global-model broadcast into `params` (reused); returns the header (round). Unlike
/// an upload, a global model is checked here: every value must be finite, since a vehicle
/// loads it into its detector as it is (FlServer never aggregates a non-finite upload, so
/// only a broken or forged broadcast fails).
pub fn decode_global_into(
    buf: &[u8],
    manifest: &Manifest,
    params: &mut Vec<f32>,
) -> Result<WireHeader, DecodeError> {
    let hdr = decode_params(buf, manifest, PayloadKind::GlobalModel, params)?;
    if let Some((index, &value)) = params.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(DecodeError::NonFinite {
            index,
            bits: value.to_bits(),
        });
    }
    Ok(hdr)
}

/// Decodes a global-model broadcast.
pub fn decode_global(buf: &[u8], manifest: &Arc<Manifest>) -> Result<GlobalModel, DecodeError> {
    let mut params = Vec::new();
    let hdr = decode_global_into(buf, manifest, &mut params)?;
    Ok(GlobalModel {
        round: hdr.round,
        manifest: Arc::clone(manifest),
        params,
    })
}
