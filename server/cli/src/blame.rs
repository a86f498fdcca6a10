//! `intervene blame` and `intervene replay`: which single corrective intervention would have won
//! each lost episode of a checkpoint (intervene-blame), and the replay of one episode under given
//! corrections that checks such a claim.

use anyhow::{Context, Result};
use clap::Args;
use intervene_blame::{BranchOutcome, Correction, Report, Summary};
use intervene_policy::load_policy;
use intervene_sim::rng::derive_seed;
use intervene_sim::{Env, GameConfig, StrategyChoice};
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct BlameArgs {
    /// Checkpoint folder, or a run folder (its best/): a hard or soft concept model.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Game profile: sim or real.
    #[arg(long, default_value = "real")]
    profile: String,
    /// Episodes, seeded as `eval` seeds them (episode k's seed is derive_seed(--seed, k)).
    #[arg(short = 'n', long, default_value_t = 20)]
    episodes: u64,
    /// Seed of the episode seeds.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write the report as JSON (every episode, its rescuing corrections, the summary).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the report as Markdown.
    #[arg(long)]
    markdown: Option<PathBuf>,
    /// Compute device.
    #[arg(long, default_value = "cpu")]
    device: String,
}

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// Checkpoint folder, or a run folder (its best/).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Game profile: sim or real.
    #[arg(long, default_value = "real")]
    profile: String,
    /// The episode's own seed (a `seed` of `intervene blame`'s JSON).
    #[arg(long)]
    episode_seed: u64,
    /// A correction DEFENDER:CONCEPT[.OPPONENT]:FROM-TO (0-based, steps inclusive), such as
    /// 1:range.0:14-21; repeatable.
    #[arg(long = "correct")]
    corrections: Vec<Correction>,
    /// Where to write the outcome as JSON (`-`: standard output).
    #[arg(long, default_value = "-")]
    json: PathBuf,
    /// Compute device.
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// The checkpoint's policy and the game it plays on `profile`.
fn load(
    checkpoint: &Path,
    profile: &str,
    device: &str,
) -> Result<(intervene_policy::ConceptPolicy, Env, burn::tensor::Device)> {
    let device = intervene_policy::device::by_name(device).map_err(anyhow::Error::msg)?;
    let dir = intervene_train::RunDir::new(checkpoint).policy_dir()?;
    let policy = load_policy(&dir, &device)?;
    let game = Env::new(
        GameConfig::profile(profile)?,
        policy.config.teams(),
        StrategyChoice::Sampled,
    )?;
    Ok((policy, game, device))
}

fn write(path: &Path, text: &str) -> Result<()> {
    if path == Path::new("-") {
        println!("{text}");
        return Ok(());
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

pub fn blame(a: BlameArgs) -> Result<()> {
    anyhow::ensure!(a.episodes > 0, "-n/--episodes must be at least 1");
    let (policy, game, device) = load(&a.checkpoint, &a.profile, &a.device)?;
    let seeds: Vec<u64> = (0..a.episodes).map(|k| derive_seed(a.seed, k)).collect();
    let started = std::time::Instant::now();
    let episodes = intervene_blame::blame_episodes(&policy, &game, &seeds, &device, |k| {
        eprint!("\rblame: episode {} of {}", k + 1, seeds.len());
    })?;
    eprintln!();
    let summary = Summary::new(&episodes, &policy.schema().concepts, game.teams().defenders);
    let report = Report {
        checkpoint: a.checkpoint.display().to_string(),
        profile: a.profile.clone(),
        seed: a.seed,
        episodes,
        summary,
    };
    let s = &report.summary;
    println!(
        "{} episodes, {} lost; one correction rescues {} of them ({:.0}% [{:.0}, {:.0}]); {:.1} s",
        s.episodes,
        s.lost,
        s.rescued.successes,
        100.0 * s.rescued.rate,
        100.0 * s.rescued.low,
        100.0 * s.rescued.high,
        started.elapsed().as_secs_f64()
    );
    if let Some(p) = &a.json {
        write(p, &serde_json::to_string_pretty(&report)?)?;
    }
    if let Some(p) = &a.markdown {
        write(p, &report.markdown())?;
    }
    Ok(())
}

pub fn replay(a: ReplayArgs) -> Result<()> {
    let (policy, game, device) = load(&a.checkpoint, &a.profile, &a.device)?;
    // A model without concepts can still replay its own episode; corrections need concepts.
    if !a.corrections.is_empty() {
        intervene_blame::check(&policy, &game, &a.corrections)?;
    }
    let rec = intervene_blame::play(&policy, &game, a.episode_seed, &a.corrections, &device);
    let original = intervene_blame::play(&policy, &game, a.episode_seed, &[], &device);
    let departs_at = (0..rec.hashes.len().max(original.hashes.len()))
        .find(|&t| rec.hashes.get(t) != original.hashes.get(t))
        .map(|t| t as u32);
    let result = BranchOutcome {
        outcome: rec.outcome,
        length: rec.len(),
        departs_at,
    };
    let json = serde_json::json!({
        "episode_seed": a.episode_seed,
        "corrections": a.corrections.iter().map(ToString::to_string).collect::<Vec<_>>(),
        "outcome": result.outcome,
        "won": result.won(),
        "length": result.length,
        "departs_at": result.departs_at,
        "original": {"outcome": original.outcome, "length": original.len()},
    });
    write(&a.json, &serde_json::to_string_pretty(&json)?)
}
