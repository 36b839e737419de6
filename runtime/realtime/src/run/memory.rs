//! Resident memory over a run: every node's VmRSS (and the orchestrator's own) sampled at a
//! fixed interval, and per process the growth over the second half of its life — so a soak
//! can tell warm-up (buffers growing to their high-water mark) from a leak (growth that
//! goes on).
//!
//! Each reading also splits VmRSS into RssAnon (private heap and stacks: what a leak grows),
//! RssFile (mapped files: the executable, libraries) and RssShmem (shared memory: the iceoryx2
//! segments). A subscriber that touches a data segment's slots for the first time raises its
//! RssShmem until every slot was touched once — a plateau, not a leak — so the growth is
//! reported for VmRSS and for each part.

use serde::Serialize;
use std::collections::BTreeMap;

/// The orchestrator's own entry in the trace.
pub const ORCHESTRATOR: &str = "orchestrator";

pub use crate::run::procfs::{Resident, resident, rss_kb, shm_mapped_kb};

/// One reading of one process.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RssPoint {
    /// Since the run started (s).
    pub t_s: f64,
    pub pid: u32,
    /// VmRSS.
    pub kb: u64,
    /// Of `kb`: private (heap, stacks), mapped files, shared memory.
    pub anon_kb: u64,
    pub file_kb: u64,
    pub shmem_kb: u64,
    /// The ceiling of `shmem_kb`: the size of the shared-memory segments mapped.
    pub shm_mapped_kb: u64,
}

impl RssPoint {
    pub fn new(t_s: f64, pid: u32, r: Resident) -> Self {
        Self {
            t_s,
            pid,
            kb: r.rss_kb,
            anon_kb: r.anon_kb,
            file_kb: r.file_kb,
            shmem_kb: r.shmem_kb,
            shm_mapped_kb: r.shm_mapped_kb,
        }
    }
}

/// Every reading, per node name (a restarted node continues its series with a new pid).
#[derive(Debug, Clone, Default, Serialize)]
pub struct MemoryTrace {
    pub every_s: f64,
    pub nodes: BTreeMap<String, Vec<RssPoint>>,
}

/// One process's memory over its life in the run: its last pid's readings only.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Growth {
    pub node: String,
    pub pid: u32,
    pub samples: usize,
    pub first_kb: u64,
    /// The reading at half of the process's sampled life.
    pub half_kb: u64,
    pub end_kb: u64,
    /// `end_kb - half_kb` (negative when it shrank).
    pub second_half_growth_kb: i64,
    /// Least-squares slope over the second half (kB per minute).
    pub second_half_slope_kb_per_min: f64,
    /// The same for RssAnon (private memory: what a leak grows)...
    pub first_anon_kb: u64,
    pub half_anon_kb: u64,
    pub end_anon_kb: u64,
    pub second_half_anon_growth_kb: i64,
    pub second_half_anon_slope_kb_per_min: f64,
    /// ... and the second-half growth of RssShmem (shared-memory pages touched) and RssFile.
    pub second_half_shmem_growth_kb: i64,
    pub second_half_shmem_slope_kb_per_min: f64,
    pub second_half_file_growth_kb: i64,
    /// The last reading's shared memory touched and mapped: RssShmem cannot pass the latter.
    pub end_shmem_kb: u64,
    pub end_shm_mapped_kb: u64,
}

impl MemoryTrace {
    pub fn new(every_s: f64) -> Self {
        Self {
            every_s,
            nodes: BTreeMap::new(),
        }
    }

    /// Reads every `(node, pid)` (a process gone since is skipped) at `t_s`.
    pub fn sample(&mut self, t_s: f64, pids: impl IntoIterator<Item = (String, u32)>) {
        for (node, pid) in pids {
            if let Some(r) = resident(pid) {
                self.nodes
                    .entry(node)
                    .or_default()
                    .push(RssPoint::new(t_s, pid, r));
            }
        }
    }

    /// The first reading of `node` (the start of the run as the soak prints it).
    pub fn first_kb(&self, node: &str) -> Option<u64> {
        self.nodes.get(node)?.first().map(|p| p.kb)
    }

    /// The last reading of every node but the orchestrator, and the orchestrator's own (0 when
    /// never read): the end of the run.
    pub fn end_kb(&self) -> (Vec<(String, u64)>, u64) {
        let last = |pts: &Vec<RssPoint>| pts.last().map_or(0, |p| p.kb);
        let nodes = self
            .nodes
            .iter()
            .filter(|(n, _)| n.as_str() != ORCHESTRATOR)
            .map(|(n, pts)| (n.clone(), last(pts)))
            .collect();
        (nodes, self.nodes.get(ORCHESTRATOR).map_or(0, last))
    }

    /// Per node, its last process's growth; nodes with fewer than 2 readings are left out.
    pub fn growth(&self) -> Vec<Growth> {
        self.nodes
            .iter()
            .filter_map(|(node, pts)| growth_of(node, pts))
            .collect()
    }
}

fn growth_of(node: &str, pts: &[RssPoint]) -> Option<Growth> {
    let last = pts.last()?;
    let life: Vec<RssPoint> = pts.iter().filter(|p| p.pid == last.pid).copied().collect();
    if life.len() < 2 {
        return None;
    }
    let (t0, t1) = (life[0].t_s, last.t_s);
    let mid = t0 + (t1 - t0) / 2.0;
    let second: Vec<RssPoint> = life.iter().filter(|p| p.t_s >= mid).copied().collect();
    let half = second[0];
    let diff = |f: fn(&RssPoint) -> u64| f(last) as i64 - f(&half) as i64;
    Some(Growth {
        node: node.to_string(),
        pid: last.pid,
        samples: life.len(),
        first_kb: life[0].kb,
        half_kb: half.kb,
        end_kb: last.kb,
        second_half_growth_kb: diff(|p| p.kb),
        second_half_slope_kb_per_min: slope_per_min(&second, |p| p.kb),
        first_anon_kb: life[0].anon_kb,
        half_anon_kb: half.anon_kb,
        end_anon_kb: last.anon_kb,
        second_half_anon_growth_kb: diff(|p| p.anon_kb),
        second_half_anon_slope_kb_per_min: slope_per_min(&second, |p| p.anon_kb),
        second_half_shmem_growth_kb: diff(|p| p.shmem_kb),
        second_half_shmem_slope_kb_per_min: slope_per_min(&second, |p| p.shmem_kb),
        second_half_file_growth_kb: diff(|p| p.file_kb),
        end_shmem_kb: last.shmem_kb,
        end_shm_mapped_kb: last.shm_mapped_kb,
    })
}

/// Least-squares slope of `kb(point)` over time, per minute (0 for fewer than 2 distinct
/// times).
fn slope_per_min(pts: &[RssPoint], kb: fn(&RssPoint) -> u64) -> f64 {
    let n = pts.len() as f64;
    let mt = pts.iter().map(|p| p.t_s).sum::<f64>() / n;
    let mk = pts.iter().map(|p| kb(p) as f64).sum::<f64>() / n;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for p in pts {
        sxy += (p.t_s - mt) * (kb(p) as f64 - mk);
        sxx += (p.t_s - mt) * (p.t_s - mt);
    }
    if sxx > 0.0 { 60.0 * sxy / sxx } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(t_s: f64, pid: u32, kb: u64) -> RssPoint {
        RssPoint::new(
            t_s,
            pid,
            Resident {
                rss_kb: kb,
                anon_kb: kb,
                file_kb: 0,
                shmem_kb: 0,
                shm_mapped_kb: 0,
            },
        )
    }

    #[test]
    fn status_is_split_into_anon_file_and_shmem() {
        let status = "Name:\tinvs-runtime\nVmHWM:\t   90000 kB\nVmRSS:\t   81234 kB\n\
                      RssAnon:\t   50000 kB\nRssFile:\t   20000 kB\nRssShmem:\t   11234 kB\n\
                      VmData:\t  400000 kB\n";
        assert_eq!(
            Resident::parse(status),
            Some(Resident {
                rss_kb: 81_234,
                anon_kb: 50_000,
                file_kb: 20_000,
                shmem_kb: 11_234,
                shm_mapped_kb: 0,
            })
        );
        // An old kernel: VmRSS only.
        let old = Resident::parse("VmRSS:\t 100 kB\n").unwrap();
        assert_eq!((old.rss_kb, old.anon_kb, old.shmem_kb), (100, 0, 0));
        // A zombie has no VmRSS.
        assert_eq!(Resident::parse("Name:\tx\nState:\tZ (zombie)\n"), None);
    }

    #[test]
    fn touched_shared_memory_is_not_anon_growth() {
        // Anon flat; shared-memory pages touched at 6 kB/s throughout (a subscriber meeting new
        // slots): VmRSS grows but the private part does not.
        let pts: Vec<RssPoint> = (0..=20)
            .map(|i| {
                let r = Resident {
                    rss_kb: 3000 + 60 * i,
                    anon_kb: 2000,
                    file_kb: 1000,
                    shmem_kb: 60 * i,
                    shm_mapped_kb: 9456,
                };
                RssPoint::new(i as f64 * 10.0, 3, r)
            })
            .collect();
        let g = growth_of("orchestrator", &pts).unwrap();
        assert_eq!(g.second_half_growth_kb, 600);
        assert_eq!(g.second_half_shmem_growth_kb, 600);
        assert!((g.second_half_shmem_slope_kb_per_min - 360.0).abs() < 1e-9);
        assert_eq!(g.second_half_anon_growth_kb, 0);
        assert_eq!(g.second_half_anon_slope_kb_per_min, 0.0);
        assert_eq!(
            (g.first_anon_kb, g.half_anon_kb, g.end_anon_kb),
            (2000, 2000, 2000)
        );
        assert_eq!(g.second_half_file_growth_kb, 0);
        assert_eq!((g.end_shmem_kb, g.end_shm_mapped_kb), (1200, 9456));
    }

    #[test]
    fn only_shared_mappings_of_dev_shm_count_as_mapped() {
        let maps = "\
55d0a0000000-55d0a0100000 r-xp 00000000 08:01 123 /usr/bin/invs-runtime
7f28ec287000-7f28ecbc3000 rw-s 00000000 00:1c 16644 /dev/shm/iox2_a__0.data
7f28ecbc3000-7f28ecbc4000 r--s 00000000 00:1c 16645 /dev/shm/iox2_a.connection
7f28ecc00000-7f28ecd00000 rw-p 00000000 00:1c 16646 /dev/shm/private_copy
7f28ece00000-7f28ecf00000 rw-p 00000000 00:00 0
7ffd00000000-7ffd00021000 rw-p 00000000 00:00 0 [stack]
";
        // 9456 kB + 4 kB; the private mapping and the anonymous ones are not shared memory.
        assert_eq!(shm_mapped_kb(maps), 9460);
        assert_eq!(shm_mapped_kb(""), 0);
    }

    #[test]
    fn warm_up_is_not_growth_and_a_leak_is() {
        // Grows to its high-water mark in the first half, then flat.
        let warm: Vec<RssPoint> = (0..=20)
            .map(|i| pt(i as f64 * 10.0, 7, 1000 + 50 * i.min(8)))
            .collect();
        let g = growth_of("world", &warm).unwrap();
        assert_eq!(g.second_half_growth_kb, 0);
        assert_eq!(g.second_half_slope_kb_per_min, 0.0);
        assert_eq!((g.first_kb, g.end_kb, g.samples), (1000, 1400, 21));
        // 1 kB per second throughout: 60 kB per minute in the second half.
        let leak: Vec<RssPoint> = (0..=20)
            .map(|i| pt(i as f64 * 10.0, 7, 1000 + 10 * i))
            .collect();
        let g = growth_of("world", &leak).unwrap();
        assert_eq!(g.second_half_growth_kb, 100);
        assert!((g.second_half_slope_kb_per_min - 60.0).abs() < 1e-9);
        // All of it private (the helper puts VmRSS in RssAnon).
        assert_eq!(g.second_half_anon_growth_kb, 100);
        assert!((g.second_half_anon_slope_kb_per_min - 60.0).abs() < 1e-9);
        assert_eq!(g.second_half_shmem_growth_kb, 0);
    }

    #[test]
    fn a_restarted_node_is_judged_on_its_last_process() {
        let pts = [
            pt(0.0, 1, 100),
            pt(10.0, 1, 900),
            pt(20.0, 2, 200),
            pt(30.0, 2, 200),
        ];
        let g = growth_of("edge", &pts).unwrap();
        assert_eq!((g.pid, g.samples, g.first_kb, g.end_kb), (2, 2, 200, 200));
        assert!(
            growth_of("edge", &pts[..3]).is_none(),
            "one reading of pid 2"
        );
    }

    #[test]
    fn this_process_can_be_read() {
        let mut m = MemoryTrace::new(1.0);
        m.sample(0.0, [(ORCHESTRATOR.to_string(), std::process::id())]);
        m.sample(
            1.0,
            [
                (ORCHESTRATOR.to_string(), std::process::id()),
                ("gone".into(), u32::MAX),
            ],
        );
        assert_eq!(m.nodes[ORCHESTRATOR].len(), 2);
        assert!(!m.nodes.contains_key("gone"));
        assert!(m.first_kb(ORCHESTRATOR).unwrap() > 0);
        let p = m.nodes[ORCHESTRATOR][1];
        // Linux prints VmRSS as the sum of the three parts.
        assert!(p.anon_kb > 0 && p.file_kb > 0, "{p:?}");
        assert_eq!(p.anon_kb + p.file_kb + p.shmem_kb, p.kb, "{p:?}");
    }
}
