//! The operative layers' test rigs (fake cards, lockstep rigs) live in `harness::rigs`,
//! beside the lockstep harness, so that every test that needs a fake card shares one.
#![allow(unused_imports)]

pub use harness::rigs::*;
