//! Benchmark: training throughput of the concept policy models on the CPU backend.
//!
//! Prints, per model (2v2): rollout throughput (env steps/s and samples/s, inference in batches
//! of all rows), and the time of one PPO update on one minibatch of 32 sequences x 50 steps
//! (forward + backward + global clip + Adam), with samples/s.
//!
//! Run: `cargo bench -p intervene-train --bench ppo_update` (`-- --iters 3` for more iterations).

use burn::tensor::Device;
use intervene_policy::{ConceptPolicy, ModelConfig, Variant};
use intervene_sim::{GameConfig, Teams};
use intervene_train::{Ppo, TrainConfig};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let iters: u64 = args
        .iter()
        .position(|a| a == "--iters")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(2);
    let variants: Vec<Variant> = match args
        .iter()
        .position(|a| a == "--model")
        .and_then(|i| args.get(i + 1))
    {
        Some(v) => vec![v.parse().unwrap()],
        None => Variant::ALL.to_vec(),
    };
    let teams = Teams::equal(2);
    println!(
        "{:<6} {:>14} {:>14} {:>22} {:>16}",
        "model", "env steps/s", "samples/s", "ms per 32x50 update", "update samples/s"
    );
    for variant in variants {
        let device = Device::flex().autodiff();
        device.seed(0);
        let model = ModelConfig::variant(variant, 7 * teams.total(), teams.attackers);
        let mut cfg = TrainConfig::new(teams, GameConfig::sim(), model.clone());
        // One epoch over the batch: update time per minibatch is total update time / minibatches.
        cfg.epochs = 1;
        let policy = ConceptPolicy::init(model, &device);
        let mut ppo = Ppo::new(cfg.clone(), policy, &device, None).unwrap();
        ppo.iterate(); // warm up
        let (mut rollout_s, mut update_s, mut samples) = (0.0, 0.0, 0.0);
        for _ in 0..iters {
            let m = ppo.iterate();
            rollout_s += m.rollout_seconds;
            update_s += m.update_seconds;
            samples += (ppo.rows() * cfg.seq_len) as f64;
        }
        let minibatches = (ppo.rows().div_ceil(cfg.minibatch_seqs) as u64 * iters) as f64;
        let per_update = update_s / minibatches;
        println!(
            "{:<6} {:>14.0} {:>14.0} {:>22.1} {:>16.0}",
            variant.name(),
            samples / teams.defenders as f64 / rollout_s,
            samples / rollout_s,
            per_update * 1e3,
            (cfg.minibatch_seqs * cfg.seq_len) as f64 / per_update
        );
    }
}
