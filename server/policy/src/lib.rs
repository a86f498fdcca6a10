//! Concept policy models for the tag game (paper Section 4, appendices B-E), in burn.
//!
//! - [`agent`]: a policy playing one game's defenders, with overrides;
//! - [`suggest`]: the suggestion rule (which group to check next) and its calibration;
//! - [`model`]: the network (FC, FC, LSTM, concept and residual layers, IterNorm, group softmax,
//!   interventions, policy and value heads) and its variants;
//! - [`iternorm`]: the whitening layer; [`lstm`]: the recurrent layer with episode resets;
//! - [`loss`]: focal loss and the concept loss;
//! - [`fused`]: the network's training-mode forward and backward by hand, for fast CPU updates;
//! - [`checkpoint`]: config + weights on disk, with clear errors;
//! - [`export`]: the weights as safetensors for other frameworks (the Python package's format);
//! - [`device`]: the backend choice (CPU by default, wgpu behind the `gpu` feature).

#![warn(missing_docs)]

pub mod agent;
pub mod checkpoint;
pub mod device;
pub mod export;
pub mod fused;
pub mod iternorm;
pub mod loss;
pub mod lstm;
pub mod model;
pub mod suggest;

pub use agent::{AgentStep, NodeOverrides, PolicyAgent, Sampling};
pub use checkpoint::{load_policy, save_policy, CheckpointError};
pub use lstm::LstmState;
pub use model::{ConceptPolicy, Intervention, ModelConfig, Output, PolicyNet, Variant};
