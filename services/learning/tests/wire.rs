//! Wire format: round trips, truncation at every offset, random corruption — typed errors,
//! never a panic, never a silently different model.

use invs_learning::wire::{
    self, DecodeError, HEADER_LEN, PayloadKind, decode_global, decode_header, decode_update,
    encode_global, encode_update,
};
use invs_learning::{GlobalModel, Manifest, ModelUpdate, TensorSpec};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

fn small() -> (Arc<Manifest>, ModelUpdate) {
    let m = Arc::new(
        Manifest::new(vec![
            TensorSpec {
                name: "w".into(),
                shape: vec![3, 2],
            },
            TensorSpec {
                name: "b".into(),
                shape: vec![3],
            },
        ])
        .unwrap(),
    );
    let p: Vec<f32> = (0..9).map(|i| i as f32 * 0.25 - 1.0).collect();
    let u = ModelUpdate::from_flat(3, 2, 170, Arc::clone(&m), p).unwrap();
    (m, u)
}

#[test]
fn update_and_global_round_trip() {
    let (m, u) = small();
    let bytes = encode_update(&u);
    assert_eq!(bytes.len(), wire::encoded_len(9));
    assert_eq!(&bytes[..4], b"INVM");
    let h = decode_header(&bytes).unwrap();
    assert_eq!(h.kind, PayloadKind::ClientUpdate);
    assert_eq!(
        (h.client_id, h.round, h.num_samples, h.num_values),
        (3, 2, 170, 9)
    );
    assert_eq!(h.manifest_hash, m.hash());
    assert_eq!(decode_update(&bytes, &m).unwrap(), u);
    // Values are bit-exact, NaN payloads included (validation, not decoding, refuses them).
    let mut odd = u.clone();
    odd.params[0] = f32::NAN;
    odd.params[1] = -0.0;
    let back = decode_update(&encode_update(&odd), &m).unwrap();
    assert!(back.params[0].is_nan());
    assert_eq!(back.params[1].to_bits(), (-0.0f32).to_bits());

    let g = GlobalModel {
        round: 4,
        manifest: Arc::clone(&m),
        params: u.params.clone(),
    };
    let gb = encode_global(&g);
    assert_eq!(decode_global(&gb, &m).unwrap(), g);
    assert_eq!(
        decode_update(&gb, &m).unwrap_err(),
        DecodeError::WrongKind {
            expected: PayloadKind::ClientUpdate,
            got: PayloadKind::GlobalModel
        }
    );
}

#[test]
fn wrong_manifest_is_refused() {
    let (_, u) = small();
    let other = Arc::new(
        Manifest::new(vec![TensorSpec {
            name: "w".into(),
            shape: vec![9],
        }])
        .unwrap(),
    );
    let e = decode_update(&encode_update(&u), &other).unwrap_err();
    assert!(matches!(e, DecodeError::ManifestMismatch { .. }), "{e}");
}

#[test]
fn truncation_at_every_offset_is_a_typed_error() {
    let (m, u) = small();
    let bytes = encode_update(&u);
    for len in 0..bytes.len() {
        let e = decode_update(&bytes[..len], &m).unwrap_err();
        if len < HEADER_LEN {
            assert_eq!(e, DecodeError::TooShort { got: len });
        } else {
            assert!(
                matches!(e, DecodeError::LengthMismatch { .. }),
                "len {len}: {e}"
            );
        }
    }
    // Trailing garbage too.
    let mut long = bytes.clone();
    long.push(0);
    assert!(matches!(
        decode_update(&long, &m),
        Err(DecodeError::LengthMismatch { .. })
    ));
}

#[test]
fn every_single_byte_corruption_is_detected() {
    let (m, u) = small();
    let bytes = encode_update(&u);
    for i in 0..bytes.len() {
        for flip in [0x01u8, 0x80, 0xff] {
            let mut b = bytes.clone();
            b[i] ^= flip;
            let r = decode_update(&b, &m);
            assert!(r.is_err(), "flip {flip:#x} at byte {i} decoded as {r:?}");
        }
    }
}

#[test]
fn random_corruption_never_panics_or_decodes_silently() {
    let (m, u) = small();
    let bytes = encode_update(&u);
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut ok = 0;
    for _ in 0..20_000 {
        let mut b = bytes.clone();
        let n = rng.random_range(1..=6);
        for _ in 0..n {
            let i = rng.random_range(0..b.len());
            b[i] = rng.random();
        }
        if rng.random_bool(0.2) {
            let cut = rng.random_range(0..b.len());
            b.truncate(cut);
        }
        // Random bytes equal to the originals leave the buffer intact.
        if let Ok(d) = decode_update(&b, &m) {
            assert_eq!(b, bytes);
            assert_eq!(d, u);
            ok += 1;
        }
    }
    assert!(ok < 200, "{ok} untouched buffers");
    // Pure noise of random lengths.
    for _ in 0..2_000 {
        let len = rng.random_range(0..200);
        let b: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        assert!(decode_update(&b, &m).is_err());
    }
    // A header claiming a huge value count must not overflow into a plausible length.
    let mut b = bytes.clone();
    b[32..40].copy_from_slice(&(u64::MAX / 2).to_le_bytes());
    assert!(matches!(
        decode_header(&b),
        Err(DecodeError::LengthMismatch { .. })
    ));
}

#[test]
fn a_non_finite_global_model_is_refused_but_an_upload_decodes_for_the_server_to_judge() {
    let (m, u) = small();
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut p = u.params.clone();
        p[4] = bad;
        let g = GlobalModel::new(Arc::clone(&m), p.clone()).unwrap();
        match decode_global(&encode_global(&g), &m) {
            Err(e @ DecodeError::NonFinite { index: 4, bits }) => {
                assert_eq!(bits, bad.to_bits());
                assert!(e.to_string().contains("value 4 is"), "{e}");
            }
            other => panic!("{bad}: {other:?}"),
        }
        let up = ModelUpdate::from_flat(3, 2, 170, Arc::clone(&m), p).unwrap();
        // FlServer::submit rejects it, with the reason counted (tests/fl_rounds.rs).
        assert!(decode_update(&encode_update(&up), &m).is_ok());
    }
}
