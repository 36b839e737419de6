//! The edge's side of FL rounds: open a round for the expected clients, validate each upload as
//! it arrives, close the round when all answered or the timeout passed, aggregate in client-id
//! order (so the result does not depend on arrival order), and keep the previous global model
//! when too few clients made it.
//!
//! FedAvg can stream ([`FlServer::streaming`]): each accepted upload is folded into one f64
//! accumulator as soon as the relative norm check can no longer refuse it, and freed, so a
//! round of K clients holds the accumulator, not K uploads. Median and trimmed mean always
//! keep every accepted upload until the close (they need them all at once).
//!
//! The server owns no clock and no transport: the caller (runtime or experiment) feeds uploads
//! and asks [`FlServer::should_close`] with the time elapsed since the round opened.

use crate::aggregate::{
    AggregateError, Aggregator, RejectKind, RejectReason, ValidationConfig, l2_distance,
    validate_update,
};
use crate::fedavg_stream::FedAvgAccumulator;
use crate::model::{GlobalModel, ModelUpdate};
use std::time::Duration;

/// Minimum participation and what failures do to a round.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoundPolicy {
    /// Fewer accepted uploads than this keep the previous global model.
    pub min_clients: usize,
    /// When false, any rejected or missing client keeps the previous global model.
    pub accept_failures: bool,
    /// A round closes this long after it opened even if clients are missing.
    pub round_timeout: Duration,
}

impl Default for RoundPolicy {
    fn default() -> Self {
        Self {
            min_clients: 3,
            accept_failures: true,
            round_timeout: Duration::from_secs(60),
        }
    }
}

/// Why a round kept the previous global model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SkipReason {
    #[error("only {accepted} valid uploads, {required} required")]
    TooFewClients { accepted: usize, required: usize },
    #[error("{failures} clients failed (rejected or missing) and accept_failures is off")]
    FailuresNotAccepted { failures: usize },
}

/// What a closed round did to the global model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RoundStatus {
    /// The accepted uploads were aggregated into a new global model.
    Aggregated,
    /// The previous global model was kept.
    KeptPrevious(SkipReason),
}

/// Everything a closed round knows, for logs and reports.
#[derive(Debug, Clone, PartialEq)]
pub struct RoundStats {
    /// 0-based index of the round.
    pub round: u32,
    pub status: RoundStatus,
    /// Clients asked to take part.
    pub expected: Vec<u32>,
    /// Uploads that reached the server (accepted or not, duplicates included).
    pub received: usize,
    /// (client, ‖w_k − g‖₂) of every upload that was averaged, by client id.
    pub accepted: Vec<(u32, f32)>,
    /// (client, reason) of every refused upload, in arrival order.
    pub rejected: Vec<(u32, RejectReason)>,
    /// Expected clients that never uploaded a valid model (rejected ones included).
    pub missing: Vec<u32>,
    /// ‖g_new − g_old‖₂ (0 when the previous model was kept).
    pub global_delta_norm: f32,
}

impl RoundStats {
    /// Number of rejections of one kind.
    pub fn rejected_count(&self, kind: RejectKind) -> usize {
        self.rejected
            .iter()
            .filter(|(_, r)| r.kind() == kind)
            .count()
    }
}

/// Misuse of the round protocol by the caller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RoundError {
    #[error("round {0} is already open")]
    AlreadyOpen(u32),
    #[error("no round is open")]
    NotOpen,
    #[error("aggregation failed: {0}")]
    Aggregate(#[from] AggregateError),
}

#[derive(Debug)]
struct OpenRound {
    expected: Vec<u32>,
    received: usize,
    /// Accepted uploads kept whole: all of them on the batch path; on the streaming path only
    /// those the relative norm check could still refuse. In arrival order.
    accepted: Vec<(ModelUpdate, f32)>,
    /// Streaming path: (client, norm) of the accepted uploads already folded into `acc`.
    folded: Vec<(u32, f32)>,
    /// Streaming path: Σ n_k w_k and Σ n_k of the folded uploads.
    acc: Option<FedAvgAccumulator>,
    rejected: Vec<(u32, RejectReason)>,
    /// Expected clients that answered (accepted or refused), for the median's lower bound.
    answered: usize,
}

impl OpenRound {
    fn has_answered(&self, id: u32) -> bool {
        self.accepted.iter().any(|(u, _)| u.client_id == id)
            || self.folded.iter().any(|&(c, _)| c == id)
            || self.rejected.iter().any(|&(c, _)| c == id)
    }

    /// Norms of every accepted upload, folded or kept.
    fn norms(&self) -> Vec<f32> {
        self.accepted
            .iter()
            .map(|(_, n)| *n)
            .chain(self.folded.iter().map(|&(_, n)| n))
            .collect()
    }

    /// Streaming path: folds every kept upload the relative check can no longer refuse, and
    /// frees it. The round's final median norm is at least the median of today's norms plus a
    /// zero for every expected client yet to answer (a median never rises when a value drops
    /// to 0 or a zero is added), so a norm within `ratio` × that bound stays within `ratio` ×
    /// the final median, whoever answers next.
    fn fold_safe(&mut self, ratio: f32) {
        if self.acc.is_none() || self.accepted.is_empty() {
            return;
        }
        let bound = if ratio > 0.0 {
            let mut norms = self.norms();
            norms.resize(norms.len() + self.expected.len() - self.answered, 0.0);
            ratio * median_of(&mut norms)
        } else {
            f32::INFINITY
        };
        let Some(acc) = self.acc.as_mut() else {
            return;
        };
        let folded = &mut self.folded;
        self.accepted.retain(|(u, norm)| {
            if *norm > bound {
                return true;
            }
            // Lengths were validated against the global model, which sized `acc`.
            acc.add(&u.params, u.num_samples)
                .expect("validated upload length");
            folded.push((u.client_id, *norm));
            false
        });
    }
}

/// Median of `v` (mean of the two middle values for an even count); 0 for none. Sorts `v`.
fn median_of(v: &mut [f32]) -> f32 {
    v.sort_unstable_by(f32::total_cmp);
    let k = v.len();
    if k == 0 {
        0.0
    } else if k % 2 == 1 {
        v[k / 2]
    } else {
        0.5 * (v[k / 2 - 1] + v[k / 2])
    }
}

/// FL server: the global model and the round in progress.
#[derive(Debug)]
pub struct FlServer {
    global: GlobalModel,
    aggregator: Aggregator,
    validation: ValidationConfig,
    policy: RoundPolicy,
    open: Option<OpenRound>,
    /// Output buffer of the batch aggregation, swapped with the global parameters (sized on
    /// first use: the streaming path writes the global model in place).
    next: Vec<f32>,
    /// FedAvg folds each upload into one accumulator as it arrives ([`FlServer::streaming`]).
    streaming: bool,
}

impl FlServer {
    pub fn new(
        global: GlobalModel,
        aggregator: Aggregator,
        validation: ValidationConfig,
        policy: RoundPolicy,
    ) -> Self {
        Self {
            global,
            aggregator,
            validation,
            policy,
            open: None,
            next: Vec::new(),
            streaming: false,
        }
    }

    /// Streaming FedAvg (for rounds of many clients): each accepted upload is folded into one
    /// f64 accumulator of Σ n_k w_k and Σ n_k (see [`crate::fedavg_stream`]) and freed, so a
    /// round holds the accumulator (2 models' worth of bytes) instead of every upload. An upload
    /// is folded as soon as the relative norm check (`max_update_norm_ratio`) can no longer
    /// refuse it — at once when that check is off; the others are kept until that is known or
    /// the round closes, so the same uploads are accepted and refused as on the batch path. The
    /// new model is the batch FedAvg's up to float rounding (f64 sums: as close to the exact
    /// mean or closer), but it follows the fold order, so two arrival orders can differ by one
    /// f32 ulp in rare coordinates (the batch path is bit-identical for any order). Ignored by
    /// Median and TrimmedMean, which need every upload at once.
    pub fn streaming(mut self, on: bool) -> Self {
        self.streaming = on;
        self
    }

    /// True when rounds fold FedAvg uploads as they arrive.
    pub fn is_streaming(&self) -> bool {
        self.streaming && self.aggregator == Aggregator::FedAvg
    }

    /// Accepted uploads of the open round kept whole (all of them on the batch path; on the
    /// streaming path those the relative norm check may still refuse).
    pub fn kept_uploads(&self) -> usize {
        self.open.as_ref().map_or(0, |o| o.accepted.len())
    }

    /// The current global model; `global().round` is the index of the next round to run.
    pub fn global(&self) -> &GlobalModel {
        &self.global
    }

    pub fn policy(&self) -> &RoundPolicy {
        &self.policy
    }

    pub fn is_open(&self) -> bool {
        self.open.is_some()
    }

    /// Opens round `global().round` for `expected_clients`; returns its index.
    pub fn open_round(&mut self, expected_clients: &[u32]) -> Result<u32, RoundError> {
        if self.open.is_some() {
            return Err(RoundError::AlreadyOpen(self.global.round));
        }
        let mut expected = expected_clients.to_vec();
        expected.sort_unstable();
        expected.dedup();
        let streaming = self.is_streaming();
        self.open = Some(OpenRound {
            accepted: Vec::with_capacity(if streaming { 0 } else { expected.len() }),
            folded: Vec::with_capacity(if streaming { expected.len() } else { 0 }),
            acc: streaming.then(|| FedAvgAccumulator::new(self.global.params.len())),
            expected,
            received: 0,
            rejected: Vec::new(),
            answered: 0,
        });
        Ok(self.global.round)
    }

    /// Validates an upload and, if good, keeps it for the round's aggregation. Returns the
    /// update norm. A refused upload is counted in the round's stats and never averaged.
    pub fn submit(&mut self, update: ModelUpdate) -> Result<f32, RejectReason> {
        let round = self.global.round;
        let Some(open) = self.open.as_mut() else {
            return Err(RejectReason::NoOpenRound);
        };
        open.received += 1;
        let id = update.client_id;
        let verdict = (|| {
            if open.expected.binary_search(&id).is_err() {
                return Err(RejectReason::UnexpectedClient { client_id: id });
            }
            if open.has_answered(id) {
                return Err(RejectReason::DuplicateClient { client_id: id });
            }
            if update.round != round {
                return Err(RejectReason::WrongRound {
                    expected: round,
                    got: update.round,
                });
            }
            validate_update(&update, &self.global, &self.validation)
        })();
        if !matches!(
            verdict,
            Err(RejectReason::UnexpectedClient { .. } | RejectReason::DuplicateClient { .. })
        ) {
            open.answered += 1;
        }
        let out = match verdict {
            Ok(norm) => {
                tracing::debug!(client = id, round, norm, "upload accepted");
                open.accepted.push((update, norm));
                Ok(norm)
            }
            Err(reason) => {
                tracing::warn!(client = id, round, %reason, "upload rejected");
                open.rejected.push((id, reason));
                Err(reason)
            }
        };
        // A refusal raises the median's lower bound too (one client fewer may answer 0).
        open.fold_safe(self.validation.max_update_norm_ratio);
        out
    }

    /// Every expected client has answered (with a valid or a refused upload).
    pub fn all_answered(&self) -> bool {
        self.open
            .as_ref()
            .is_some_and(|o| o.expected.iter().all(|&id| o.has_answered(id)))
    }

    /// Close now? True when all expected clients answered or `elapsed` reached the timeout.
    pub fn should_close(&self, elapsed: Duration) -> bool {
        self.open.is_some() && (self.all_answered() || elapsed >= self.policy.round_timeout)
    }

    /// Closes the open round: applies the relative norm check, then aggregates (or keeps the
    /// previous model and says why). The round index advances either way.
    pub fn close_round(&mut self) -> Result<RoundStats, RoundError> {
        let mut open = self.open.take().ok_or(RoundError::NotOpen)?;
        let round = self.global.round;

        // Relative bound: only meaningful against a non-zero median.
        let ratio = self.validation.max_update_norm_ratio;
        if ratio > 0.0 && !open.accepted.is_empty() {
            let median = median_of(&mut open.norms());
            // Streaming: every folded upload was within the bound of a lower median.
            debug_assert!(open.folded.iter().all(|&(_, n)| n <= ratio * median));
            if median > 0.0 {
                let mut kept = Vec::with_capacity(open.accepted.len());
                for (u, norm) in open.accepted.drain(..) {
                    if norm > ratio * median {
                        let reason = RejectReason::NormOutlier {
                            norm,
                            median,
                            ratio,
                        };
                        tracing::warn!(client = u.client_id, round, %reason, "upload rejected");
                        open.rejected.push((u.client_id, reason));
                    } else {
                        kept.push((u, norm));
                    }
                }
                open.accepted = kept;
            }
        }

        // Deterministic order: client id, whatever the arrival order was.
        open.accepted.sort_by_key(|(u, _)| u.client_id);
        if let Some(acc) = open.acc.as_mut() {
            // Streaming: what is left passed the relative check; fold it too.
            for (u, norm) in open.accepted.drain(..) {
                acc.add(&u.params, u.num_samples)?;
                open.folded.push((u.client_id, norm));
            }
        }
        let mut accepted: Vec<(u32, f32)> = open
            .accepted
            .iter()
            .map(|(u, n)| (u.client_id, *n))
            .chain(open.folded.iter().copied())
            .collect();
        accepted.sort_by_key(|&(c, _)| c);
        let missing: Vec<u32> = open
            .expected
            .iter()
            .copied()
            .filter(|id| accepted.iter().all(|(a, _)| a != id))
            .collect();

        let skip = if accepted.len() < self.policy.min_clients.max(1) {
            Some(SkipReason::TooFewClients {
                accepted: accepted.len(),
                required: self.policy.min_clients.max(1),
            })
        } else if !self.policy.accept_failures && !missing.is_empty() {
            Some(SkipReason::FailuresNotAccepted {
                failures: missing.len(),
            })
        } else {
            None
        };

        let (status, global_delta_norm) = match skip {
            Some(reason) => {
                tracing::warn!(round, %reason, "round keeps the previous global model");
                (RoundStatus::KeptPrevious(reason), 0.0)
            }
            None if open.acc.is_some() => {
                let acc = open.acc.take().expect("checked");
                let delta = acc.finish_replace(&mut self.global.params)?;
                tracing::info!(
                    round,
                    clients = accepted.len(),
                    delta_norm = delta,
                    "round aggregated (streamed)"
                );
                (RoundStatus::Aggregated, delta)
            }
            None => {
                let models: Vec<&[f32]> = open
                    .accepted
                    .iter()
                    .map(|(u, _)| u.params.as_slice())
                    .collect();
                let samples: Vec<u64> = open.accepted.iter().map(|(u, _)| u.num_samples).collect();
                self.next.resize(self.global.params.len(), 0.0);
                self.aggregator
                    .aggregate_into(&models, &samples, &mut self.next)?;
                let delta = l2_distance(&self.next, &self.global.params);
                std::mem::swap(&mut self.next, &mut self.global.params);
                tracing::info!(
                    round,
                    clients = accepted.len(),
                    delta_norm = delta,
                    "round aggregated"
                );
                (RoundStatus::Aggregated, delta)
            }
        };
        self.global.round += 1;
        Ok(RoundStats {
            round,
            status,
            expected: open.expected,
            received: open.received,
            accepted,
            rejected: open.rejected,
            missing,
            global_delta_norm,
        })
    }
}
