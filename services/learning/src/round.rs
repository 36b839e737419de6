//! The edge's side of FL rounds: open a round for the expected clients, validate each upload as
//! it arrives, close the round when all answered or the timeout passed, aggregate in client-id
//! order (so the result does not depend on arrival order), and keep the previous global model
//! when too few clients made it.
//!
//! The server owns no clock and no transport: the caller (runtime or experiment) feeds uploads
//! and asks [`FlServer::should_close`] with the time elapsed since the round opened.

use crate::aggregate::{
    AggregateError, Aggregator, RejectKind, RejectReason, ValidationConfig, l2_distance,
    validate_update,
};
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
    accepted: Vec<(ModelUpdate, f32)>,
    rejected: Vec<(u32, RejectReason)>,
}

/// FL server: the global model and the round in progress.
#[derive(Debug)]
pub struct FlServer {
    global: GlobalModel,
    aggregator: Aggregator,
    validation: ValidationConfig,
    policy: RoundPolicy,
    open: Option<OpenRound>,
    /// Output buffer of the aggregation, swapped with the global parameters.
    next: Vec<f32>,
}

impl FlServer {
    pub fn new(
        global: GlobalModel,
        aggregator: Aggregator,
        validation: ValidationConfig,
        policy: RoundPolicy,
    ) -> Self {
        let next = vec![0.0; global.params.len()];
        Self {
            global,
            aggregator,
            validation,
            policy,
            open: None,
            next,
        }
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
        self.open = Some(OpenRound {
            accepted: Vec::with_capacity(expected.len()),
            expected,
            received: 0,
            rejected: Vec::new(),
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
            if open.accepted.iter().any(|(u, _)| u.client_id == id)
                || open.rejected.iter().any(|&(c, _)| c == id)
            {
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
        match verdict {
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
        }
    }

    /// Every expected client has answered (with a valid or a refused upload).
    pub fn all_answered(&self) -> bool {
        self.open.as_ref().is_some_and(|o| {
            o.expected.iter().all(|id| {
                o.accepted.iter().any(|(u, _)| u.client_id == *id)
                    || o.rejected.iter().any(|(c, _)| c == id)
            })
        })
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
            let mut norms: Vec<f32> = open.accepted.iter().map(|(_, n)| *n).collect();
            norms.sort_unstable_by(f32::total_cmp);
            let k = norms.len();
            let median = if k % 2 == 1 {
                norms[k / 2]
            } else {
                0.5 * (norms[k / 2 - 1] + norms[k / 2])
            };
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
        let accepted: Vec<(u32, f32)> = open
            .accepted
            .iter()
            .map(|(u, n)| (u.client_id, *n))
            .collect();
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
