//! The paper's experiment end to end (issue 6): simulate the crossroad, detect with the
//! pretrained model, make perfect and EDFL labels on every n-th frame of the FL phase, run
//! federated fine-tuning with each, detect the test frames with all models, fuse, and score
//! the eight schemes of the paper's figure per vehicle, pooled, and per bin. Optionally the
//! robustness figures: a poisoned client and a pose-noise sweep.
//!
//! Phases and threads: the simulator runs on its own thread and feeds frames through a
//! bounded channel while `threads` workers detect (one job per model × vehicle); the FL runs
//! are independent and go on `threads` workers, one run each.

pub mod compare;
pub mod data;
pub mod fl;
pub mod jackknife;
pub mod labels;
pub mod ladder;
pub mod plot;
pub mod replay;
pub mod report;
pub mod scheme;
pub mod score;

use anyhow::{Context, bail};
use data::{DetectorPool, TestFrame, TrainFrame, ego_boxes, scan_frame};
use fl::{FlContext, FlOutcome, FlSpec, Poison, Relabeller, RoundLabels};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use invs_dataset::VehicleFrameMeta;
use invs_fusion::{Fuser, Method};
use invs_geometry::{Box3d, Detection};
use invs_learning::{Aggregator, KdRelabel, ValidationConfig};
use invs_perception::Detector;
use invs_perception::decode::DecodeParams;
use invs_scenario::Config;
use invs_sim::World;
use invs_sim::noise::PoseNoise;
use report::{
    FlReport, NoiseSweep, PoisonResult, Results, Robustness, RunInfo, SchemeEntry, Timings,
};
use scheme::{Fusion, Scheme};
use score::SchemeScore;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// Noise stream of the robustness sweep's extra pose error.
const POSE_SWEEP_STREAM: u64 = 0x0915_E5EE_D000;

/// What to run beyond the core experiment.
#[derive(Debug, Clone)]
pub struct Options {
    /// Also the poisoned-client runs and the pose-noise sweep.
    pub robustness: bool,
    /// σ of the sweep, applied as metres to x and y and as degrees to yaw.
    pub noise_sigmas: Vec<f64>,
    /// 0-based vehicle that uploads the poisoned model.
    pub poison_vehicle: usize,
    /// Worker threads for detection and for FL runs.
    pub threads: usize,
    /// Shown in results (the file the config came from).
    pub config_path: String,
    /// Markdown put into results.md under "Choices made on validation".
    pub notes: Option<String>,
    /// The ladder's extra rungs: centralised fine-tuning and the oracle (`--no-ladder`: off;
    /// the ladder then shows source, EDFL and perfect FL only).
    pub ladder: bool,
    /// Where to write every trained model (`<scheme>.safetensors`: each FL run's global model,
    /// and `centralised.safetensors`), to inspect them with `train --eval-only`; none when unset.
    pub save_models: Option<std::path::PathBuf>,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            robustness: false,
            noise_sigmas: vec![0.0, 0.2, 0.4, 0.6],
            poison_vehicle: 0,
            threads: 2,
            config_path: String::new(),
            notes: None,
            ladder: true,
            save_models: None,
        }
    }
}

fn bar(mp: &MultiProgress, len: u64, what: &str) -> ProgressBar {
    let pb = mp.add(ProgressBar::new(len));
    pb.set_style(
        ProgressStyle::with_template(&format!(
            "{what:>22} [{{bar:30}}] {{pos}}/{{len}} {{msg}} ({{elapsed}}<{{eta}})"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    pb
}

type FrameData = (u32, Vec<Vec<[f32; 4]>>, Vec<VehicleFrameMeta>, Vec<Box3d>);

/// Steps `world` up to (not including) frame `until`; every frame `wanted` is scanned on the
/// simulator thread and detected by `pool` here; `sink` gets it with its detections.
fn stream(
    world: &mut World,
    until: u32,
    wanted: impl Fn(u32) -> bool + Send,
    pool: &mut DetectorPool,
    pb: &ProgressBar,
    mut sink: impl FnMut(FrameData, Vec<Vec<Vec<Detection>>>),
) -> anyhow::Result<()> {
    let (tx, rx) = crossbeam::channel::bounded::<FrameData>(2);
    std::thread::scope(|s| {
        let sim = s.spawn(move || {
            while world.frame() < until {
                let f = world.frame();
                if wanted(f) {
                    let (clouds, metas) = scan_frame(world);
                    let ego = ego_boxes(world, &metas);
                    if tx.send((f, clouds, metas, ego)).is_err() {
                        break; // the consumer stopped (error)
                    }
                }
                world.step();
            }
        });
        let mut result = Ok(());
        for fd in rx.iter() {
            match pool.detect(&fd.1) {
                Ok(dets) => sink(fd, dets),
                Err(e) => {
                    result = Err(e);
                    break;
                }
            }
            pb.inc(1);
        }
        drop(rx);
        sim.join()
            .map_err(|_| anyhow::anyhow!("the simulator thread panicked"))?;
        result
    })
}

/// The ladder's centralised rung, trained beside the FL runs.
struct CentralisedJob<'a> {
    /// Every vehicle's perfect-FL samples, pooled.
    samples: Vec<&'a invs_perception::dataset::Sample>,
    epochs: u32,
    lr: f32,
}

type Centralised = (invs_perception::Network, ladder::CentralisedReport);

/// Runs `specs` (and the centralised fine-tuning, first: it is the longest) on `threads`
/// workers; FL results in spec order.
fn run_fl_all(
    specs: &[FlSpec],
    ctx: &FlContext<'_>,
    threads: usize,
    mp: &MultiProgress,
    centralised: Option<&CentralisedJob<'_>>,
) -> anyhow::Result<(Vec<FlOutcome>, Option<Centralised>)> {
    let central_bar = centralised.map(|c| {
        let per_epoch = c
            .samples
            .len()
            .div_ceil(ctx.train.batch_size.max(1) as usize) as u64;
        bar(mp, per_epoch * c.epochs as u64, "centralised")
    });
    let central_slot: std::sync::Mutex<Option<anyhow::Result<Centralised>>> =
        std::sync::Mutex::new(None);
    let bars: Vec<ProgressBar> = specs
        .iter()
        .map(|s| {
            let steps: u64 = (0..s.samples.len())
                .map(|k| fl::client_steps(s, k, ctx))
                .sum();
            bar(mp, steps, &format!("FL {}", s.name))
        })
        .collect();
    let next = AtomicUsize::new(0);
    let slots: Vec<std::sync::Mutex<Option<anyhow::Result<FlOutcome>>>> =
        specs.iter().map(|_| std::sync::Mutex::new(None)).collect();
    let first = usize::from(centralised.is_some());
    let jobs = specs.len() + first;
    std::thread::scope(|s| {
        for _ in 0..threads.clamp(1, jobs.max(1)) {
            s.spawn(|| {
                loop {
                    let j = next.fetch_add(1, Ordering::Relaxed);
                    if j >= jobs {
                        break;
                    }
                    if let (Some(c), Some(pb), 0, 1) = (centralised, &central_bar, j, first) {
                        pb.set_message(format!("{} epochs", c.epochs));
                        let r = ladder::fine_tune_centralised(
                            ctx.pretrained,
                            ctx.network_config,
                            ctx.train,
                            &c.samples,
                            c.epochs,
                            c.lr,
                            |_| pb.inc(1),
                        )
                        .context("centralised fine-tuning");
                        pb.finish_with_message("done");
                        if let Ok(mut slot) = central_slot.lock() {
                            *slot = Some(r);
                        }
                        continue;
                    }
                    let i = j - first;
                    let r = fl::run_fl(&specs[i], ctx, &bars[i]);
                    bars[i].finish_with_message("done");
                    if let Ok(mut slot) = slots[i].lock() {
                        *slot = Some(r);
                    }
                }
            });
        }
    });
    let outcomes = slots
        .into_iter()
        .zip(specs)
        .map(|(m, s)| {
            m.into_inner()
                .ok()
                .flatten()
                .unwrap_or_else(|| Err(anyhow::anyhow!("FL run {} did not finish", s.name)))
                .with_context(|| format!("FL run {}", s.name))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let central = match centralised {
        None => None,
        Some(_) => Some(
            central_slot
                .into_inner()
                .ok()
                .flatten()
                .unwrap_or_else(|| {
                    Err(anyhow::anyhow!(
                        "the centralised fine-tuning did not finish"
                    ))
                })?,
        ),
    };
    Ok((outcomes, central))
}

/// Writes each FL run's global model and the centralised one into `dir` (`--save-models`).
fn save_models(
    dir: &std::path::Path,
    outcomes: &[FlOutcome],
    centralised: Option<&invs_perception::Network>,
    ncfg: &invs_perception::NetworkConfig,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let named = outcomes
        .iter()
        .map(|o| (o.name.as_str(), &o.network))
        .chain(centralised.map(|n| ("centralised", n)));
    for (name, net) in named {
        let path = dir.join(format!("{name}.safetensors"));
        invs_perception::detector::save_network(&path, net, ncfg, &[], Default::default())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn entry(s: &SchemeScore) -> BTreeMap<String, SchemeEntry> {
    let mut m = BTreeMap::new();
    for (k, ap) in s.per_vehicle.iter().enumerate() {
        m.insert((k + 1).to_string(), SchemeEntry::plain(*ap));
    }
    m.insert("all".to_string(), SchemeEntry::with_bins(s.all, &s.bins));
    m
}

/// Runs the experiment described by `cfg`.
// Long by design: the five phases in order, each a call or a short commented block; what stays
// here is the hand-over of the world, detector pools, frames and timings from one to the next.
pub fn run(cfg: &Config, opts: &Options, mp: &MultiProgress) -> anyhow::Result<Results> {
    let t_all = Instant::now();
    let lcfg = &cfg.learning;
    let frames = cfg.scenario.frames;
    let train_end = lcfg.train_frames_end;
    let k_n = cfg.traffic.intelligent_vehicles as usize;
    if train_end >= frames {
        bail!(
            "learning.train_frames_end = {train_end} leaves no test frames (scenario.frames = {frames})"
        );
    }
    if opts.robustness && opts.poison_vehicle >= k_n {
        bail!(
            "--poison-vehicle {} is not one of the {k_n} intelligent vehicles",
            opts.poison_vehicle + 1
        );
    }
    let threads = opts.threads.max(1);
    let decode = DecodeParams::from_config(&cfg.detector);
    let pretrained = load_pretrained(cfg, decode)?;
    let ncfg = pretrained.network_config.clone();
    let (oracle, oracle_absent) = load_oracle(lcfg, opts, decode)?;
    let rule = cfg.map_rule();
    let mut timings = Timings::default();

    // The replayed pretraining frames first (none when replay is off), so that a bad
    // `replay_config` fails at once.
    let t = Instant::now();
    let pb = bar(mp, 0, "replayed frames");
    let replay = replay::replay_shares(lcfg, k_n, |_, last| {
        pb.set_length(last as u64 + 1);
        pb.inc(1);
    })?;
    pb.finish_and_clear();
    timings.replay_s = t.elapsed().as_secs_f64();

    // Phases 1 and 2: the FL/KD frames with the pretrained detector, and their labels.
    let (mut world, train_frames, sets) =
        train_labels(cfg, &pretrained, decode, threads, &mut timings, mp)?;
    let label_report = sets.report.clone();
    tracing::info!(?label_report, "labels");
    // Relabelling keeps the training frames' clouds for g to detect on; otherwise they go.
    let relabel = (lcfg.kd_relabel == KdRelabel::EveryRound)
        .then(|| relabeller(train_frames, replay.clone(), cfg, &ncfg, decode));

    // Phase 3: federated learning, each client on its labels and its replayed share.
    let t = Instant::now();
    let perfect = Arc::new(replay::with_replay(sets.perfect, replay.clone()));
    let edfl = Arc::new(replay::with_replay(sets.edfl, replay));
    let specs = fl_specs(lcfg, opts, &perfect, &edfl, relabel.as_ref());
    let ctx = FlContext {
        pretrained: &pretrained.net,
        network_config: &ncfg,
        train: &cfg.detector.train,
        learning: lcfg,
    };
    let central_job = (opts.ladder && lcfg.centralised_epochs > 0).then(|| CentralisedJob {
        samples: perfect.iter().flatten().collect(),
        epochs: lcfg.centralised_epochs,
        lr: lcfg.lr,
    });
    let centralised_absent = if !opts.ladder {
        Some("skipped: --no-ladder".to_string())
    } else if lcfg.centralised_epochs == 0 {
        Some("learning.centralised_epochs = 0".to_string())
    } else {
        None
    };
    let (outcomes, centralised) = run_fl_all(&specs, &ctx, threads, mp, central_job.as_ref())?;
    drop(central_job);
    drop(perfect);
    drop(edfl);
    timings.fl_s = t.elapsed().as_secs_f64();
    if let Some(dir) = &opts.save_models {
        save_models(dir, &outcomes, centralised.as_ref().map(|c| &c.0), &ncfg)?;
    }

    // Phase 4: the test frames, every model.
    let t = Instant::now();
    let mut nets = vec![(&pretrained.net, &ncfg)];
    nets.extend(outcomes.iter().map(|o| (&o.network, &ncfg)));
    // The ladder's models after every other: the indices of the schemes stay as they were.
    let central_model = centralised.as_ref().map(|(net, _)| {
        nets.push((net, &ncfg));
        nets.len() - 1
    });
    let oracle_model = oracle.as_ref().map(|d| {
        nets.push((&d.net, &d.network_config));
        nets.len() - 1
    });
    let pool = DetectorPool::with_configs(&nets, decode, threads, cfg.lidar.mount_height_m as f32);
    let mut test = detect_test_frames(&mut world, frames, pool, mp)?;
    timings.test_frames_s = t.elapsed().as_secs_f64();

    // Phase 5: scores. Model indices: 0 pretrained, 1 perfect FL, 2 EDFL, then robustness.
    let t = Instant::now();
    let mut fuser = Fuser::new(&cfg.fusion)?;
    let SchemeScores {
        scores,
        schemes,
        jackknife,
    } = score_schemes(&test, k_n, &mut fuser, &rule);

    let fusion_diag = score::fusion_diagnostics(&test, 0, &mut fuser);
    let extra = fusion_on_perfect_fl(&test, k_n, &mut fuser, &rule);
    let (detector_own_visible, detector_recall_by_kind) =
        detector_own_visible(&test, k_n, &rule, oracle_model);
    let robustness = if opts.robustness {
        Some(robustness(
            cfg, opts, &scores, &outcomes, &specs, &test, &mut fuser, &rule,
        )?)
    } else {
        None
    };
    let ceiling = ceiling(&mut test, k_n, &mut fuser, &rule);
    let pb = bar(mp, 5, "ladder");
    let mut rung = |m: usize| {
        let r = ladder::RungScores::of(&test, m, k_n, &mut fuser, &rule);
        pb.inc(1);
        r
    };
    let (source, perfect_rung, edfl_rung) = (
        rung(scheme::Model::Pretrained.index()),
        rung(scheme::Model::PerfectFl.index()),
        rung(scheme::Model::Edfl.index()),
    );
    let central_rung = central_model.map(&mut rung);
    let oracle_rung = oracle_model.map(&mut rung);
    pb.finish_and_clear();
    let ladder = ladder::Ladder {
        centralised_training: centralised.map(|(_, r)| r),
        centralised_absent,
        oracle_absent,
        oracle_weights: oracle_rung
            .and(lcfg.oracle_weights.as_ref())
            .map(|p| p.display().to_string()),
        ..ladder::Ladder::new(source, edfl_rung, perfect_rung, central_rung, oracle_rung)
    };
    tracing::info!(closed_gap = ?ladder.closed_gap, fl_efficiency = ?ladder.fl_efficiency, "ladder");
    timings.score_s = t.elapsed().as_secs_f64();
    timings.total_s = t_all.elapsed().as_secs_f64();

    let fl = outcomes
        .iter()
        .map(|o| (o.name.clone(), FlReport::from(o)))
        .collect();
    Ok(Results {
        schemes,
        run: RunInfo::new(
            cfg,
            opts,
            pretrained.net.num_parameters(),
            label_report.frames_per_vehicle as usize,
            &test,
            timings,
        ),
        labels: label_report,
        fusion_diagnostics: fusion_diag,
        fusion_on_perfect_fl: extra,
        ceiling: Some(ceiling),
        detector_own_visible,
        detector_recall_by_kind,
        jackknife,
        fl,
        robustness,
        ladder: Some(ladder),
    })
}

/// `dets[k]`: one model's detections on every vehicle's cloud of one frame.
type FrameDetections = Vec<Vec<Detection>>;

/// Phase 1: the training frames of the FL/KD phase and w⁰'s detections on them
/// (`dets[i][k]`: frame i, vehicle k).
/// Phase 1, the FL/KD frames detected by `pretrained`, and phase 2, their label sets; returns
/// the world at the first frame after them.
fn train_labels(
    cfg: &Config,
    pretrained: &Detector,
    decode: DecodeParams,
    threads: usize,
    timings: &mut Timings,
    mp: &MultiProgress,
) -> anyhow::Result<(World, Vec<TrainFrame>, labels::LabelSets)> {
    let lcfg = &cfg.learning;
    let t = Instant::now();
    let mut world = World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar)
        .context("building the simulated world")?;
    let n_train = (0..lcfg.train_frames_end)
        .filter(|&f| lcfg.is_training_frame(f))
        .count();
    let pool = DetectorPool::new(
        &[&pretrained.net],
        &pretrained.network_config,
        decode,
        threads,
        cfg.lidar.mount_height_m as f32,
    );
    let (train_frames, train_dets) = detect_train_frames(&mut world, lcfg, pool, n_train, mp)?;
    timings.train_frames_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let sets = labels::build(
        &train_frames,
        &train_dets,
        lcfg,
        &cfg.fusion,
        &cfg.lidar,
        labels::Sets::Both,
    )?;
    timings.labels_s = t.elapsed().as_secs_f64();
    Ok((world, train_frames, sets))
}

/// w⁰, the detector of `[detector] weights`.
fn load_pretrained(cfg: &Config, decode: DecodeParams) -> anyhow::Result<Detector> {
    Detector::from_weights(&cfg.detector.weights, decode).with_context(|| {
        format!(
            "loading the pretrained detector {}",
            cfg.detector.weights.display()
        )
    })
}

/// Phases 1 and 2 alone (`experiment --labels-only`): what a label rule gives against the
/// perfect labels, in a minute instead of the FL runs' ten; the report and every perfect
/// label's pair.
pub fn labels_only(
    cfg: &Config,
    opts: &Options,
    mp: &MultiProgress,
) -> anyhow::Result<(labels::LabelReport, Vec<labels::LabelPair>)> {
    let decode = DecodeParams::from_config(&cfg.detector);
    let pretrained = load_pretrained(cfg, decode)?;
    let mut timings = Timings::default();
    let (_, _, sets) = train_labels(
        cfg,
        &pretrained,
        decode,
        opts.threads.max(1),
        &mut timings,
        mp,
    )?;
    Ok((sets.report, sets.pairs))
}

fn detect_train_frames(
    world: &mut World,
    lcfg: &invs_learning::LearningConfig,
    mut pool: DetectorPool,
    n_train: usize,
    mp: &MultiProgress,
) -> anyhow::Result<(Vec<TrainFrame>, Vec<FrameDetections>)> {
    let pb = bar(mp, n_train as u64, "train frames");
    let mut train_frames: Vec<TrainFrame> = Vec::with_capacity(n_train);
    let mut train_dets: Vec<FrameDetections> = Vec::with_capacity(n_train);
    stream(
        world,
        lcfg.train_frames_end,
        |f| lcfg.is_training_frame(f),
        &mut pool,
        &pb,
        |(frame, clouds, metas, _), mut dets| {
            train_frames.push(TrainFrame {
                frame,
                clouds,
                metas,
            });
            train_dets.push(dets.swap_remove(0));
        },
    )?;
    pb.finish_and_clear();
    Ok((train_frames, train_dets))
}

/// Phase 4: every model on every test frame (from the world's current frame to `until`);
/// the clouds are dropped once detected.
fn detect_test_frames(
    world: &mut World,
    until: u32,
    mut pool: DetectorPool,
    mp: &MultiProgress,
) -> anyhow::Result<Vec<TestFrame>> {
    let n = until.saturating_sub(world.frame()) as usize;
    let pb = bar(mp, n as u64, "test frames");
    let mut test: Vec<TestFrame> = Vec::with_capacity(n);
    stream(
        world,
        until,
        |_| true,
        &mut pool,
        &pb,
        |(frame, _clouds, metas, ego), dets| {
            let dense = invs_eval::frame_is_dense(&metas);
            test.push(TestFrame {
                frame,
                metas,
                ego,
                dense,
                dets,
            });
        },
    )?;
    pb.finish_and_clear();
    Ok(test)
}

/// Not in the paper's figure: the fusion baselines on the perfect-FL maps, to see whether the
/// ranking of the fusion methods depends on how good the local maps are.
fn fusion_on_perfect_fl(
    test: &[TestFrame],
    k_n: usize,
    fuser: &mut Fuser,
    rule: &invs_eval::MapRule,
) -> BTreeMap<String, invs_eval::ApPair> {
    let reported = |t: &TestFrame, k: usize| t.metas[k].reported_world_from_vehicle;
    let perfect = scheme::Model::PerfectFl.index();
    let mut extra = BTreeMap::new();
    for s in Scheme::FUSION_METHODS {
        if let Fusion::Method(method) = s.fusion() {
            let frames = score::fused_frames(test, perfect, method, fuser, reported, rule);
            extra.insert(s.on_perfect_fl_key(), score::score(&frames, k_n, false).all);
        }
    }
    extra
}

/// Each model's detector alone on what its own LiDAR sees: the AP of w⁰, perfect FL and EDFL,
/// and the recall by body type of those and of the oracle (`oracle_model`, when loaded).
fn detector_own_visible(
    test: &[TestFrame],
    k_n: usize,
    rule: &invs_eval::MapRule,
    oracle_model: Option<usize>,
) -> (BTreeMap<String, invs_eval::ApPair>, score::RecallByModel) {
    let mut ap = BTreeMap::new();
    let mut by_kind = BTreeMap::new();
    // (name, model index, whether its AP is reported: the oracle's is the ladder's).
    let models = [
        ("pretrained", scheme::Model::Pretrained.index(), true),
        ("perfect_fl", scheme::Model::PerfectFl.index(), true),
        ("edfl", scheme::Model::Edfl.index(), true),
    ];
    for (name, m, with_ap) in models
        .into_iter()
        .chain(oracle_model.map(|m| ("oracle", m, false)))
    {
        let frames = score::own_visible_frames(test, m, rule);
        if with_ap {
            ap.insert(name.to_string(), score::score(&frames, k_n, false).all);
        }
        by_kind.insert(name.to_string(), score::recall_by_kind(test, &frames));
    }
    (ap, by_kind)
}

/// The FL runs: perfect FL and EDFL, and with `--robustness` the poisoned-client runs (on
/// EDFL's labels).
fn fl_specs(
    lcfg: &invs_learning::LearningConfig,
    opts: &Options,
    perfect: &Arc<Vec<Vec<invs_perception::dataset::Sample>>>,
    edfl: &Arc<Vec<Vec<invs_perception::dataset::Sample>>>,
    relabel: Option<&Relabeller>,
) -> Vec<FlSpec> {
    let validation = lcfg.validation();
    let aggregator = lcfg.aggregator();
    let mut specs = vec![
        FlSpec {
            name: "perfect_fl".into(),
            samples: Arc::clone(perfect),
            relabel: None,
            poison: None,
            aggregator,
            validation,
        },
        FlSpec {
            name: "edfl".into(),
            samples: Arc::clone(edfl),
            relabel: relabel.cloned(),
            poison: None,
            aggregator,
            validation,
        },
    ];
    if opts.robustness {
        let pv = opts.poison_vehicle;
        specs.push(FlSpec {
            name: "edfl_poison_nan".into(),
            samples: Arc::clone(edfl),
            relabel: relabel.cloned(),
            poison: Some((pv, Poison::Nan)),
            aggregator,
            validation,
        });
        specs.push(FlSpec {
            name: "edfl_poison_x100".into(),
            samples: Arc::clone(edfl),
            relabel: relabel.cloned(),
            poison: Some((pv, Poison::Scale(100.0))),
            aggregator,
            validation,
        });
        // No norm bound at all: only the coordinate median stands between ×100 and g.
        specs.push(FlSpec {
            name: "edfl_poison_x100_median".into(),
            samples: Arc::clone(edfl),
            relabel: relabel.cloned(),
            poison: Some((pv, Poison::Scale(100.0))),
            aggregator: Aggregator::Median,
            validation: ValidationConfig {
                max_update_norm: f32::MAX,
                max_update_norm_ratio: 0.0,
            },
        });
    }
    specs
}

/// What [`score_schemes`] gives.
struct SchemeScores {
    scores: Vec<(Scheme, SchemeScore)>,
    /// results.json's `schemes`: scheme → vehicle ("1"…, "all") → entry.
    schemes: BTreeMap<String, BTreeMap<String, SchemeEntry>>,
    jackknife: Option<jackknife::Jackknife>,
}

/// The schemes of the paper's figure, scored on the test frames (pooled, per vehicle, per
/// bin), with the matches the jackknife resamples.
fn score_schemes(
    test: &[TestFrame],
    k_n: usize,
    fuser: &mut Fuser,
    rule: &invs_eval::MapRule,
) -> SchemeScores {
    let reported = |t: &TestFrame, k: usize| t.metas[k].reported_world_from_vehicle;
    let mut matches = Vec::with_capacity(Scheme::ALL.len());
    let mut scheme_score = |s: Scheme| {
        let model = s.model().index();
        let frames = match s.fusion() {
            Fusion::None => score::own_frames(test, model, rule),
            Fusion::Method(m) => score::fused_frames(test, model, m, fuser, reported, rule),
        };
        matches.push(jackknife::SchemeMatches::new(s, &frames, score::IOU));
        score::score(&frames, k_n, true)
    };
    let scores: Vec<(Scheme, SchemeScore)> =
        Scheme::ALL.iter().map(|&s| (s, scheme_score(s))).collect();
    let jackknife = jackknife::run(&matches, test.len(), k_n);
    drop(matches);
    let mut schemes = BTreeMap::new();
    for (s, sc) in &scores {
        for (b, ap) in invs_eval::Bin::BREAKDOWN.iter().zip(&sc.bins) {
            tracing::debug!(scheme = s.key(), bin = b.name(), ?ap, "bin");
        }
        schemes.insert(s.key().to_string(), entry(sc));
    }

    SchemeScores {
        scores,
        schemes,
        jackknife,
    }
}

/// EDFL's labels made anew from the current g (`kd_relabel = "every_round"`): g detects every
/// training frame of every vehicle, the edge fuses the maps, KD distils them — the same steps
/// as the first labels from w⁰, on the same frames.
fn relabeller(
    frames: Vec<TrainFrame>,
    replayed: Vec<Vec<invs_perception::dataset::Sample>>,
    cfg: &Config,
    ncfg: &invs_perception::NetworkConfig,
    decode: DecodeParams,
) -> Relabeller {
    let (lcfg, fcfg, ncfg) = (cfg.learning.clone(), cfg.fusion.clone(), ncfg.clone());
    let lidar = cfg.lidar.clone();
    let sensor_height_m = lidar.mount_height_m as f32;
    Relabeller(Arc::new(move |g: &invs_perception::Network| {
        let t = Instant::now();
        // One thread: the FL runs beside this one have the others.
        let mut pool = DetectorPool::new(&[g], &ncfg, decode, 1, sensor_height_m);
        let dets = frames
            .iter()
            .map(|f| pool.detect(&f.clouds).map(|mut d| d.swap_remove(0)))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let sets = labels::build(&frames, &dets, &lcfg, &fcfg, &lidar, labels::Sets::EdflOnly)?;
        let r = &sets.report;
        let quality = RoundLabels {
            labels: r.edfl_labels,
            precision_07: r.edfl_label_precision_07,
            precision_3d_07: r.edfl_label_precision_3d_07,
            recall_07: r.edfl_label_recall_07,
            recall_3d_07: r.edfl_label_recall_3d_07,
            seconds: t.elapsed().as_secs_f64(),
        };
        Ok((replay::with_replay(sets.edfl, replayed.clone()), quality))
    }))
}

/// The ladder's oracle detector, or why it is absent: `--no-ladder`, no
/// `learning.oracle_weights`, or no such file. A file that exists but does not load is an error.
fn load_oracle(
    lcfg: &invs_learning::LearningConfig,
    opts: &Options,
    decode: DecodeParams,
) -> anyhow::Result<(Option<Detector>, Option<String>)> {
    if !opts.ladder {
        return Ok((None, Some("skipped: --no-ladder".into())));
    }
    let Some(path) = &lcfg.oracle_weights else {
        return Ok((None, Some("no learning.oracle_weights".into())));
    };
    if !path.exists() {
        tracing::warn!(path = %path.display(), "the ladder's oracle weights are missing");
        return Ok((
            None,
            Some(format!(
                "learning.oracle_weights = {}: no such file",
                path.display()
            )),
        ));
    }
    let d = Detector::from_weights(path, decode).with_context(|| {
        format!(
            "loading the ladder's oracle learning.oracle_weights = {}",
            path.display()
        )
    })?;
    Ok((Some(d), None))
}

/// What these definitions allow at best: an oracle detector that finds every object with at
/// least [`invs_dataset::MIN_POINTS_SEEN`] points of the vehicle's own cloud in its region, box
/// exact, score 1, scored as a vehicle's own map and as the three-stage fused map. Truth for
/// vehicle k is what *any* intelligent vehicle sees in k's region, so the own map cannot reach
/// 100, and neither can the fused map where the only vehicles that see an object have it
/// outside their own region. Appends the oracle as the last model of `test`.
fn ceiling(
    test: &mut [TestFrame],
    k_n: usize,
    fuser: &mut Fuser,
    rule: &invs_eval::MapRule,
) -> report::Ceiling {
    for t in test.iter_mut() {
        let oracle = t
            .metas
            .iter()
            .map(|m| {
                m.objects
                    .iter()
                    .filter(|o| o.points >= invs_dataset::MIN_POINTS_SEEN)
                    .map(|o| Detection::new(o.vehicle_box, 1.0))
                    .collect()
            })
            .collect();
        t.dets.push(oracle);
    }
    let model = test.first().map_or(0, |t| t.dets.len() - 1);
    let reported = |t: &TestFrame, k: usize| t.metas[k].reported_world_from_vehicle;
    let own = score::own_frames(test, model, rule);
    let fused = score::fused_frames(test, model, Method::ThreeStage, fuser, reported, rule);
    report::Ceiling {
        own: score::score(&own, k_n, false).all,
        three_stage: score::score(&fused, k_n, false).all,
    }
}

/// The robustness figures: the poisoned-client runs and the pose-noise sweep, scored as the
/// clean schemes are.
#[allow(clippy::too_many_arguments)]
fn robustness(
    cfg: &Config,
    opts: &Options,
    scores: &[(Scheme, SchemeScore)],
    outcomes: &[FlOutcome],
    specs: &[FlSpec],
    test: &[TestFrame],
    fuser: &mut Fuser,
    rule: &invs_eval::MapRule,
) -> anyhow::Result<Robustness> {
    let k_n = cfg.traffic.intelligent_vehicles as usize;
    let reported = |t: &TestFrame, k: usize| t.metas[k].reported_world_from_vehicle;
    let all_of = |want: Scheme| {
        scores
            .iter()
            .find(|(s, _)| *s == want)
            .map(|(_, sc)| sc.all)
            .expect("every scheme is scored")
    };
    let clean_own = all_of(Scheme::Edfl);
    let clean_fused = all_of(Scheme::EdflFusion);
    let mut poison = Vec::new();
    for (i, o) in outcomes.iter().enumerate().skip(2) {
        let m = i + 1;
        let own_all = score::score(&score::own_frames(test, m, rule), k_n, false).all;
        let fused_all = score::score(
            &score::fused_frames(test, m, Method::ThreeStage, fuser, reported, rule),
            k_n,
            false,
        )
        .all;
        poison.push(PoisonResult::new(
            &specs[i],
            o,
            own_all,
            fused_all,
            clean_own,
            clean_fused,
        ));
    }
    let mut methods: BTreeMap<String, Vec<score::ApPair>> = BTreeMap::new();
    let seed = cfg.scenario.seed;
    for &sigma in &opts.noise_sigmas {
        // Extra noise on top of the reported pose, on a stream of its own.
        let noise = PoseNoise::new(sigma, sigma, POSE_SWEEP_STREAM)
            .with_context(|| format!("pose-noise σ {sigma}"))?;
        let noisy = |t: &TestFrame, k: usize| {
            noise.apply(&t.metas[k].reported_world_from_vehicle, seed, t.frame, k)
        };
        for s in Scheme::FUSION_METHODS {
            if let Fusion::Method(method) = s.fusion() {
                let model = s.model().index();
                let frames = score::fused_frames(test, model, method, fuser, noisy, rule);
                methods
                    .entry(s.key().to_string())
                    .or_default()
                    .push(score::score(&frames, k_n, false).all);
            }
        }
    }
    Ok(Robustness {
        poison_vehicle: opts.poison_vehicle as u32 + 1,
        poison,
        noise: NoiseSweep {
            sigmas: opts.noise_sigmas.clone(),
            methods,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn oracle_of(path: Option<&str>, ladder: bool) -> anyhow::Result<Option<String>> {
        let lcfg = invs_learning::LearningConfig {
            oracle_weights: path.map(Into::into),
            ..Default::default()
        };
        let opts = Options {
            ladder,
            ..Options::default()
        };
        let decode = DecodeParams::from_config(&Default::default());
        let (d, why) = load_oracle(&lcfg, &opts, decode)?;
        assert_eq!(d.is_some(), why.is_none());
        Ok(why)
    }

    #[test]
    fn a_missing_oracle_is_absent_and_a_broken_one_an_error() {
        assert_eq!(
            oracle_of(None, true).unwrap().as_deref(),
            Some("no learning.oracle_weights")
        );
        let why = oracle_of(Some("/no/such/oracle.safetensors"), true).unwrap();
        assert!(why.unwrap().contains("no such file"));
        assert_eq!(
            oracle_of(Some("/no/such/oracle.safetensors"), false)
                .unwrap()
                .as_deref(),
            Some("skipped: --no-ladder")
        );
        let bad = std::env::temp_dir().join(format!("invs_bad_oracle_{}", std::process::id()));
        std::fs::write(&bad, b"not a safetensors file").unwrap();
        let e = oracle_of(bad.to_str(), true).unwrap_err();
        assert!(
            format!("{e:#}").contains("learning.oracle_weights"),
            "{e:#}"
        );
        std::fs::remove_file(&bad).unwrap();
    }
}
