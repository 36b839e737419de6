//! Network-level tests: whole-network gradients vs central finite differences
//! (f64), determinism, weight copies, output geometry and parameter layout.

use invs_config::Validate;
use invs_perception::network::{HEAD_CHANNELS, HEATMAP_PRIOR_BIAS, Network, NetworkConfig};
use invs_perception::voxel::{VoxelConfig, synthetic};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A small region and narrow layers so finite differences stay fast.
fn small_cfg(stage_kernel: u32) -> NetworkConfig {
    NetworkConfig {
        voxel: VoxelConfig {
            range_min_m: [4.0, -4.0, -3.0],
            range_max_m: [14.0, 4.0, 1.0],
            voxel_size_m: [0.2, 0.2, 0.4],
            max_voxels: 5000,
        },
        stage_channels: [4, 5, 6],
        stage_kernel,
        stage_subm: [1, 1, 1],
        bev_channels: 6,
        bev_dilate: 1,
        bev_subm: 2,
        heading: Default::default(),
        iou_head: false,
    }
}

fn points_in_small_region() -> Vec<[f32; 4]> {
    let (pts, _) = synthetic::scan(5, 14);
    let pts: Vec<_> = pts
        .into_iter()
        .filter(|p| p[0] > 4.0 && p[0] < 14.0 && p[1].abs() < 4.0)
        .collect();
    assert!(
        pts.len() > 300,
        "only {} points in the test region",
        pts.len()
    );
    pts
}

fn loss(net: &mut Network<f64>, pts: &[[f32; 4]], r: &[f64]) -> f64 {
    let out = net.forward(pts);
    out.values.iter().zip(r).map(|(a, b)| a * b).sum()
}

#[test]
fn whole_network_gradients_match_finite_differences_f64() {
    for stage_kernel in [2, 3] {
        let cfg = small_cfg(stage_kernel);
        cfg.validate("detector.network").unwrap();
        let pts = points_in_small_region();
        let mut net: Network<f64> = Network::with_scalar(&cfg, 7);
        // Nudge biases positive so most units are active (more paths checked).
        for p in net
            .params_mut()
            .iter_mut()
            .filter(|p| p.name.ends_with(".bias"))
        {
            p.data.iter_mut().for_each(|b| *b += 0.05);
        }
        let n = net.forward(&pts).values.len();
        assert!(n > 0);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let r: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        net.zero_grad();
        loss(&mut net, &pts, &r);
        net.backward(&r);
        let eps = 1e-6;
        let mut checked = 0;
        let mut worst = (0.0f64, String::new());
        for pi in 0..net.params().len() {
            let len = net.params()[pi].data.len();
            // Up to 6 entries per tensor, including the largest-gradient one.
            let g = net.params()[pi].grad.clone();
            let argmax = (0..len)
                .max_by(|&a, &b| g[a].abs().total_cmp(&g[b].abs()))
                .unwrap();
            let mut idx: Vec<usize> = (0..5).map(|_| rng.random_range(0..len)).collect();
            idx.push(argmax);
            for i in idx {
                let orig = net.params()[pi].data[i];
                net.params_mut()[pi].data[i] = orig + eps;
                let lp = loss(&mut net, &pts, &r);
                net.params_mut()[pi].data[i] = orig - eps;
                let lm = loss(&mut net, &pts, &r);
                net.params_mut()[pi].data[i] = orig;
                let fd = (lp - lm) / (2.0 * eps);
                let an = g[i];
                let rel = (an - fd).abs() / an.abs().max(fd.abs()).max(1e-4);
                let name = format!(
                    "{}[{i}] (k{stage_kernel}): analytic {an:e} fd {fd:e}",
                    net.params()[pi].name
                );
                assert!(rel <= 1e-2, "{name}");
                if rel > worst.0 {
                    worst = (rel, name);
                }
                checked += 1;
            }
        }
        assert!(checked >= 6 * net.params().len());
        // The largest-gradient entries must be non-trivial, else the check is vacuous.
        let total: f64 = net
            .params()
            .iter()
            .flat_map(|p| p.grad.iter())
            .map(|g| g.abs())
            .sum();
        assert!(total > 1e-3, "gradients are all ~0");
        eprintln!(
            "k{stage_kernel}: {checked} entries, worst rel err {:e} at {}",
            worst.0, worst.1
        );
    }
}

#[test]
fn forward_is_deterministic_and_clone_copies_weights() {
    let cfg = NetworkConfig::default();
    let (pts, _) = synthetic::scan(3, 10);
    let mut a = Network::new(&cfg, 42);
    let mut b = Network::new(&cfg, 42);
    let va = a.forward(&pts).values.to_vec();
    assert_eq!(va, b.forward(&pts).values);
    let mut c = a.clone();
    assert_eq!(va, c.forward(&pts).values);
    let mut d = Network::new(&cfg, 43);
    assert_ne!(va, d.forward(&pts).values, "seed must matter");
    d.copy_weights_from(&a);
    assert_eq!(va, d.forward(&pts).values);
    // Re-running after another frame gives the same result (no stale state).
    let (other, _) = synthetic::scan(4, 10);
    a.forward(&other);
    assert_eq!(va, a.forward(&pts).values);
}

#[test]
fn output_contract_and_parameter_layout() {
    let cfg = NetworkConfig::default();
    let net = Network::new(&cfg, 1);
    let names: Vec<&str> = net.params().iter().map(|p| p.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "conv1.weight",
            "conv1.bias",
            "conv2.weight",
            "conv2.bias",
            "subm2_0.weight",
            "subm2_0.bias",
            "conv3.weight",
            "conv3.bias",
            "subm3_0.weight",
            "subm3_0.bias",
            "collapse.weight",
            "collapse.bias",
            "bev_dil0.weight",
            "bev_dil0.bias",
            "bev_subm0.weight",
            "bev_subm0.bias",
            "head.weight",
            "head.bias",
        ]
    );
    for p in net.params() {
        assert_eq!(
            p.data.len(),
            p.shape.iter().product::<usize>(),
            "{}",
            p.name
        );
        assert_eq!(p.grad.len(), p.data.len(), "{}", p.name);
    }
    let shape = |n: &str| {
        net.params()
            .iter()
            .find(|p| p.name == n)
            .unwrap()
            .shape
            .clone()
    };
    assert_eq!(shape("conv1.weight"), [8, 7, 16]);
    assert_eq!(shape("subm3_0.weight"), [27, 64, 64]);
    // z: 4 m / 0.2 m = 20 cells, padded to 24, three stride-2 stages → 3.
    assert_eq!(shape("collapse.weight"), [3, 64, 64]);
    assert_eq!(shape("bev_subm0.weight"), [9, 64, 64]);
    assert_eq!(shape("head.weight"), [1, 64, HEAD_CHANNELS]);
    assert_eq!(net.params().last().unwrap().data[0], HEATMAP_PRIOR_BIAS);

    let mut net = net;
    let (pts, _) = synthetic::scan(2, 12);
    let out = net.forward(&pts);
    assert_eq!(out.channels, HEAD_CHANNELS);
    assert_eq!(out.values.len(), out.cells.len() * HEAD_CHANNELS);
    assert!(out.cells.len() > 100);
    assert_eq!(out.cell_size_m, [0.8, 0.8]);
    // k2 s2 stages: cell o covers voxels 8o..8o+8 exactly → origin = region min.
    assert!(
        (out.origin_m[0] - 0.0).abs() < 1e-5 && (out.origin_m[1] + 40.0).abs() < 1e-5,
        "{:?}",
        out.origin_m
    );
    assert!(out.values.iter().all(|v| v.is_finite()));
    let cells = out.cells.to_vec();

    // The IoU-quality channel adds one output to the head and changes nothing before it.
    let iou_cfg = NetworkConfig {
        iou_head: true,
        ..NetworkConfig::default()
    };
    let mut with_iou = Network::new(&iou_cfg, 1);
    assert_eq!(
        with_iou.params().last().unwrap().shape,
        [HEAD_CHANNELS + 1],
        "head bias"
    );
    let n = net.params().len();
    assert_eq!(net.params()[..n - 2], with_iou.params()[..n - 2]);
    let out10 = with_iou.forward(&pts);
    assert_eq!(
        (out10.channels, out10.cells),
        (HEAD_CHANNELS + 1, &cells[..])
    );
    assert_eq!(out10.values.len(), cells.len() * (HEAD_CHANNELS + 1));
}

/// Every occupied BEV cell must come out of the head, at the cell that
/// `origin + index · cell_size` says contains the points.
#[test]
fn head_cells_cover_the_points() {
    for stage_kernel in [2, 3] {
        let cfg = NetworkConfig {
            stage_kernel,
            bev_dilate: 0,
            ..Default::default()
        };
        let mut net = Network::new(&cfg, 1);
        let pts = [[20.33f32, 5.71, -1.0, 0.5], [61.05, -30.2, 0.5, 0.5]];
        let out = net.forward(&pts);
        for p in pts {
            let ix = ((p[0] - out.origin_m[0]) / out.cell_size_m[0]).floor() as i32;
            let iy = ((p[1] - out.origin_m[1]) / out.cell_size_m[1]).floor() as i32;
            // k2 stages map exactly; k3 s2 p1 stages dilate, and the cell holding
            // the point must be among the active ones.
            assert!(
                out.cells.contains(&[ix, iy]),
                "k{stage_kernel}: {p:?} → cell {ix},{iy} not in {:?}",
                out.cells
            );
        }
        if stage_kernel == 2 {
            assert_eq!(out.cells.len(), 2);
        } else {
            // k3 s2 p1: cell o is centred on voxel 8o, so the origin is 3.5 voxels (0.35 m)
            // below the region's corner (docs/weights.md).
            let want = [-0.35f32, -40.35];
            assert!(
                (0..2).all(|d| (out.origin_m[d] - want[d]).abs() < 1e-4),
                "{:?}",
                out.origin_m
            );
        }
    }
}

#[test]
fn invalid_network_config_names_the_field() {
    let bad = NetworkConfig {
        stage_kernel: 4,
        ..Default::default()
    };
    assert_eq!(
        bad.validate("detector.network").unwrap_err().path,
        "detector.network.stage_kernel"
    );
    let mut bad = NetworkConfig::default();
    bad.voxel.voxel_size_m[2] = 0.02; // 200 z cells → 25 remain: too many to collapse
    let e = bad.validate("detector.network").unwrap_err();
    assert_eq!(e.path, "detector.network.voxel.voxel_size_m", "{e}");
    assert!(
        NetworkConfig::default()
            .validate("detector.network")
            .is_ok()
    );
}

#[test]
fn empty_and_out_of_region_clouds_give_no_cells() {
    let mut net = Network::new(&NetworkConfig::default(), 1);
    for pts in [
        vec![],
        vec![
            [-5.0f32, 0.0, 0.0, 1.0],
            [10.0, 50.0, 0.0, 1.0],
            [f32::NAN; 4],
        ],
    ] {
        let out = net.forward(&pts);
        assert!(out.cells.is_empty() && out.values.is_empty());
        net.backward(&[]);
        assert_eq!(net.last_voxel_stats().points_outside, pts.len());
    }
    assert!(
        net.params()
            .iter()
            .all(|p| p.grad.iter().all(|&g| g == 0.0))
    );
}

#[test]
fn stage_timings_add_up_when_enabled_and_are_zero_when_disabled() {
    let mut net = Network::new(&NetworkConfig::default(), 1);
    let (pts, _) = synthetic::scan(6, 12);
    net.forward(&pts);
    assert_eq!(*net.last_timings(), Default::default());
    net.set_timing(true);
    net.forward(&pts);
    let t = *net.last_timings();
    assert!(t.voxelize_ns > 0 && t.rulebook_ns > 0 && t.gemm_ns > 0 && t.head_ns > 0);
    // The stages cover the pass (slack for clock reads and preemption on a shared machine).
    assert!(t.stages_sum_ns() <= t.total_ns, "{t:?}");
    assert!(t.stages_sum_ns() * 2 >= t.total_ns, "{t:?}");
}
