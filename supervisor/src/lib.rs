//! The Supervisory Agent's side of the controller: for now the operator console (shell
//! commands that send targets and follow the published state) and the `robot` launcher.
//! Mission decision and the cooperative mission of paper §7.2 come with their issue.
#![warn(missing_docs)]

pub mod console;
pub mod launcher;
