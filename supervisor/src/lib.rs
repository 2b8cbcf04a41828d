//! The Supervisory Agent's side of the controller: for now the operator console (shell
//! commands that send targets and requests and follow the published state). Mission
//! decision and the cooperative mission of paper §7.2 come with their issue. It depends
//! on `rt-core` only and talks to the other agents through services; the `robot`
//! launcher that starts every process is its own crate.
#![warn(missing_docs)]

pub mod console;
