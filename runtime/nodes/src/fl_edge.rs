//! The edge's federated rounds (paper Alg. 2) over iceoryx2, run while the world's frame clock
//! is paused: for each round the edge broadcasts g (pub-sub `[u8]`, history 1), collects the
//! vehicles' uploads w_k (request-response `[u8]`), validates each with [`FlServer`] (names
//! and shapes, finite, norm bound), answers with an ack, closes the round when every vehicle
//! answered, the live ones did, or the round timeout passed, aggregates, and publishes the
//! round's stats. After the last round it broadcasts the final g and tells the world to resume.
//!
//! In a multi-edge run (`[learning] cloud`) every `cloud_every_rounds`-th round and the last end
//! with a cloud round: the edge puts its g and the round's samples on its host's bridge
//! ([`transport::CLOUD_UPLOAD`]), which carries them to the cloud; the cloud's FedAvg over the
//! edges comes back ([`transport::CLOUD_MODEL`]) and becomes the edge's g, broadcast with version
//! [`CLOUD_VERSION_BASE`] + the cloud rounds closed, so the vehicles' lists say they ran the
//! cloud's model. No answer within `cloud_timeout_s` (a cloud or link down): the edge keeps its
//! own g and goes on.

use anyhow::Context;
use iceoryx2::prelude::*;
use invs_learning::perception::global_from_params;
use invs_learning::{FlServer, GlobalModel, LearningConfig, RejectKind, RoundStatus, wire};
use invs_msgs::{
    FL_DONE, FL_ROUND_CLOSED, FL_ROUND_OPEN, FlStatus, FrameHeader, MAX_FL_VEHICLES, MODEL_FINAL,
    MODEL_TRAIN_ROUND, ModelHeader, REJECT_DECLINED, REJECT_FOREIGN, REJECT_MALFORMED, UploadAck,
    UploadHeader,
};
use invs_transport::clock::Clock;
use invs_transport::{self as transport, Domain, my_layout_hash};
use std::sync::Arc;
use std::time::Duration;

/// `reject_code` of a [`invs_learning::RejectReason`]: 1 + its kind's index.
pub fn reject_code(kind: RejectKind) -> u32 {
    1 + RejectKind::ALL.iter().position(|k| *k == kind).unwrap_or(0) as u32
}

/// The name of a `reject_code` (report and logs).
pub fn reject_name(code: u32) -> &'static str {
    match code {
        0 => "none",
        REJECT_MALFORMED => "malformed",
        REJECT_DECLINED => "declined",
        REJECT_FOREIGN => "foreign",
        c => RejectKind::ALL
            .get(c as usize - 1)
            .map(|k| k.as_str())
            .unwrap_or("unknown"),
    }
}

/// The file [`FlEdge::persist_final`] writes in the prefix's state folder.
pub const FINAL_MODEL_FILE: &str = "edge_final_model.invm";

/// The version of a model the cloud aggregated: this plus the cloud rounds closed so far
/// (`[learning] rounds` ≤ 10 000 keeps the edges' own versions below it).
pub const CLOUD_VERSION_BASE: u32 = 100_000;
/// `ModelHeader::purpose` of the cloud exchange's models (the edge's upload, the cloud's answer).
pub const MODEL_CLOUD: u32 = 3;

/// The edge's ports to its host's bridge for the cloud rounds.
struct CloudPorts {
    up: transport::ModelOutlet,
    down: transport::ModelInlet,
    bytes: Vec<u8>,
}

pub struct FlEdge {
    cfg: LearningConfig,
    k: usize,
    pretrained: GlobalModel,
    model: transport::ModelOutlet,
    status: transport::FlStatusOutlet,
    _upload_svc: transport::UploadFactory,
    upload: transport::UploadServer,
    bytes: Vec<u8>,
    clock: Arc<dyn Clock>,
    /// Multi-edge runs only (`[learning] cloud`).
    cloud: Option<CloudPorts>,
}

/// How an FL phase ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PhaseEnd {
    Done,
    /// SIGINT/SIGTERM during the rounds.
    Terminated,
}

impl FlEdge {
    /// Opens the FL services and loads the pretrained detector as g of version 0.
    pub fn open(
        cfg: &invs_scenario::Config,
        node: &Node<transport::IpcService>,
        clock: Arc<dyn Clock>,
    ) -> anyhow::Result<Self> {
        let det = invs_perception::Detector::from_weights(
            &cfg.detector.weights,
            invs_perception::DecodeParams::from_config(&cfg.detector),
        )
        .map_err(|e| {
            anyhow::anyhow!(
                "[learning] enabled: the edge cannot load the initial global model {}: {e}",
                cfg.detector.weights.display()
            )
        })?;
        let pretrained = global_from_params(det.net.params()).context("pretrained model")?;
        let max_bytes = wire::encoded_len(pretrained.params.len());
        let (upload_svc, upload) = transport::upload_server(node)?;
        let cloud = match cfg.learning.cloud {
            true => Some(CloudPorts {
                up: transport::model_outlet_on(node, transport::CLOUD_UPLOAD, max_bytes)?,
                down: transport::model_inlet_on(node, transport::CLOUD_MODEL)?,
                bytes: Vec::with_capacity(max_bytes),
            }),
            false => None,
        };
        Ok(Self {
            cloud,
            cfg: cfg.learning.clone(),
            k: cfg.traffic.intelligent_vehicles as usize,
            model: transport::model_outlet(node, max_bytes)?,
            status: transport::fl_status_outlet(node)?,
            _upload_svc: upload_svc,
            upload,
            pretrained,
            bytes: Vec::with_capacity(max_bytes),
            clock,
        })
    }

    /// Keeps the final g of run `run_id` in `dir` (written to a temporary file, then renamed),
    /// for an edge that restarts after the rounds: it would otherwise have only the pretrained
    /// model to offer a restarted vehicle. A write error is logged, never fatal.
    pub fn persist_final(&self, dir: &std::path::Path, run_id: u64, g: &GlobalModel) {
        let write = || -> std::io::Result<()> {
            std::fs::create_dir_all(dir)?;
            let tmp = dir.join(format!("{FINAL_MODEL_FILE}.tmp"));
            let mut bytes = run_id.to_le_bytes().to_vec();
            bytes.extend(wire::encode_global(g));
            std::fs::write(&tmp, bytes)?;
            std::fs::rename(&tmp, dir.join(FINAL_MODEL_FILE))
        };
        if let Err(e) = write() {
            tracing::warn!(dir = %dir.display(), "cannot keep the final global model: {e}");
        }
    }

    /// An edge started after the rounds of run `run_id` (a restart): broadcasts the final g kept
    /// by [`FlEdge::persist_final`] and returns its version; `None` when there is none for this
    /// run (a first start, another run's file, or a file that does not decode).
    pub fn restore_final(&mut self, dir: &std::path::Path, run_id: u64) -> Option<u32> {
        let bytes = std::fs::read(dir.join(FINAL_MODEL_FILE)).ok()?;
        let (id, model) = bytes.split_at_checked(8)?;
        if u64::from_le_bytes(id.try_into().ok()?) != run_id {
            return None;
        }
        let g = match wire::decode_global(model, &self.pretrained.manifest) {
            Ok(g) => g,
            Err(e) => {
                tracing::warn!(dir = %dir.display(), "kept global model ignored: {e}");
                return None;
            }
        };
        // The model only: the FL status of the phase (its FL_DONE, its duration) was published
        // by the edge that ran it and stays the monitor's record.
        self.broadcast(&g, g.round, run_id, 0, MODEL_FINAL, 0.0);
        tracing::info!(
            version = g.round,
            "restarted after the rounds: final global model restored"
        );
        Some(g.round)
    }

    /// Hands the latest g and FL status to nodes that joined since (a restarted vehicle or world).
    pub fn offer_history(&self) {
        self.model.offer_history();
        self.status.offer_history();
    }

    /// Broadcasts `g` (its version, `g.round`, is what the vehicles run and report) for round
    /// `round` (the header's version: the round they train for, `server.global().round`).
    fn broadcast(
        &mut self,
        g: &GlobalModel,
        round: u32,
        run_id: u64,
        session: u64,
        purpose: u32,
        lr: f32,
    ) {
        wire::encode_global_into(g, &mut self.bytes);
        let header = ModelHeader {
            layout_hash: my_layout_hash(),
            run_id,
            send_ns: self.clock.now_ns(),
            fl_session: session,
            version: round,
            purpose,
            rounds: self.cfg.rounds,
            lr,
            num_bytes: self.bytes.len() as u32,
            _reserved: 0,
        };
        match self.model.send_slice(&self.bytes, header) {
            Ok(n) => tracing::info!(
                version = g.round,
                purpose,
                receivers = n,
                bytes = self.bytes.len(),
                "global model broadcast"
            ),
            Err(e) => tracing::error!("cannot send the global model: {e}"),
        }
    }

    fn publish(&self, st: FlStatus) {
        let msg = FlStatus {
            layout_hash: my_layout_hash(),
            send_ns: self.clock.now_ns(),
            ..st
        };
        let header = FrameHeader {
            layout_hash: my_layout_hash(),
            ..FrameHeader::new(st.run_id, 0, 0)
        };
        if let Err(e) = self.status.send_value(msg, header) {
            tracing::warn!("cannot publish the FL status: {e}");
        }
    }

    /// Runs every round; blocks (the world is paused). `node` gives signal-aware sleeps,
    /// `domain` the liveness of vehicle nodes.
    pub fn run_phase(
        &mut self,
        node: &Node<transport::IpcService>,
        domain: &Domain,
        run_id: u64,
    ) -> anyhow::Result<PhaseEnd> {
        let clock = Arc::clone(&self.clock);
        let session = clock.now_ns();
        let phase_t0 = clock.now_ns();
        let mut server = FlServer::new(
            self.pretrained.clone(),
            self.cfg.aggregator(),
            self.cfg.validation(),
            self.cfg.round_policy(),
        );
        let manifest = std::sync::Arc::clone(&self.pretrained.manifest);
        let ids: Vec<u32> = (0..self.k as u32).collect();
        let all = all_vehicles(self.k);
        // The cloud's version of g once a cloud round answered (None: the edge's own g).
        let mut cloud_version: Option<u32> = None;
        let mut cloud_rounds = 0u32;
        // Σ n_k of the latest aggregated round: the edge's FedAvg weight at the cloud.
        let mut samples = 0u64;
        tracing::info!(
            rounds = self.cfg.rounds,
            vehicles = self.k,
            "FL phase begins"
        );
        for r in 0..self.cfg.rounds {
            let t0 = clock.now_ns();
            server.open_round(&ids)?;
            let g = labelled(server.global(), cloud_version);
            let lr = self.cfg.lr_for_round(r);
            self.broadcast(
                &g,
                server.global().round,
                run_id,
                session,
                MODEL_TRAIN_ROUND,
                lr,
            );
            let mut st = FlStatus {
                run_id,
                state: FL_ROUND_OPEN,
                round: g.round,
                rounds: self.cfg.rounds,
                model_version: g.round,
                expected_mask: all,
                ..Default::default()
            };
            self.publish(st);
            let open = OpenRound {
                run_id,
                session,
                k: self.k,
                round: g.round,
                manifest: &manifest,
            };
            if !self.collect_round(node, domain, &open, &mut server, &mut st, t0)? {
                return Ok(PhaseEnd::Terminated);
            }
            let stats = server.close_round()?;
            st.state = FL_ROUND_CLOSED;
            st.round_ns = clock.elapsed(t0).as_nanos() as u64;
            record_close(&mut st, &stats, self.k);
            if matches!(stats.status, RoundStatus::Aggregated) {
                cloud_version = None;
                samples = stats
                    .accepted
                    .iter()
                    .map(|&(c, _)| st.samples[c as usize] as u64)
                    .sum();
            }
            if self.cfg.is_cloud_round(r) {
                let c = cloud_rounds;
                cloud_rounds += 1;
                match self.cloud_round(node, &server, run_id, session, c, samples)? {
                    CloudAnswer::Model(cloud_g) => {
                        cloud_version = Some(CLOUD_VERSION_BASE + cloud_g.round);
                        // The cloud's parameters, the edge's round count.
                        server = FlServer::new(
                            GlobalModel {
                                round: server.global().round,
                                ..cloud_g
                            },
                            self.cfg.aggregator(),
                            self.cfg.validation(),
                            self.cfg.round_policy(),
                        );
                    }
                    CloudAnswer::None => {}
                    CloudAnswer::Terminated => return Ok(PhaseEnd::Terminated),
                }
            }
            st.model_version = cloud_version.unwrap_or(server.global().round);
            tracing::info!(
                round = stats.round,
                status = ?stats.status,
                accepted = stats.accepted.len(),
                rejected = stats.rejected.len(),
                missing = stats.missing.len(),
                round_s = clock.elapsed(t0).as_secs_f64(),
                "FL round closed"
            );
            self.publish(st);
        }
        let g = labelled(server.global(), cloud_version);
        self.broadcast(&g, server.global().round, run_id, session, MODEL_FINAL, 0.0);
        self.persist_final(&domain.state_dir(), run_id, &g);
        self.publish(FlStatus {
            run_id,
            state: FL_DONE,
            round: self.cfg.rounds,
            rounds: self.cfg.rounds,
            model_version: g.round,
            expected_mask: all,
            round_ns: clock.elapsed(phase_t0).as_nanos() as u64,
            ..Default::default()
        });
        tracing::info!(
            version = g.round,
            phase_s = clock.elapsed(phase_t0).as_secs_f64(),
            "FL phase done"
        );
        Ok(PhaseEnd::Done)
    }

    /// Cloud round `c`: puts g (as an update of `samples` samples) on the cloud upload service
    /// and waits up to `cloud_timeout_s` for the cloud's model of that round.
    fn cloud_round(
        &mut self,
        node: &Node<transport::IpcService>,
        server: &FlServer,
        run_id: u64,
        session: u64,
        c: u32,
        samples: u64,
    ) -> anyhow::Result<CloudAnswer> {
        let clock = Arc::clone(&self.clock);
        let Some(cloud) = self.cloud.as_mut() else {
            return Ok(CloudAnswer::None);
        };
        // No aggregated round yet: nothing of this edge's fleet to add to the cloud's model.
        if samples == 0 {
            tracing::warn!(
                cloud_round = c,
                "no aggregated round: not uploading to the cloud"
            );
            return Ok(CloudAnswer::None);
        }
        let g = server.global();
        let update = invs_learning::ModelUpdate {
            client_id: 0,
            round: c,
            num_samples: samples,
            manifest: Arc::clone(&g.manifest),
            params: g.params.clone(),
        };
        wire::encode_update_into(&update, &mut cloud.bytes);
        let header = ModelHeader {
            layout_hash: my_layout_hash(),
            run_id,
            send_ns: clock.now_ns(),
            fl_session: session,
            version: c,
            purpose: MODEL_CLOUD,
            rounds: g.round,
            lr: 0.0,
            num_bytes: cloud.bytes.len() as u32,
            _reserved: 0,
        };
        let t0 = clock.now_ns();
        cloud
            .up
            .send_slice(&cloud.bytes, header)
            .map_err(|e| anyhow::anyhow!("cannot send the edge's model to the cloud: {e}"))?;
        tracing::info!(
            cloud_round = c,
            samples,
            bytes = cloud.bytes.len(),
            "model sent to the cloud"
        );
        let timeout = Duration::from_secs_f64(self.cfg.cloud_timeout_s);
        let manifest = Arc::clone(&g.manifest);
        while clock.elapsed(t0) < timeout {
            let mut got = None;
            let _ = cloud.down.for_each(|s| {
                let h = *s.user_header();
                let n = (h.num_bytes as usize).min(s.payload().len());
                if h.run_id == run_id && h.fl_session == session && h.version == c {
                    // Empty: the cloud round kept its previous model (too few edges).
                    got = Some((n > 0).then(|| wire::decode_global(&s.payload()[..n], &manifest)));
                }
            });
            match got {
                Some(None) => {
                    tracing::warn!(
                        cloud_round = c,
                        "the cloud kept its model: the edge keeps its own"
                    );
                    return Ok(CloudAnswer::None);
                }
                Some(Some(Ok(m))) if m.params.iter().all(|v| v.is_finite()) => {
                    tracing::info!(
                        cloud_round = c,
                        version = CLOUD_VERSION_BASE + m.round,
                        wait_s = clock.elapsed(t0).as_secs_f64(),
                        "cloud model received"
                    );
                    return Ok(CloudAnswer::Model(m));
                }
                Some(Some(Ok(_))) => {
                    tracing::warn!(cloud_round = c, "cloud model not finite: ignored")
                }
                Some(Some(Err(e))) => tracing::warn!(cloud_round = c, "cloud model ignored: {e}"),
                None => {}
            }
            match node.wait(Duration::from_millis(10)) {
                Ok(()) | Err(iceoryx2::node::NodeWaitFailure::Interrupt) => {}
                Err(iceoryx2::node::NodeWaitFailure::TerminationRequest) => {
                    return Ok(CloudAnswer::Terminated);
                }
            }
        }
        tracing::warn!(
            cloud_round = c,
            timeout_s = timeout.as_secs_f64(),
            "no cloud model in time: the edge keeps its own"
        );
        Ok(CloudAnswer::None)
    }

    /// The open round (started at `t0`): answers uploads until the server closes it or every
    /// vehicle has answered or is gone. false: a termination request came first.
    fn collect_round(
        &mut self,
        node: &Node<transport::IpcService>,
        domain: &Domain,
        open: &OpenRound<'_>,
        server: &mut FlServer,
        st: &mut FlStatus,
        t0: u64,
    ) -> anyhow::Result<bool> {
        let clock = Arc::clone(&self.clock);
        let all = all_vehicles(self.k);
        let mut answered = 0u32;
        let mut dead = 0u32;
        let mut last_live = clock.now_ns();
        loop {
            while let Some(req) = self
                .upload
                .receive()
                .map_err(|e| anyhow::anyhow!("upload server failed: {e:?}"))?
            {
                let h = *req.user_header();
                let v = h.vehicle_id as usize;
                let ack = judge_upload(&h, req.payload(), open, server, st, &mut answered);
                if let Err(e) = req.send_copy(ack) {
                    tracing::warn!(vehicle = v, "cannot answer an upload: {e:?}");
                }
            }
            // A dead vehicle will not upload: do not wait for it until the timeout.
            if clock.elapsed(last_live) > Duration::from_millis(100) {
                last_live = clock.now_ns();
                self.offer_history();
                dead = absent_vehicles(domain, self.k)?;
            }
            if server.should_close(clock.elapsed(t0)) || (answered | dead) & all == all {
                return Ok(true);
            }
            match node.wait(Duration::from_millis(2)) {
                // EINTR after SIGSTOP/SIGCONT is not a stop (see `should_stop`).
                Ok(()) | Err(iceoryx2::node::NodeWaitFailure::Interrupt) => {}
                Err(iceoryx2::node::NodeWaitFailure::TerminationRequest) => return Ok(false),
            }
        }
    }
}

/// What a cloud round gave the edge.
enum CloudAnswer {
    Model(GlobalModel),
    /// No model: the edge keeps its own g.
    None,
    Terminated,
}

/// `g` as broadcast: with the cloud's version once the cloud's model is g.
fn labelled(g: &GlobalModel, cloud_version: Option<u32>) -> GlobalModel {
    let mut out = g.clone();
    if let Some(v) = cloud_version {
        out.round = v;
    }
    out
}

/// The mask of vehicles 0..k.
fn all_vehicles(k: usize) -> u32 {
    if k >= 32 { u32::MAX } else { (1 << k) - 1 }
}

/// The mask of vehicles 0..k whose node is not alive in `domain`.
fn absent_vehicles(domain: &Domain, k: usize) -> anyhow::Result<u32> {
    let alive: Vec<String> = domain
        .list_nodes()?
        .into_iter()
        .filter(|(_, _, a)| *a)
        .map(|(n, _, _)| n)
        .collect();
    let mut dead = 0u32;
    for v in 0..k {
        let names = alive.iter().map(String::as_str);
        if !invs_transport::node_names::vehicle_present(names, v as u32) {
            dead |= 1 << v;
        }
    }
    Ok(dead)
}

/// A closed round's verdicts in its status: aggregated or not, the accepted updates' norms,
/// each rejection's code (a malformed upload's too), the vehicles that sent nothing.
fn record_close(st: &mut FlStatus, stats: &invs_learning::RoundStats, k: usize) {
    st.aggregated = matches!(stats.status, RoundStatus::Aggregated) as u32;
    st.global_delta_norm = stats.global_delta_norm;
    for &(c, n) in &stats.accepted {
        st.accepted_mask |= 1 << c;
        st.update_norm[c as usize] = n;
    }
    for (c, why) in &stats.rejected {
        st.rejected_mask |= 1 << c;
        st.reject_code[*c as usize] = reject_code(why.kind());
    }
    for v in 0..k {
        if st.reject_code[v] == REJECT_MALFORMED {
            st.rejected_mask |= 1 << v;
        }
    }
    for &c in &stats.missing {
        st.missing_mask |= 1 << c;
    }
}

/// What the edge knows of the round an upload is for.
#[derive(Debug, Clone, Copy)]
pub struct OpenRound<'a> {
    pub run_id: u64,
    pub session: u64,
    /// Intelligent vehicles: a vehicle id past them is foreign.
    pub k: usize,
    /// The version of g the round trains.
    pub round: u32,
    pub manifest: &'a Arc<invs_learning::Manifest>,
}

/// Judges one upload and returns the ack to send: an upload of another run, FL session or
/// message layout, or from a vehicle id past K, is refused as foreign and changes nothing else;
/// otherwise the vehicle counts as answered (`answered` gets its bit), `st` gets its capture
/// figures, and a decline, an upload that does not decode or names another vehicle, and
/// [`FlServer::submit`]'s verdict (finite, norm) set its reject code.
pub fn judge_upload(
    h: &UploadHeader,
    payload: &[u8],
    open: &OpenRound<'_>,
    server: &mut FlServer,
    st: &mut FlStatus,
    answered: &mut u32,
) -> UploadAck {
    let v = h.vehicle_id as usize;
    let mut ack = UploadAck {
        round: open.round,
        ..Default::default()
    };
    if h.layout_hash != my_layout_hash()
        || h.run_id != open.run_id
        || h.fl_session != open.session
        || v >= open.k.min(MAX_FL_VEHICLES)
    {
        ack.reject_code = REJECT_FOREIGN;
        tracing::warn!(
            vehicle = h.vehicle_id,
            round = h.round,
            "upload of another run, session or layout refused"
        );
        return ack;
    }
    *answered |= 1 << v;
    record_capture(st, v, h);
    if h.declined == 1 {
        ack.reject_code = REJECT_DECLINED;
        st.reject_code[v] = REJECT_DECLINED;
        return ack;
    }
    st.samples[v] = h.num_samples;
    match wire::decode_update(payload, open.manifest) {
        Err(e) => {
            tracing::warn!(vehicle = v, "upload does not decode: {e}");
            ack.reject_code = REJECT_MALFORMED;
        }
        Ok(u) if u.client_id as usize != v => {
            tracing::warn!(
                vehicle = v,
                claimed = u.client_id,
                "upload names another vehicle"
            );
            ack.reject_code = REJECT_MALFORMED;
        }
        Ok(u) => match server.submit(u) {
            Ok(norm) => {
                ack.accepted = 1;
                ack.update_norm = norm;
                st.update_norm[v] = norm;
            }
            Err(reason) => {
                tracing::warn!(vehicle = v, round = open.round, %reason, "upload rejected");
                ack.reject_code = reject_code(reason.kind());
            }
        },
    }
    if ack.accepted == 0 {
        st.reject_code[v] = ack.reject_code;
    }
    ack
}

/// What vehicle `v`'s upload says of its training-frame capture.
fn record_capture(st: &mut FlStatus, v: usize, h: &UploadHeader) {
    st.frames_scheduled[v] = h.frames_scheduled;
    st.frames_kept[v] = h.frames_kept;
    st.frames_labelled[v] = h.frames_labelled;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reject_codes_round_trip_to_names() {
        for k in RejectKind::ALL {
            assert_eq!(reject_name(reject_code(k)), k.as_str());
        }
        assert_eq!(reject_name(REJECT_MALFORMED), "malformed");
        assert_eq!(reject_name(REJECT_DECLINED), "declined");
        assert_eq!(reject_name(0), "none");
        assert_eq!(reject_name(77), "unknown");
    }
}
