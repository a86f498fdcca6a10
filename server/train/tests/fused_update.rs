//! The fused CPU update is the autodiff update: on a real rollout's first minibatch, the PPO loss
//! (policy, value, entropy, concept terms and the debug figures) and every parameter's gradient
//! agree between the fused pass and burn's graph, for each variant and thread count; and a fused
//! run is deterministic given its seed and thread count.

use burn::tensor::Device;
use intervene_policy::fused::Params;
use intervene_policy::{ConceptPolicy, ModelConfig, Variant};
use intervene_sim::Named;
use intervene_sim::{GameConfig, Teams};
use intervene_train::{Ppo, TrainConfig, UpdatePath};

fn config(variant: Variant, threads: usize) -> TrainConfig {
    let mut c = TrainConfig::new(
        Teams::equal(2),
        GameConfig::sim(),
        ModelConfig::variant(variant, 28, 2),
    );
    c.batch_steps = 640;
    c.seq_len = 20;
    c.minibatch_seqs = 8;
    c.update_epochs = 2;
    c.update_threads = threads;
    c
}

/// burn's initialisation draws from one generator per device, shared by this binary's test
/// threads: the tests that initialise models take turns, so that a seed alone decides a run.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// Every parameter's gradient in `ours` within `tolerance` of `theirs`, relative to the larger of
/// that parameter's largest gradient and 1e-3 of the largest gradient of all. The bottleneck's
/// bias gradient is zero in exact arithmetic (IterNorm's centring cancels it), so on both sides it
/// is rounding noise: it is checked to vanish instead.
fn assert_gradients_close(ours: &Params, theirs: &Params, tolerance: f32, what: &str) {
    let biggest = |v: &[f32]| v.iter().fold(0.0f32, |m, x| m.max(x.abs()));
    let largest = theirs
        .slices()
        .iter()
        .map(|v| biggest(v))
        .fold(0.0, f32::max);
    assert!(largest > 0.0, "{what}: no gradient at all");
    for ((name, a), b) in Params::NAMES.iter().zip(ours.slices()).zip(theirs.slices()) {
        if *name == "bottleneck.bias" {
            assert!(
                biggest(a) < 1e-4 * largest && biggest(b) < 1e-4 * largest,
                "{what}: the bottleneck bias gradient should vanish: {} and {} against {largest}",
                biggest(a),
                biggest(b)
            );
            continue;
        }
        let scale = biggest(b).max(1e-3 * largest);
        let err = a
            .iter()
            .zip(b.iter())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
            / scale;
        assert!(
            err < tolerance,
            "gradient of {name}, {what}: relative error {err}"
        );
    }
}

fn ppo(cfg: TrainConfig) -> Ppo {
    let device = Device::flex().autodiff();
    device.seed(9);
    let policy = ConceptPolicy::init(cfg.model.clone(), &device);
    Ppo::new(cfg, policy, &device, None).unwrap()
}

#[test]
fn fused_loss_and_gradients_equal_autodiffs_on_a_rollout() {
    let _turn = serial();
    for (variant, threads) in [(Variant::Hard, 1), (Variant::Soft, 2), (Variant::Base, 2)] {
        let mut p = ppo(config(variant, threads));
        // Train a little first, so that the probe sees a policy away from its initialisation.
        p.iterate();
        let [(fused, f), (autodiff, a)] = p.probe_gradients();
        for ((name, x), (_, y)) in f.named().into_iter().zip(a.named()) {
            assert!(
                (x - y).abs() <= 1e-4 * (1.0 + y.abs()),
                "{name} of {}: fused {x}, autodiff {y}",
                variant.name()
            );
        }
        let what = format!("{} with {threads} thread(s)", variant.name());
        assert_gradients_close(&fused, &autodiff, 5e-3, &what);
    }
}

#[test]
fn a_fused_run_repeats_given_its_seed_and_thread_count() {
    let _turn = serial();
    let run = |threads: usize| {
        let mut p = ppo(config(Variant::Hard, threads));
        let m: Vec<_> = (0..2).map(|_| p.iterate()).collect();
        (
            m[1].policy_loss,
            m[1].value_loss,
            m[1].concept_loss,
            Params::from_net(&p.policy.net),
        )
    };
    let (a, b) = (run(2), run(2));
    assert!(
        a == b,
        "two runs with the same seed and two threads differ: losses {:?} vs {:?}",
        (a.0, a.1, a.2),
        (b.0, b.1, b.2)
    );
    let c = run(1);
    assert!(
        (a.0 - c.0).abs() < 1e-3 && (a.2 - c.2).abs() < 1e-3,
        "one and two threads train alike: {:?} vs {:?}",
        (a.0, a.2),
        (c.0, c.2)
    );
}

#[test]
fn the_fused_update_is_refused_off_the_cpu_and_threads_are_bounded() {
    let mut cfg = config(Variant::Hard, 0);
    assert!(cfg.validate().unwrap_err().contains("update_threads"));
    cfg.update_threads = 1;
    cfg.update = UpdatePath::Autodiff;
    assert!(cfg.validate().is_ok());
    assert_eq!("fused".parse::<UpdatePath>(), Ok(UpdatePath::Fused));
    assert!("jit"
        .parse::<UpdatePath>()
        .unwrap_err()
        .contains("fused or autodiff"));
}

/// On the GPU (built with `--features gpu`; CI uses Mesa's software Vulkan): a training run's
/// rollout and autodiff update run there, and the GPU's gradients of a real minibatch equal the
/// fused CPU pass's.
#[cfg(feature = "gpu")]
#[test]
fn the_gpu_update_matches_the_fused_cpu_update() {
    let _turn = serial();
    let gpu = intervene_policy::device::by_name("gpu")
        .expect("a wgpu adapter (CI installs mesa-vulkan-drivers)")
        .autodiff();
    let mut cfg = config(Variant::Hard, 1);
    cfg.update = UpdatePath::Fused;
    gpu.seed(9);
    let policy = ConceptPolicy::init(cfg.model.clone(), &gpu);
    let e = Ppo::new(cfg.clone(), policy.clone(), &gpu, None)
        .err()
        .unwrap();
    assert!(e.to_string().contains("CPU only"), "{e}");
    cfg.update = UpdatePath::Autodiff;
    let mut p = Ppo::new(cfg, policy, &gpu, None).unwrap();
    let m = p.iterate();
    assert!(m.policy_loss.is_finite() && m.value_loss.is_finite() && m.concept_loss.is_finite());
    let [(fused, f), (on_gpu, g)] = p.probe_gradients();
    for ((_, x), (_, y)) in f.named().into_iter().zip(g.named()) {
        assert!(
            (x - y).abs() <= 1e-3 * (1.0 + y.abs()),
            "figures: fused {f:?}, gpu {g:?}"
        );
    }
    assert_gradients_close(&fused, &on_gpu, 1e-2, "gpu vs fused cpu");
}
