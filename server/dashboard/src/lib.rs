//! The intervention dashboard (the product's face): a headless server that steps the tag game and
//! the concept policy for each browser session, streams agent states and live concept predictions
//! over a WebSocket (and to Rerun), and applies operator overrides in the concept layer.
//!
//! - [`protocol`]: the versioned wire protocol (the one Rust definition);
//! - [`session`]: one session's logic, free of networking (episodes, twins, overrides, batches);
//! - [`overrides`]: overrides and oracle groups as the model's (mask, values) intervention;
//! - [`models`]: the playable checkpoints;
//! - [`calibration`]: each model's continuous miss rates per game, for the live suggestion;
//! - [`rerun_log`]: live Rerun streams and `.rrd` export;
//! - [`config`]: `serve`'s settings and their validation;
//! - [`server`]: the shared state and [`start`];
//! - [`routes`]: the axum router (static files, `/ws`, `/api/*`) and its layers;
//! - [`guard`]: the Host / Origin check and the token, as middleware;
//! - [`ws`]: one WebSocket session as a task (limits, timeouts, the writer);
//! - [`error`]: the HTTP refusals, as one error type.
//!
//! Data flows one way: a client message is parsed ([`protocol`]) into a request the [`session`]
//! handles; its replies go back out through [`ws`]'s writer and, when streaming, [`rerun_log`].

#![warn(missing_docs)]

pub mod calibration;
pub mod config;
pub mod error;
pub mod guard;
pub mod models;
pub mod overrides;
pub mod protocol;
pub mod rerun_log;
pub mod routes;
pub mod server;
pub mod session;
pub mod ws;

pub use config::ServerConfig;
pub use server::{start, RunningServer};
