//! piloting: the piloting layer of the RobuTER/ULM agents (PLMRA for the base, PLARA for
//! the manipulator, paper §4).
//!
//! [`kin`] is PLARA's Position Calculation (DKM, IKM, workspace test) as a JSON-lines
//! service, the logic of the `kin` tool.
#![warn(missing_docs)]

pub mod kin;
