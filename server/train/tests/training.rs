//! Behaviour of the trainer: a tiny run learns its concepts with finite losses, the importance
//! ratio starts at 1, checkpoints resume with nothing lost, a stop request saves, evaluation is
//! repeatable, and the global gradient clip holds.

use burn::module::Module;
use burn::nn::LinearConfig;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use intervene_policy::agent::Sampling;
use intervene_policy::{ConceptPolicy, ModelConfig, Variant};
use intervene_sim::{Concept, GameConfig, StrategyChoice, Teams};
use intervene_train::ppo::clip_global_norm;
use intervene_train::run::read_metrics;
use intervene_train::{
    evaluate, train, EvalSpec, MetricsLine, Observer, Ppo, RunEnd, Start, TrainConfig,
};
use std::sync::atomic::AtomicBool;

/// burn's random initialisation draws from one generator per device, shared by every thread of
/// this test binary; the tests that initialise models take turns so that each run's seed alone
/// decides its numbers (a training run is one per process).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn tiny(variant: Variant) -> TrainConfig {
    let teams = Teams::equal(2);
    let mut c = TrainConfig::new(
        teams,
        GameConfig::sim(),
        ModelConfig::variant(variant, 28, 2),
    );
    c.batch_steps = 1280;
    c.seq_len = 20;
    c.minibatch_seqs = 8;
    c.update_epochs = 2;
    c.eval_every = 2;
    c.eval_episodes = 4;
    c.checkpoint_every = 2;
    c.total_steps = 1280 * 4;
    c
}

fn device() -> Device {
    let d = Device::flex().autodiff();
    d.seed(3);
    d
}

#[test]
fn a_tiny_run_keeps_losses_finite_and_learns_its_concepts() {
    let _turn = serial();
    let dev = device();
    let cfg = tiny(Variant::Hard);
    let policy = ConceptPolicy::init(cfg.model.clone(), &dev);
    let mut ppo = Ppo::new(cfg, policy, &dev, None).unwrap();
    let mut concept = Vec::new();
    for _ in 0..10 {
        let m = ppo.iterate();
        for x in [
            m.policy_loss,
            m.value_loss,
            m.entropy,
            m.concept_loss,
            m.approx_kl,
        ] {
            assert!(x.is_finite(), "{m:?}");
        }
        assert!(
            (m.ratio_start - 1.0).abs() < 0.05,
            "the first minibatch's ratio starts near 1: {}",
            m.ratio_start
        );
        // The rollout's concept errors, summed over the five concepts.
        concept.push(m.concept_errors.values().sum::<f64>());
    }
    let early = (concept[0] + concept[1]) / 2.0;
    let late = (concept[8] + concept[9]) / 2.0;
    assert!(late < 0.7 * early, "concept error falls: {concept:?}");
}

struct Quiet(usize);
impl Observer for Quiet {
    fn iteration(&mut self, _: &MetricsLine, _: &TrainConfig) {
        self.0 += 1;
    }
}

fn scratch(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("intervene-train-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn a_run_resumes_from_its_checkpoint_with_nothing_lost() {
    let _turn = serial();
    let dev = device();
    let dir = scratch("resume");
    let stop = AtomicBool::new(false);
    let mut obs = Quiet(0);
    assert_eq!(
        train(&dir, Start::New(tiny(Variant::Soft)), &dev, &stop, &mut obs).unwrap(),
        RunEnd::Finished
    );
    assert_eq!(obs.0, 4);
    for f in [
        "config.json",
        "metrics.jsonl",
        "curves.svg",
        "latest/model.json",
        "latest/weights.bpk",
        "latest/optimizer.bpk",
        "latest/state.json",
        "best/model.json",
        "best/eval.json",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    // A second start in the same folder without --resume is refused.
    assert!(
        train(&dir, Start::New(tiny(Variant::Soft)), &dev, &stop, &mut obs)
            .unwrap_err()
            .to_string()
            .contains("--resume")
    );
    // Simulate metrics written after the last checkpoint (a crash), then resume to more steps.
    let metrics = dir.join("metrics.jsonl");
    let mut text = std::fs::read_to_string(&metrics).unwrap();
    let mut extra: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    extra["iteration"] = serde_json::json!(5);
    text.push_str(&format!("{extra}\n{{torn"));
    std::fs::write(&metrics, text).unwrap();
    assert_eq!(
        train(
            &dir,
            Start::Resume {
                total_steps: Some(1280 * 6),
                update: None,
                update_threads: None,
            },
            &dev,
            &stop,
            &mut obs
        )
        .unwrap(),
        RunEnd::Finished
    );
    let lines = read_metrics(&metrics).unwrap();
    let iterations: Vec<u64> = lines.iter().map(|l| l.metrics.iteration).collect();
    assert_eq!(iterations, [1, 2, 3, 4, 5, 6]);
    assert!(lines
        .windows(2)
        .all(|w| w[1].metrics.global_step > w[0].metrics.global_step));
}

#[test]
fn a_run_shorter_than_its_evaluation_period_still_leaves_a_best_checkpoint() {
    let _turn = serial();
    let dev = device();
    let dir = scratch("short");
    let mut cfg = tiny(Variant::Soft);
    cfg.eval_every = 10;
    cfg.total_steps = 1280 * 3;
    let end = train(
        &dir,
        Start::New(cfg),
        &dev,
        &AtomicBool::new(false),
        &mut Quiet(0),
    )
    .unwrap();
    assert_eq!(end, RunEnd::Finished);
    assert!(dir.join("best/model.json").exists());
    assert!(dir.join("best/eval.json").exists());
}

#[test]
fn a_stop_request_saves_and_ends_the_run() {
    let _turn = serial();
    let dev = device();
    let dir = scratch("stop");
    let stop = AtomicBool::new(true);
    assert_eq!(
        train(
            &dir,
            Start::New(tiny(Variant::Base)),
            &dev,
            &stop,
            &mut Quiet(0)
        )
        .unwrap(),
        RunEnd::Interrupted
    );
    assert!(dir.join("latest/state.json").exists());
    // Resuming a folder without a checkpoint is a clear error.
    let empty = scratch("empty");
    std::fs::create_dir_all(&empty).unwrap();
    std::fs::write(
        empty.join("config.json"),
        serde_json::to_string(&tiny(Variant::Base)).unwrap(),
    )
    .unwrap();
    let e = train(
        &empty,
        Start::Resume {
            total_steps: None,
            update: None,
            update_threads: None,
        },
        &dev,
        &AtomicBool::new(false),
        &mut Quiet(0),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("no checkpoint"), "{e}");
}

#[test]
fn evaluation_is_repeatable_and_splits_by_strategy() {
    let _turn = serial();
    let dev = Device::flex();
    dev.seed(1);
    let policy = ConceptPolicy::init(ModelConfig::variant(Variant::Hard, 28, 2), &dev);
    let spec = EvalSpec {
        game: GameConfig::sim(),
        teams: Teams::equal(2),
        strategy: StrategyChoice::Sampled,
        episodes: 12,
        seed: 9,
        oracle: vec![],
        oracle_mode: Default::default(),
        sampling: Sampling::Sample,
        budget: None,
    };
    let a = evaluate(&policy, &spec, &dev).unwrap();
    let b = evaluate(&policy, &spec, &dev).unwrap();
    assert_eq!(a.wins, b.wins);
    assert_eq!(
        a.win_rate_by_strategy
            .values()
            .map(|p| p.trials)
            .sum::<u64>(),
        12
    );
    assert_eq!(a.concept_errors.len(), 5);
    let iv = evaluate(
        &policy,
        &EvalSpec {
            oracle: vec![Concept::Range, Concept::Target],
            oracle_mode: Default::default(),
            ..spec.clone()
        },
        &dev,
    )
    .unwrap();
    assert_eq!(iv.oracle, vec![Concept::Range, Concept::Target]);
    // A model for another team size is refused.
    let other = ConceptPolicy::init(ModelConfig::variant(Variant::Hard, 42, 3), &dev);
    assert!(evaluate(&other, &spec, &dev).is_err());
}

#[test]
fn global_gradient_clipping_bounds_the_total_norm() {
    let _turn = serial();
    let dev = device();
    let layer = LinearConfig::new(4, 3).init(&dev);
    let x: Tensor<2> = Tensor::ones([5, 4], &dev).mul_scalar(10.0);
    let loss = layer.forward(x).powf_scalar(2.0).sum();
    let grads = GradientsParams::from_grads(loss.backward(), &layer);
    let clipped = clip_global_norm(&layer, grads, 0.5);
    let mut total = 0.0f32;
    let w: Tensor<2> = clipped.get(layer.weight.id).unwrap();
    total += w.powf_scalar(2.0).sum().into_scalar::<f32>();
    let b: Tensor<1> = clipped.get(layer.bias.as_ref().unwrap().id).unwrap();
    total += b.powf_scalar(2.0).sum().into_scalar::<f32>();
    assert!((total.sqrt() - 0.5).abs() < 1e-3, "{}", total.sqrt());
    let _ = layer.num_params();
}

#[test]
fn explained_variance_matches_hand_computed_values() {
    let _turn = serial();
    use intervene_train::ppo::explained_variance;
    assert!((explained_variance(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]) - 1.0).abs() < 1e-12);
    // returns 1, 2, 3 (var 2/3), residuals 1, 0, -1 (var 2/3): 0.
    assert!(explained_variance(&[0.0, 2.0, 4.0], &[1.0, 2.0, 3.0]).abs() < 1e-12);
}

#[test]
fn invalid_configs_are_refused_with_the_field() {
    let _turn = serial();
    let mut c = tiny(Variant::Hard);
    c.seq_len = 0;
    assert!(c.validate().unwrap_err().contains("seq_len"));
    let mut c = tiny(Variant::Hard);
    c.teams = "3v3".into();
    assert!(c.validate().unwrap_err().contains("model"));
    // The model must read the frame the game writes, and training never runs on the shift.
    let mut c = tiny(Variant::Hard);
    c.game = c.game.with_frame(intervene_sim::ObservationFrame::World);
    assert!(c.validate().unwrap_err().contains("observation_frame"));
    let mut c = tiny(Variant::Hard);
    c.game = c.game.with_severity(1.0);
    assert!(c.validate().unwrap_err().contains("reality.severity"));
}

#[test]
fn a_seed_makes_a_run_repeatable() {
    let _turn = serial();
    let run = |seed: u64| {
        let dev = Device::flex().autodiff();
        let mut cfg = tiny(Variant::Hard);
        cfg.seed = seed;
        dev.seed(seed);
        let policy = ConceptPolicy::init(cfg.model.clone(), &dev);
        let mut ppo = Ppo::new(cfg, policy, &dev, None).unwrap();
        (0..2)
            .map(|_| {
                let m = ppo.iterate();
                (m.policy_loss, m.concept_loss, m.episodes, m.win_rate)
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(run(5), run(5));
    assert_ne!(run(5), run(6));
}
