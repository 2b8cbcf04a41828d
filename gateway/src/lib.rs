//! The network gateway (its own issue): it will extend chosen iceoryx2 services over Zenoh
//! between the on-board and the off-board PC, with authentication. It is the only crate
//! that will depend on Zenoh, so nothing else pulls in a network stack.
