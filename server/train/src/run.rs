//! The training loop around [`Ppo`]: a run folder with its config, metrics, checkpoints and
//! learning curves; resume; the best checkpoint by evaluation win rate (the paper kept the best
//! checkpoint, appendix B); a clean stop on request (Ctrl-C) that saves first.
//!
//! Run folder ([`RunDir`] owns its layout):
//! - `config.json`: the [`TrainConfig`];
//! - `metrics.jsonl`: one [`crate::metrics::IterationMetrics`] per iteration (plus `eval_win_rate` when evaluated);
//! - `latest/`: policy (`model.json`, `weights.bpk`), `optimizer.bpk`, `state.json` (iteration,
//!   steps, ValueNorm, best win rate), replaced atomically;
//! - `best/`: the policy with the best evaluation win rate, and its `eval.json`;
//! - `curves.svg`, `curves.png`: the learning curves, rewritten at every checkpoint and at the end;
//! - `done`: written when the run reaches its total steps (and taken back when a resumption asks
//!   for more).

use crate::config::{TrainConfig, UpdatePath};
use crate::curves::learning_curves;
use crate::eval::{evaluate, EvalSpec};
pub use crate::metrics::{read_metrics, MetricsLine};
use crate::ppo::Ppo;
use crate::run_dir::RunDir;
use crate::valuenorm::ValueNorm;
use anyhow::{bail, Context, Result};
use burn::optim::record::OptimizerRecord;
use burn::optim::AdamConfig;
use burn::tensor::Device;
use intervene_plot::write_figure;
use intervene_policy::{load_policy, save_policy, ConceptPolicy};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// Seed of the evaluation episodes used to pick the best checkpoint (distinct from training's).
pub const SELECTION_SEED: u64 = 0x5e1ec7;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunState {
    iteration: u64,
    global_step: u64,
    value_norm: ValueNorm,
    best_win_rate: Option<f64>,
}

/// How a run ended.
#[derive(Clone, Debug, PartialEq)]
pub enum RunEnd {
    /// `total_steps` reached.
    Finished,
    /// Stopped on request, after saving.
    Interrupted,
}

/// How a run begins.
#[derive(Clone, Debug)]
pub enum Start {
    /// A new run in an empty folder.
    New(TrainConfig),
    /// Continue the run in the folder from its last checkpoint, optionally to a new total.
    Resume {
        /// Replaces the saved `total_steps` (to extend or shorten the run).
        total_steps: Option<u64>,
        /// Replaces the saved `update` path for this session (both give the same gradients to
        /// rounding; a run saved on the CPU continues on a GPU with `autodiff`).
        update: Option<UpdatePath>,
        /// Replaces the saved `update_threads` for this session.
        update_threads: Option<usize>,
    },
}

/// Called after every iteration (progress bars, Rerun, ...).
pub trait Observer {
    /// One iteration is done.
    fn iteration(&mut self, line: &MetricsLine, config: &TrainConfig);
}

/// Runs (or continues) a training run in `dir`.
pub fn train(
    dir: &Path,
    start: Start,
    device: &Device,
    stop: &AtomicBool,
    observer: &mut dyn Observer,
) -> Result<RunEnd> {
    let run = RunDir::new(dir);
    let (mut ppo, mut best) = match start {
        Start::Resume {
            total_steps,
            update,
            update_threads,
        } => load_run(dir, total_steps, update, update_threads, device)?,
        Start::New(config) => {
            if run.latest().exists() {
                bail!("{} already holds a run; pass --resume to continue it, or choose another folder", dir.display());
            }
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            std::fs::write(run.config_path(), serde_json::to_string_pretty(&config)?)?;
            std::fs::write(run.metrics_path(), "")?;
            device.seed(config.seed);
            let policy = ConceptPolicy::init(config.model.clone(), device);
            (Ppo::new(config, policy, device, None)?, None)
        }
    };
    let mut metrics_file = std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(run.metrics_path())?;
    if ppo.global_step < ppo.config.total_steps {
        // A finished run resumed to a larger total is not finished any more.
        run.clear_done()?;
    }
    loop {
        if ppo.global_step >= ppo.config.total_steps {
            // Every finished run leaves a best checkpoint: evaluate the last policy unless this
            // iteration already did (a short run may end before its first evaluation).
            let evaluated = ppo.config.eval_every > 0 && ppo.iteration % ppo.config.eval_every == 0;
            if ppo.iteration > 0 && (!evaluated || best.is_none()) {
                select_best(dir, &ppo, &mut best, device)?;
            }
            save_checkpoint(dir, &ppo, best)?;
            write_curves(dir)?;
            run.mark_done()?;
            return Ok(RunEnd::Finished);
        }
        if stop.load(Ordering::SeqCst) {
            save_checkpoint(dir, &ppo, best)?;
            write_curves(dir)?;
            return Ok(RunEnd::Interrupted);
        }
        let metrics = ppo.iterate();
        let mut line = MetricsLine {
            metrics,
            eval_win_rate: None,
        };
        let cfg = ppo.config.clone();
        if cfg.eval_every > 0 && ppo.iteration % cfg.eval_every == 0 {
            line.eval_win_rate = Some(select_best(dir, &ppo, &mut best, device)?);
        }
        writeln!(metrics_file, "{}", serde_json::to_string(&line)?)?;
        metrics_file.flush()?;
        observer.iteration(&line, &cfg);
        if cfg.checkpoint_every > 0 && ppo.iteration % cfg.checkpoint_every == 0 {
            save_checkpoint(dir, &ppo, best)?;
            write_curves(dir)?;
        }
    }
}

/// Evaluates the current policy on the selection seeds and keeps it in `best/` when it beats
/// `best`; returns its win rate.
fn select_best(dir: &Path, ppo: &Ppo, best: &mut Option<f64>, device: &Device) -> Result<f64> {
    let report = evaluate(
        &ppo.policy,
        &selection_spec(&ppo.config)?,
        &device.clone().inner(),
    )?;
    let rate = report.win_rate.rate;
    if best.is_none_or(|b| rate > b) {
        *best = Some(rate);
        let run = RunDir::new(dir);
        let best_dir = run.best();
        save_policy(&best_dir, &ppo.policy)?;
        std::fs::write(
            run.selection_path(),
            serde_json::to_string_pretty(
                &serde_json::json!({"iteration": ppo.iteration, "global_step": ppo.global_step, "report": report}),
            )?,
        )?;
    }
    Ok(rate)
}

/// The evaluation that picks the best checkpoint: the training game, sampled strategies, fixed seeds.
fn selection_spec(cfg: &TrainConfig) -> Result<EvalSpec> {
    Ok(EvalSpec::new(
        cfg.game.clone(),
        cfg.teams().map_err(anyhow::Error::msg)?,
        cfg.eval_episodes,
        SELECTION_SEED,
    ))
}

fn save_checkpoint(dir: &Path, ppo: &Ppo, best: Option<f64>) -> Result<()> {
    let run = RunDir::new(dir);
    let tmp = run.latest_tmp();
    let _ = std::fs::remove_dir_all(&tmp);
    save_policy(&tmp, &ppo.policy)?;
    ppo.optim
        .to_record()
        .save(tmp.join("optimizer.bpk"))
        .map_err(|e| anyhow::anyhow!("saving the optimizer: {e}"))?;
    let state = RunState {
        iteration: ppo.iteration,
        global_step: ppo.global_step,
        value_norm: ppo.value_norm.clone(),
        best_win_rate: best,
    };
    std::fs::write(
        tmp.join("state.json"),
        serde_json::to_string_pretty(&state)?,
    )?;
    // Swap in: latest -> latest.old, latest.tmp -> latest; a crash in between leaves latest.old.
    let (latest, old) = (run.latest(), run.latest_old());
    let _ = std::fs::remove_dir_all(&old);
    if latest.exists() {
        std::fs::rename(&latest, &old)?;
    }
    std::fs::rename(&tmp, &latest)?;
    let _ = std::fs::remove_dir_all(&old);
    Ok(())
}

/// The checkpoint folder to resume from.
fn latest_dir(dir: &Path) -> Result<PathBuf> {
    RunDir::new(dir).checkpoint().with_context(|| {
        format!(
            "{} holds no checkpoint to resume (no latest/state.json)",
            dir.display()
        )
    })
}

fn load_run(
    dir: &Path,
    total_steps: Option<u64>,
    update: Option<UpdatePath>,
    update_threads: Option<usize>,
    device: &Device,
) -> Result<(Ppo, Option<f64>)> {
    let mut config: TrainConfig = RunDir::new(dir).read_config()?;
    if let Some(t) = total_steps {
        config.total_steps = t;
    }
    if let Some(u) = update {
        config.update = u;
    }
    if let Some(t) = update_threads {
        config.update_threads = t;
    }
    let latest = latest_dir(dir)?;
    let state: RunState =
        serde_json::from_str(&std::fs::read_to_string(latest.join("state.json"))?)
            .context("parsing state.json")?;
    let policy = load_policy(&latest, device)?;
    anyhow::ensure!(
        policy.config == config.model,
        "the checkpoint's model differs from config.json's"
    );
    let record = OptimizerRecord::load(latest.join("optimizer.bpk"))
        .map_err(|e| anyhow::anyhow!("loading the optimizer state: {e}"))?;
    let optim = AdamConfig::new()
        .with_beta_1(config.adam_betas[0])
        .with_beta_2(config.adam_betas[1])
        .with_epsilon(config.adam_eps)
        .init()
        .load_record(record);
    truncate_metrics(&RunDir::new(dir).metrics_path(), state.iteration)?;
    let ppo = Ppo::new(
        config,
        policy,
        device,
        Some((state.iteration, state.global_step, state.value_norm, optim)),
    )?;
    Ok((ppo, state.best_win_rate))
}

/// Keeps the metrics of iterations up to `iteration` (those after the checkpoint are redone).
fn truncate_metrics(path: &Path, iteration: u64) -> Result<()> {
    let lines = read_metrics(path)?;
    let mut out = String::new();
    for l in lines.iter().filter(|l| l.metrics.iteration <= iteration) {
        out.push_str(&serde_json::to_string(l)?);
        out.push('\n');
    }
    std::fs::write(path, out)?;
    Ok(())
}

fn write_curves(dir: &Path) -> Result<()> {
    let run = RunDir::new(dir);
    let lines = read_metrics(&run.metrics_path())?;
    write_figure(&run.curves_stem(), &learning_curves(&lines), 2)?;
    Ok(())
}
