//! `intervene`: the product's command-line program.
//!
//! Run `intervene --help`; every subcommand has its own `--help`.

mod episodes;
mod learn;
mod record;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use intervene_sim::defenders::DefenderKind;
use intervene_sim::{GameConfig, StrategyChoice, Teams};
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
    /// Run episodes headless with a reference defender; print the win rate and, optionally, every step as JSON lines.
    Rollout(RolloutArgs),
    /// Run every reference defender on 2v2, 3v3 and 5v5 on both profiles; print the calibration table (Markdown).
    Calibrate(CalibrateArgs),
    /// Print a game config (a built-in profile, or a file with its overrides applied) as complete JSON.
    Config(ConfigArgs),
    /// Train a concept policy model with recurrent MAPPO and the concept loss (checkpoints, resume, curves).
    Train(TrainArgs),
    /// Evaluate checkpoints: win rate, intervened win rate, concept errors, Fisher's exact test for two.
    Eval(EvalArgs),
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
    /// A JSON file of training settings laid over the defaults (see the fields of config.json).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Total training steps (samples); also extends a resumed run.
    #[arg(long)]
    steps: Option<u64>,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Compute device: cpu (or gpu, when built with --features gpu).
    #[arg(long, default_value = "cpu")]
    device: String,
}

#[derive(Args, Debug)]
struct EvalArgs {
    /// Checkpoint folders or run folders (their best/); two are compared with Fisher's exact test.
    #[arg(long = "checkpoint", required = true, num_args = 1..=2)]
    checkpoints: Vec<PathBuf>,
    /// Game profile: sim or real.
    #[arg(long, default_value = "sim")]
    profile: String,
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

impl GameArgs {
    fn game_config(&self) -> Result<GameConfig> {
        match &self.config {
            Some(path) => GameConfig::from_file(path).with_context(|| format!("loading {}", path.display())),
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
            let spec = episodes::RolloutSpec { cfg, teams: a.game.teams, strategy: a.game.strategy, policy: a.policy, episodes: a.episodes, seed: a.seed };
            episodes::rollout(&spec, a.steps.as_deref(), a.json)
        }
        Command::Calibrate(a) => episodes::calibrate(a.episodes, a.seed),
        Command::Train(a) => {
            let concepts = a.concepts.as_deref().map(intervene_sim::Concept::parse_list).transpose().map_err(anyhow::Error::msg)?;
            learn::train(learn::TrainRequest {
                out: a.out,
                resume: a.resume,
                model: a.model,
                concepts,
                teams: a.teams,
                game: GameConfig::profile(&a.profile)?,
                config: a.config,
                steps: a.steps,
                seed: a.seed,
                device: intervene_policy::device::by_name(&a.device).map_err(anyhow::Error::msg)?.autodiff(),
            })
        }
        Command::Eval(a) => {
            let oracles = a.oracle.iter().map(|o| intervene_sim::Concept::parse_list(o)).collect::<Result<Vec<_>, _>>().map_err(anyhow::Error::msg)?;
            learn::eval(learn::EvalRequest {
                checkpoints: a.checkpoints,
                game: GameConfig::profile(&a.profile)?,
                strategy: a.strategy,
                episodes: a.episodes,
                seed: a.seed,
                oracles,
                greedy: a.greedy,
                json: a.json,
                markdown: a.markdown,
                device: intervene_policy::device::by_name(&a.device).map_err(anyhow::Error::msg)?,
            })
        }
        Command::Config(a) => {
            let cfg = match a.file {
                Some(path) => GameConfig::from_file(&path).with_context(|| format!("loading {}", path.display()))?,
                None => GameConfig::profile(&a.profile)?,
            };
            println!("{}", cfg.to_json_pretty());
            Ok(())
        }
    }
}
