//! `intervene`: the product's command-line program.
//!
//! Run `intervene --help`; every subcommand has its own `--help`.

mod episodes;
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
