//! The replay clock across processes: the replayer ([`ClockDriver`]) moves a replayed node's
//! time in steps over iceoryx2 (`invs/replay/clock`), and the node ([`ClockFollower`], started
//! with `node --replay-clock`) answers each step on `invs/replay/done` once it has handled every
//! input sent before it. That lockstep is what makes a replay through the real transport
//! deterministic: the replayer sends a step's inputs, then the step; the node sets its
//! [`ManualClock`] to the step's time *before* it reads those inputs (so a list is stamped with
//! the recorded receive time), decides and publishes, then answers; only then does the replayer
//! send the next step. No real time enters the node's decisions: a wake-up of its WaitSet that
//! brings no new step does nothing.
//!
//! A step is a [`Step::Wake`] (take the inputs, then decide: fuse what is due, detect) or a
//! [`Step::Deliver`] (only take them). The live edge decides once per wake-up, after draining
//! everything that arrived, and each list gets its own receive time; a replay gives each list
//! its own step (its recorded receive time) and wakes the edge where the recorded edge fused,
//! so the edge decides at the recorded fusions and nowhere else. At every other wake-up of the
//! live edge its check found nothing due (it would have fused there, and the recording would
//! have that map).

/// What a step asks of the node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// Take the step's inputs and decide, as after a wake-up of the WaitSet.
    Wake,
    /// Only take the step's inputs (each stamped with the step's time).
    Deliver,
}

use crate::clock::{Clock, ManualClock};
use crate::{IpcService, ReplayClockInlet, ReplayClockOutlet, TransportError, my_layout_hash};
use iceoryx2::prelude::*;
use invs_msgs::{REPLAY_DELIVER, REPLAY_WAKE, ReplayClock};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The replayed node's side: its clock, and the step it is handling.
pub struct ClockFollower {
    clock: ManualClock,
    steps: ReplayClockInlet,
    done: ReplayClockOutlet,
    // A cell: the node's WaitSet holds a borrow of `steps`' listener while the loop steps.
    seq: std::cell::Cell<u64>,
}

impl ClockFollower {
    /// Opens the two services and tells the replayer the node is ready (step 0): every input
    /// port of the node must exist by then, or the first inputs would find no subscriber.
    pub fn open(node: &Node<IpcService>) -> Result<Self, TransportError> {
        Ok(Self {
            clock: ManualClock::new(0),
            steps: crate::replay_clock_inlet(node)?,
            done: crate::replay_done_outlet(node)?,
            seq: std::cell::Cell::new(0),
        })
    }

    /// A node's follower and clock: with `replay` (`node --replay-clock`) the replayer's,
    /// stepped; without, no follower and the node's own `clock`.
    pub fn for_node(
        node: &Node<IpcService>,
        replay: bool,
        clock: &Arc<dyn Clock>,
    ) -> Result<(Option<Self>, Arc<dyn Clock>), TransportError> {
        if !replay {
            return Ok((None, Arc::clone(clock)));
        }
        let f = Self::open(node)?;
        let c = f.clock();
        Ok((Some(f), c))
    }

    /// The node's clock (moves only with the replayer's steps).
    pub fn clock(&self) -> Arc<dyn Clock> {
        Arc::new(self.clock.clone())
    }

    /// What to attach to the node's WaitSet.
    pub fn listener(&self) -> &iceoryx2::port::listener::Listener<IpcService> {
        self.steps.listener()
    }

    /// Sends the "ready" answer (step 0). Call once every input port is open.
    pub fn ready(&self) -> Result<(), TransportError> {
        self.answer()
    }

    /// Takes the newest step: moves the clock to its time. None when no new step came (the
    /// wake-up was not the replayer's; the node must not act on it).
    pub fn step(&self) -> Option<Step> {
        let mut newest: Option<ReplayClock> = None;
        let _ = self.steps.for_each(|s| {
            let c = *s.payload();
            if c.layout_hash == my_layout_hash() && c.seq > self.seq.get() {
                newest = Some(c);
            }
        });
        match newest {
            Some(c) => {
                self.clock.set(c.now_ns);
                self.seq.set(c.seq);
                Some(if c.kind == REPLAY_WAKE {
                    Step::Wake
                } else {
                    Step::Deliver
                })
            }
            None => None,
        }
    }

    /// Tells the replayer the current step is handled (its outputs are sent).
    pub fn done(&self) -> Result<(), TransportError> {
        self.answer()
    }

    fn answer(&self) -> Result<(), TransportError> {
        self.done.send_value(
            ReplayClock {
                layout_hash: my_layout_hash(),
                seq: self.seq.get(),
                now_ns: self.clock.now_ns(),
                ..Default::default()
            },
            (),
        )?;
        Ok(())
    }
}

/// Why a step did not complete.
#[derive(Debug, thiserror::Error)]
pub enum DriveError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("the replayed node did not answer step {seq} within {waited_s:.0} s")]
    Timeout { seq: u64, waited_s: f64 },
    #[error("the replayed node ended before step {seq}: {status}")]
    NodeEnded { seq: u64, status: String },
}

/// The replayer's side: sends steps and waits for the node's answers.
pub struct ClockDriver {
    steps: ReplayClockOutlet,
    done: ReplayClockInlet,
    seq: u64,
    /// Longest wait for one answer (a vehicle's detector on a cloud; the node's start-up).
    pub timeout: Duration,
}

impl ClockDriver {
    /// Opens the services; do this before the node starts, so its first answer is not lost.
    pub fn open(node: &Node<IpcService>) -> Result<Self, TransportError> {
        Ok(Self {
            steps: crate::replay_clock_outlet(node)?,
            done: crate::replay_done_inlet(node)?,
            seq: 0,
            timeout: Duration::from_secs(60),
        })
    }

    /// Waits for the node's "ready" (step 0). `alive` is asked while waiting: `Err(status)`
    /// once the node process has ended.
    pub fn wait_ready(
        &mut self,
        alive: &mut dyn FnMut() -> Result<(), String>,
    ) -> Result<(), DriveError> {
        self.wait_for(0, alive)
    }

    /// Moves the node's clock to `now_ns` and waits until it has handled everything sent
    /// before this call (and, for [`Step::Wake`], decided).
    pub fn step(
        &mut self,
        now_ns: u64,
        step: Step,
        alive: &mut dyn FnMut() -> Result<(), String>,
    ) -> Result<(), DriveError> {
        self.seq += 1;
        self.steps
            .send_value(
                ReplayClock {
                    layout_hash: my_layout_hash(),
                    seq: self.seq,
                    now_ns,
                    kind: match step {
                        Step::Wake => REPLAY_WAKE,
                        Step::Deliver => REPLAY_DELIVER,
                    },
                    _reserved: 0,
                },
                (),
            )
            .map_err(TransportError::from)?;
        self.wait_for(self.seq, alive)
    }

    /// Steps sent so far.
    pub fn steps(&self) -> u64 {
        self.seq
    }

    fn wait_for(
        &mut self,
        seq: u64,
        alive: &mut dyn FnMut() -> Result<(), String>,
    ) -> Result<(), DriveError> {
        // Real time here only bounds how long the replayer waits for a dead or stuck node; it
        // never enters the node's decisions.
        let t0 = Instant::now();
        loop {
            let mut answered = false;
            let _ = self.done.for_each(|s| {
                let c = s.payload();
                answered |= c.layout_hash == my_layout_hash() && c.seq >= seq;
            });
            if answered {
                return Ok(());
            }
            alive().map_err(|status| DriveError::NodeEnded { seq, status })?;
            if t0.elapsed() > self.timeout {
                return Err(DriveError::Timeout {
                    seq,
                    waited_s: t0.elapsed().as_secs_f64(),
                });
            }
            let _ = self
                .done
                .listener()
                .timed_wait(|_| {}, Duration::from_millis(20));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Domain;

    /// Lockstep over real iceoryx2: each step reaches the follower with its time and kind
    /// before the driver goes on, and a dead follower is reported, not waited for forever.
    #[test]
    fn steps_arrive_in_lockstep_with_their_time_and_kind() {
        let prefix = format!(
            "invsu_rclock_{}_{}_",
            std::process::id(),
            crate::clock::mono_now_ns() % 1_000_000_000
        );
        let domain = Domain::new(&prefix).unwrap();
        let node = domain.node("replayer", false).unwrap();
        let mut driver = ClockDriver::open(&node).unwrap();
        let (seen_tx, seen_rx) = std::sync::mpsc::channel();
        let follower = {
            let domain = domain.clone();
            std::thread::spawn(move || {
                let node = domain.node("edge", false).unwrap();
                let f = ClockFollower::open(&node).unwrap();
                let clock = f.clock();
                f.ready().unwrap();
                let mut steps = 0;
                while steps < 3 {
                    match f.step() {
                        Some(s) => {
                            seen_tx.send((clock.now_ns(), s)).unwrap();
                            f.done().unwrap();
                            steps += 1;
                        }
                        None => std::thread::sleep(Duration::from_millis(1)),
                    }
                }
            })
        };
        let mut alive = || Ok(());
        driver.wait_ready(&mut alive).unwrap();
        for (t, s) in [(100, Step::Deliver), (100, Step::Wake), (250, Step::Wake)] {
            driver.step(t, s, &mut alive).unwrap();
            // Answered: the follower has taken this step, at this time, already.
            assert_eq!(seen_rx.try_recv().unwrap(), (t, s));
        }
        assert_eq!(driver.steps(), 3);
        follower.join().unwrap();
        // Nobody answers now: the driver reports the node as ended instead of waiting.
        let mut dead = || Err("exit status: 1".to_string());
        match driver.step(300, Step::Wake, &mut dead) {
            Err(DriveError::NodeEnded { seq: 4, .. }) => {}
            other => panic!("{other:?}"),
        }
    }
}
