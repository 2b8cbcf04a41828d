//! sim-plant: the simulated RobuTER/ULM behind its CAN bus — the four MPC555 cards and the
//! sonar card, the physics of the differential-drive base and of the ULM arm, the sonar
//! belt, the front laser and the world they move in (Hentout et al., §5).
//!
//! - [`world`]: world files (walls, boxes, objects, start pose, demo target), validated.
//! - [`plant`]: [`Plant`], the whole plant stepped on a virtual clock over any
//!   [`CanBus`](rt_core::can::CanBus): deterministic for a seed, for lockstep and replay.
//! - [`base`], [`arm`], [`sensors`], [`cards`], [`geometry`], [`rng`]: its parts.
//! - [`lockstep`]: plant and both operative layers in one thread over an in-memory bus.
//! - [`replay`]: candump traces in, candump traces out, byte-identical run after run.
//! - [`realtime`]: the `sim-plant run` loop on the iceoryx2 sim bus.
#![warn(missing_docs)]
#![deny(unsafe_op_in_unsafe_fn)]

pub mod arm;
pub mod base;
pub mod cards;
pub mod cli;
pub mod geometry;
pub mod lockstep;
pub mod plant;
pub mod realtime;
pub mod replay;
pub mod rng;
pub mod sensors;
pub mod world;

pub use plant::{Plant, PlantOptions, StepEvents};
pub use world::{World, WorldError};
