//! Harnesses of the file and wire parsers.

use crate::alloc::with_limit;
use crate::input::Input;
use crate::{Verdict, check_message, text};
use invs_learning::wire;
use invs_learning::{GlobalModel, Manifest, ModelUpdate, TensorSpec};
use std::path::Path;
use std::sync::Arc;

/// Fixed part of every parser's allocation bound: a parser may allocate this much plus a
/// multiple of its input's length in one piece (buffers, error strings, reserved tables).
pub const FIXED_BOUND: usize = 1 << 20;

fn bound(len: usize, per_byte: usize) -> usize {
    FIXED_BOUND + per_byte * len
}

fn verdict<T, E: std::fmt::Display>(target: &str, r: &Result<T, E>, must_name: &[&str]) -> Verdict {
    match r {
        Ok(_) => Verdict::Accepted,
        Err(e) => {
            check_message(target, &e.to_string(), must_name);
            Verdict::Rejected
        }
    }
}

/// The scenario TOML ([`invs_scenario::Config::from_toml_str`]): parse, `deny_unknown_fields`,
/// every section's `Validate`. A rejection names the file and a line:column (and the field when
/// a value is invalid). Bound: 1 MiB + 64 × input.
pub fn config_toml(data: &[u8]) -> Verdict {
    let t = text(data);
    let (r, _) = with_limit(bound(t.len(), 64), || {
        invs_scenario::Config::from_toml_str(t, Path::new("fuzz.toml"))
    });
    if let Err(invs_scenario::ConfigError::Invalid { field, .. }) = &r {
        assert!(
            !field.is_empty(),
            "config_toml: invalid value without a field"
        );
    }
    verdict("config_toml", &r, &["fuzz.toml:"])
}

/// A KITTI label file ([`invs_kitti::parse_labels`]). A rejection names the file, the line and
/// the column. Bound: 1 MiB + 16 × input.
pub fn kitti_label(data: &[u8]) -> Verdict {
    let t = text(data);
    let (r, _) = with_limit(bound(t.len(), 16), || invs_kitti::parse_labels(t, "l.txt"));
    if let Ok(labels) = &r {
        for l in labels {
            // Every number the parser accepts is finite.
            let nums = [
                l.truncated,
                l.alpha_rad,
                l.rotation_y_rad,
                l.score.unwrap_or(0.0),
            ];
            assert!(
                nums.iter()
                    .chain(&l.bbox_px)
                    .chain(&l.dimensions_hwl_m)
                    .chain(&l.location_cam_m)
                    .all(|v| v.is_finite()),
                "kitti_label: accepted a non-finite value: {l:?}"
            );
        }
    }
    verdict("kitti_label", &r, &["l.txt:"])
}

/// A KITTI calib file ([`invs_kitti::Calib::parse`]). Accepted calibrations are finite and
/// invertible. Bound: 1 MiB + 16 × input.
pub fn kitti_calib(data: &[u8]) -> Verdict {
    let t = text(data);
    let (r, _) = with_limit(bound(t.len(), 16), || invs_kitti::Calib::parse(t, "c.txt"));
    if let Ok(c) = &r {
        assert!(
            c.velo_from_rect().is_some(),
            "kitti_calib: accepted a singular calibration"
        );
    }
    verdict("kitti_calib", &r, &["c.txt"])
}

/// A KITTI velodyne `.bin` ([`invs_kitti::parse_velodyne`]): any length that is a multiple of 16
/// decodes to exactly `len / 16` points (NaN and infinities are data; the voxelizer drops them).
/// Bound: 1 MiB + 1 × input.
pub fn kitti_velodyne(data: &[u8]) -> Verdict {
    let mut out = Vec::new();
    let (r, _) = with_limit(bound(data.len(), 1), || {
        invs_kitti::parse_velodyne(data, "v.bin", &mut out)
    });
    if r.is_ok() {
        assert_eq!(out.len(), data.len() / 16, "kitti_velodyne: point count");
    }
    verdict("kitti_velodyne", &r, &["v.bin"])
}

/// The `fuse --input` JSON ([`invs_fusion::local_maps`]), parsed and fused with the default
/// `[fusion]` section: a rejection names the line and column (serde) or the frame and list over
/// its limit; the fused maps are finite boxes with a score in (0, 1] and a non-empty support.
/// Bound: 1 MiB + 64 × input.
pub fn fuse_json(data: &[u8]) -> Verdict {
    use invs_fusion::local_maps::{LocalFile, LocalMapsError, fuse_local_file};
    let t = text(data);
    let mut fuser = invs_fusion::Fuser::new(&invs_fusion::FusionConfig::default())
        .expect("default [fusion] is valid");
    let (r, _) = with_limit(bound(t.len(), 64), || {
        let local = LocalFile::from_json(t)?;
        let (global, stats) = fuse_local_file(&mut fuser, invs_fusion::Method::ThreeStage, &local);
        Ok::<_, LocalMapsError>((global, stats))
    });
    if let Ok((global, stats)) = &r {
        let n: usize = global.frames.iter().map(|f| f.objects.len()).sum();
        assert_eq!(n as u32, stats.output_objects, "fuse_json: output count");
        for o in global.frames.iter().flat_map(|f| &f.objects) {
            let v = [o.x, o.y, o.z, o.l, o.w, o.h, o.yaw];
            assert!(
                v.iter().all(|x| x.is_finite())
                    && o.l > 0.0
                    && o.w > 0.0
                    && o.h > 0.0
                    && o.score > 0.0
                    && o.score <= 1.0
                    && !o.support.is_empty(),
                "fuse_json: fused an invalid object {o:?}"
            );
        }
    }
    let must: &[&str] = match &r {
        Err(LocalMapsError::Json(_)) => &["line", "column"],
        _ => &["frames["],
    };
    verdict("fuse_json", &r, must)
}

/// The simulator export's JSON ([`invs_dataset::read::parse_meta`] for
/// `vehicle_<k>/meta/<frame>.json` when the first byte is even, [`invs_dataset::read::parse_world`]
/// for `world/<frame>.json` when odd): a rejection names the file (and the field of a box or
/// pose out of range); what is accepted gives finite boxes in the vehicle's frame (the reader's
/// `ego_box`, `box_in`). Bound: 1 MiB + 64 × input.
pub fn export_json(data: &[u8]) -> Verdict {
    use invs_dataset::read::{parse_meta, parse_world};
    let Some((&which, rest)) = data.split_first() else {
        return Verdict::Rejected;
    };
    let t = text(rest);
    let finite = |b: &invs_geometry::Box3d| {
        b.center_m.is_finite() && b.size_m.is_finite() && b.yaw_rad.is_finite()
    };
    if which % 2 == 0 {
        let path = Path::new("meta.json");
        let (r, _) = with_limit(bound(t.len(), 64), || parse_meta(t, path));
        if let Ok(m) = &r {
            for o in &m.objects {
                assert!(finite(&o.vehicle_box), "export_json: accepted {o:?}");
            }
            // The vehicle's own body, a unit box at the world origin, seen from its pose.
            let world = invs_dataset::WorldFrameTruth {
                frame: m.frame,
                time_s: 0.0,
                objects: vec![invs_dataset::WorldObject {
                    id: m.object_id,
                    kind: invs_dataset::VehicleKind::Sedan,
                    world_box: invs_geometry::Box3d::new(glam::Vec3::ZERO, glam::Vec3::ONE, 0.0),
                    intelligent_index: Some(m.vehicle_index),
                    speed_mps: 0.0,
                }],
            };
            assert!(finite(&world.ego_box(m)), "export_json: ego box of {m:?}");
        }
        verdict("export_json", &r, &["meta.json"])
    } else {
        let path = Path::new("world.json");
        let (r, _) = with_limit(bound(t.len(), 64), || parse_world(t, path));
        if let Ok(w) = &r {
            let pose = invs_geometry::Pose::IDENTITY;
            for o in &w.objects {
                let b = w.box_in(o.id, &pose).expect("the id is in the frame");
                assert!(finite(&b), "export_json: accepted {o:?}");
            }
        }
        verdict("export_json", &r, &["world.json"])
    }
}

/// Most voxels a valid `[detector.network.voxel]` may ask for (`max_voxels`' Validate limit):
/// the voxelizer reserves that many 20-byte sums up front, so the loader's bound includes them.
pub const MAX_VOXELS: usize = 10_000_000;

/// Detector weights ([`invs_perception::weights::WeightsFile::from_bytes`], then
/// [`invs_perception::detector::network_from_weights`]): a rejection names the file; a loaded
/// network has the file's tensors and runs a forward pass. Bound: 1 MiB + 4 × input for the parse; the network adds
/// 20 B × [`MAX_VOXELS`] (the voxelizer's reserve).
pub fn weights(data: &[u8]) -> Verdict {
    use invs_perception::weights::WeightsFile;
    let path = Path::new("w.safetensors");
    let (r, _) = with_limit(bound(data.len(), 4), || WeightsFile::from_bytes(data, path));
    let file = match r {
        Ok(f) => f,
        Err(e) => {
            check_message("weights", &e.to_string(), &["w.safetensors"]);
            return Verdict::Rejected;
        }
    };
    let (r, _) = with_limit(bound(data.len(), 4) + 20 * MAX_VOXELS, || {
        let mut r = invs_perception::detector::network_from_weights(&file);
        if let Ok((net, cfg)) = &mut r {
            // A loaded network runs: one point in the first voxel of its region.
            let (lo, vs) = (cfg.voxel.range_min_m, cfg.voxel.voxel_size_m);
            let p = [
                lo[0] + 0.5 * vs[0],
                lo[1] + 0.5 * vs[1],
                lo[2] + 0.5 * vs[2],
                0.5,
            ];
            let head = net.forward(&[p; 3]);
            assert_eq!(
                head.values.len(),
                head.cells.len() * head.channels,
                "weights: head output"
            );
        }
        r
    });
    if let Ok((net, _)) = &r {
        // Bit for bit: a file's NaN weights load as the same NaN.
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for p in net.params() {
            let t = file.tensors.get(&p.name).map(|t| bits(&t.1));
            assert_eq!(
                t,
                Some(bits(&p.data)),
                "weights: loaded tensor {} differs",
                p.name
            );
        }
    }
    verdict("weights", &r, &["w.safetensors"])
}

/// A manifest of small tensors (`sizes` values each), as the INVM harness decodes against.
pub(crate) fn manifest(sizes: &[usize]) -> Arc<Manifest> {
    let t = sizes
        .iter()
        .enumerate()
        .map(|(i, &n)| TensorSpec {
            name: format!("t{i}"),
            shape: vec![n],
        })
        .collect();
    Arc::new(Manifest::new(t).expect("valid manifest"))
}

/// The INVM model wire format ([`invs_learning::wire`]) and the FL server's validation of what
/// decodes ([`invs_learning::FlServer::submit`]), two ways per input:
/// - raw: the input itself as an upload and as a broadcast;
/// - structured: a model built from the input is encoded and decoded again, which must give it
///   back exactly (or, for another manifest or kind, the matching error); with one byte of the
///   buffer changed it must be refused.
///
/// Bound: 1 MiB + 4 × input.
pub fn invm(data: &[u8]) -> Verdict {
    let m = manifest(&[6, 4]);
    let (v, _) = with_limit(bound(data.len(), 4), || {
        let raw = invm_raw(data, &m);
        invm_structured(data, &m);
        raw
    });
    v
}

fn invm_raw(data: &[u8], m: &Arc<Manifest>) -> Verdict {
    let h = wire::decode_header(data);
    let _ = verdict("invm", &h, &[]);
    let g = wire::decode_global(data, m);
    let _ = verdict("invm", &g, &[]);
    match wire::decode_update(data, m) {
        Ok(u) => {
            let mut server = invs_learning::FlServer::new(
                GlobalModel::new(Arc::clone(m), vec![0.0; m.total_len()]).expect("length"),
                invs_learning::Aggregator::FedAvg,
                invs_learning::ValidationConfig::default(),
                invs_learning::RoundPolicy::default(),
            );
            server.open_round(&[0, 1, 2, 3]).expect("no round open");
            let r = server.submit(u);
            if let Ok(norm) = r {
                assert!(norm.is_finite(), "invm: accepted an update of norm {norm}");
            }
            verdict("invm", &r, &[])
        }
        Err(e) => {
            check_message("invm", &e.to_string(), &[]);
            Verdict::Rejected
        }
    }
}

fn invm_structured(data: &[u8], m: &Arc<Manifest>) {
    use wire::DecodeError as E;
    let mut inp = Input::new(data);
    let shape = inp.u8();
    // Mostly the expected manifest; sometimes another one (same or other length).
    let sent = match shape % 8 {
        6 => manifest(&[4, 6]),
        7 => manifest(&[3]),
        _ => Arc::clone(m),
    };
    let global = shape & 0x80 != 0;
    let client_id = inp.u8() as u32;
    let round = inp.u8() as u32;
    let n = inp.u64();
    let params: Vec<f32> = (0..sent.total_len())
        .map(|_| crate::input::float(&mut inp, -1.0, 0.01))
        .collect();
    let buf = if global {
        let mut g = GlobalModel::new(Arc::clone(&sent), params.clone()).expect("length");
        g.round = round;
        wire::encode_global(&g)
    } else {
        wire::encode_update(
            &ModelUpdate::from_flat(client_id, round, n, Arc::clone(&sent), params.clone())
                .expect("length"),
        )
    };
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let same_manifest = sent.hash() == m.hash();
    let g = wire::decode_global(&buf, m);
    let u = wire::decode_update(&buf, m);
    match (global, same_manifest) {
        (true, true) => {
            match params.iter().position(|v| !v.is_finite()) {
                // A vehicle never loads a non-finite global model.
                Some(i) => assert!(
                    matches!(g, Err(E::NonFinite { index, .. }) if index == i),
                    "invm: {g:?}"
                ),
                None => {
                    let g = g.expect("invm: an encoded global model must decode");
                    assert_eq!((g.round, bits(&g.params)), (round, bits(&params)));
                }
            }
            assert!(matches!(u, Err(E::WrongKind { .. })), "invm: {u:?}");
        }
        (false, true) => {
            let u = u.expect("invm: an encoded update must decode");
            assert_eq!(
                (u.client_id, u.round, u.num_samples, bits(&u.params)),
                (client_id, round, n, bits(&params))
            );
            assert!(matches!(g, Err(E::WrongKind { .. })), "invm: {g:?}");
        }
        (_, false) => {
            let r = if global { g.map(|_| ()) } else { u.map(|_| ()) };
            assert!(matches!(r, Err(E::ManifestMismatch { .. })), "invm: {r:?}");
        }
    }
    // One byte changed anywhere: the checksum, the length or a header check refuses it.
    let at = inp.u16() as usize % buf.len();
    let x = inp.u8().max(1);
    let mut bad = buf;
    bad[at] ^= x;
    assert!(
        wire::decode_header(&bad).is_err(),
        "invm: byte {at} changed (xor {x:#04x}) and the buffer still decodes"
    );
}

/// An MCAP recording ([`invs_record::reader::Recording::from_bytes`], the reader of `replay`
/// and `render --recording`), then its replay check and its per-frame view. A damaged file is
/// read up to the damage; a rejection names the file. Bound: 4 GiB + the largest chunk it
/// decompresses ([`invs_record::reader::MAX_CHUNK_BYTES`]) + 1 MiB + 16 × input — the 4 GiB
/// because mcap 0.26 (through binrw) reserves a string's declared `u32` length before reading
/// it, whatever the record's size (found by this harness; docs/fuzzing.md). Reserved, not
/// touched: the pages are never written.
pub fn mcap_recording(data: &[u8]) -> Verdict {
    use invs_record::reader::{MAX_CHUNK_BYTES, Recording};
    let limit = u32::MAX as usize + MAX_CHUNK_BYTES as usize + bound(data.len(), 16);
    let (r, _) = with_limit(limit, || {
        let rec = Recording::from_bytes(data, Path::new("fuzz.mcap"))?;
        if let Some(d) = &rec.damage {
            assert!(!d.trim().is_empty(), "mcap_recording: empty damage text");
        }
        let frames = rec.frames();
        for f in frames.values() {
            assert!(
                f.local_maps
                    .iter()
                    .all(|(k, _, _)| (*k as usize) < invs_msgs::MAX_VEHICLES)
            );
        }
        rec.require_replayable(invs_msgs::LAYOUT_HASH).map(|_| ())
    });
    verdict("mcap_recording", &r, &["fuzz.mcap"])
}
