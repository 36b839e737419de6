//! The hook a campaign of faults acts through inside one run: the orchestrator calls it at
//! fixed points of the run and puts what it reports in report.json's `chaos` section. The
//! points are the orchestrator's; what happens at them is the campaign's (the chaos soak,
//! invs-campaigns' `chaos`), so this crate needs nothing of it.
//! Not a campaign itself (the chaos soak's is invs-campaigns' `chaos::campaign`).

use crate::observe::monitor::{Liveness, MonitorResult};
use crate::report::LearningReport;
use crate::report::chaos::ChaosReport;
use crate::run::supervisor::Supervisor;
use invs_transport::Domain;
use std::path::Path;
use std::time::Duration;

/// The run before its prefix's dead nodes are reclaimed.
#[derive(Debug, Clone, Copy)]
pub struct BeforeReclaim<'a> {
    /// The invs-runtime executable the nodes run.
    pub exe: &'a Path,
    /// The run's own config (in its output folder).
    pub config: &'a Path,
    pub prefix: &'a str,
    pub domain: &'a Domain,
}

/// The run once its prefix was claimed and its dead nodes reclaimed, before any node starts.
#[derive(Debug, Clone, Copy)]
pub struct RunStart<'a> {
    /// Intelligent vehicles K.
    pub vehicles: u32,
    pub run_id: u64,
    pub period_ns: u64,
    pub domain: &'a Domain,
    /// `[learning] enabled`: the FL phase runs.
    pub learning: bool,
    /// Dead nodes the start-up reclaimed, and how long that took.
    pub reclaimed: usize,
    pub reclaim_ms: f64,
}

/// The run after its nodes were stopped.
#[derive(Debug, Clone, Copy)]
pub struct RunEnd<'a> {
    pub monitor: &'a MonitorResult,
    pub learning: Option<&'a LearningReport>,
    pub period_ns: u64,
}

/// A campaign's hand in one run, called in this order: [`before_reclaim`](Self::before_reclaim),
/// [`start`](Self::start), [`begin`](Self::begin), [`step`](Self::step) on every pass of the
/// orchestrator's loop, [`finish`](Self::finish), [`report`](Self::report).
pub trait FaultCampaign {
    /// Before the prefix's dead nodes are reclaimed (the chaos soak leaves one there).
    fn before_reclaim(&mut self, run: BeforeReclaim<'_>);
    /// Before the nodes start; returns the vehicles that are to upload NaN models.
    fn start(&mut self, run: RunStart<'_>) -> Vec<u32>;
    /// The world (the frame clock) started at `now_ns`.
    fn begin(&mut self, now_ns: u64);
    /// One pass of the orchestrator's loop; `left`: the time to the run's `--duration`, if it
    /// has one.
    fn step(&mut self, now_ns: u64, sup: &Supervisor, live: &Liveness, left: Option<Duration>);
    /// The loop ended, before the nodes are stopped.
    fn finish(&mut self, now_ns: u64);
    /// The `chaos` section of report.json.
    fn report(&mut self, run: RunEnd<'_>) -> ChaosReport;
}
