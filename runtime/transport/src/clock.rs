//! Time: the [`Clock`] every node, the monitor and the supervisor read, and the frame clock
//! ([`FrameClock`]: the configured rate, the fusion bound and the deadline of every frame).
//!
//! The world ticks with an iceoryx2 WaitSet interval (drift-free, DESIGN.md §3) and the
//! WaitSets' deadlines stay the real-time triggers; every timestamp and every time decision
//! (capture, send, durations, bounds, timeouts) goes through a [`Clock`], so a test or a replay
//! can drive time with a [`ManualClock`]. [`SystemClock`] is CLOCK_MONOTONIC
//! ([`invs_msgs::mono_now_ns`]), comparable across the processes of a machine.

pub use invs_msgs::mono_now_ns;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

/// Monotonic time in nanoseconds. Object-safe: nodes hold an `Arc<dyn Clock>` (one virtual
/// call per reading, no allocation).
pub trait Clock: Send + Sync + core::fmt::Debug {
    /// Now, in ns of this clock's monotonic time base.
    fn now_ns(&self) -> u64;
    /// Blocks until `at_ns` (returns at once when it has passed).
    fn sleep_until_ns(&self, at_ns: u64);

    /// Blocks for `d` of this clock's time.
    fn sleep(&self, d: Duration) {
        self.sleep_until_ns(self.now_ns().saturating_add(d.as_nanos() as u64));
    }
    /// Time since `since_ns` (zero if `since_ns` is in the future).
    fn elapsed(&self, since_ns: u64) -> Duration {
        Duration::from_nanos(self.now_ns().saturating_sub(since_ns))
    }
}

/// CLOCK_MONOTONIC: the clock of a real run.
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemClock;

impl SystemClock {
    /// The system clock as a node's `Arc<dyn Clock>`.
    pub fn shared() -> Arc<dyn Clock> {
        Arc::new(SystemClock)
    }
}

impl Clock for SystemClock {
    #[inline]
    fn now_ns(&self) -> u64 {
        mono_now_ns()
    }
    fn sleep_until_ns(&self, at_ns: u64) {
        let now = mono_now_ns();
        if at_ns > now {
            std::thread::sleep(Duration::from_nanos(at_ns - now));
        }
    }
}

/// A clock that moves only when told to ([`ManualClock::advance`], [`ManualClock::set`]);
/// clones share one time, so a test (or a replay) can drive nodes on other threads.
/// `sleep_until_ns` blocks until another thread moves the clock far enough.
#[derive(Debug, Clone, Default)]
pub struct ManualClock {
    inner: Arc<ManualInner>,
}

#[derive(Debug, Default)]
struct ManualInner {
    now_ns: AtomicU64,
    // Sleepers wait here; the mutex only orders a wake-up after a move of the clock.
    lock: Mutex<()>,
    moved: Condvar,
}

impl ManualClock {
    pub fn new(start_ns: u64) -> Self {
        let c = Self::default();
        c.set(start_ns);
        c
    }

    /// Moves the clock forward by `d`.
    pub fn advance(&self, d: Duration) {
        let _g = self.inner.lock.lock().unwrap_or_else(|e| e.into_inner());
        self.inner
            .now_ns
            .fetch_add(d.as_nanos() as u64, Ordering::SeqCst);
        self.inner.moved.notify_all();
    }

    /// Sets the time (never backwards: a monotonic clock).
    pub fn set(&self, now_ns: u64) {
        let _g = self.inner.lock.lock().unwrap_or_else(|e| e.into_inner());
        self.inner.now_ns.fetch_max(now_ns, Ordering::SeqCst);
        self.inner.moved.notify_all();
    }
}

impl Clock for ManualClock {
    #[inline]
    fn now_ns(&self) -> u64 {
        self.inner.now_ns.load(Ordering::SeqCst)
    }
    fn sleep_until_ns(&self, at_ns: u64) {
        let mut g = self.inner.lock.lock().unwrap_or_else(|e| e.into_inner());
        while self.now_ns() < at_ns {
            g = self.inner.moved.wait(g).unwrap_or_else(|e| e.into_inner());
        }
    }
}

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
        // Saturating: `capture_ns` comes from a peer's header.
        capture_ns.saturating_add(self.period_ns)
    }

    /// The edge stops waiting for lists at this time.
    pub fn fusion_bound_at_ns(&self, capture_ns: u64) -> u64 {
        // Saturating: `capture_ns` comes from a peer's header (it overflowed under fuzzing).
        capture_ns.saturating_add(self.fusion_bound_ns)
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

    /// Regression (fuzzing, issue 13, `msg_edge`): a tick or list whose header claims a capture
    /// time near `u64::MAX` overflowed the bound (a panic with overflow checks; in release a
    /// bound in the past, so the frame was fused at once). The bound saturates instead.
    #[test]
    fn bounds_of_a_hostile_capture_time_saturate() {
        let c = FrameClock::new(20.0, 35.0);
        assert_eq!(c.fusion_bound_at_ns(u64::MAX - 5), u64::MAX);
        assert_eq!(c.deadline_ns(u64::MAX - 5), u64::MAX);
        assert!(!c.is_deadline_miss(u64::MAX - 5, u64::MAX));
    }

    #[test]
    fn the_system_clock_is_clock_monotonic() {
        let c = SystemClock;
        let (a, b) = (mono_now_ns(), c.now_ns());
        assert!(b >= a);
        c.sleep_until_ns(0);
        c.sleep(Duration::from_millis(1));
        assert!(c.elapsed(b) >= Duration::from_millis(1));
    }

    #[test]
    fn a_manual_clock_moves_only_by_hand_and_wakes_sleepers() {
        let c = ManualClock::new(1_000);
        assert_eq!(c.now_ns(), 1_000);
        c.set(500);
        assert_eq!(c.now_ns(), 1_000, "never backwards");
        c.advance(Duration::from_nanos(10));
        assert_eq!(c.now_ns(), 1_010);
        assert_eq!(c.elapsed(1_000), Duration::from_nanos(10));
        let shared: Arc<dyn Clock> = Arc::new(c.clone());
        let at = c.now_ns() + 50_000_000;
        let sleeper = std::thread::spawn(move || {
            shared.sleep_until_ns(at);
            shared.now_ns()
        });
        // The sleeper wakes only once another thread has moved the clock far enough.
        for _ in 0..5 {
            std::thread::sleep(Duration::from_millis(2));
            c.advance(Duration::from_millis(20));
        }
        assert!(sleeper.join().unwrap() >= at);
    }
}
