//! In-memory CAN buses for lockstep simulation in one thread: a [`LoopbackHub`] with any
//! number of endpoints, and [`pair`] for the common two-ended case.
//!
//! Semantics are the simulated bus's: a broadcast bus where a frame sent by one endpoint is
//! received by every other endpoint, in order, and never by its sender. Each endpoint has
//! a fixed-capacity receive queue (`heapless::Deque`, `N` frames); a send that would
//! overflow any receiver's queue is refused with [`CanBusError::TxFull`] and delivered to
//! nobody, so a lockstep run stays deterministic. Single-threaded by design
//! (`Rc<RefCell<..>>`): no lock, no allocation in `send`/`try_recv`.

use super::{CanBus, CanBusError, CanFrame, RxFrame};
use core::cell::RefCell;
use heapless::Deque;
use std::rc::Rc;

/// Default receive-queue capacity (frames) of a loopback endpoint.
pub const DEFAULT_CAPACITY: usize = 64;

struct Hub<const N: usize> {
    queues: Vec<Deque<RxFrame, N>>,
    time_ns: u64,
}

/// A broadcast bus in memory; make endpoints with [`LoopbackHub::endpoint`].
#[derive(Clone)]
pub struct LoopbackHub<const N: usize = DEFAULT_CAPACITY> {
    inner: Rc<RefCell<Hub<N>>>,
}

impl<const N: usize> Default for LoopbackHub<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> LoopbackHub<N> {
    /// A bus without endpoints.
    pub fn new() -> Self {
        Self {
            inner: Rc::new(RefCell::new(Hub {
                queues: Vec::new(),
                time_ns: 0,
            })),
        }
    }

    /// Sets the bus's virtual time (ns): frames sent from now on carry it as their stamp.
    pub fn set_time_ns(&self, t_ns: u64) {
        self.inner.borrow_mut().time_ns = t_ns;
    }

    /// A new endpoint on this bus (setup time: allocates its queue).
    pub fn endpoint(&self) -> LoopbackBus<N> {
        let mut hub = self.inner.borrow_mut();
        hub.queues.push(Deque::new());
        LoopbackBus {
            hub: self.inner.clone(),
            index: hub.queues.len() - 1,
        }
    }
}

/// One endpoint of a [`LoopbackHub`].
pub struct LoopbackBus<const N: usize = DEFAULT_CAPACITY> {
    hub: Rc<RefCell<Hub<N>>>,
    index: usize,
}

impl<const N: usize> LoopbackBus<N> {
    /// Frames waiting in this endpoint's receive queue.
    pub fn pending(&self) -> usize {
        self.hub
            .borrow()
            .queues
            .get(self.index)
            .map_or(0, |q| q.len())
    }
}

/// Two connected endpoints with receive queues of `N` frames.
pub fn pair<const N: usize>() -> (LoopbackBus<N>, LoopbackBus<N>) {
    let hub = LoopbackHub::<N>::new();
    (hub.endpoint(), hub.endpoint())
}

impl<const N: usize> CanBus for LoopbackBus<N> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanBusError> {
        frame.validate()?;
        let mut hub = self.hub.borrow_mut();
        let me = self.index;
        if hub
            .queues
            .iter()
            .enumerate()
            .any(|(i, q)| i != me && q.is_full())
        {
            return Err(CanBusError::TxFull);
        }
        let rx = RxFrame {
            frame: *frame,
            stamp_ns: hub.time_ns,
        };
        for (i, q) in hub.queues.iter_mut().enumerate() {
            if i != me {
                // Room was checked above; single thread, so it cannot have changed.
                let _ = q.push_back(rx);
            }
        }
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<RxFrame>, CanBusError> {
        let mut hub = self.hub.borrow_mut();
        Ok(hub.queues.get_mut(self.index).and_then(|q| q.pop_front()))
    }
}
