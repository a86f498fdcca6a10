//! Benchmark: environment steps per second on one core, simulator + observations + concepts,
//! single and batched, for 2v2, 3v3 and 5v5 with uniformly random defender actions (the
//! measure the original Python FortAttack gives about 800 env steps/s for, 5v5, on this machine).
//!
//! Run: `cargo bench --workspace --bench env_steps` (add `-- --seconds 5` for longer
//! runs, `-- --profile sim --teams 5v5` for one row).

use intervene_sim::rng::Rng;
use intervene_sim::{Action, BatchEnv, Env, GameConfig, StrategyChoice, Teams};
use std::hint::black_box;
use std::time::{Duration, Instant};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds: f64 = args
        .iter()
        .position(|a| a == "--seconds")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(2.0);
    let budget = Duration::from_secs_f64(seconds);
    let only = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let (only_profile, only_teams) = (only("--profile"), only("--teams"));
    println!(
        "{:<8} {:<8} {:<8} {:>16} {:>12}",
        "profile", "teams", "mode", "env steps/s", "ns/step"
    );
    for profile in ["sim", "real"] {
        for n in [2, 3, 5] {
            let teams = Teams::equal(n);
            if only_profile.as_deref().is_some_and(|p| p != profile)
                || only_teams
                    .as_deref()
                    .is_some_and(|t| t != teams.to_string())
            {
                continue;
            }
            let single = bench_single(GameConfig::profile(profile).unwrap(), teams, budget);
            report(profile, teams, "single", single);
            for n_envs in [16, 256] {
                let batched =
                    bench_batched(GameConfig::profile(profile).unwrap(), teams, n_envs, budget);
                report(profile, teams, &format!("batch{n_envs}"), batched);
            }
        }
    }
}

fn report(profile: &str, teams: Teams, mode: &str, steps_per_s: f64) {
    println!(
        "{profile:<8} {:<8} {mode:<8} {steps_per_s:>16.0} {:>12.0}",
        teams.to_string(),
        1e9 / steps_per_s
    );
}

/// One env: step, then write every defender's observation and concepts; reset at episode end.
fn bench_single(cfg: GameConfig, teams: Teams, budget: Duration) -> f64 {
    let mut env = Env::new(cfg, teams, StrategyChoice::Sampled).unwrap();
    let mut obs = vec![0.0f32; env.observation_len()];
    let mut concepts = vec![0.0f32; env.concept_len()];
    let mut actions = vec![Action::Noop; teams.defenders];
    let mut rng = Rng::new(1);
    let mut episode = 0u64;
    let mut steps = 0u64;
    let start = Instant::now();
    loop {
        for _ in 0..1024 {
            for a in actions.iter_mut() {
                *a = Action::from_index(rng.below(Action::COUNT));
            }
            if env.step(&actions).is_some() {
                episode += 1;
                env.reset(episode);
            }
            for d in 0..teams.defenders {
                env.write_observation(d, &mut obs);
                env.write_concepts(d, &mut concepts);
            }
            black_box((&obs, &concepts));
        }
        steps += 1024;
        if start.elapsed() >= budget {
            return steps as f64 / start.elapsed().as_secs_f64();
        }
    }
}

/// A batch of envs with automatic reset (observations and concepts written by the batch).
fn bench_batched(cfg: GameConfig, teams: Teams, n_envs: usize, budget: Duration) -> f64 {
    let mut batch = BatchEnv::new(cfg, teams, StrategyChoice::Sampled, n_envs, 1).unwrap();
    let mut actions = vec![Action::Noop; n_envs * teams.defenders];
    let mut rng = Rng::new(1);
    let mut steps = 0u64;
    let start = Instant::now();
    loop {
        for _ in 0..16 {
            for a in actions.iter_mut() {
                *a = Action::from_index(rng.below(Action::COUNT));
            }
            batch.step(&actions);
            black_box((batch.obs(), batch.concepts()));
        }
        steps += 16 * n_envs as u64;
        if start.elapsed() >= budget {
            return steps as f64 / start.elapsed().as_secs_f64();
        }
    }
}
