//! The fused training pass against burn's autodiff: the same outputs in training mode, the same
//! parameter gradients of a loss over logits, values and predicted concepts, the same IterNorm
//! running statistics, for every variant, with one part and with two.

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use intervene_policy::fused::{update_running_statistics, FusedPass, Minibatch, Params};
use intervene_policy::{ConceptPolicy, LstmState, ModelConfig, Output, Variant};
use intervene_sim::rng::Rng;
use intervene_sim::Named;

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

/// max |a - b| / max |b|, with the largest |b| at least 1e-3 (so zero gradients compare absolutely).
fn relative(a: &[f32], b: &[f32]) -> f32 {
    relative_to(a, b, 1e-3)
}

/// max |a - b| / max(max |b|, floor).
fn relative_to(a: &[f32], b: &[f32], floor: f32) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(floor, |m, x| m.max(x.abs()));
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
        / scale
}

struct Case {
    sequences: usize,
    seq_len: usize,
    obs: Vec<f32>,
    starts: Vec<f32>,
    hidden: Vec<f32>,
    cell: Vec<f32>,
    d_logits: Vec<f32>,
    d_value: Vec<f32>,
    d_predicted: Vec<f32>,
}

fn case(config: &ModelConfig, sequences: usize, seq_len: usize, seed: u64) -> Case {
    let mut rng = Rng::new(seed);
    let mut normal =
        |n: usize, s: f32| -> Vec<f32> { (0..n).map(|_| rng.uniform(-s, s)).collect() };
    let rows = sequences * seq_len;
    let j = config.schema().len();
    let obs = normal(rows * config.obs_len, 1.5);
    let hidden = normal(sequences * config.hidden, 0.5);
    let cell = normal(sequences * config.hidden, 0.8);
    let d_logits = normal(rows * 6, 1.0);
    let d_value = normal(rows, 1.0);
    let d_predicted = normal(rows * j, 1.0);
    let mut rng = Rng::new(seed + 1);
    let starts = (0..rows)
        .map(|_| (rng.uniform(0.0, 1.0) < 0.08) as u8 as f32)
        .collect();
    Case {
        sequences,
        seq_len,
        obs,
        starts,
        hidden,
        cell,
        d_logits,
        d_value,
        d_predicted,
    }
}

impl Case {
    /// burn's forward pass of `policy` (training mode on an autodiff device) on this case.
    fn burn_forward(&self, policy: &ConceptPolicy, device: &Device) -> Output {
        let (b, t, h) = (self.sequences, self.seq_len, policy.config.hidden);
        let t2 = |v: &[f32], shape: [usize; 2]| {
            Tensor::<2>::from_data(TensorData::new(v.to_vec(), shape), device)
        };
        policy.forward(
            Tensor::<3>::from_data(
                TensorData::new(self.obs.clone(), [b, t, policy.config.obs_len]),
                device,
            ),
            t2(&self.starts, [b, t]),
            LstmState {
                hidden: t2(&self.hidden, [b, h]),
                cell: t2(&self.cell, [b, h]),
            },
            None,
        )
    }

    /// The same case as the fused pass's input.
    fn minibatch(&self) -> Minibatch<'_> {
        Minibatch {
            sequences: self.sequences,
            seq_len: self.seq_len,
            obs: &self.obs,
            starts: &self.starts,
            hidden: &self.hidden,
            cell: &self.cell,
        }
    }
}

/// burn's seed is the backend's, shared by the tests that run at once in this process: each test
/// holds this while it seeds and draws, so that another's draws cannot come in between (which made
/// the initial weights, and so the rounding the tolerances allow for, differ from run to run).
static SEEDED: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn seeded() -> std::sync::MutexGuard<'static, ()> {
    SEEDED.lock().unwrap_or_else(|e| e.into_inner())
}

fn check(variant: Variant, parts: usize) {
    let _seeded = seeded();
    let device = Device::flex().autodiff();
    device.seed(7);
    let config = ModelConfig::variant(variant, 28, 2);
    let policy = ConceptPolicy::init(config.clone(), &device);
    let j = policy.n_concepts();
    let c = case(&config, 6, 9, 11);
    let rows = c.sequences * c.seq_len;

    // burn: forward in training mode, loss = <dL/dlogits, logits> + <dL/dv, v> + <dL/dc, c>.
    let t2 = |v: &[f32], shape: [usize; 2]| {
        Tensor::<2>::from_data(TensorData::new(v.to_vec(), shape), &device)
    };
    let out = c.burn_forward(&policy, &device);
    let burn_logits = values(out.logits.clone());
    let burn_value = values(out.value.clone());
    let mut loss = out
        .logits
        .mul(t2(&c.d_logits, [rows, 6]))
        .sum()
        .add(out.value.mul(t2(&c.d_value, [rows, 1])).sum());
    let mut burn_predicted = Vec::new();
    if let Some(p) = out.concepts {
        burn_predicted = values(p.clone());
        loss = loss.add(p.mul(t2(&c.d_predicted, [rows, j])).sum());
    }
    let burn_grads = Params::from_gradients(
        &GradientsParams::from_grads(loss.backward(), &policy.net),
        &policy.net,
    );

    // fused
    let pass = FusedPass::new(&policy, parts);
    let mut tape = pass.forward(&c.minibatch());
    let what = format!("{} with {parts} part(s)", variant.name());
    assert!(
        relative(&tape.logits(), &burn_logits) < 1e-4,
        "logits, {what}"
    );
    assert!(
        relative(&tape.value(), &burn_value) < 1e-4,
        "values, {what}"
    );
    assert!(
        relative(&tape.predicted(j), &burn_predicted) < 1e-4,
        "concepts, {what}"
    );
    let grads = pass.backward(&mut tape, &c.d_logits, &c.d_value, &c.d_predicted);
    // The bottleneck's bias gradient is zero in exact arithmetic (IterNorm's centring cancels it):
    // on both sides it is rounding noise, so check that it vanishes against the largest gradient.
    // Other gradients near zero are compared against a floor of 1e-3 of the largest.
    let largest = burn_grads
        .slices()
        .iter()
        .flat_map(|v| v.iter())
        .fold(0.0f32, |m, x| m.max(x.abs()));
    for ((name, ours), theirs) in Params::NAMES
        .iter()
        .zip(grads.slices())
        .zip(burn_grads.slices())
    {
        if *name == "bottleneck.bias" {
            let biggest = |v: &[f32]| v.iter().fold(0.0f32, |m, x| m.max(x.abs()));
            assert!(
                biggest(ours) < 1e-4 * largest && biggest(theirs) < 1e-4 * largest,
                "the bottleneck bias gradient should vanish, {what}: {} and {} against {largest}",
                biggest(ours),
                biggest(theirs)
            );
            continue;
        }
        let e = relative_to(ours, theirs, 1e-3 * largest);
        assert!(e < 5e-3, "gradient of {name}, {what}: relative error {e}");
    }
    assert!(grads.squared_norm() > 0.0);
}

#[test]
fn fused_pass_matches_burn_for_hard_soft_and_base() {
    for &variant in Variant::all() {
        check(variant, 1);
    }
}

#[test]
fn fused_pass_split_over_parts_matches_burn() {
    check(Variant::Hard, 2);
    check(Variant::Soft, 4);
}

#[test]
fn fused_running_statistics_follow_the_batch_like_burn() {
    let config = ModelConfig::variant(Variant::Soft, 28, 2);
    let c = case(&config, 4, 8, 3);
    let _seeded = seeded();
    let device = Device::flex().autodiff();
    device.seed(5);
    let burn_policy = ConceptPolicy::init(config.clone(), &device);
    // A second policy with the same values and running statistics of its own.
    let fused_policy = ConceptPolicy::new(
        config.clone(),
        config
            .init(&device)
            .load_record(burn_policy.net.clone().into_record()),
    );
    assert_eq!(
        Params::from_net(&burn_policy.net),
        Params::from_net(&fused_policy.net),
        "two policies from one seed"
    );
    let _ = c.burn_forward(&burn_policy, &device);
    let pass = FusedPass::new(&fused_policy, 1);
    let tape = pass.forward(&c.minibatch());
    update_running_statistics(&fused_policy, &tape.mean, &tape.whitening);
    let (a, b) = (burn_policy.valid(), fused_policy.valid());
    let obs = Tensor::<3>::random(
        [3, 2, 28],
        Distribution::Normal(0.0, 1.0),
        &device.clone().inner(),
    );
    let starts = Tensor::<2>::ones([3, 2], &device.clone().inner());
    let out_a = a.forward(
        obs.clone(),
        starts.clone(),
        a.initial_state(3, &device.clone().inner()),
        None,
    );
    let out_b = b.forward(
        obs,
        starts,
        b.initial_state(3, &device.clone().inner()),
        None,
    );
    let e = relative(&values(out_b.logits), &values(out_a.logits));
    assert!(
        e < 1e-4,
        "inference after the running-statistics update: {e}"
    );
    let e = relative(
        &values(out_b.concepts.unwrap()),
        &values(out_a.concepts.unwrap()),
    );
    assert!(
        e < 1e-4,
        "concepts after the running-statistics update: {e}"
    );
}
