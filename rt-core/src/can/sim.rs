//! The simulated CAN bus `can0` of the sim plant: a broadcast bus over one iceoryx2
//! publish-subscribe service, `robuter/<robot>/can/can0` ([`SimCanTopic`]).
//!
//! Every node on the bus (the operative loops, the simulated MPC555 cards, a sniffer) has
//! one publisher and one subscriber on the service, and drops the frames whose
//! `header.sender` is its own node id, so a sender never receives its own frame, as on
//! SocketCAN. This transport was chosen because it is
//! - zero-copy and lock-free (shared memory, ~1 µs one way when polled), so the RT cycle
//!   can drain and send frames without a system call;
//! - a broadcast bus like the real one: every subscriber sees every frame, in order;
//! - sniffable: any process can open a subscriber and log the traffic in candump format
//!   (see `trace`), without the nodes knowing;
//! - restart-tolerant: a node that dies is cleaned up by iceoryx2 when a peer opens the
//!   service or a node, and the restarted node just opens the service again.
//!
//! Frames carry a sequence number and a `CLOCK_MONOTONIC` stamp ([`now_ns`]) in their
//! header. Frames from shared memory are untrusted: one with a bad length or id is dropped
//! and counted.

use super::{CAN_MAX_DLEN, CanBus, CanBusError, CanFrame, RxFrame};
use crate::cycle::now_ns;
use crate::frames::{Header, SimCanFrame};
use crate::services::{self, Ipc, Pub, ServiceError, SimCanTopic, Sub};
use iceoryx2::node::Node;
use iceoryx2::port::LoanError;

/// One node's endpoint on the simulated bus.
pub struct SimCanBus {
    publisher: Pub<SimCanFrame>,
    subscriber: Sub<SimCanFrame>,
    node_id: u32,
    seq: u64,
    dropped_malformed: u64,
}

impl core::fmt::Debug for SimCanBus {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SimCanBus")
            .field("node_id", &self.node_id)
            .field("seq", &self.seq)
            .finish_non_exhaustive()
    }
}

impl SimCanBus {
    /// Joins the bus of `robot` as node `node_id` (an [`agent`](crate::frames::agent) id or
    /// any id unique on the bus), with a publisher and a subscriber on `node`.
    pub fn open(node: &Node<Ipc>, robot: &str, node_id: u32) -> Result<Self, ServiceError> {
        let publisher = services::publisher::<SimCanTopic>(node, robot)?;
        let subscriber = services::subscriber::<SimCanTopic>(node, robot)?;
        Ok(Self {
            publisher,
            subscriber,
            node_id,
            seq: 0,
            dropped_malformed: 0,
        })
    }

    /// This node's id on the bus.
    pub fn node_id(&self) -> u32 {
        self.node_id
    }

    /// Frames sent since open.
    pub fn sent(&self) -> u64 {
        self.seq
    }

    /// Received frames dropped because their length or id was invalid.
    pub fn dropped_malformed(&self) -> u64 {
        self.dropped_malformed
    }
}

impl CanBus for SimCanBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanBusError> {
        frame.validate()?;
        // Bytes past `len` (and all of a remote frame's) are sent as 0.
        let mut clean = *frame;
        let keep = if frame.rtr { 0 } else { usize::from(frame.len) };
        clean.data[keep..].fill(0);
        let header = Header::new(self.node_id, self.seq, now_ns());
        match services::publish(&self.publisher, SimCanFrame::from_can(header, &clean)) {
            Ok(()) => {
                self.seq += 1;
                Ok(())
            }
            Err(LoanError::OutOfMemory | LoanError::ExceedsMaxLoans) => Err(CanBusError::TxFull),
            Err(_) => Err(CanBusError::Disconnected),
        }
    }

    fn try_recv(&mut self) -> Result<Option<RxFrame>, CanBusError> {
        loop {
            let sample = match self.subscriber.receive() {
                Ok(Some(s)) => s,
                Ok(None) => return Ok(None),
                Err(_) => return Err(CanBusError::Disconnected),
            };
            let raw = *sample.payload();
            drop(sample);
            if raw.header.sender == self.node_id {
                continue;
            }
            let frame = CanFrame {
                len: raw.len,
                ..raw.to_can()
            };
            if usize::from(raw.len) > CAN_MAX_DLEN || frame.validate().is_err() {
                self.dropped_malformed += 1;
                continue;
            }
            return Ok(Some(RxFrame {
                frame,
                stamp_ns: raw.header.stamp_ns,
            }));
        }
    }
}
