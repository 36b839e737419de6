//! Harnesses of the nodes' checks on samples read from shared memory: each input is a stream of
//! messages (arbitrary bytes under a valid layout hash, see [`crate::input::frame_header`]) fed
//! to the pure cores the nodes run (no iceoryx2 port is opened).

use crate::Verdict;
use crate::alloc::with_limit;
use crate::input::{Input, RUN, box_values, frame_header, pod_from_bytes, tame_u32, tame_u64};
use invs_geometry::Detection;
use invs_learning::{KdMode, LearningConfig};
use invs_msgs::{
    GLOBAL_MAP_CAPACITY, GlobalMap, LAYOUT_HASH, MapHeader, MapObject, OBJECT_LIST_CAPACITY,
    ObjectList, ObjectMsg, TeacherList, TeacherObject,
};
use invs_nodes::detection_to_msg;
use invs_nodes::edge::EdgeCore;
use invs_nodes::vehicle::{CloudVerdict, VehicleCore};
use invs_transport::clock::FrameClock;

/// Largest single allocation while messages are handled (after the set-up of the node's
/// buffers): the 20 Hz paths reuse buffers sized at start-up, so this does not grow with the
/// input.
pub const MESSAGE_BOUND: usize = 1 << 20;

/// The detector's share of [`msg_vehicle`]'s bound: its buffers (voxels, sites, rulebooks,
/// activations) grow with the cloud, by at most this much in one piece per point.
pub const DETECTOR_BOUND_PER_POINT: usize = 2048;

/// Intelligent vehicles of the fuzzed edge.
const K: usize = 4;

/// `n` objects: a flag byte per object picks raw bytes (0xff: any f32, NaN included) or a box
/// made of one byte per value (mostly valid boxes in the region).
fn objects<T: crate::input::Plain>(
    inp: &mut Input<'_>,
    n: usize,
    out: &mut [T],
    from_box: impl Fn([f32; 8], u32) -> T,
) {
    for (i, o) in out.iter_mut().take(n).enumerate() {
        *o = if inp.u8() == 0xff {
            *pod_from_bytes(inp.take(size_of::<T>()))
        } else {
            from_box(box_values(inp), i as u32)
        };
    }
}

fn check_map(h: &MapHeader, map: &GlobalMap) {
    let all = (1u32 << K) - 1;
    assert!(
        h.received_mask & !all == 0,
        "msg_edge: received mask {:#x}",
        h.received_mask
    );
    assert!(
        map.count as usize <= GLOBAL_MAP_CAPACITY,
        "msg_edge: map count {}",
        map.count
    );
    for o in &map.objects[..map.count as usize] {
        let ok = o.center_m.iter().chain(&o.size_m).all(|v| v.is_finite())
            && o.size_m.iter().all(|&v| v > 0.0)
            && o.yaw_rad.is_finite()
            && o.score > 0.0
            && o.score <= 1.0
            && o.support_count > 0
            && o.support_mask & !h.received_mask == 0;
        assert!(ok, "msg_edge: invalid object in the global map: {o:?}");
    }
}

/// The edge ([`EdgeCore`]): ticks, object lists from K = 4 vehicles (and from an index past
/// them), fusion at arbitrary times. A list whose count exceeds the capacity or disagrees with
/// its header, of another run, layout or vehicle, is counted and dropped; every object that
/// reaches the map is a finite box with a score in (0, 1] supported by a fused list.
pub fn msg_edge(data: &[u8]) -> Verdict {
    let fusion = invs_fusion::FusionConfig::default();
    let mut core = EdgeCore::new(K, FrameClock::new(20.0, 40.0), &fusion, 0).expect("valid edge");
    let mut list: Box<ObjectList> = pod_from_bytes(&[]);
    let mut map: Box<GlobalMap> = pod_from_bytes(&[]);
    let mut inp = Input::new(data);
    let (maps, _) = with_limit(MESSAGE_BOUND, || {
        let mut maps = 0u32;
        let mut fuse_until = |core: &mut EdgeCore, now: u64| {
            while core.ready(now) {
                let Some(out) = core.fuse(now) else { break };
                let h = core.header(&out);
                core.write_map(&mut map);
                check_map(&h, &map);
                maps += 1;
            }
        };
        while !inp.is_empty() {
            match inp.u8() % 3 {
                0 => core.on_tick(&frame_header(&mut inp, invs_msgs::NO_VEHICLE)),
                1 => {
                    let k = inp.u8() as usize % (K + 1);
                    let mut h = frame_header(&mut inp, k as u32);
                    let n = (inp.u16() as usize) % (OBJECT_LIST_CAPACITY + 8);
                    objects(&mut inp, n, &mut list.objects, |b, id| ObjectMsg {
                        center_m: [b[0], b[1], b[2]],
                        size_m: [b[3], b[4], b[5]],
                        yaw_rad: b[6],
                        score: b[7],
                        id,
                        _reserved: 0,
                    });
                    h.count = tame_u32(h.count, 1).wrapping_add(n as u32);
                    list.count = if inp.u8() == 0xff {
                        inp.u8() as u32
                    } else {
                        h.count
                    };
                    let recv = tame_u64(inp.u64(), 1 << 40);
                    core.on_list(k, &h, &list, recv);
                }
                _ => fuse_until(&mut core, tame_u64(inp.u64(), 1 << 40)),
            }
        }
        fuse_until(&mut core, u64::MAX);
        maps
    });
    if maps > 0 {
        Verdict::Accepted
    } else {
        Verdict::Rejected
    }
}

/// A vehicle ([`VehicleCore`] + the tiny detector): clouds of arbitrary points (NaN, infinities,
/// outside the region) under headers of any run, frame order and count; the detections and the
/// object list made from them are finite, at most the list's capacity, with the header's count.
pub fn msg_vehicle(data: &[u8]) -> Verdict {
    use invs_perception::{DecodeParams, Detector, NetworkConfig};
    let mut det = Detector::new(&NetworkConfig::tiny(), 1, DecodeParams::default());
    let mut core = VehicleCore::new(0);
    let mut points: Vec<[f32; 4]> = Vec::with_capacity(4096);
    let mut dets: Vec<Detection> = Vec::with_capacity(1024);
    let mut inp = Input::new(data);
    // The detector's buffers grow with the clouds (then are reused): its bound is per point of
    // the largest cloud, 4095 here.
    let (detected, _) = with_limit(MESSAGE_BOUND + DETECTOR_BOUND_PER_POINT * 4096, || {
        let mut detected = 0u32;
        while !inp.is_empty() {
            let older = inp.u8() as u32;
            let h = frame_header(&mut inp, 0);
            let n = inp.u16() as usize % 4096;
            points.clear();
            for _ in 0..n {
                if inp.is_empty() {
                    break;
                }
                let p = if inp.u8() == 0xff {
                    let raw = inp.take(16);
                    let mut b = [0u8; 16];
                    b[..raw.len()].copy_from_slice(raw);
                    std::array::from_fn(|i| {
                        f32::from_le_bytes(b[4 * i..4 * i + 4].try_into().expect("4 bytes"))
                    })
                } else {
                    let b = inp.take(3);
                    let g = |i: usize| b.get(i).copied().unwrap_or(0) as f32;
                    [g(0) * 0.16, g(1) * 0.16 - 20.0, g(2) * 0.016 - 3.0, 0.5]
                };
                points.push(p);
            }
            match core.on_cloud(older, &h) {
                CloudVerdict::Detect => {}
                CloudVerdict::Foreign | CloudVerdict::Old => continue,
            }
            // As the vehicle's loop: the header's count, at most the payload's length.
            let n = (h.count as usize).min(points.len());
            dets.clear();
            if let Err(e) = det.detect(&points[..n], &mut dets) {
                crate::check_message("msg_vehicle", &e.to_string(), &[]);
                continue;
            }
            detected += 1;
            let count = dets.len().min(OBJECT_LIST_CAPACITY);
            for (i, d) in dets[..count].iter().enumerate() {
                let m = detection_to_msg(d, i as u32);
                let ok = m.center_m.iter().chain(&m.size_m).all(|v| v.is_finite())
                    && m.size_m.iter().all(|&v| v > 0.0)
                    && m.score > 0.0
                    && m.score <= 1.0;
                assert!(ok, "msg_vehicle: detection {m:?} from cloud {h:?}");
            }
            let lh = core.list_header(&h, 0, 0, 0, count as u32, 0);
            assert_eq!(
                (lh.layout_hash, lh.count, lh.frame, lh.vehicle_id),
                (LAYOUT_HASH, count as u32, h.frame, 0),
                "msg_vehicle: list header"
            );
        }
        detected
    });
    if detected > 0 {
        Verdict::Accepted
    } else {
        Verdict::Rejected
    }
}

/// A vehicle's learner ([`invs_learner::learner::Learner`], perfect or EDFL by the first byte):
/// training clouds, teacher lists and global maps of any count, run, frame and content; the
/// training set it hands over has only finite labels with positive sizes.
pub fn msg_learner(data: &[u8]) -> Verdict {
    use invs_learner::learner::Learner;
    let mut inp = Input::new(data);
    let cfg = LearningConfig {
        kd_mode: if inp.u8() & 1 == 0 {
            KdMode::Perfect
        } else {
            KdMode::Edfl
        },
        train_every_nth_frame: 2,
        train_frames_end: 32,
        kd_min_points: 1,
        ..Default::default()
    };
    let mut learner = Learner::new(&cfg, 0, 64, 1024);
    let mut teacher: Box<TeacherList> = pod_from_bytes(&[]);
    let mut map: Box<GlobalMap> = pod_from_bytes(&[]);
    let mut points: Vec<[f32; 4]> = Vec::with_capacity(1024);
    let (samples, _) = with_limit(MESSAGE_BOUND, || {
        while !inp.is_empty() {
            match inp.u8() % 3 {
                0 => {
                    let h = frame_header(&mut inp, 0);
                    let n = inp.u16() as usize % 1024;
                    points.clear();
                    for _ in 0..n {
                        if inp.is_empty() {
                            break;
                        }
                        let b = box_values(&mut inp);
                        points.push([b[0], b[1], b[2], b[7]]);
                    }
                    learner.keep(&h, &points);
                }
                1 => {
                    let h = frame_header(&mut inp, 0);
                    let n = inp.u16() as usize % (invs_msgs::TRUTH_CAPACITY + 8);
                    objects(&mut inp, n, &mut teacher.objects, |b, id| TeacherObject {
                        center_m: [b[0], b[1], b[2]],
                        size_m: [b[3], b[4], b[5]],
                        yaw_rad: b[6],
                        id,
                        own_points: (b[7] * 20.0) as u32,
                        fleet_seen: id & 1,
                    });
                    teacher.count = tame_u32(inp.u8() as u32, 1).wrapping_add(n as u32);
                    learner.on_teacher(&h, &teacher);
                }
                _ => {
                    let fh = frame_header(&mut inp, 0);
                    let h = MapHeader {
                        layout_hash: fh.layout_hash,
                        run_id: RUN,
                        frame: fh.frame,
                        scenario_frame: fh.scenario_frame,
                        student_mask: fh.skipped_stale,
                        ..Default::default()
                    };
                    let n = inp.u16() as usize % (GLOBAL_MAP_CAPACITY + 8);
                    objects(&mut inp, n, &mut map.objects, |b, id| MapObject {
                        center_m: [b[0], b[1], b[2]],
                        size_m: [b[3], b[4], b[5]],
                        yaw_rad: b[6],
                        score: b[7],
                        support_mask: 1,
                        support_count: 1,
                        id,
                        _reserved: 0,
                    });
                    map.count = tame_u32(inp.u8() as u32, 1).wrapping_add(n as u32);
                    learner.on_map(&h, &map);
                }
            }
        }
        learner.take_samples(invs_perception::frame::DEFAULT_SENSOR_HEIGHT_M)
    });
    for s in &samples {
        for b in &s.boxes {
            let ok = b.center_m.is_finite()
                && b.size_m.is_finite()
                && b.size_m.min_element() > 0.0
                && b.yaw_rad.is_finite();
            assert!(ok, "msg_learner: training label {b:?} in {}", s.id);
        }
    }
    if samples.is_empty() {
        Verdict::Rejected
    } else {
        Verdict::Accepted
    }
}

/// The edge's judgement of FL uploads ([`invs_nodes::fl_edge::judge_upload`]) in one
/// open round of K vehicles: headers are arbitrary bytes under this build's layout hash (1 in 256
/// foreign; run, session and vehicle mostly right), payloads either an encoded upload of values
/// from the input (NaN and ∞ included, sometimes naming another vehicle) or raw bytes. Every
/// answer is consistent: only vehicles of the round count as answered, an accepted upload has a
/// finite norm and no reject code, every reject code has a name, and the round then closes to a
/// finite global model.
pub fn msg_fl_upload(data: &[u8]) -> Verdict {
    use invs_learning::{
        Aggregator, FlServer, GlobalModel, ModelUpdate, RoundPolicy, ValidationConfig, wire,
    };
    use invs_msgs::{FlStatus, UploadHeader};
    use invs_nodes::fl_edge::{OpenRound, judge_upload, reject_name};
    const SESSION: u64 = 11;
    let m = crate::parsers::manifest(&[6, 4]);
    let mut server = FlServer::new(
        GlobalModel::new(std::sync::Arc::clone(&m), vec![0.0; m.total_len()]).expect("length"),
        Aggregator::FedAvg,
        ValidationConfig::default(),
        RoundPolicy::default(),
    );
    let round = server.open_round(&[0, 1, 2, 3]).expect("no round open");
    let open = OpenRound {
        run_id: RUN,
        session: SESSION,
        k: K,
        round,
        manifest: &m,
    };
    let mut inp = Input::new(data);
    let mut st = FlStatus::default();
    let mut answered = 0u32;
    let mut accepted = 0;
    let (closed, _) = with_limit(MESSAGE_BOUND, || {
        while !inp.is_empty() {
            let mut h = *inp.pod::<UploadHeader>();
            if h.layout_hash & 0xff != 0xff {
                h.layout_hash = LAYOUT_HASH;
            }
            if h.run_id & 1 == 0 {
                h.run_id = RUN;
            }
            if h.fl_session & 1 == 0 {
                h.fl_session = SESSION;
            }
            h.vehicle_id = tame_u32(h.vehicle_id, K as u32 + 1);
            h.declined = tame_u32(h.declined, 4);
            let payload = match inp.u8() % 4 {
                0 => {
                    let n = inp.u16() as usize % 256;
                    inp.take(n).to_vec()
                }
                flag => {
                    let params: Vec<f32> = (0..m.total_len())
                        .map(|_| crate::input::float(&mut inp, -1.0, 0.01))
                        .collect();
                    let client = if flag == 3 {
                        h.vehicle_id ^ 1
                    } else {
                        h.vehicle_id
                    };
                    let u = ModelUpdate::from_flat(
                        client,
                        round,
                        1 + inp.u8() as u64,
                        std::sync::Arc::clone(&m),
                        params,
                    )
                    .expect("length");
                    wire::encode_update(&u)
                }
            };
            let ack = judge_upload(&h, &payload, &open, &mut server, &mut st, &mut answered);
            assert!(
                answered & !((1u32 << K) - 1) == 0,
                "msg_fl_upload: answered {answered:#x}"
            );
            assert_eq!(ack.round, round, "msg_fl_upload: ack round");
            if ack.accepted == 1 {
                accepted += 1;
                assert!(
                    ack.reject_code == 0 && ack.update_norm.is_finite(),
                    "msg_fl_upload: accepted {ack:?}"
                );
            } else {
                assert_ne!(
                    reject_name(ack.reject_code),
                    "unknown",
                    "msg_fl_upload: {ack:?}"
                );
            }
        }
        server.close_round()
    });
    if closed.is_ok() {
        assert!(
            server.global().params.iter().all(|v| v.is_finite()),
            "msg_fl_upload: non-finite global model after {accepted} accepted uploads"
        );
    }
    if accepted > 0 {
        Verdict::Accepted
    } else {
        Verdict::Rejected
    }
}
