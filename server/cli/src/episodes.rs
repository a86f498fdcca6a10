//! `intervene rollout` and `intervene calibrate`: headless episodes with reference defenders,
//! summarised as win rates with 95% Wilson intervals, split by attacker strategy.

use crate::record::StepRecord;
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use intervene_sim::defenders::{DefenderKind, ReferenceDefenders};
use intervene_sim::rng::derive_seed;
use intervene_sim::Named;
use intervene_sim::{Action, Env, GameConfig, Outcome, Strategy, StrategyChoice, Teams};
use intervene_stats::Proportion;
use serde::Serialize;
use std::io::Write;
use std::path::Path;

/// What to roll out.
pub struct RolloutSpec {
    /// The rules.
    pub cfg: GameConfig,
    /// Team sizes.
    pub teams: Teams,
    /// Attacker strategy choice.
    pub strategy: StrategyChoice,
    /// The defenders.
    pub policy: DefenderKind,
    /// Number of episodes.
    pub episodes: u64,
    /// Seed of the episodes' seed sequence: episode k uses `derive_seed(seed, k)`.
    pub seed: u64,
}

/// Tallies of finished episodes.
#[derive(Default, Clone)]
struct Tally {
    episodes: u64,
    wins: u64,
    steps: u64,
    by_strategy: [(u64, u64); 3],
    by_outcome: [u64; 3],
}

impl Tally {
    fn add(&mut self, strategy: Strategy, outcome: Outcome, steps: u32) {
        let win = outcome.defenders_win() as u64;
        self.episodes += 1;
        self.wins += win;
        self.steps += steps as u64;
        self.by_strategy[strategy.index()].0 += 1;
        self.by_strategy[strategy.index()].1 += win;
        self.by_outcome[outcome as usize] += 1;
    }

    fn merge(&mut self, o: &Tally) {
        self.episodes += o.episodes;
        self.wins += o.wins;
        self.steps += o.steps;
        for i in 0..3 {
            self.by_strategy[i].0 += o.by_strategy[i].0;
            self.by_strategy[i].1 += o.by_strategy[i].1;
            self.by_outcome[i] += o.by_outcome[i];
        }
    }
}

/// The printed (or JSON) summary of a rollout.
#[derive(Serialize)]
pub struct Summary {
    policy: String,
    teams: String,
    profile: String,
    strategy: String,
    episodes: u64,
    win_rate: Proportion,
    mean_length: f64,
    by_strategy: Vec<StrategyRow>,
    fort_reached: u64,
    all_tagged: u64,
    time_limit: u64,
}

#[derive(Serialize)]
struct StrategyRow {
    strategy: &'static str,
    win_rate: Proportion,
}

impl Summary {
    fn new(spec: &RolloutSpec, t: &Tally) -> Self {
        Self {
            policy: spec.policy.to_string(),
            teams: spec.teams.to_string(),
            profile: spec.cfg.profile.clone(),
            strategy: spec.strategy.to_string(),
            episodes: t.episodes,
            win_rate: Proportion::wilson(t.wins, t.episodes),
            mean_length: t.steps as f64 / t.episodes.max(1) as f64,
            by_strategy: Strategy::all()
                .iter()
                .filter(|s| t.by_strategy[s.index()].0 > 0)
                .map(|s| StrategyRow {
                    strategy: s.name(),
                    win_rate: Proportion::wilson(
                        t.by_strategy[s.index()].1,
                        t.by_strategy[s.index()].0,
                    ),
                })
                .collect(),
            fort_reached: t.by_outcome[Outcome::FortReached as usize],
            all_tagged: t.by_outcome[Outcome::AllTagged as usize],
            time_limit: t.by_outcome[Outcome::TimeLimit as usize],
        }
    }

    fn print(&self, out: &mut dyn Write) -> std::io::Result<()> {
        writeln!(
            out,
            "{} defenders, {} on {}, attackers {}: {} episodes",
            self.policy, self.teams, self.profile, self.strategy, self.episodes
        )?;
        writeln!(
            out,
            "defender win rate  {} (95% Wilson interval)",
            self.win_rate
        )?;
        writeln!(out, "mean episode length {:.1} steps", self.mean_length)?;
        writeln!(
            out,
            "outcomes: fort reached {}, all tagged {}, time limit {}",
            self.fort_reached, self.all_tagged, self.time_limit
        )?;
        for row in &self.by_strategy {
            writeln!(out, "  vs {:<6} {}", row.strategy, row.win_rate)?;
        }
        Ok(())
    }
}

/// Runs episodes `range` of `spec`, calling `on_step` after the reset and after every step.
fn run_episodes(
    spec: &RolloutSpec,
    range: std::ops::Range<u64>,
    mut on_step: impl FnMut(&Env, u64) -> Result<()>,
    progress: &ProgressBar,
) -> Result<Tally> {
    let mut env = Env::new(spec.cfg.clone(), spec.teams, spec.strategy)?;
    let mut actions = vec![Action::Noop; spec.teams.defenders];
    let mut tally = Tally::default();
    for ep in range {
        let seed = derive_seed(spec.seed, ep);
        env.reset(seed);
        let mut defenders = ReferenceDefenders::new(spec.policy, derive_seed(seed, 99));
        on_step(&env, ep)?;
        let outcome = loop {
            defenders.act(&env, &mut actions);
            let outcome = env.step(&actions);
            on_step(&env, ep)?;
            if let Some(o) = outcome {
                break o;
            }
        };
        tally.add(env.strategy(), outcome, env.steps());
        progress.inc(1);
    }
    Ok(tally)
}

fn progress_bar(len: u64) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} episodes  {per_sec}  eta {eta}")
            .expect("valid template"),
    );
    bar
}

/// `intervene rollout`.
pub fn rollout(spec: &RolloutSpec, steps: Option<&Path>, json: bool) -> Result<()> {
    let bar = progress_bar(spec.episodes);
    let to_stdout = steps.is_some_and(|p| p == Path::new("-"));
    let mut sink: Option<Box<dyn Write>> = match steps {
        None => None,
        Some(p) if p == Path::new("-") => {
            Some(Box::new(std::io::BufWriter::new(std::io::stdout().lock())))
        }
        Some(p) => Some(Box::new(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        ))),
    };
    let tally = run_episodes(
        spec,
        0..spec.episodes,
        |env, ep| {
            if let Some(w) = sink.as_mut() {
                serde_json::to_writer(&mut *w, &StepRecord::of(env, ep))?;
                w.write_all(b"\n")?;
            }
            Ok(())
        },
        &bar,
    )?;
    bar.finish_and_clear();
    if let Some(mut w) = sink {
        w.flush().context("writing the steps")?;
    }
    let summary = Summary::new(spec, &tally);
    let mut out: Box<dyn Write> = if to_stdout {
        Box::new(std::io::stderr())
    } else {
        Box::new(std::io::stdout())
    };
    if json {
        writeln!(out, "{}", serde_json::to_string_pretty(&summary)?)?;
    } else {
        summary.print(&mut out)?;
    }
    Ok(())
}

/// Runs a spec's episodes on every core, without writing steps.
fn rollout_parallel(spec: &RolloutSpec, bar: &ProgressBar) -> Result<Tally> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()) as u64;
    let chunk = spec.episodes.div_ceil(threads.max(1));
    let parts: Vec<Result<Tally>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let range = (t * chunk).min(spec.episodes)..((t + 1) * chunk).min(spec.episodes);
                s.spawn(move || run_episodes(spec, range, |_, _| Ok(()), bar))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("rollout thread panicked"))
            .collect()
    });
    let mut tally = Tally::default();
    for p in parts {
        tally.merge(&p?);
    }
    Ok(tally)
}

/// `intervene calibrate`: the reference defenders' table, on both profiles, or on the `sim` rules
/// at each of `severities` (0 = `sim`, 1 = `real`): how much of a policy's win rate at a severity
/// the shifted game itself gives away.
pub fn calibrate(episodes: u64, seed: u64, severities: Option<&[f32]>) -> Result<()> {
    let games: Vec<(String, GameConfig)> = match severities {
        None => ["sim", "real"]
            .into_iter()
            .map(|p| Ok((p.to_string(), GameConfig::profile(p)?)))
            .collect::<Result<_>>()?,
        Some(list) => list
            .iter()
            .map(|&s| {
                let g = GameConfig::sim().with_severity(s);
                g.validate()?;
                Ok((g.profile.clone(), g))
            })
            .collect::<Result<_>>()?,
    };
    let teams = [Teams::equal(2), Teams::equal(3), Teams::equal(5)];
    let bar =
        progress_bar(episodes * (games.len() * teams.len() * DefenderKind::all().len()) as u64);
    let mut rows = Vec::new();
    for (profile, game) in &games {
        for t in teams {
            let mut cells = Vec::new();
            for &policy in DefenderKind::all() {
                let spec = RolloutSpec {
                    cfg: game.clone(),
                    teams: t,
                    strategy: StrategyChoice::Sampled,
                    policy,
                    episodes,
                    seed,
                };
                let tally = rollout_parallel(&spec, &bar)?;
                cells.push((
                    Proportion::wilson(tally.wins, tally.episodes),
                    tally.steps as f64 / tally.episodes.max(1) as f64,
                ));
            }
            rows.push((profile.clone(), t, cells));
        }
    }
    bar.finish_and_clear();
    println!("Defender win rate over {episodes} episodes per cell (95% Wilson interval; mean episode length in steps), attackers sampled, seed {seed}.\n");
    let header: Vec<String> = DefenderKind::all()
        .iter()
        .map(|k| k.name().to_string())
        .collect();
    println!("| profile | teams | {} |", header.join(" | "));
    println!("|---|---|{}", "---|".repeat(header.len()));
    for (profile, t, cells) in rows {
        let cells: Vec<String> = cells
            .iter()
            .map(|(p, len)| format!("{:.3} [{:.3}, {:.3}] ({len:.0})", p.rate, p.low, p.high))
            .collect();
        println!("| {profile} | {t} | {} |", cells.join(" | "));
    }
    Ok(())
}
