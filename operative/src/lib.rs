//! The operative layers of the RobuTER/ULM controller (paper §6.1 and §6.2): OLMRA drives
//! the mobile base, OLARA the manipulator, each as a fixed-period RT cycle between the
//! CAN cards and the iceoryx2 services.
//!
//! The layers are plain structs stepped with the cycle time, a [`CanBus`](rt_core::can::CanBus)
//! and an io port ([`io::BaseIo`], [`io::ArmIo`]), so the same code runs in the
//! `operative` process (iceoryx2 ports, simulated or SocketCAN bus, [`run`]), in lockstep
//! inside the simulator (loopback bus, memory ports) and in trace replay. A step never
//! allocates, locks, blocks or logs (`tests/no_alloc.rs`); the one allocation left in the
//! deployed cycle is iceoryx2's own, one small `Rc` per published sample (see [`io`]).
//!
//! Modules, named after the paper's threads: [`supervision`] (command gate, modes,
//! watchdog, emergency stop, card supervision), [`navigation`] (to a target with obstacle avoidance), [`movement`] (joint profiles),
//! [`olmra`] and [`olara`] (the two cycles), [`layer`] (what they share: the
//! [`OperativeLayer`] trait and the one core of receive, gate, request end, publish tail
//! and shutdown), [`io`] (commands and state), [`counters`] (shared with the status
//! publisher), [`run`] (the process).
#![warn(missing_docs)]
#![deny(unsafe_op_in_unsafe_fn)]

pub mod counters;
pub mod io;
pub mod layer;
pub mod movement;
pub mod navigation;
pub mod olara;
pub mod olmra;
pub mod run;
pub mod supervision;

pub use counters::LayerCounters;
pub use io::{ArmIo, BaseIo, IceoryxArmIo, IceoryxBaseIo, MemoryArmIo, MemoryBaseIo};
pub use layer::{CommandQueue, FromKnowledgeBase, LayerIo, OperativeLayer, Step};
pub use olara::Olara;
pub use olmra::Olmra;
