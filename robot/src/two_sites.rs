//! The paper's deployment on one machine: the on-board site (sim plant, OLMRA, OLARA,
//! gateway) and the off-board site (gateway, piloting agents, console) in two iceoryx2
//! domains, so that the only path between them is the gateway pair over Zenoh with TLS.
//! The site pair's files come from [`gateway::pair`].

pub use gateway::pair::{OFFBOARD_TEMPLATE, ONBOARD_TEMPLATE, free_port, make, site_text};

/// The iceoryx2 domain of the on-board site.
pub const ONBOARD_DOMAIN: &str = "onboard";
/// The iceoryx2 domain of the off-board site.
pub const OFFBOARD_DOMAIN: &str = "offboard";
