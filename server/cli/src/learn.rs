//! `intervene train` and `intervene eval`: the trainer and the evaluator on the command line.

use anyhow::{Context, Result};
use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressStyle};
use intervene_policy::agent::Sampling;
use intervene_policy::{load_policy, ModelConfig, Variant};
use intervene_sim::Named;
use intervene_sim::{
    Concept, GameConfig, ObservationFrame, OracleMode, Strategy, StrategyChoice, Teams,
};
use intervene_stats::paired_arms;
use intervene_study::format::{concept_cells, concept_columns, model_label};
use intervene_train::{
    evaluate, EvalReport, EvalSpec, MetricsLine, Observer, RunEnd, TrainConfig, UpdatePath,
};
use serde::Serialize;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// What `intervene train` was asked.
pub struct TrainRequest {
    /// Run folder.
    pub out: PathBuf,
    /// Continue the run in `out`.
    pub resume: bool,
    /// Model variant (new runs).
    pub model: Variant,
    /// Concept subset for an ablation (replaces the variant's concepts).
    pub concepts: Option<Vec<Concept>>,
    /// Observation frame the model reads (new runs).
    pub frame: ObservationFrame,
    /// Team sizes (new runs).
    pub teams: Teams,
    /// The game (new runs).
    pub game: GameConfig,
    /// A training config file (new runs), laid over the defaults.
    pub config: Option<PathBuf>,
    /// Total steps (also extends a resumed run).
    pub steps: Option<u64>,
    /// Seed (new runs).
    pub seed: u64,
    /// Compute device.
    pub device: Device,
    /// The update path (new runs: fused on the CPU, autodiff elsewhere; resumed runs: their own).
    pub update: Option<UpdatePath>,
    /// Threads of the fused update.
    pub threads: Option<usize>,
    /// Also log the metrics to this Rerun recording (`.rrd`).
    pub rerun_save: Option<PathBuf>,
    /// Also stream the metrics to a Rerun viewer at this URL.
    pub rerun_connect: Option<String>,
}

struct Bar {
    bar: ProgressBar,
    rerun: Option<rerun::RecordingStream>,
}

impl Bar {
    /// Logs every numeric metric of the line as a Rerun time series under `train/`.
    fn log_to_rerun(&self, line: &MetricsLine) {
        let Some(rec) = &self.rerun else { return };
        rec.set_time_sequence("iteration", line.metrics.iteration as i64);
        rec.set_time_sequence("global_step", line.metrics.global_step as i64);
        let value = serde_json::to_value(line).expect("metrics serialise");
        let mut flat = Vec::new();
        flatten("train", &value, &mut flat);
        for (path, x) in flat {
            let _ = rec.log(path, &rerun::Scalars::single(x));
        }
    }
}

/// `(path, number)` for every number in a JSON tree.
fn flatten(prefix: &str, v: &serde_json::Value, out: &mut Vec<(String, f64)>) {
    match v {
        serde_json::Value::Number(n) => out.extend(n.as_f64().map(|x| (prefix.to_string(), x))),
        serde_json::Value::Object(o) => o
            .iter()
            .for_each(|(k, v)| flatten(&format!("{prefix}/{k}"), v, out)),
        _ => {}
    }
}

impl Observer for Bar {
    fn iteration(&mut self, line: &MetricsLine, config: &TrainConfig) {
        self.log_to_rerun(line);
        let m = &line.metrics;
        self.bar.set_length(config.total_steps);
        self.bar.set_position(m.global_step.min(config.total_steps));
        let fmt = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.2}"));
        self.bar.set_message(format!(
            "it {} win {} eval {} ret {} ent {:.2} concept {:.3} kl {:.4} ratio0 {:.3}",
            m.iteration,
            fmt(m.win_rate),
            fmt(line.eval_win_rate),
            fmt(m.episodic_return),
            m.entropy,
            m.concept_loss,
            m.approx_kl,
            m.ratio_start
        ));
    }
}

/// Runs `intervene train`.
pub fn train(req: TrainRequest) -> Result<()> {
    // Off the CPU the update defaults to autodiff; `Ppo::new` refuses `--update fused` there.
    let on_cpu = intervene_policy::device::is_cpu(&req.device);
    let update = req.update.or((!on_cpu).then_some(UpdatePath::Autodiff));
    let start = if req.resume {
        // Says where it picks up (a resumed run's log shows it), if the checkpoint reads; a bad
        // one is refused by `train` below with the file named.
        if let Ok(p) = intervene_train::RunDir::new(&req.out).progress() {
            println!(
                "resuming {} from its checkpoint: iteration {}, {} samples",
                req.out.display(),
                p.iteration,
                p.global_step
            );
        }
        intervene_train::Start::Resume {
            total_steps: req.steps,
            update,
            update_threads: req.threads,
        }
    } else {
        let obs_len = req.teams.obs_len();
        let mut model = ModelConfig::variant(req.model, obs_len, req.teams.attackers);
        if let Some(c) = &req.concepts {
            model = ModelConfig::custom(c, model.residual, obs_len, req.teams.attackers);
        }
        let model = model.with_frame(req.frame);
        let game = req.game.clone().with_frame(req.frame);
        let mut cfg = TrainConfig::new(req.teams, game, model);
        if let Some(path) = &req.config {
            let patch: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(path)
                    .with_context(|| format!("reading {}", path.display()))?,
            )
            .with_context(|| format!("parsing {}", path.display()))?;
            cfg = cfg
                .patched(patch)
                .map_err(|e| anyhow::anyhow!("{}: not a training config: {e}", path.display()))?;
        }
        cfg.seed = req.seed;
        if let Some(s) = req.steps {
            cfg.total_steps = s;
        }
        if let Some(u) = update {
            cfg.update = u;
        }
        if let Some(t) = req.threads {
            cfg.update_threads = t;
        }
        cfg.validate()
            .map_err(|e| anyhow::anyhow!("invalid training config: {e}"))?;
        intervene_train::Start::New(cfg)
    };
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || {
        eprintln!("\nstopping: saving a checkpoint first (press again to abort)");
        if flag.swap(true, std::sync::atomic::Ordering::SeqCst) {
            std::process::exit(130);
        }
    })
    .context("installing the Ctrl-C handler")?;
    let bar = ProgressBar::new(match &start {
        intervene_train::Start::New(c) => c.total_steps,
        intervene_train::Start::Resume { .. } => 1,
    });
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:30} {human_pos}/{human_len} steps  {per_sec}  eta {eta}  {msg}",
        )
        .expect("valid template"),
    );
    let rerun = match (&req.rerun_save, &req.rerun_connect) {
        (Some(p), _) => Some(
            rerun::RecordingStreamBuilder::new("intervene-train")
                .save(p)
                .with_context(|| format!("opening {}", p.display()))?,
        ),
        (_, Some(u)) => Some(
            rerun::RecordingStreamBuilder::new("intervene-train")
                .connect_grpc_opts(u.clone())
                .with_context(|| format!("connecting to {u}"))?,
        ),
        _ => None,
    };
    let mut observer = Bar {
        bar: bar.clone(),
        rerun,
    };
    let end = intervene_train::train(&req.out, start, &req.device, &stop, &mut observer)?;
    bar.finish();
    if let Some(rec) = observer.rerun.take() {
        let _ = rec.flush_blocking();
    }
    match end {
        RunEnd::Finished => println!(
            "finished: {} (best policy in {}/best, curves in {}/curves.svg)",
            req.out.display(),
            req.out.display(),
            req.out.display()
        ),
        RunEnd::Interrupted => println!(
            "interrupted: checkpoint saved; continue with `intervene train --out {} --resume`",
            req.out.display()
        ),
    }
    Ok(())
}

/// What `intervene eval` was asked.
pub struct EvalRequest {
    /// Checkpoints (one or two).
    pub checkpoints: Vec<PathBuf>,
    /// The game.
    pub game: GameConfig,
    /// Attackers.
    pub strategy: StrategyChoice,
    /// Episodes.
    pub episodes: u64,
    /// Seed of the episode seeds.
    pub seed: u64,
    /// Oracle intervention sets to evaluate besides the plain policy.
    pub oracles: Vec<Vec<Concept>>,
    /// How the oracle intervenes.
    pub oracle_mode: OracleMode,
    /// Greedy instead of sampled actions.
    pub greedy: bool,
    /// Write the results as JSON here.
    pub json: Option<PathBuf>,
    /// Write the results as Markdown here.
    pub markdown: Option<PathBuf>,
    /// Compute device.
    pub device: Device,
}

#[derive(Serialize)]
struct CheckpointResult {
    checkpoint: String,
    model: String,
    plain: EvalReport,
    intervened: Vec<EvalReport>,
    /// McNemar's exact p-value of each intervened arm against the plain one, on the same
    /// episodes (paired), in the order of `intervened`.
    mcnemar_p_values: Vec<f64>,
}

#[derive(Serialize)]
struct EvalOutput {
    profile: String,
    episodes: u64,
    seed: u64,
    results: Vec<CheckpointResult>,
    fisher_p_value: Option<f64>,
}

/// Runs `intervene eval`.
pub fn eval(req: EvalRequest) -> Result<()> {
    let mut results = Vec::new();
    for path in &req.checkpoints {
        let dir = intervene_train::RunDir::new(path).policy_dir()?;
        let policy = load_policy(&dir, &req.device)?;
        let model = policy.config.clone();
        let teams = model.teams();
        let spec = |oracle: Vec<Concept>| EvalSpec {
            strategy: req.strategy,
            oracle,
            oracle_mode: req.oracle_mode,
            sampling: if req.greedy {
                Sampling::Greedy
            } else {
                Sampling::Sample
            },
            ..EvalSpec::new(req.game.clone(), teams, req.episodes, req.seed)
        };
        let plain = evaluate(&policy, &spec(Vec::new()), &req.device)?;
        let mut intervened = Vec::new();
        for o in req
            .oracles
            .iter()
            .filter(|o| !o.is_empty() && !model.concepts.is_empty())
        {
            let usable: Vec<Concept> = o
                .iter()
                .copied()
                .filter(|c| model.concepts.contains(c))
                .collect();
            if !usable.is_empty() {
                intervened.push(evaluate(&policy, &spec(usable), &req.device)?);
            }
        }
        let mcnemar_p_values = intervened
            .iter()
            .map(|r| paired_arms(&plain.wins, &r.wins).mcnemar_p)
            .collect();
        results.push(CheckpointResult {
            checkpoint: dir.display().to_string(),
            model: model_label(&model, teams),
            plain,
            intervened,
            mcnemar_p_values,
        });
    }
    // Both checkpoints play the same episodes; Fisher's test compares their rates.
    let fisher_p_value = (results.len() == 2)
        .then(|| paired_arms(&results[0].plain.wins, &results[1].plain.wins).fisher_p);
    let out = EvalOutput {
        profile: req.game.profile.clone(),
        episodes: req.episodes,
        seed: req.seed,
        results,
        fisher_p_value,
    };
    let md = markdown(&out);
    print!("{md}");
    if let Some(p) = &req.json {
        std::fs::write(p, serde_json::to_string_pretty(&out)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = &req.markdown {
        std::fs::write(p, &md).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

/// The win-rate columns by attacker strategy (`| vs left | ...`), without the leading bar.
fn strategy_columns() -> (String, String) {
    let names: Vec<String> = Strategy::all().iter().map(|s| format!("vs {s}")).collect();
    (
        format!(" {} |", names.join(" | ")),
        "---|".repeat(names.len()),
    )
}

fn markdown(out: &EvalOutput) -> String {
    let mut s = format!(
        "Evaluation on `{}`, {} episodes per row, episode seeds from {}.\n\n",
        out.profile, out.episodes, out.seed
    );
    let (concepts, concept_sep) = concept_columns();
    let (strategies, strategy_sep) = strategy_columns();
    s.push_str(&format!(
        "| model | intervention | win rate [95% CI] | McNemar p vs none | groups corrected |{strategies}{concepts}\n|---|---|---|---|---|{strategy_sep}{concept_sep}\n"
    ));
    for r in &out.results {
        let paired = std::iter::once(None).chain(r.mcnemar_p_values.iter().map(Some));
        for (rep, p) in std::iter::once(&r.plain).chain(&r.intervened).zip(paired) {
            let iv = if rep.oracle.is_empty() {
                "none".to_string()
            } else {
                format!(
                    "oracle ({}): {}",
                    rep.oracle_mode,
                    rep.oracle
                        .iter()
                        .map(|c| c.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            };
            let p = p.map_or("-".into(), |p| format!("{p:.4}"));
            let corrected = if rep.oracle.is_empty() {
                "-".into()
            } else {
                format!("{:.3}", rep.oracle_rate)
            };
            let by: String = Strategy::all()
                .iter()
                .map(|s| {
                    rep.win_rate_by_strategy.get(s).map_or(" - |".into(), |p| {
                        format!(" {:.2} ({}) |", p.rate, p.trials)
                    })
                })
                .collect();
            s.push_str(&format!(
                "| {} | {} | {:.3} [{:.3}, {:.3}] | {} | {} |{by}{}\n",
                r.model,
                iv,
                rep.win_rate.rate,
                rep.win_rate.low,
                rep.win_rate.high,
                p,
                corrected,
                concept_cells(&rep.concept_errors),
            ));
        }
    }
    if let Some(p) = out.fisher_p_value {
        s.push_str(&format!(
            "\nFisher's exact test on the two models' win rates (no intervention): p = {p:.4}\n"
        ));
    }
    s.push_str("\nConcept errors are of the predicted concepts over defender steps, tagged agents' constants left out: 1 - accuracy for Range, Strategy, Target; mean squared error for Orientation (radians squared) and Position (scaled units squared). The corrective oracle (the paper's) replaces a group only where it is mispredicted (discrete: argmax differs; Orientation: error > pi/10; Position: error > 0.1); `groups corrected` is the fraction of watched groups it replaced. McNemar's exact test pairs each intervened arm with the plain one on the same episodes.\n");
    s
}
