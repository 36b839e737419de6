//! The two ends of a data service (an [`Outlet`] sends, an [`Inlet`] receives; each with the
//! service's event port) and the typed operations nodes use on them: loan (zeroed, or filled
//! in order) → write → send + notify, and receive newest / receive all behind the
//! layout-hash + run-id check of an [`Accept`]. Nodes never touch the iceoryx2 ports nor write
//! `unsafe`; the 20 Hz path gets `Copy` errors ([`SampleError`]) and allocates nothing.

use crate::IpcService;
use core::fmt::Debug;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::{Notifier, NotifierNotifyError};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use invs_msgs::{
    FlStatus, FrameHeader, GlobalMap, MapHeader, ModelHeader, ObjectList, PhaseMsg, SeenList,
    TeacherList, TruthList, UploadHeader,
};
use std::mem::MaybeUninit;

/// A failure on the 20 Hz path: iceoryx2's own `Copy` error enums, nothing allocated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SampleError {
    #[error("loan failed ({0:?})")]
    Loan(LoanError),
    #[error("send failed ({0:?})")]
    Send(SendError),
    #[error("receive failed ({0:?})")]
    Receive(ReceiveError),
    #[error("sent, but the listeners were not notified ({0:?})")]
    Notify(NotifierNotifyError),
}

/// A header (or payload) stamped with the sender's layout hash and run id.
pub trait Stamped {
    fn layout_hash(&self) -> u64;
    fn run_id(&self) -> u64;
}

macro_rules! stamped {
    ($($t:ty),*) => {$(
        impl Stamped for $t {
            fn layout_hash(&self) -> u64 {
                self.layout_hash
            }
            fn run_id(&self) -> u64 {
                self.run_id
            }
        }
    )*};
}
stamped!(
    FrameHeader,
    MapHeader,
    ModelHeader,
    PhaseMsg,
    FlStatus,
    UploadHeader
);

/// Which samples a reader takes: this build's message layout and one run (`run_id` 0: any
/// run). The one home of the layout-hash + run-id check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Accept {
    pub layout_hash: u64,
    pub run_id: u64,
}

impl Accept {
    /// Samples of run `run_id` (0: of any run) and this process's layout.
    pub fn run(run_id: u64) -> Self {
        Self {
            layout_hash: crate::my_layout_hash(),
            run_id,
        }
    }

    /// Samples of this layout, whatever their run.
    pub fn any_run() -> Self {
        Self::run(0)
    }

    #[inline]
    pub fn admits(&self, s: &impl Stamped) -> bool {
        s.layout_hash() == self.layout_hash && (self.run_id == 0 || s.run_id() == self.run_id)
    }

    /// As [`Accept::admits`], but a filter of any run first adopts the run of the first
    /// sample of this layout (nodes started by hand join the world's run).
    #[inline]
    pub fn admits_adopting(&mut self, s: &impl Stamped) -> bool {
        if s.layout_hash() != self.layout_hash {
            return false;
        }
        if self.run_id == 0 {
            self.run_id = s.run_id();
        }
        s.run_id() == self.run_id
    }
}

/// A payload that may be zeroed in place before it is filled.
///
/// # Safety
/// All-zero bytes must be a valid value of the type (integers and floats only).
pub unsafe trait ZeroValid: Sized {}
// SAFETY: `#[repr(C)]` structs of integers, floats and arrays of them (runtime/msgs).
unsafe impl ZeroValid for ObjectList {}
// SAFETY: as above.
unsafe impl ZeroValid for GlobalMap {}
// SAFETY: as above.
unsafe impl ZeroValid for TruthList {}
// SAFETY: as above.
unsafe impl ZeroValid for TeacherList {}
// SAFETY: as above.
unsafe impl ZeroValid for SeenList {}

/// Sending side of a data service and its event service.
pub struct Outlet<P: ?Sized + Debug + IceoryxSend + 'static, H: Debug + ZeroCopySend + 'static> {
    pub(super) publisher: Publisher<IpcService, P, H>,
    pub(super) notifier: Notifier<IpcService>,
    pub name: String,
    pub(super) _data: PubSubFactory<IpcService, P, H>,
    pub(super) _event: EventFactory<IpcService>,
}

/// Receiving side of a data service and its event service.
pub struct Inlet<P: ?Sized + Debug + IceoryxSend + 'static, H: Debug + ZeroCopySend + 'static> {
    pub(super) subscriber: Subscriber<IpcService, P, H>,
    pub(super) listener: Listener<IpcService>,
    pub name: String,
    pub(super) _data: PubSubFactory<IpcService, P, H>,
    pub(super) _event: EventFactory<IpcService>,
}

/// A loaned, fully initialised sample: write its payload and header (through `Deref` to
/// iceoryx2's `SampleMut`), then [`Loan::send`] it.
pub struct Loan<'a, P: ?Sized + Debug + IceoryxSend + 'static, H: Debug + ZeroCopySend + 'static> {
    sample: SampleMut<IpcService, P, H>,
    outlet: &'a Outlet<P, H>,
}

impl<P: ?Sized + Debug + IceoryxSend, H: Debug + ZeroCopySend> core::ops::Deref for Loan<'_, P, H> {
    type Target = SampleMut<IpcService, P, H>;
    fn deref(&self) -> &Self::Target {
        &self.sample
    }
}

impl<P: ?Sized + Debug + IceoryxSend, H: Debug + ZeroCopySend> core::ops::DerefMut
    for Loan<'_, P, H>
{
    fn deref_mut(&mut self) -> &mut Self::Target {
        &mut self.sample
    }
}

impl<P: ?Sized + Debug + IceoryxSend, H: Debug + ZeroCopySend> Loan<'_, P, H> {
    /// Sends and wakes the service's listeners; the number of subscribers reached.
    pub fn send(self) -> Result<usize, SampleError> {
        let n = self.sample.send().map_err(SampleError::Send)?;
        self.outlet.notify()?;
        Ok(n)
    }
}

/// Writes a slice sample in order; what is not written is zero-filled by the transport.
pub struct SliceWriter<'a, T> {
    buf: &'a mut [MaybeUninit<T>],
    len: usize,
}

impl<T> SliceWriter<'_, T> {
    /// Appends `v`; false (and `v` dropped) when the loan is full.
    #[inline]
    pub fn push(&mut self, v: T) -> bool {
        match self.buf.get_mut(self.len) {
            Some(slot) => {
                slot.write(v);
                self.len += 1;
                true
            }
            None => false,
        }
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl<P: ?Sized + Debug + IceoryxSend, H: Debug + ZeroCopySend> Outlet<P, H> {
    fn notify(&self) -> Result<(), SampleError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(SampleError::Notify)
    }

    /// Connects subscribers that joined since the last send and hands them the history (iceoryx2
    /// does this only on send or here), so a restarted node gets the latest sample at once.
    pub fn offer_history(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = self.publisher.update_connections();
    }

    /// The iceoryx2 publisher itself, for benchmarks that measure iceoryx2; nodes use the
    /// typed operations.
    pub fn raw_publisher(&self) -> &Publisher<IpcService, P, H> {
        &self.publisher
    }
}

impl<P: Debug + ZeroCopySend, H: Debug + ZeroCopySend + Default> Outlet<P, H> {
    /// Loan, write `payload` and `header`, send, notify (small payloads: tick, phase, status).
    pub fn send_value(&self, payload: P, header: H) -> Result<usize, SampleError> {
        let s = self.publisher.loan_uninit().map_err(SampleError::Loan)?;
        let mut s = s.write_payload(payload);
        *s.user_header_mut() = header;
        Loan {
            sample: s,
            outlet: self,
        }
        .send()
    }

    /// A sample whose payload is zeroed in place: no 10–24 KB value is built on the stack
    /// and copied (object lists, maps, truth).
    pub fn loan_zeroed(&self) -> Result<Loan<'_, P, H>, SampleError>
    where
        P: ZeroValid,
    {
        let mut s = self.publisher.loan_uninit().map_err(SampleError::Loan)?;
        // SAFETY: `P: ZeroValid` makes all-zero bytes a valid `P`; the payload is zeroed in
        // place before it is assumed initialised.
        let sample = unsafe {
            s.payload_mut().as_mut_ptr().write_bytes(0, 1);
            s.assume_init()
        };
        Ok(Loan {
            sample,
            outlet: self,
        })
    }
}

impl<T: Debug + ZeroCopySend + Copy + Default, H: Debug + ZeroCopySend + Default> Outlet<[T], H> {
    /// A slice sample of `len` elements that `fill` writes in order; the rest is zero-filled,
    /// so every byte an outside reader can see is initialised. Also returns `fill`'s result.
    pub fn loan_slice_with<R>(
        &self,
        len: usize,
        fill: impl FnOnce(&mut SliceWriter<'_, T>) -> R,
    ) -> Result<(Loan<'_, [T], H>, R), SampleError> {
        let mut s = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(SampleError::Loan)?;
        let buf = s.payload_mut();
        let mut w = SliceWriter { buf, len: 0 };
        let r = fill(&mut w);
        let n = w.len;
        buf[n..].fill(MaybeUninit::new(T::default()));
        // SAFETY: elements 0..n were written by the writer and n.. were just filled.
        let sample = unsafe { s.assume_init() };
        Ok((
            Loan {
                sample,
                outlet: self,
            },
            r,
        ))
    }

    /// Loan, copy `items`, write `header`, send, notify. An empty slice goes out as one
    /// default element (the header's count says how many are valid).
    pub fn send_slice(&self, items: &[T], header: H) -> Result<usize, SampleError> {
        let s = self
            .publisher
            .loan_slice_uninit(items.len().max(1))
            .map_err(SampleError::Loan)?;
        let mut s = if items.is_empty() {
            s.write_from_fn(|_| T::default())
        } else {
            s.write_from_slice(items)
        };
        *s.user_header_mut() = header;
        Loan {
            sample: s,
            outlet: self,
        }
        .send()
    }
}

/// What [`Inlet::receive_newest`] found: the newest sample and how many older ones it dropped.
pub struct Newest<T> {
    pub sample: Option<T>,
    pub older: u32,
}

impl<P: ?Sized + Debug + IceoryxSend, H: Debug + ZeroCopySend> Inlet<P, H> {
    /// Consumes pending event activations so the listener's fd goes quiet again.
    fn drain_events(&self) {
        let _ = self.listener.try_wait(|_| {});
    }

    /// The event port, to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<IpcService> {
        &self.listener
    }

    /// A sample is waiting (e.g. the history of a run in progress).
    pub fn has_samples(&self) -> bool {
        self.subscriber.has_samples().unwrap_or(false)
    }

    /// The iceoryx2 subscriber itself, for benchmarks that measure iceoryx2; nodes use the
    /// typed operations.
    pub fn raw_subscriber(&self) -> &Subscriber<IpcService, P, H> {
        &self.subscriber
    }
}

// iceoryx2 has one `receive` for sized payloads and one for slices: the same operations twice.
macro_rules! inlet_ops {
    ($payload:ty, $($g:ident),*) => {
        impl<$($g: Debug + ZeroCopySend,)* H: Debug + ZeroCopySend> Inlet<$payload, H> {
            /// Takes everything queued and keeps the newest; a receive failure ends the drain
            /// (an error only if nothing was received).
            pub fn receive_newest(&self) -> Result<Newest<Sample<IpcService, $payload, H>>, SampleError> {
                self.drain_events();
                let mut n = Newest { sample: None, older: 0 };
                loop {
                    match self.subscriber.receive() {
                        Ok(Some(s)) => n.older += n.sample.replace(s).is_some() as u32,
                        Ok(None) => return Ok(n),
                        Err(_) if n.sample.is_some() => return Ok(n),
                        Err(e) => return Err(SampleError::Receive(e)),
                    }
                }
            }

            /// Hands every queued sample to `f` in order; how many there were.
            pub fn for_each(
                &self,
                mut f: impl FnMut(&Sample<IpcService, $payload, H>),
            ) -> Result<usize, SampleError> {
                self.drain_events();
                let mut n = 0;
                loop {
                    match self.subscriber.receive() {
                        Ok(Some(s)) => {
                            f(&s);
                            n += 1;
                        }
                        Ok(None) => return Ok(n),
                        Err(e) => return Err(SampleError::Receive(e)),
                    }
                }
            }

            /// [`Inlet::for_each`] over the samples `accept` admits (by their header); the
            /// others are dropped. How many were admitted.
            pub fn for_each_accepted(
                &self,
                accept: &Accept,
                mut f: impl FnMut(&Sample<IpcService, $payload, H>),
            ) -> Result<usize, SampleError>
            where
                H: Stamped,
            {
                let mut n = 0;
                self.for_each(|s| {
                    if accept.admits(s.user_header()) {
                        f(s);
                        n += 1;
                    }
                })?;
                Ok(n)
            }
        }
    };
}
inlet_ops!(P, P);
inlet_ops!([T], T);
