//! Training and evaluation of the concept policy models (paper Section 5.2, appendices B, C, E).
//!
//! - [`config`]: every hyperparameter, saved beside each checkpoint;
//! - [`ppo`]: recurrent MAPPO with the concept loss (rollout, GAE, update);
//! - [`ppo_loss`]: the same minibatch loss on flat vectors with its output gradients, for the
//!   fused CPU update;
//! - [`metrics`]: what a run reports per iteration, and reading `metrics.jsonl` back;
//! - [`gae`], [`valuenorm`]: advantage estimation and return normalisation;
//! - [`run`]: the training loop with checkpoints, resume, best-by-evaluation and metrics files;
//! - [`run_dir`]: the run folder's layout and typed readers of what the loop writes there;
//! - [`eval`]: win rates, intervened win rates and concept errors over fixed seeds;
//! - [`curves`]: a run's learning curves (drawn with `intervene_plot`).

#![warn(missing_docs)]

pub mod config;
pub mod curves;
pub mod eval;
pub mod gae;
pub mod metrics;
pub mod ppo;
pub mod ppo_loss;
pub mod run;
pub mod run_dir;
pub mod valuenorm;

pub use config::{TrainConfig, UpdatePath};
pub use eval::{evaluate, EvalReport, EvalSpec};
pub use metrics::{IterationMetrics, MetricsLine};
pub use ppo::Ppo;
pub use run::{train, Observer, RunEnd, Start};
pub use run_dir::RunDir;
