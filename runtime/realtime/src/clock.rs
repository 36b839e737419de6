//! The frame clock: the configured rate, the fusion bound and the deadline of every frame.
//!
//! The world ticks with an iceoryx2 WaitSet interval (drift-free, DESIGN.md §3); everything
//! else derives its timing from the capture time carried in each header, so no node needs a
//! clock of its own beyond CLOCK_MONOTONIC ([`invs_msgs::mono_now_ns`]).

pub use invs_msgs::mono_now_ns;
use std::time::Duration;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameClock {
    pub period_ns: u64,
    /// How long after capture the edge fuses with whatever lists are in.
    pub fusion_bound_ns: u64,
}

impl FrameClock {
    pub fn new(rate_hz: f64, fusion_bound_ms: f64) -> Self {
        Self {
            period_ns: (1e9 / rate_hz).round() as u64,
            fusion_bound_ns: (fusion_bound_ms * 1e6).round() as u64,
        }
    }

    pub fn period(&self) -> Duration {
        Duration::from_nanos(self.period_ns)
    }

    /// The frame's global map must be published by this time.
    pub fn deadline_ns(&self, capture_ns: u64) -> u64 {
        capture_ns + self.period_ns
    }

    /// The edge stops waiting for lists at this time.
    pub fn fusion_bound_at_ns(&self, capture_ns: u64) -> u64 {
        capture_ns + self.fusion_bound_ns
    }

    /// A map sent after capture + period misses its deadline.
    pub fn is_deadline_miss(&self, capture_ns: u64, sent_ns: u64) -> bool {
        sent_ns > self.deadline_ns(capture_ns)
    }

    /// Time left until `at_ns` (zero when it has passed).
    pub fn until(at_ns: u64, now_ns: u64) -> Duration {
        Duration::from_nanos(at_ns.saturating_sub(now_ns))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deadlines_follow_the_rate() {
        let c = FrameClock::new(20.0, 35.0);
        assert_eq!(c.period_ns, 50_000_000);
        assert_eq!(c.fusion_bound_at_ns(1_000), 35_001_000);
        assert!(!c.is_deadline_miss(0, 50_000_000));
        assert!(c.is_deadline_miss(0, 50_000_001));
        assert_eq!(FrameClock::until(10, 20), Duration::ZERO);
        assert_eq!(FrameClock::until(30, 20), Duration::from_nanos(10));
    }
}
