//! Benchmark: training throughput of the concept policy models on the CPU backend.
//!
//! Prints, per model (2v2) and per update path (burn's autodiff graph; the fused CPU pass on one
//! and on two threads; burn's autodiff on the wgpu device, in a build with the `gpu` feature): rollout throughput (env steps/s and samples/s, inference in batches of
//! all rows), the time of one PPO update on one minibatch of 32 sequences x 50 steps (forward +
//! backward + global clip + Adam) with samples/s, and the samples/s of a whole default training
//! iteration (the rollout plus five epochs of updates).
//!
//! Then, where `python3 -c "import torch"` works, it runs `torch_reference.py` beside this file
//! (the same network and update in PyTorch, one thread) right after each model's own measurement,
//! for as many updates as it timed itself, and prints both medians and the ratio of the fused
//! one-thread update to PyTorch. Without torch it says how to get it and carries on.
//!
//! Run: `cargo bench --workspace --bench ppo_update` (`-- --iters 3` for more iterations,
//! `-- --model hard` for one model, `-- --paths fused1,fused2` for some paths (autodiff, fusedN, gpu), `-- --no-torch`
//! to skip the PyTorch reference, `-- --torch-threads N` to give PyTorch N threads;
//! `INTERVENE_PYTHON` names another Python).

use intervene_policy::{ConceptPolicy, ModelConfig, Variant};
use intervene_sim::Named;
use intervene_sim::{GameConfig, Teams};
use intervene_train::{Ppo, TrainConfig, UpdatePath};
use std::process::{Command, Stdio};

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
        None => Variant::all().to_vec(),
    };
    let torch_threads: usize = args
        .iter()
        .position(|a| a == "--torch-threads")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let python = std::env::var("INTERVENE_PYTHON").unwrap_or_else(|_| "python3".into());
    let no_torch = args.iter().any(|a| a == "--no-torch");
    // Which update paths to time: `--paths autodiff,fused1,fused2,gpu` (the default; `gpu` is
    // burn's autodiff on the wgpu device, where the build has it and an adapter answers).
    let default_paths = if cfg!(feature = "gpu") {
        "autodiff,fused1,fused2,gpu"
    } else {
        "autodiff,fused1,fused2"
    };
    let paths: Vec<(UpdatePath, usize, &str)> = args
        .iter()
        .position(|a| a == "--paths")
        .and_then(|i| args.get(i + 1))
        .map_or(default_paths, |s| s.as_str())
        .split(',')
        .map(|p| match p {
            "autodiff" => (UpdatePath::Autodiff, 1, "cpu"),
            "gpu" => (UpdatePath::Autodiff, 1, "gpu"),
            other => {
                let threads = other
                    .strip_prefix("fused")
                    .and_then(|n| n.parse().ok())
                    .unwrap_or_else(|| panic!("unknown path `{other}` (autodiff, fusedN or gpu)"));
                (UpdatePath::Fused, threads, "cpu")
            }
        })
        .collect();
    let torch = !no_torch && torch_available(&python);
    let mut comparisons = Vec::new();
    let teams = Teams::equal(2);
    println!(
        "{:<6} {:<12} {:>12} {:>12} {:>20} {:>15} {:>16}",
        "model",
        "update",
        "env steps/s",
        "samples/s",
        "ms per 32x50 update",
        "update samples/s",
        "iteration sps*"
    );
    for variant in variants {
        let mut fused_one_thread = None;
        for &(path, threads, device_name) in &paths {
            let device = match intervene_policy::device::by_name(device_name) {
                Ok(d) => d.autodiff(),
                Err(e) => {
                    println!("{:<6} {device_name:<12} skipped: {e}", variant.name());
                    continue;
                }
            };
            device.seed(0);
            let model = ModelConfig::variant(variant, teams.obs_len(), teams.attackers);
            let mut cfg = TrainConfig::new(teams, GameConfig::sim(), model.clone());
            // One epoch over the batch: update time per minibatch is total update time / minibatches.
            cfg.update_epochs = 1;
            cfg.update = path;
            cfg.update_threads = threads;
            let policy = ConceptPolicy::init(model, &device);
            let mut ppo = Ppo::new(cfg.clone(), policy, &device, None).unwrap();
            ppo.iterate(); // warm up
            let (mut rollout_s, mut update_s, mut samples) = (0.0, 0.0, 0.0);
            let per_iteration_minibatches = ppo.rows().div_ceil(cfg.minibatch_seqs);
            let mut per_update_ms = Vec::new();
            for _ in 0..iters {
                let m = ppo.iterate();
                rollout_s += m.rollout_seconds;
                update_s += m.update_seconds;
                samples += (ppo.rows() * cfg.seq_len) as f64;
                per_update_ms.push(m.update_seconds * 1e3 / per_iteration_minibatches as f64);
            }
            let minibatches = (per_iteration_minibatches as u64 * iters) as f64;
            let per_update = update_s / minibatches;
            // What `intervene train` gets with its default 5 epochs: one rollout, five passes.
            let epochs =
                TrainConfig::new(teams, GameConfig::sim(), cfg.model.clone()).update_epochs;
            let iteration_sps = samples / (rollout_s + epochs as f64 * update_s);
            let label = match (path, device_name) {
                (UpdatePath::Autodiff, "cpu") => "autodiff".to_string(),
                (UpdatePath::Autodiff, other) => format!("{other} autodiff"),
                (UpdatePath::Fused, _) => format!("fused x{threads}"),
            };
            println!(
                "{:<6} {:<12} {:>12.0} {:>12.0} {:>20.1} {:>15.0} {:>16.0}",
                variant.name(),
                label,
                samples / teams.defenders as f64 / rollout_s,
                samples / rollout_s,
                per_update * 1e3,
                (cfg.minibatch_seqs * cfg.seq_len) as f64 / per_update,
                iteration_sps,
            );
            if path == UpdatePath::Fused && threads == 1 {
                fused_one_thread = Some((median(&mut per_update_ms), minibatches as u64));
            }
        }
        if let (true, Some((ours, updates))) = (torch && iters > 0, fused_one_thread) {
            // Right after our own measurement, for as many minibatch updates as we timed.
            comparisons.push((
                variant,
                ours,
                run_torch(&python, variant, updates, torch_threads),
            ));
        }
    }
    println!(
        "* samples/s of a whole training iteration with the default 5 epochs: this rollout plus \
         five times this update"
    );
    if !torch {
        if !no_torch {
            println!(
                "PyTorch comparison skipped: `{python} -c \"import torch\"` fails; `pip install torch` \
                 and rerun this bench to see PyTorch's time for the same update (benches/torch_reference.py)"
            );
        }
        return;
    }
    println!(
        "PyTorch reference (benches/torch_reference.py, {torch_threads} thread(s), same network \
         with IterNorm, same 32x50 update; run after each model's own measurement), against the \
         fused update on one thread:"
    );
    for (variant, ours, result) in comparisons {
        match result {
            Ok(t) => {
                println!("{}", t.line);
                println!(
                    "ppo_update_vs_torch model={} ours_median={ours:.2} torch_median={:.2} \
                     torch_min={:.2} ratio={:.2} (ours / PyTorch, ms per 32x50 update)",
                    variant.name(),
                    t.median,
                    t.min,
                    ours / t.median
                );
            }
            Err(e) => println!("PyTorch reference for {} failed: {e}", variant.name()),
        }
    }
}

/// Median of per-iteration figures (the mean of the middle two for an even count).
fn median(xs: &mut [f64]) -> f64 {
    xs.sort_by(|a, b| a.total_cmp(b));
    let n = xs.len();
    if n % 2 == 1 {
        xs[n / 2]
    } else {
        (xs[n / 2 - 1] + xs[n / 2]) / 2.0
    }
}

/// Whether `python -c "import torch"` works.
fn torch_available(python: &str) -> bool {
    Command::new(python)
        .args(["-c", "import torch"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// PyTorch's figures for one model: its machine-readable line, median and min in ms.
struct TorchFigures {
    line: String,
    median: f64,
    min: f64,
}

/// Runs the PyTorch reference for `updates` timed updates and reads its `torch_update_ms` line.
fn run_torch(
    python: &str,
    variant: Variant,
    updates: u64,
    threads: usize,
) -> Result<TorchFigures, String> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/torch_reference.py");
    let out = Command::new(python)
        .arg(script)
        .args(["--model", variant.name()])
        .args(["--iters", &updates.to_string()])
        .args(["--threads", &threads.to_string()])
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("could not run {python} {script}: {e}"))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        let tail: Vec<&str> = stderr.lines().rev().take(5).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        return Err(format!("{} ({})", out.status, tail.join(" | ")));
    }
    let line = stdout
        .lines()
        .find(|l| l.starts_with("torch_update_ms "))
        .ok_or_else(|| format!("no `torch_update_ms` line in its output: {stdout}"))?;
    let field = |name: &str| -> Result<f64, String> {
        line.split_whitespace()
            .find_map(|kv| kv.strip_prefix(name)?.strip_prefix('=')?.parse().ok())
            .ok_or_else(|| format!("no {name}= in `{line}`"))
    };
    Ok(TorchFigures {
        median: field("median")?,
        min: field("min")?,
        line: line.to_string(),
    })
}
