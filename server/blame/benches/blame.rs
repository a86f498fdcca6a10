//! The time blame takes per lost episode (issue goal: at most 1 s for 2v2 and 5 s for 5v5 on one
//! core), on the shipped hard models on `real`: the first `BLAME_BENCH_EPISODES` (default 10)
//! lost episodes of the seeds `eval --seed 2027` uses; prints per team size the median, mean and
//! largest time (recording the episode with its snapshots, then the search), the candidates
//! played and how many episodes one correction rescues.
//!
//! Run on one core: `RAYON_NUM_THREADS=1 taskset -c 0 cargo bench --workspace --bench blame`.

use intervene_blame::{blame, play};
use intervene_policy::load_policy;
use intervene_sim::rng::derive_seed;
use intervene_sim::{Env, GameConfig, StrategyChoice};
use std::path::PathBuf;
use std::time::Instant;

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let device = intervene_policy::device::cpu();
    let wanted: usize = std::env::var("BLAME_BENCH_EPISODES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    for name in ["hard-2v2", "hard-3v3", "hard-5v5"] {
        let policy = load_policy(&root.join("assets/models").join(name), &device)
            .expect("the shipped hard models load");
        let game = Env::new(
            GameConfig::profile("real").unwrap(),
            policy.config.teams(),
            StrategyChoice::Sampled,
        )
        .unwrap();
        let (mut times, mut record_ms, mut candidates, mut rescued) = (Vec::new(), 0.0, 0, 0);
        let mut k = 0;
        while times.len() < wanted && k < 200 {
            let t0 = Instant::now();
            let rec = play(&policy, &game, derive_seed(2027, k), &[], &device);
            let recorded = t0.elapsed().as_secs_f64();
            k += 1;
            if rec.won() {
                continue;
            }
            record_ms += recorded * 1e3;
            let t1 = Instant::now();
            let found = blame(&policy, &rec, &device);
            times.push(recorded + t1.elapsed().as_secs_f64());
            candidates += found.candidates;
            rescued += !found.rescues.is_empty() as usize;
        }
        let n = times.len();
        let mean = times.iter().sum::<f64>() / n as f64;
        times.sort_by(f64::total_cmp);
        println!(
            "blame {name} on real: {n} lost episodes, each (recording and search) median {:.2} s, \
             mean {mean:.2} s, max {:.2} s (recording alone {:.0} ms); {:.0} candidates each; \
             {rescued} of {n} rescued by one correction",
            times[n / 2],
            times[n - 1],
            record_ms / n as f64,
            candidates as f64 / n as f64,
        );
    }
}
