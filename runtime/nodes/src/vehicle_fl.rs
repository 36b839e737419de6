//! A vehicle's federated-learning ports: keeps the training frames with their KD labels
//! ([`Learner`]), loads every broadcast global model g into its detector, trains E local epochs
//! on a worker thread when a round opens and uploads w_k over request-response.
//!
//! The model traffic happens while the world is paused; the 20 Hz path only copies a training
//! cloud into a buffer reserved at start-up.

use crate::NodeContext;
use crate::detector::LocalDetector;
use crate::learner::{Learner, TrainJob, TrainOutcome, TrainWorker, WorkerSetup};
use anyhow::Context;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use invs_learning::perception::{check_layout, manifest_of};
use invs_learning::{KdMode, Manifest, wire};
use invs_msgs::{MODEL_FINAL, MODEL_TRAIN_ROUND, ModelHeader, Point, UploadHeader};
use invs_transport::clock::Clock;
use invs_transport::{self as transport, Accept, my_layout_hash};
use std::sync::Arc;

/// The vehicle's learning ports (borrowed by its WaitSet, hence apart from [`VehicleFl`]).
pub struct FlPorts {
    /// Training clouds on their own deep queue: their capture never waits for the detector.
    train: transport::PointsInlet,
    model: transport::ModelInlet,
    map: Option<transport::MapInlet>,
    teacher: Option<transport::TeacherInlet>,
    _upload_svc: transport::UploadFactory,
    client: transport::UploadClient,
}

impl FlPorts {
    /// Listeners to wake the vehicle's WaitSet on.
    pub fn listeners(&self) -> Vec<&Listener<transport::IpcService>> {
        let mut v = vec![self.train.listener(), self.model.listener()];
        if let Some(m) = &self.map {
            v.push(m.listener());
        }
        if let Some(t) = &self.teacher {
            v.push(t.listener());
        }
        v
    }

    /// A global model is waiting (history of a run in progress).
    pub fn has_model(&self) -> bool {
        self.model.has_samples()
    }
}

pub struct VehicleFl {
    k: u32,
    /// 0: adopt the run id of the first broadcast (nodes started by hand).
    run_id: u64,
    pending: Option<transport::UploadPending>,
    pub learner: Learner,
    worker: Option<TrainWorker>,
    setup: Option<WorkerSetup>,
    manifest: Arc<Manifest>,
    flat: Vec<f32>,
    /// Version of the weights the detector runs (0 = pretrained; r = g after r rounds).
    pub model_version: u32,
    /// (FL session, round) of the last round this vehicle took part in.
    last_round: Option<(u64, u32)>,
    clock: Arc<dyn Clock>,
    /// This vehicle's LiDAR height: the frame of its training clouds and labels.
    sensor_height_m: f32,
}

impl VehicleFl {
    pub fn open(
        ctx: &NodeContext,
        node: &Node<transport::IpcService>,
        k: u32,
        detector: &mut dyn LocalDetector,
        nan_upload: bool,
    ) -> anyhow::Result<(FlPorts, Self)> {
        let cfg = &ctx.cfg;
        let det = detector.learned_mut().context(
            "[learning] enabled needs the learned detector (`[runtime] detector = \"learned\"`)",
        )?;
        let manifest = Arc::new(manifest_of(det.net.params()).context("detector manifest")?);
        let max_bytes = wire::encoded_len(manifest.total_len());
        let train = transport::train_points_inlet(node, k)?;
        let model = transport::model_inlet(node)?;
        let map = match cfg.learning.kd_mode {
            KdMode::Edfl => Some(transport::map_label_inlet(node)?),
            KdMode::Perfect => None,
        };
        let teacher = match cfg.learning.kd_mode {
            KdMode::Perfect => Some(transport::teacher_inlet(node, k)?),
            KdMode::Edfl => None,
        };
        let (upload_svc, client) = transport::upload_client(node, max_bytes)?;
        let learner = Learner::new(
            &cfg.learning,
            k,
            cfg.scenario.frames,
            cfg.lidar.rays().max(1),
        );
        let setup = WorkerSetup {
            vehicle: k,
            network: det.net.clone(),
            network_config: det.network_config.clone(),
            train: cfg.detector.train.clone(),
            learning: cfg.learning.clone(),
            manifest: Arc::clone(&manifest),
            nan_upload,
            // The labels are refined on the training thread, not on the 20 Hz loop.
            refiner: invs_learning::LabelRefiner::new(
                &cfg.learning,
                cfg.lidar.mount_height_m as f32,
                cfg.lidar.horizontal_center_deg,
                cfg.lidar.horizontal_fov_deg,
            ),
        };
        let ports = FlPorts {
            train,
            model,
            map,
            teacher,
            _upload_svc: upload_svc,
            client,
        };
        Ok((
            ports,
            Self {
                k,
                run_id: ctx.run_id,
                pending: None,
                learner,
                worker: None,
                setup: Some(setup),
                flat: Vec::with_capacity(manifest.total_len()),
                manifest,
                model_version: 0,
                last_round: None,
                clock: Arc::clone(&ctx.clock),
                sensor_height_m: cfg.lidar.mount_height_m as f32,
            },
        ))
    }

    /// Training, or an upload not yet answered.
    pub fn busy(&self) -> bool {
        self.pending.is_some() || self.worker.as_ref().is_some_and(|w| w.busy)
    }

    /// Handles everything that arrived: training clouds, teacher lists, maps (labels), global
    /// models, finished local training, upload acks. Call it before detecting: it is what
    /// keeps the training frames, whatever the detector's pace.
    pub fn poll(&mut self, ports: &FlPorts, detector: &mut dyn LocalDetector) {
        // The newest g is taken first and handled last: every training cloud, teacher list and
        // map was sent before the broadcast that ends the capture, so draining them after
        // taking g leaves none behind when the training set is handed over.
        let newest = ports.model.receive_newest().ok().and_then(|n| n.sample);
        let any = Accept::any_run();
        let _ = ports.train.for_each_accepted(&any, |s| {
            let h = s.user_header();
            let n = (h.count as usize).min(s.payload().len());
            self.learner.keep(h, Point::as_arrays(&s.payload()[..n]));
        });
        if let Some(t) = &ports.teacher {
            let _ = t.for_each_accepted(&any, |s| {
                self.learner.on_teacher(s.user_header(), s.payload())
            });
        }
        if let Some(m) = &ports.map {
            let _ =
                m.for_each_accepted(&any, |s| self.learner.on_map(s.user_header(), s.payload()));
        }
        if let Some(s) = newest {
            let h = *s.user_header();
            let n = (h.num_bytes as usize).min(s.payload().len());
            if let Err(e) = self.on_model(ports, &h, &s.payload()[..n], detector) {
                tracing::warn!(vehicle = self.k, "global model ignored: {e:#}");
            }
        }
        let mut done: Vec<TrainOutcome> = Vec::new();
        if let Some(w) = self.worker.as_mut() {
            while let Some(o) = w.try_result() {
                done.push(o);
            }
        }
        for o in done {
            self.on_trained(ports, o);
        }
        if let Some(p) = &self.pending {
            match p.receive() {
                Ok(Some(ack)) => {
                    let a = *ack.payload();
                    if a.accepted == 1 {
                        tracing::info!(
                            vehicle = self.k,
                            round = a.round,
                            norm = a.update_norm,
                            "upload accepted"
                        );
                    } else {
                        tracing::warn!(
                            vehicle = self.k,
                            round = a.round,
                            code = a.reject_code,
                            "upload refused by the edge"
                        );
                    }
                    self.pending = None;
                }
                Ok(None) => {}
                Err(e) => {
                    tracing::warn!(vehicle = self.k, "upload ack failed: {e:?}");
                    self.pending = None;
                }
            }
        }
    }

    fn on_model(
        &mut self,
        ports: &FlPorts,
        h: &ModelHeader,
        bytes: &[u8],
        detector: &mut dyn LocalDetector,
    ) -> anyhow::Result<()> {
        if h.layout_hash != my_layout_hash() {
            anyhow::bail!("foreign message layout");
        }
        if self.run_id == 0 {
            self.run_id = h.run_id;
        }
        if h.run_id != self.run_id {
            return Ok(()); // another run's model (history of a previous run on this prefix)
        }
        let wh = wire::decode_global_into(bytes, &self.manifest, &mut self.flat)
            .context("decoding the global model")?;
        let det = detector
            .learned_mut()
            .context("no learned detector to load g into")?;
        check_layout(&self.manifest, det.net.params())?;
        self.manifest.unflatten_into(
            &self.flat,
            det.net
                .params_mut()
                .iter_mut()
                .map(|p| p.data.as_mut_slice()),
        )?;
        if wh.round != self.model_version {
            tracing::info!(vehicle = self.k, version = wh.round, "global model loaded");
        }
        self.model_version = wh.round;

        match h.purpose {
            MODEL_TRAIN_ROUND if self.last_round != Some((h.fl_session, h.version)) => {
                self.last_round = Some((h.fl_session, h.version));
                if self.learner.is_collecting() {
                    let samples = self.learner.take_samples(self.sensor_height_m);
                    let st = self.learner.stats;
                    if st.lost_frames() > 0 || st.unlabelled_frames() > 0 {
                        tracing::warn!(
                            vehicle = self.k,
                            scheduled = st.scheduled_frames,
                            lost = st.lost_frames(),
                            unlabelled = st.unlabelled_frames(),
                            "training frames missing from the local training set"
                        );
                    }
                    tracing::info!(
                        vehicle = self.k,
                        samples = samples.len(),
                        stats = ?st,
                        "training phase over; local training set ready"
                    );
                    if !samples.is_empty()
                        && let Some(setup) = self.setup.take()
                    {
                        self.worker = Some(
                            TrainWorker::spawn(setup, samples)
                                .context("cannot start the training thread")?,
                        );
                    }
                }
                // A new round supersedes an upload the edge never answered.
                self.pending = None;
                match self.worker.as_mut() {
                    Some(w) => w.submit(TrainJob {
                        session: h.fl_session,
                        round: h.version,
                        lr: h.lr,
                        global: self.flat.clone(),
                    }),
                    None => self.send(ports, h.fl_session, h.version, 0, None)?,
                }
            }
            MODEL_FINAL => {
                // The rounds are over: the training set (~80 MB of clouds) and the worker's
                // optimiser state are not needed any more. A vehicle that joined after the
                // rounds never trained: it only drops what it collected.
                if self.learner.is_collecting() {
                    drop(self.learner.take_samples(self.sensor_height_m));
                }
                self.worker = None;
                self.setup = None;
            }
            _ => {}
        }
        Ok(())
    }

    fn on_trained(&mut self, ports: &FlPorts, o: TrainOutcome) {
        if self.last_round != Some((o.session, o.round)) {
            // Finished after the edge moved on: the upload would only be refused.
            tracing::warn!(
                vehicle = self.k,
                round = o.round,
                "local training finished too late; not uploaded"
            );
            return;
        }
        match &o.upload {
            Ok(bytes) => {
                tracing::info!(
                    vehicle = self.k,
                    round = o.round,
                    samples = o.num_samples,
                    loss = o.mean_loss,
                    train_s = o.train_s,
                    "local training done; uploading"
                );
                if let Err(e) = self.send(ports, o.session, o.round, o.num_samples, Some(bytes)) {
                    tracing::warn!(vehicle = self.k, "upload failed: {e:#}");
                }
            }
            Err(e) => {
                tracing::warn!(
                    vehicle = self.k,
                    round = o.round,
                    "local training failed: {e}"
                );
                let _ = self.send(ports, o.session, o.round, 0, None);
            }
        }
    }

    /// Uploads w_k (or declines the round with `None`).
    fn send(
        &mut self,
        ports: &FlPorts,
        session: u64,
        round: u32,
        samples: u32,
        bytes: Option<&[u8]>,
    ) -> anyhow::Result<()> {
        self.pending = None;
        let payload: &[u8] = bytes.unwrap_or(&[0]);
        let mut req = ports
            .client
            .loan_slice_uninit(payload.len())
            .map_err(|e| anyhow::anyhow!("cannot loan an upload request: {e:?}"))?;
        *req.user_header_mut() = UploadHeader {
            layout_hash: my_layout_hash(),
            run_id: self.run_id,
            fl_session: session,
            send_ns: self.clock.now_ns(),
            vehicle_id: self.k,
            round,
            num_samples: samples,
            declined: bytes.is_none() as u32,
            frames_scheduled: self.learner.stats.scheduled_frames,
            frames_kept: self.learner.stats.kept_frames,
            frames_labelled: self.learner.stats.labelled_frames,
            _reserved: 0,
        };
        let pending = req
            .write_from_slice(payload)
            .send()
            .map_err(|e| anyhow::anyhow!("cannot send the upload: {e:?}"))?;
        if bytes.is_none() {
            tracing::info!(
                vehicle = self.k,
                round,
                "no training samples; round declined"
            );
        }
        self.pending = Some(pending);
        Ok(())
    }
}
