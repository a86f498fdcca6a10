//! Training and evaluation of the concept policy models (paper Section 5.2, appendices B, C, E).
//!
//! - [`config`]: every hyperparameter, saved beside each checkpoint;
//! - [`ppo`]: recurrent MAPPO with the concept loss (rollout, GAE, update);
//! - [`ppo_loss`]: the same minibatch loss on flat vectors with its output gradients, for the
//!   fused CPU update;
//! - [`metrics`]: what a run reports per iteration, and reading `metrics.jsonl` back;
//! - [`gae`], [`valuenorm`]: advantage estimation and return normalisation;
//! - [`run`]: the training loop with checkpoints, resume, best-by-evaluation and metrics files;
//! - [`eval`]: win rates, intervened win rates and concept errors over fixed seeds;
//! - [`plot`]: figures (ticks, grid, legends, bands) as SVG and PNG, and a run's learning curves.

#![warn(missing_docs)]

pub mod config;
pub mod eval;
pub mod gae;
pub mod metrics;
pub mod plot;
pub mod ppo;
pub mod ppo_loss;
pub mod run;
pub mod valuenorm;

pub use config::{TrainConfig, UpdatePath};
pub use eval::{evaluate, EvalReport, EvalSpec};
pub use metrics::{IterationMetrics, MetricsLine};
pub use ppo::Ppo;
pub use run::{train, Observer, RunEnd, Start};
