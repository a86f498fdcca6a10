//! The intervention dashboard (the product's face): a headless server that steps the tag game and
//! the concept policy for each browser session, streams agent states and live concept predictions
//! over a WebSocket (and to Rerun), and applies operator overrides in the concept layer.
//!
//! - [`protocol`]: the versioned wire protocol (the one Rust definition);
//! - [`session`]: one session's logic, free of networking (episodes, twins, overrides, batches);
//! - [`overrides`]: overrides and oracle groups as the model's (mask, values) intervention;
//! - [`models`]: the playable checkpoints;
//! - [`rerun_log`]: live Rerun streams and `.rrd` export;
//! - [`server`]: axum routes, sessions as tasks, limits and security;
//! - [`client`]: a WebSocket client speaking the protocol (tests and the load benchmark).

#![warn(missing_docs)]

pub mod client;
pub mod models;
pub mod overrides;
pub mod protocol;
pub mod rerun_log;
pub mod server;
pub mod session;

pub use server::{start, RunningServer, ServerConfig};
