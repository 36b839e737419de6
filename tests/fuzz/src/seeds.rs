//! Valid inputs of every harness: the starting corpus of the fuzz targets
//! (`cargo run --release -p invs-fuzz --example write_corpus`) and the documents the bounded
//! run mutates.

use invs_perception::weights::{base_metadata, tensor_refs, to_bytes};
use invs_perception::{Network, NetworkConfig};

const CONFIGS: &[&str] = &[
    include_str!("../../../config/smoke.toml"),
    include_str!("../../../config/crossroad.toml"),
    include_str!("../../../config/pretrain.toml"),
    include_str!("../../../config/invalid/unknown_field.toml"),
    include_str!("../../../config/invalid/zero_channels.toml"),
];

const LABELS: &str = "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n\
Van 0.50 2 1.2 0 0 100 50 2.2 1.9 5.1 3.0 1.6 20.0 0.3\n\
\n\
DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10\n\
Car 0 0 0.5 10 20 30 40 1.5 1.6 4.2 1 1.7 12 0.1 0.87\n";

/// A calib file with the devkit's keys and an unknown one (ignored).
const CALIB: &str = "P0: 7.215377e+02 0 6.095593e+02 0 0 7.215377e+02 1.728540e+02 0 0 0 1 0\n\
P1: 7.215377e+02 0 6.095593e+02 -3.875744e+02 0 7.215377e+02 1.728540e+02 0 0 0 1 0\n\
P2: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03\n\
P3: 7.215377e+02 0 6.095593e+02 -3.395242e+02 0 7.215377e+02 1.728540e+02 2.199936e+00 0 0 1 2.729905e-03\n\
R0_rect: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01\n\
Tr_velo_to_cam: 7.533745e-03 -9.999714e-01 -6.166020e-04 -4.069766e-03 1.480249e-02 7.280733e-04 -9.998902e-01 -7.631618e-02 9.998621e-01 7.523790e-03 1.480755e-02 -2.717806e-01\n\
Tr_imu_to_velo: 9.999976e-01 7.553071e-04 -2.035826e-03 -8.086759e-01 -7.854027e-04 9.998898e-01 -1.482298e-02 3.195559e-01 2.024406e-03 1.482454e-02 9.998881e-01 -7.997231e-01\n\
extra: 1 2 3\n";

const LOCAL_MAPS: &str = r#"{"frames":[{"frame":0,"vehicles":[
 {"id":1,"pose":{"x":0,"y":0,"z":0,"yaw":0},"objects":[
  {"x":10,"y":0,"z":0.8,"l":4,"w":1.8,"h":1.6,"yaw":0,"score":0.8},
  {"x":40,"y":0,"z":0.8,"l":4,"w":1.8,"h":1.6,"yaw":0,"score":0.4}]},
 {"id":3,"pose":{"x":20,"y":0,"z":0,"yaw":3.141592653589793},"objects":[
  {"x":10,"y":0.5,"z":0.8,"l":5,"w":1.8,"h":1.6,"yaw":3.141592653589793,"score":0.2}]}]},
 {"frame":7,"vehicles":[]}]}"#;

/// The tiny detector's weights as a file would hold them.
pub fn tiny_weights() -> Vec<u8> {
    let cfg = NetworkConfig::tiny();
    let net = Network::new(&cfg, 5);
    let tensors = tensor_refs(net.params());
    let json = serde_json::to_string(&cfg).expect("config serialises");
    to_bytes(&tensors, base_metadata(json)).expect("tensors serialise")
}

/// A metadata file (prefix 0) and a world file (prefix 1) as the export writes them.
fn export_seeds() -> Vec<Vec<u8>> {
    use invs_dataset::{
        ObjectView, VehicleFrameMeta, VehicleKind, Viewers, WorldFrameTruth, WorldObject,
    };
    use invs_geometry::{Box3d, Pose};
    let b = Box3d::new(
        glam::Vec3::new(12.0, -3.5, 0.8),
        glam::Vec3::new(4.5, 1.9, 1.6),
        0.3,
    );
    let pose = Pose::new(-20.0, 5.0, 1.9, 1.2);
    let meta = VehicleFrameMeta {
        frame: 42,
        vehicle_index: 1,
        object_id: 7,
        world_from_vehicle: pose,
        reported_world_from_vehicle: pose,
        objects: vec![ObjectView::new(
            3,
            VehicleKind::Van,
            b,
            120,
            300,
            [0, 1].into_iter().collect::<Viewers>(),
        )],
    };
    let world = WorldFrameTruth {
        frame: 42,
        time_s: 2.1,
        objects: vec![WorldObject {
            id: 7,
            kind: VehicleKind::Truck,
            world_box: b,
            intelligent_index: Some(1),
            speed_mps: 6.0,
        }],
    };
    let with = |p: u8, json: String| [vec![p], json.into_bytes()].concat();
    vec![
        with(0, serde_json::to_string(&meta).expect("meta serialises")),
        with(1, serde_json::to_string(&world).expect("world serialises")),
    ]
}

/// Two uploads of vehicles 0 and 1 (headers of zeros: this run's layout, run and session are
/// filled in by the harness; an encoded update of sensible values).
fn upload_seeds() -> Vec<Vec<u8>> {
    let header = size_of::<invs_msgs::UploadHeader>();
    let mut s = Vec::new();
    for v in 0..2u8 {
        let mut h = vec![0u8; header];
        h[32] = v; // vehicle_id
        s.extend(h);
        s.push(1); // an encoded update
        s.extend((0..10).map(|i| 40 + i * 3 + v));
        s.push(16); // samples
    }
    vec![s]
}

/// Message streams: op byte, then the op's fields (see `messages.rs`); zero bytes read as
/// zeros, so short streams are valid too.
fn message_seeds() -> Vec<Vec<u8>> {
    let mut tick_list_fuse = vec![0u8];
    tick_list_fuse.extend([0u8; 112]);
    for k in 0..4u8 {
        tick_list_fuse.extend([1, k]);
        tick_list_fuse.extend([0u8; 112]);
        tick_list_fuse.extend([2, 0]); // two objects
        for _ in 0..2 {
            tick_list_fuse.extend([0, 25 + k, 128, 100, 100, 90, 80, 128, 200]);
        }
        tick_list_fuse.extend([0; 9]);
    }
    tick_list_fuse.push(2);
    tick_list_fuse.extend(u64::MAX.to_le_bytes());
    vec![tick_list_fuse, vec![0; 64], (0..=255).collect()]
}

/// The seeds of harness `target` (see [`crate::TARGETS`]).
pub fn seeds(target: &str) -> Vec<Vec<u8>> {
    match target {
        "config_toml" => CONFIGS.iter().map(|c| c.as_bytes().to_vec()).collect(),
        "kitti_label" => vec![LABELS.into(), b"Car 0 0 0 0 0 0 0 1 1 1 0 0 0 0".to_vec()],
        "kitti_calib" => vec![
            CALIB.into(),
            invs_kitti::Calib::virtual_camera().to_text().into_bytes(),
        ],
        "kitti_velodyne" => vec![invs_kitti::velodyne_bytes(&[
            [10.0, -2.5, 0.25, 0.9],
            [f32::MAX, 0.0, -0.0, 1e-7],
            [35.0, 12.0, -1.0, 0.0],
        ])],
        "fuse_json" => vec![LOCAL_MAPS.into()],
        "export_json" => export_seeds(),
        "weights" => vec![tiny_weights()],
        "invm" => {
            // A valid upload of client 1 for the harness's manifest, and bytes for the
            // structured half (which builds its own models).
            let m = crate::parsers::manifest(&[6, 4]);
            let p = (0..10).map(|i| i as f32 * 0.01).collect();
            let u = invs_learning::ModelUpdate::from_flat(1, 0, 12, m, p).expect("length");
            vec![
                invs_learning::wire::encode_update(&u),
                (0..200).map(|i| (i * 37) as u8).collect(),
            ]
        }
        "msg_edge" | "msg_vehicle" | "msg_learner" => message_seeds(),
        "msg_fl_upload" => upload_seeds(),
        "mcap_recording" => vec![small_recording()],
        "bridge_envelope" => vec![crate::bridge::seed_list(), (0..120).collect()],
        _ => Vec::new(),
    }
}

/// A recording as the recorder writes it: 3 frames of one vehicle's cloud and list, a tick and
/// a global map each, with the Foxglove view channels.
pub fn small_recording() -> Vec<u8> {
    use invs_msgs::{
        FrameHeader, FrameTick, GlobalMap, MapHeader, MapObject, ObjectList, ObjectMsg, Point,
    };
    use invs_record::{RecordingMeta, Stream, bytes_of, bytes_of_slice, writer};
    let path = std::env::temp_dir().join(format!("invs_fuzz_seed_{}.mcap", std::process::id()));
    let meta = RecordingMeta {
        layout: invs_msgs::layout_attribute_value(invs_msgs::LAYOUT_HASH),
        vehicles: 1,
        rate_hz: 20.0,
        fusion_bound_ms: 35.0,
        mount_height_m: 2.5,
        config_toml: String::new(),
        config_path: "seed".into(),
        prefix: "seed".into(),
        run_id: 1,
        views: true,
        cloud_every: 1,
    };
    let mut o = writer::Options::new(&path, meta);
    o.ring_bytes = 1 << 20;
    let (mut cap, w) = writer::start(o).expect("temp file");
    for f in 0..3u64 {
        let h = FrameHeader {
            vehicle_id: 0,
            count: 2,
            send_ns: 10 + f,
            ..FrameHeader::new(1, f, 5 + f)
        };
        let pts = [
            Point::new(1.0, 2.0, 0.5, 0.3),
            Point::new(8.0, -1.0, -2.4, 0.9),
        ];
        cap.push(
            Stream::Points(0),
            h.capture_ns,
            h.send_ns,
            bytes_of(&h),
            bytes_of_slice(&pts),
        );
        let mut l = Box::new(ObjectList {
            count: 1,
            _reserved: 0,
            objects: [ObjectMsg::default(); invs_msgs::OBJECT_LIST_CAPACITY],
        });
        l.objects[0] = ObjectMsg {
            center_m: [9.0, 0.0, 0.8],
            size_m: [4.5, 1.9, 1.6],
            score: 0.8,
            ..Default::default()
        };
        let lh = FrameHeader { count: 1, ..h };
        cap.push(
            Stream::Objects(0),
            h.capture_ns,
            h.send_ns,
            bytes_of(&lh),
            bytes_of(&*l),
        );
        let tick = FrameTick {
            period_ns: 50_000_000,
            num_vehicles: 1,
            _reserved: 0,
        };
        let th = FrameHeader::new(1, f, 5 + f);
        cap.push(
            Stream::Tick,
            th.capture_ns,
            th.capture_ns,
            bytes_of(&th),
            bytes_of(&tick),
        );
        let mut m = Box::new(GlobalMap {
            count: 1,
            _reserved: 0,
            objects: [MapObject::default(); invs_msgs::GLOBAL_MAP_CAPACITY],
        });
        m.objects[0] = MapObject {
            center_m: [9.0, 0.0, 0.8],
            size_m: [4.5, 1.9, 1.6],
            score: 0.8,
            support_mask: 1,
            support_count: 1,
            ..Default::default()
        };
        let mh = MapHeader {
            layout_hash: invs_msgs::LAYOUT_HASH,
            run_id: 1,
            frame: f,
            capture_ns: 5 + f,
            send_ns: 20 + f,
            expected_lists: 1,
            received_mask: 1,
            ..Default::default()
        };
        cap.push(
            Stream::GlobalMap,
            mh.capture_ns,
            mh.send_ns,
            bytes_of(&mh),
            bytes_of(&*m),
        );
    }
    drop(cap);
    let s = w.finish();
    assert!(s.error.is_none(), "{:?}", s.error);
    let bytes = std::fs::read(&path).expect("the seed recording");
    let _ = std::fs::remove_file(&path);
    bytes
}
