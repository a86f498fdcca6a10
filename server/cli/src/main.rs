//! `intervene`: the product's command-line program.
//!
//! Run `intervene --help`; every subcommand has its own `--help`.

mod blame;
mod episodes;
mod export;
mod learn;
mod record;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use intervene_sim::defenders::DefenderKind;
use intervene_sim::{GameConfig, StrategyChoice, Teams};
use intervene_study::{plan, sweep};
use std::path::PathBuf;

/// Intervene: watch, question and correct interpretable multi-agent policies (the tag game of
/// "Concept Learning for Interpretable MARL", CoRL 2022).
#[derive(Parser, Debug)]
#[command(name = "intervene", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Serve the intervention dashboard: watch episodes, force concepts, compare twins (open the printed address).
    Serve(ServeArgs),
    /// Run episodes headless with a reference defender; print the win rate and, optionally, every step as JSON lines.
    Rollout(RolloutArgs),
    /// Run every reference defender on 2v2, 3v3 and 5v5 on both profiles; print the calibration table (Markdown).
    Calibrate(CalibrateArgs),
    /// Print a game config (a built-in profile, or a file with its overrides applied) as complete JSON.
    Config(ConfigArgs),
    /// Which single concept correction would have won each lost episode: counterfactual replays from per-step snapshots.
    Blame(blame::BlameArgs),
    /// Play one episode (as `eval` seeds it) with corrections, to check a blame claim: prints its outcome as JSON.
    Replay(blame::ReplayArgs),
    /// Export a checkpoint's weights as safetensors with its config beside them (for PyTorch and others).
    Export(export::ExportArgs),
    /// Turn an export folder (safetensors + config, from `export` or the PyTorch port) back into a checkpoint.
    Import(export::ImportArgs),
    /// Train a concept policy model with recurrent MAPPO and the concept loss (checkpoints, resume, curves).
    Train(TrainArgs),
    /// Evaluate checkpoints: win rate, intervened win rate, concept errors, Fisher's exact test for two.
    Eval(EvalArgs),
    /// The reproduction study's tables and figures from runs over seeds (Table 1, Figure 3).
    Study(StudyArgs),
    /// One run of the study's plan, new or resumed (what a `study --train --ray` task runs on its node).
    #[command(hide = true)]
    StudyTask(StudyTaskArgs),
}

#[derive(Args, Debug)]
struct StudyTaskArgs {
    /// Root of the runs (shared by every node).
    #[arg(long)]
    runs: PathBuf,
    /// The run: <teams>/<name>/seed-<k>.
    #[arg(long)]
    key: String,
    /// Threads of its trainer.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Samples instead of the plan's.
    #[arg(long)]
    samples: Option<u64>,
}

#[derive(Args, Debug)]
struct StudyArgs {
    /// Root of the runs: <teams>/<variant>/seed-<k>/ folders, each with a checkpoint (best/) and metrics.jsonl.
    #[arg(long, default_value = "assets/study")]
    runs: PathBuf,
    /// Folder for the tables and figures.
    #[arg(long, default_value = "docs/results/study")]
    out: PathBuf,
    /// Evaluation episodes per seed, profile and arm.
    #[arg(short = 'n', long, default_value_t = 1000)]
    episodes: u64,
    /// Seed of the evaluation episodes (a family training and selection never use).
    #[arg(long, default_value_t = 2027)]
    seed: u64,
    /// Compute device.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// First train (or resume) every run of the study's plan that is not done, into --runs.
    #[arg(long)]
    train: bool,
    /// With --train: runs at once.
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// With --train: threads per run.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// With --train: train every run for this many samples instead of the plan's (a smoke test).
    #[arg(long)]
    samples: Option<u64>,
    /// With --train: only the runs whose <teams>/<name>/seed-<k> starts with this (repeatable).
    #[arg(long)]
    only: Vec<String>,
    /// With --train: run the plan as Ray tasks on the cluster at this address (`auto`, HOST:6379,
    /// ray://HOST:10001), with the runs on storage every node shares and this program at the same
    /// path on every node; INTERVENE_PYTHON names the Python that has Ray (default python3).
    #[arg(long, value_name = "ADDRESS", requires = "train")]
    ray: Option<String>,
    /// With --ray: retries of a run whose task failed or whose node was lost (each resumes from
    /// the run's checkpoint).
    #[arg(long, default_value_t = 3)]
    retries: u32,
    /// Also copy the best seed of every model (hard, soft, base per team size; by selection score)
    /// into this folder as <variant>-<teams>/, the dashboard's models (e.g. assets/models).
    #[arg(long)]
    ship: Option<PathBuf>,
    /// Also rewrite the results section of this markdown file (between the lines
    /// `<!-- intervene study: begin -->` and `<!-- intervene study: end -->`) with summary.md.
    #[arg(long)]
    readme: Option<PathBuf>,
    /// Keep every evaluation's result in this folder and reuse it the next time (same checkpoint,
    /// same evaluation, same program), so that a study over runs it has seen plays only what is
    /// new.
    #[arg(long, value_name = "DIR")]
    cache: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct ServeArgs {
    /// Address to bind; anything but loopback also needs --public and --token.
    #[arg(long, default_value = "127.0.0.1")]
    host: std::net::IpAddr,
    /// Port (0 picks a free one).
    #[arg(long, default_value_t = 8080)]
    port: u16,
    /// Allow binding beyond this machine (requires --token).
    #[arg(long)]
    public: bool,
    /// Access token required on /ws and /api (at least 16 characters; also read from INTERVENE_TOKEN).
    #[arg(long, env = "INTERVENE_TOKEN")]
    token: Option<String>,
    /// Extra origin allowed to open WebSockets (repeatable), such as http://localhost:5173.
    #[arg(long = "allow-origin")]
    allow_origin: Vec<String>,
    /// Extra host name accepted in the Host header besides localhost, 127.0.0.1, [::1] and the
    /// bound address (repeatable), such as a reverse proxy's name; guards against DNS rebinding.
    #[arg(long = "allow-host", value_name = "NAME")]
    allow_host: Vec<String>,
    /// Folder of the UI's files.
    #[arg(long)]
    web: Option<PathBuf>,
    /// Folder of model checkpoints (one sub-folder per model).
    #[arg(long)]
    models: Option<PathBuf>,
    /// Most concurrent sessions (1 to 65536).
    #[arg(long, default_value_t = 256)]
    max_sessions: usize,
    /// Largest batch comparison, in episodes (1 to 100000).
    #[arg(long, default_value_t = 500)]
    max_batch: u64,
    /// Client messages per second per session (finite, above 0, at most 10000).
    #[arg(long, default_value_t = 30.0)]
    max_rate: f64,
    /// Also write every session to this Rerun recording (.rrd).
    #[arg(long, conflicts_with_all = ["rerun_connect", "rerun_spawn"])]
    rerun_save: Option<PathBuf>,
    /// The largest the --rerun-save file may grow, in MB (1 to 1048576); then logging to it
    /// stops, with a warning, and the file stays a valid recording.
    #[arg(long, default_value_t = 1024)]
    rerun_save_max_mb: u64,
    /// Also stream every session to a running Rerun viewer (e.g. rerun+http://127.0.0.1:9876/proxy).
    #[arg(long, conflicts_with = "rerun_spawn")]
    rerun_connect: Option<String>,
    /// Also spawn a Rerun viewer and stream every session to it.
    #[arg(long)]
    rerun_spawn: bool,
    /// Where the policies run: cpu or gpu (burn's wgpu backend, in the default build).
    #[arg(long, default_value = "cpu")]
    device: String,
}

#[derive(Args, Debug)]
struct TrainArgs {
    /// Run folder (config.json, metrics.jsonl, latest/, best/, curves.svg).
    #[arg(long)]
    out: PathBuf,
    /// Continue the run in --out from its last checkpoint.
    #[arg(long)]
    resume: bool,
    /// Model: hard, soft or base.
    #[arg(long, default_value = "hard")]
    model: intervene_policy::Variant,
    /// Ablation: train on this concept subset instead of the model's (comma-separated, e.g. range,target).
    #[arg(long)]
    concepts: Option<String>,
    /// Team sizes.
    #[arg(long, default_value = "2v2")]
    teams: Teams,
    /// Game profile to train on.
    #[arg(long, default_value = "sim")]
    profile: String,
    /// Observation frame the model reads: egocentric or world (FortAttack's).
    #[arg(long, default_value = "egocentric")]
    frame: intervene_sim::ObservationFrame,
    /// A JSON file of training settings laid over the defaults (see the fields of config.json).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Total training steps (samples); also extends a resumed run.
    #[arg(long)]
    steps: Option<u64>,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Compute device: cpu or gpu (burn's wgpu backend, in the default build).
    #[arg(long, default_value = "cpu")]
    device: String,
    /// How the update computes gradients: fused (the hand-written CPU pass; the default on the
    /// CPU) or autodiff (burn's graph; the default, and the only choice, on a GPU). Also replaces
    /// a resumed run's choice.
    #[arg(long)]
    update: Option<intervene_train::UpdatePath>,
    /// Threads of the fused update (default 2). Also replaces a resumed run's.
    #[arg(long)]
    threads: Option<usize>,
    /// Also log the training metrics to this Rerun recording (.rrd).
    #[arg(long, conflicts_with = "rerun_connect")]
    rerun_save: Option<PathBuf>,
    /// Also stream the training metrics to a running Rerun viewer (e.g. rerun+http://127.0.0.1:9876/proxy).
    #[arg(long)]
    rerun_connect: Option<String>,
}

#[derive(Args, Debug)]
struct EvalArgs {
    /// Checkpoint folders or run folders (their best/); two are compared with Fisher's exact test; a severity sweep takes up to 6.
    #[arg(long = "checkpoint", required = true, num_args = 1..=sweep::MAX_SWEEP_CHECKPOINTS)]
    checkpoints: Vec<PathBuf>,
    /// Game profile: sim or real.
    #[arg(long, default_value = "sim")]
    profile: String,
    /// Severity of the shifted game instead of --profile: the `sim` rules at reality.severity S (0 = sim, 1 = real, up to 2). A comma-separated list (0,0.5,1,1.5,2) runs the severity sweep: per checkpoint and severity, the plain win rate and the win rate with the oracle on all of the model's concepts (--oracle-mode), as a table (--markdown), JSON (--json) and a plot (--plot).
    #[arg(long, conflicts_with = "profile", allow_hyphen_values = true)]
    severity: Option<String>,
    /// Severity sweep: write the plot of win rate against severity here (SVG, with a PNG beside it); runs the sweep even for one severity.
    #[arg(long, requires = "severity")]
    plot: Option<PathBuf>,
    /// Attacker strategy: left, right, random or sampled.
    #[arg(long, default_value = "sampled")]
    strategy: StrategyChoice,
    /// Episodes.
    #[arg(long, short = 'n', default_value_t = 200)]
    episodes: u64,
    /// Seed of the episode seeds (the same for every checkpoint).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Oracle interventions to evaluate besides the plain policy: `all`, `none`, or groups such as `range,strategy`; repeatable.
    #[arg(long, default_value = "all")]
    oracle: Vec<String>,
    /// How the oracle intervenes: corrective (the paper's: only mispredicted groups) or overwrite (every group, every step).
    #[arg(long, default_value = "corrective")]
    oracle_mode: intervene_sim::OracleMode,
    /// Take the most likely action instead of sampling.
    #[arg(long)]
    greedy: bool,
    /// Write the results as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the results as Markdown.
    #[arg(long)]
    markdown: Option<PathBuf>,
    /// Compute device.
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// The game to play: team sizes, rules, attackers.
#[derive(Args, Debug, Clone)]
struct GameArgs {
    /// Team sizes, defenders v attackers (2v2, 3v3, 5v5, or unequal such as 2v3).
    #[arg(long, default_value = "2v2")]
    teams: Teams,
    /// Built-in profile: `sim` (training) or `real` (the shifted stand-in for the paper's robots).
    #[arg(long, default_value = "sim")]
    profile: String,
    /// A JSON config file laid over its profile (see `intervene config --help`); overrides --profile.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Attacker strategy: left, right, random, or sampled per episode.
    #[arg(long, default_value = "sampled")]
    strategy: StrategyChoice,
}

/// Reads a game config file (the simulator itself does no IO).
fn load_game_config(path: &std::path::Path) -> Result<GameConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("loading {}: cannot read it", path.display()))?;
    GameConfig::from_json_str(&text).with_context(|| format!("loading {}", path.display()))
}

impl GameArgs {
    fn game_config(&self) -> Result<GameConfig> {
        match &self.config {
            Some(path) => load_game_config(path),
            None => Ok(GameConfig::profile(&self.profile)?),
        }
    }
}

#[derive(Args, Debug)]
struct RolloutArgs {
    #[command(flatten)]
    game: GameArgs,
    /// Defender policy: noop, random, spin-tag or heuristic.
    #[arg(long, default_value = "heuristic")]
    policy: DefenderKind,
    /// Number of episodes.
    #[arg(long, short = 'n', default_value_t = 100)]
    episodes: u64,
    /// Seed of the first episode's seed sequence (the same seed gives the same episodes).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write every step as JSON lines to this file (`-` for stdout; the summary then goes to stderr).
    #[arg(long)]
    steps: Option<PathBuf>,
    /// Print the summary as JSON instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Args, Debug)]
struct CalibrateArgs {
    /// Episodes per cell.
    #[arg(long, short = 'n', default_value_t = 1000)]
    episodes: u64,
    /// Seed of every cell's seed sequence.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Instead of the two profiles, the `sim` rules at each of these severities (comma-separated, 0 to 2).
    #[arg(long)]
    severity: Option<String>,
}

#[derive(Args, Debug)]
struct ConfigArgs {
    /// Built-in profile to print.
    #[arg(long, default_value = "sim")]
    profile: String,
    /// A config file to load, validate and print complete instead.
    #[arg(long)]
    file: Option<PathBuf>,
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Rollout(a) => {
            let cfg = a.game.game_config()?;
            let spec = episodes::RolloutSpec {
                cfg,
                teams: a.game.teams,
                strategy: a.game.strategy,
                policy: a.policy,
                episodes: a.episodes,
                seed: a.seed,
            };
            episodes::rollout(&spec, a.steps.as_deref(), a.json)
        }
        Command::Calibrate(a) => {
            let severities = a
                .severity
                .as_deref()
                .map(sweep::parse_severities)
                .transpose()?;
            episodes::calibrate(a.episodes, a.seed, severities.as_deref())
        }
        Command::Serve(a) => serve(a),
        Command::Study(a) => {
            let device =
                intervene_policy::device::by_name(&a.device).map_err(anyhow::Error::msg)?;
            if a.train {
                // Ctrl-C or SIGTERM: no run starts after it, and every running one saves its
                // checkpoint and exits (it resumes next time).
                let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
                let flag = stop.clone();
                ctrlc::set_handler(move || {
                    eprintln!("\nstudy --train: stopping; every run saves its checkpoint first");
                    flag.store(true, std::sync::atomic::Ordering::SeqCst);
                })
                .context("installing the Ctrl-C handler")?;
                let train_plan = plan::TrainPlan {
                    runs: a.runs.clone(),
                    workers: a.workers,
                    threads: a.threads,
                    samples: a.samples,
                    only: a.only,
                };
                let (ran, failed) = match &a.ray {
                    Some(address) => {
                        let ray = intervene_study::ray::RayPlan {
                            address: address.clone(),
                            python: std::env::var("INTERVENE_PYTHON")
                                .unwrap_or_else(|_| "python3".into()),
                            retries: a.retries,
                        };
                        let s = intervene_study::ray::train_on_ray(&train_plan, &ray, &stop)?;
                        (
                            s.done.len() + s.failed.len() + s.stopped.len(),
                            s.failed.len(),
                        )
                    }
                    None => plan::train_all(&train_plan, &stop)?,
                };
                if stop.load(std::sync::atomic::Ordering::SeqCst) {
                    println!("study --train: stopped; run it again to resume");
                    return Ok(());
                }
                if failed > 0 {
                    anyhow::bail!(
                        "{failed} of {ran} training runs failed (their logs are beside their folders in {}); run again to resume",
                        a.runs.display()
                    );
                }
            }
            intervene_study::study(intervene_study::StudyRequest {
                runs: a.runs,
                out: a.out,
                episodes: a.episodes,
                seed: a.seed,
                device,
                readme: a.readme,
                ship: a.ship,
                cache: a.cache,
            })
        }
        Command::StudyTask(a) => {
            // SIGTERM (a cancelled task) or Ctrl-C: the trainer saves its checkpoint and exits.
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let flag = stop.clone();
            ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::SeqCst))
                .context("installing the signal handler")?;
            plan::train_one(&a.runs, &a.key, a.threads, a.samples, &stop)
        }
        Command::Train(a) => {
            let concepts = a
                .concepts
                .as_deref()
                .map(intervene_sim::Concept::parse_list)
                .transpose()
                .map_err(anyhow::Error::msg)?;
            learn::train(learn::TrainRequest {
                out: a.out,
                resume: a.resume,
                model: a.model,
                concepts,
                frame: a.frame,
                teams: a.teams,
                game: GameConfig::profile(&a.profile)?,
                config: a.config,
                steps: a.steps,
                seed: a.seed,
                device: intervene_policy::device::by_name(&a.device)
                    .map_err(anyhow::Error::msg)?
                    .autodiff(),
                update: a.update,
                threads: a.threads,
                rerun_save: a.rerun_save,
                rerun_connect: a.rerun_connect,
            })
        }
        Command::Eval(a) => {
            let severities = a
                .severity
                .as_deref()
                .map(sweep::parse_severities)
                .transpose()?;
            let device =
                intervene_policy::device::by_name(&a.device).map_err(anyhow::Error::msg)?;
            if let Some(severities) = severities
                .clone()
                .filter(|s| s.len() > 1 || a.plot.is_some())
            {
                return sweep::sweep(sweep::SweepRequest {
                    checkpoints: a.checkpoints,
                    severities,
                    strategy: a.strategy,
                    episodes: a.episodes,
                    seed: a.seed,
                    oracle_mode: a.oracle_mode,
                    greedy: a.greedy,
                    json: a.json,
                    markdown: a.markdown,
                    plot: a.plot,
                    device,
                });
            }
            let game = match severities.as_deref() {
                Some([s]) => GameConfig::sim().with_severity(*s),
                _ => GameConfig::profile(&a.profile)?,
            };
            let oracles = a
                .oracle
                .iter()
                .map(|o| intervene_sim::Concept::parse_list(o))
                .collect::<Result<Vec<_>, _>>()
                .map_err(anyhow::Error::msg)?;
            learn::eval(learn::EvalRequest {
                checkpoints: a.checkpoints,
                game,
                strategy: a.strategy,
                episodes: a.episodes,
                seed: a.seed,
                oracles,
                oracle_mode: a.oracle_mode,
                greedy: a.greedy,
                json: a.json,
                markdown: a.markdown,
                device,
            })
        }
        Command::Export(a) => export::run(a),
        Command::Import(a) => export::import(a),
        Command::Blame(a) => blame::blame(a),
        Command::Replay(a) => blame::replay(a),
        Command::Config(a) => {
            let cfg = match a.file {
                Some(path) => load_game_config(&path)?,
                None => GameConfig::profile(&a.profile)?,
            };
            println!("{}", cfg.to_json_pretty());
            Ok(())
        }
    }
}

fn serve(a: ServeArgs) -> Result<()> {
    use intervene_dashboard::rerun_log::RerunTarget;
    let mut cfg = intervene_dashboard::ServerConfig::new();
    cfg.addr = std::net::SocketAddr::new(a.host, a.port);
    cfg.public = a.public;
    cfg.token = a.token;
    cfg.allowed_origins = a.allow_origin;
    cfg.allowed_hosts = a.allow_host;
    if let Some(w) = a.web {
        cfg.web_dir = w;
    }
    if let Some(m) = a.models {
        cfg.models_dir = m;
    }
    cfg.device = intervene_policy::device::by_name(&a.device).map_err(anyhow::Error::msg)?;
    cfg.max_sessions = a.max_sessions;
    cfg.max_batch_episodes = a.max_batch;
    cfg.max_messages_per_second = a.max_rate;
    cfg.rerun_save_max_bytes = a.rerun_save_max_mb.saturating_mul(1 << 20);
    cfg.rerun = match (a.rerun_save, a.rerun_connect, a.rerun_spawn) {
        (Some(p), _, _) => Some(RerunTarget::Save(p)),
        (_, Some(u), _) => Some(RerunTarget::Connect(u)),
        (_, _, true) => Some(RerunTarget::Spawn),
        _ => None,
    };
    // Every number and the token, before any model is loaded (the messages name the flag).
    cfg.validate()?;
    anyhow::ensure!(
        cfg.web_dir.join("index.html").exists(),
        "no UI in {} (pass --web with the folder holding index.html)",
        cfg.web_dir.display()
    );
    // The server's log (model warnings, errors, and each request at debug level) on stderr;
    // RUST_LOG sets the level (default: info).
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let token = cfg.token.clone();
        let server = intervene_dashboard::start(cfg).await?;
        let query = token.map_or(String::new(), |t| format!("?token={t}"));
        println!("Intervene dashboard: http://{}/{query}", server.addr);
        println!("press Ctrl-C to stop");
        shutdown_signal().await;
        println!("shutting down: closing sessions");
        server.shutdown().await;
        Ok(())
    })
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .expect("installing the SIGTERM handler");
        tokio::select! {
            _ = ctrl_c => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
}
