//! The paper's behavioural checks of interventions (Section 6, game.md section 10), measured on
//! a shipped model through the dashboard's own override path: forcing Strategy moves the
//! defenders' mean position to that side; forcing Range = in range raises the probability of the
//! tag action, out of range lowers it; forcing both defenders onto the same Target lowers the
//! win rate.
//!
//! Run: `cargo run --release -p intervene-dashboard --example effects -- [MODEL_DIR] [EPISODES]`
//! (default `assets/models/hard-2v2`, 200 episodes, episode seeds 0..N, sim profile).

use intervene_dashboard::overrides::Overrides;
use intervene_dashboard::protocol::OverrideMode;
use intervene_policy::agent::{PolicyAgent, Sampling};
use intervene_policy::load_policy;
use intervene_sim::rng::derive_seed;
use intervene_sim::stats::{fisher_exact, Proportion};
use intervene_sim::{Action, ConceptValue, Env, GameConfig, Strategy, StrategyChoice, Teams};

struct Tally {
    wins: u64,
    x_sum: f64,
    x_n: u64,
    tag_p: f64,
    tag_n: u64,
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let dir = args.get(1).cloned().unwrap_or_else(|| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/models/hard-2v2").into()
    });
    let episodes: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(200);
    let device = intervene_policy::device::cpu();
    let policy = load_policy(std::path::Path::new(&dir), &device)?;
    let teams = Teams::equal(2);
    let schema = policy.schema().clone();
    let all = [0usize, 1];
    let run = |overrides: &Overrides| -> Tally {
        let mut env = Env::new(GameConfig::sim(), teams, StrategyChoice::Sampled).unwrap();
        let mut agent = PolicyAgent::new(&policy, 2, &device);
        let operator = overrides.operator_nodes(schema.len(), 2);
        let oracle = overrides.oracle();
        let mut t = Tally {
            wins: 0,
            x_sum: 0.0,
            x_n: 0,
            tag_p: 0.0,
            tag_n: 0,
        };
        for k in 0..episodes {
            let outcome = agent.play_episode_with_oracle(
                &mut env,
                derive_seed(0, k),
                Sampling::Sample,
                oracle.as_ref(),
                |_| Some(operator.clone()),
                |env, step| {
                    for d in 0..2 {
                        if env.bodies()[d].alive {
                            t.x_sum += env.bodies()[d].pos[0] as f64;
                            t.x_n += 1;
                            t.tag_p += step.probs[d * Action::COUNT + Action::Tag.index()] as f64;
                            t.tag_n += 1;
                        }
                    }
                },
            );
            t.wins += outcome.defenders_win() as u64;
        }
        t
    };
    // Every defender, every step, for each (value, opponent) pair.
    let with = |forced: &[(ConceptValue, Option<usize>)]| {
        let mut o = Overrides::default();
        for &(value, opponent) in forced {
            o.set(&schema, &all, value, opponent, OverrideMode::Hold)
                .unwrap();
        }
        o
    };
    let plain = run(&Overrides::default());
    println!("model {dir}, {episodes} episodes per row, sim, episode seeds 0..{episodes}\n");
    println!("| intervention (every defender, every step) | mean defender x | mean P(tag) | win rate [95% CI] | Fisher p vs none |");
    println!("|---|---|---|---|---|");
    let row = |name: &str, t: &Tally| {
        let p = Proportion::wilson(t.wins, episodes);
        let f = fisher_exact(t.wins, episodes - t.wins, plain.wins, episodes - plain.wins);
        println!(
            "| {name} | {:+.3} | {:.3} | {:.3} [{:.3}, {:.3}] | {f:.3} |",
            t.x_sum / t.x_n.max(1) as f64,
            t.tag_p / t.tag_n.max(1) as f64,
            p.rate,
            p.low,
            p.high
        );
    };
    row("none", &plain);
    use ConceptValue::{Range, Strategy as S, Target};
    row("Strategy = left", &run(&with(&[(S(Strategy::Left), None)])));
    row(
        "Strategy = right",
        &run(&with(&[(S(Strategy::Right), None)])),
    );
    row(
        "Range = in range (both opponents)",
        &run(&with(&[(Range(true), Some(0)), (Range(true), Some(1))])),
    );
    row(
        "Range = out of range (both opponents)",
        &run(&with(&[(Range(false), Some(0)), (Range(false), Some(1))])),
    );
    row(
        "Target = opponent 1 for both defenders",
        &run(&with(&[(Target(0), None)])),
    );
    Ok(())
}
