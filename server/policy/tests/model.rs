//! Behaviour of the concept policy model: shapes, IterNorm, the group softmax, the losses,
//! interventions, and checkpoints.

use burn::tensor::{Device, Tensor, TensorData};
use intervene_policy::iternorm::IterNorm;
use intervene_policy::loss::{concept_loss, focal, ConceptErrors, LossLayout};
use intervene_policy::{
    load_policy, save_policy, ConceptPolicy, Intervention, ModelConfig, Variant,
};
use intervene_sim::{Concept, ConceptSchema};

fn dev() -> Device {
    let d = Device::flex();
    d.seed(1);
    d
}

fn t2(data: Vec<f32>, shape: [usize; 2], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data, shape), device)
}

fn values(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn random_obs(batch: usize, seq: usize, len: usize, device: &Device) -> Tensor<3> {
    Tensor::random(
        [batch, seq, len],
        burn::tensor::Distribution::Normal(0.0, 1.0),
        device,
    )
}

#[test]
fn shapes_for_every_variant_and_team_size() {
    let device = dev();
    for n in [2, 3, 5] {
        let obs_len = 7 * 2 * n;
        let soft_k = match n {
            2 => 23,
            3 => 52,
            _ => 78,
        };
        for (variant, j, k) in [
            (Variant::Hard, 5 * n + 3, 0),
            (Variant::Soft, 3 * n + 3, soft_k),
            (Variant::Base, 0, 128),
        ] {
            let cfg = ModelConfig::variant(variant, obs_len, n);
            assert_eq!(cfg.schema().len(), j, "{variant:?} {n}");
            assert_eq!(cfg.residual, k, "{variant:?} {n}");
            let p = ConceptPolicy::init(cfg, &device);
            let out = p.forward(
                random_obs(3, 4, obs_len, &device),
                Tensor::zeros([3, 4], &device),
                p.initial_state(3, &device),
                None,
            );
            assert_eq!(out.logits.dims(), [12, 6]);
            assert_eq!(out.value.dims(), [12, 1]);
            assert_eq!(out.state.hidden.dims(), [3, 128]);
            match out.concepts {
                Some(c) => assert_eq!(c.dims(), [12, j]),
                None => assert_eq!(j, 0),
            }
        }
    }
    // An ablation's subset.
    let cfg = ModelConfig::custom(&[Concept::Target, Concept::Strategy], 0, 28, 2);
    assert_eq!(cfg.schema().len(), 5);
}

#[test]
fn discrete_groups_sum_to_one_and_continuous_nodes_pass_through() {
    let device = dev();
    let p = ConceptPolicy::init(ModelConfig::variant(Variant::Hard, 28, 2), &device);
    let out = p.forward(
        random_obs(4, 5, 28, &device),
        Tensor::zeros([4, 5], &device),
        p.initial_state(4, &device),
        None,
    );
    let c = values(out.concepts.unwrap());
    let schema = ConceptSchema::hard(2);
    for row in c.chunks(13) {
        for g in schema
            .groups
            .iter()
            .filter(|g| g.kind == intervene_sim::ConceptKind::Discrete)
        {
            let s: f32 = row[g.offset..g.offset + g.len].iter().sum();
            assert!((s - 1.0).abs() < 1e-5, "{}: {s}", g.label);
            assert!(row[g.offset..g.offset + g.len].iter().all(|x| *x > 0.0));
        }
    }
    // Continuous nodes are not squashed into (0, 1): some are negative.
    assert!(c.chunks(13).any(|row| row[9..].iter().any(|x| *x < 0.0)));
}

fn correlated(n: usize, d: usize, device: &Device) -> Tensor<2> {
    let base: Tensor<2> =
        Tensor::random([n, d], burn::tensor::Distribution::Normal(0.0, 1.0), device);
    let mix: Tensor<2> =
        Tensor::random([d, d], burn::tensor::Distribution::Normal(0.0, 1.0), device);
    base.matmul(mix).add_scalar(3.0)
}

fn covariance(y: Tensor<2>) -> (Vec<f32>, usize) {
    let [n, d] = y.dims();
    let c = y.clone().sub(y.mean_dim(0));
    (
        values(c.clone().transpose().matmul(c).div_scalar(n as f64)),
        d,
    )
}

fn off_identity(cov: &[f32], d: usize) -> f32 {
    let mut worst = 0.0f32;
    for i in 0..d {
        for k in 0..d {
            let target = if i == k { 1.0 } else { 0.0 };
            worst = worst.max((cov[i * d + k] - target).abs());
        }
    }
    worst
}

#[test]
fn iternorm_whitens_fully_for_many_iterations_and_partly_at_two() {
    let device = dev().autodiff();
    let x = correlated(4000, 6, &device);
    let (raw, d) = covariance(x.clone());
    let full = IterNorm::new(6, 40, 0.1, 1e-5, &device);
    let (cov, _) = covariance(full.forward(x.clone()));
    assert!(off_identity(&cov, d) < 0.05, "T = 40: {cov:?}");
    let partial = IterNorm::new(6, 2, 0.1, 1e-5, &device);
    let (cov2, _) = covariance(partial.forward(x));
    let e2 = off_identity(&cov2, d);
    assert!(e2 > 0.05, "T = 2 whitens only partly: {e2}");
    assert!(
        e2 < off_identity(&raw, d),
        "but it moves towards the identity: {e2}"
    );
}

#[test]
fn iternorm_inference_gives_a_row_the_same_output_alone_or_in_a_batch() {
    let device = dev();
    let ad = device.clone().autodiff();
    let norm = IterNorm::new(5, 2, 0.1, 1e-5, &ad);
    for _ in 0..20 {
        norm.forward(correlated(256, 5, &ad));
    }
    let infer = burn::module::Module::valid(&norm);
    let batch = correlated(64, 5, &device);
    let all = values(infer.forward(batch.clone()));
    let one = values(infer.forward(batch.narrow(0, 7, 1)));
    for (a, b) in one.iter().zip(&all[7 * 5..8 * 5]) {
        assert!((a - b).abs() < 1e-5);
    }
    // The running statistics moved away from their initial identity.
    let w = values(norm.running_whitening.value());
    assert!((w[0] - 1.0).abs() > 1e-3);
}

#[test]
fn focal_loss_matches_hand_computed_values() {
    let device = dev();
    // p = (0.7, 0.2, 0.1), true class 0: -(0.3^2) ln 0.7 = 0.0321004.
    // p = (0.5, 0.5), true class 1: -(0.5^2) ln 0.5 = 0.1732868.
    let a = focal(
        t2(vec![0.7, 0.2, 0.1], [1, 3], &device),
        t2(vec![1.0, 0.0, 0.0], [1, 3], &device),
        2.0,
    );
    assert!((a.into_scalar::<f32>() - 0.032_100_4).abs() < 1e-6);
    let b = focal(
        t2(vec![0.5, 0.5], [1, 2], &device),
        t2(vec![0.0, 1.0], [1, 2], &device),
        2.0,
    );
    assert!((b.into_scalar::<f32>() - 0.173_286_8).abs() < 1e-6);
    // gamma = 0 is cross-entropy.
    let ce = focal(
        t2(vec![0.5, 0.5], [1, 2], &device),
        t2(vec![0.0, 1.0], [1, 2], &device),
        0.0,
    );
    assert!((ce.into_scalar::<f32>() - std::f32::consts::LN_2).abs() < 1e-6);
}

#[test]
fn concept_loss_sums_focal_and_squared_errors_over_units_and_skips_invalid_nodes() {
    let device = dev();
    // One Strategy group (3 nodes) and, for 1 opponent, Position (1 node): 2 units, summed
    // (appendix B), averaged over the 2 rows.
    let schema = ConceptSchema::new(1, &[Concept::Strategy, Concept::Position]);
    let layout = LossLayout::new(&schema, &device);
    let pred = t2(
        vec![0.7, 0.2, 0.1, 0.5, 0.7, 0.2, 0.1, 0.5],
        [2, 4],
        &device,
    );
    let oracle = t2(
        vec![1.0, 0.0, 0.0, -0.5, 1.0, 0.0, 0.0, -0.5],
        [2, 4],
        &device,
    );
    let all = t2(vec![1.0; 8], [2, 4], &device);
    let l = concept_loss(pred.clone(), oracle.clone(), all, &layout, 2.0).into_scalar::<f32>();
    assert!((l - (0.032_100_4 + 1.0)).abs() < 1e-6, "{l}");
    // Row 2's Position is a tagged opponent's constant: left out.
    let valid = t2(
        vec![1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
        [2, 4],
        &device,
    );
    let l = concept_loss(pred, oracle, valid, &layout, 2.0).into_scalar::<f32>();
    assert!((l - (0.032_100_4 * 2.0 + 1.0) / 2.0).abs() < 1e-6, "{l}");
}

#[test]
fn concept_errors_count_accuracy_and_mse() {
    let schema = ConceptSchema::new(1, &[Concept::Strategy, Concept::Position]);
    let mut e = ConceptErrors::default();
    e.add(
        &schema,
        &[0.7, 0.2, 0.1, 0.5, 0.1, 0.8, 0.1, 0.0],
        &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0],
        &[],
    );
    let m = e.means();
    assert_eq!(m[&Concept::Strategy], 0.5);
    assert!((m[&Concept::Position] - (0.25 + 1.0) / 2.0).abs() < 1e-9);
    // With row 2's Position invalid (a tagged opponent), only row 1's counts.
    let mut e = ConceptErrors::default();
    e.add(
        &schema,
        &[0.7, 0.2, 0.1, 0.5, 0.1, 0.8, 0.1, 0.0],
        &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0],
        &[1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
    );
    assert!((e.means()[&Concept::Position] - 0.25).abs() < 1e-9);
}

#[test]
fn intervening_on_every_concept_of_a_hard_model_cuts_off_the_observation() {
    let device = dev();
    let p = ConceptPolicy::init(ModelConfig::variant(Variant::Hard, 28, 2), &device);
    let rows = 6;
    let forced: Vec<f32> = (0..rows)
        .flat_map(|_| {
            [
                1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.3, -0.2, 0.1, -0.4,
            ]
        })
        .collect();
    let iv = Intervention {
        mask: Tensor::ones([rows, 13], &device),
        values: t2(forced, [rows, 13], &device),
    };
    let run = |seed: u64, iv: Option<&Intervention>| {
        device.seed(seed);
        p.forward(
            random_obs(2, 3, 28, &device),
            Tensor::zeros([2, 3], &device),
            p.initial_state(2, &device),
            iv,
        )
    };
    let forced_run = |seed: u64| {
        let out = run(seed, Some(&iv));
        (
            values(out.logits),
            values(out.applied.unwrap()),
            values(out.concepts.unwrap()),
        )
    };
    let (la, aa, ca) = forced_run(1);
    let (lb, ab, cb) = forced_run(2);
    assert_eq!(aa, ab, "applied concepts are the forced ones");
    assert_ne!(ca, cb, "predictions still follow the observation");
    for (x, y) in la.iter().zip(&lb) {
        assert!(
            (x - y).abs() < 1e-6,
            "logits independent of the observation"
        );
    }
    // Without the intervention they differ.
    let a = values(run(1, None).logits);
    let b = values(run(2, None).logits);
    assert_ne!(a, b);
}

#[test]
fn a_partial_intervention_changes_only_its_nodes() {
    let device = dev();
    let p = ConceptPolicy::init(ModelConfig::variant(Variant::Soft, 28, 2), &device);
    let schema = p.schema().clone();
    let mask: Vec<f32> = schema
        .mask_of(&[Concept::Strategy])
        .iter()
        .map(|&m| m as u8 as f32)
        .collect();
    let mut vals = vec![0.0; 9];
    vals[4 + 1] = 1.0; // Strategy = right
    let iv = Intervention {
        mask: t2(mask.clone(), [1, 9], &device),
        values: t2(vals, [1, 9], &device),
    };
    let obs = random_obs(1, 1, 28, &device);
    let out = p.forward(
        obs,
        Tensor::zeros([1, 1], &device),
        p.initial_state(1, &device),
        Some(&iv),
    );
    let (pred, applied) = (values(out.concepts.unwrap()), values(out.applied.unwrap()));
    for i in 0..9 {
        if mask[i] == 1.0 {
            assert_eq!(applied[i], if i == 5 { 1.0 } else { 0.0 });
        } else {
            assert_eq!(applied[i], pred[i]);
        }
    }
}

#[test]
fn starts_reset_the_recurrent_state() {
    let device = dev();
    let p = ConceptPolicy::init(ModelConfig::variant(Variant::Base, 28, 2), &device);
    let obs = random_obs(1, 4, 28, &device);
    let warm = p
        .forward(
            obs.clone().narrow(1, 0, 3),
            Tensor::zeros([1, 3], &device),
            p.initial_state(1, &device),
            None,
        )
        .state;
    // Step 4 after a reset equals step 4 run alone from zeros.
    let reset = p.forward(
        obs.clone().narrow(1, 3, 1),
        Tensor::ones([1, 1], &device),
        warm.clone(),
        None,
    );
    let fresh = p.forward(
        obs.clone().narrow(1, 3, 1),
        Tensor::zeros([1, 1], &device),
        p.initial_state(1, &device),
        None,
    );
    assert_eq!(values(reset.logits.clone()), values(fresh.logits));
    let carried = p.forward(
        obs.narrow(1, 3, 1),
        Tensor::zeros([1, 1], &device),
        warm,
        None,
    );
    assert_ne!(values(reset.logits), values(carried.logits));
}

fn scratch(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("intervene-policy-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn save_and_load_give_identical_outputs() {
    let device = dev();
    let p = ConceptPolicy::init(ModelConfig::variant(Variant::Soft, 42, 3), &device);
    let dir = scratch("roundtrip");
    save_policy(&dir, &p).unwrap();
    let q = load_policy(&dir, &device).unwrap();
    assert_eq!(q.config, p.config);
    let obs = random_obs(2, 3, 42, &device);
    let a = p.forward(
        obs.clone(),
        Tensor::zeros([2, 3], &device),
        p.initial_state(2, &device),
        None,
    );
    let b = q.forward(
        obs,
        Tensor::zeros([2, 3], &device),
        q.initial_state(2, &device),
        None,
    );
    assert_eq!(values(a.logits), values(b.logits));
    assert_eq!(values(a.concepts.unwrap()), values(b.concepts.unwrap()));
}

#[test]
fn corrupt_or_mismatched_checkpoints_give_clear_errors() {
    let device = dev();
    let p = ConceptPolicy::init(ModelConfig::variant(Variant::Hard, 28, 2), &device);
    let dir = scratch("corrupt");
    save_policy(&dir, &p).unwrap();
    // Corrupt weights.
    std::fs::write(dir.join("weights.bpk"), b"not a burnpack file").unwrap();
    let e = load_policy(&dir, &device).unwrap_err().to_string();
    assert!(e.contains("weights") && e.contains("do not load"), "{e}");
    // Weights of another shape.
    let other = ConceptPolicy::init(ModelConfig::variant(Variant::Hard, 42, 3), &device);
    let dir2 = scratch("other");
    save_policy(&dir2, &other).unwrap();
    std::fs::copy(dir2.join("weights.bpk"), dir.join("weights.bpk")).unwrap();
    let e = load_policy(&dir, &device).unwrap_err().to_string();
    assert!(e.contains("do not load"), "{e}");
    // A broken description.
    std::fs::write(dir.join("model.json"), "{\"format\": 1}").unwrap();
    let e = load_policy(&dir, &device).unwrap_err().to_string();
    assert!(e.contains("invalid model description"), "{e}");
    std::fs::write(
        dir.join("model.json"),
        serde_json::json!({"format": 99, "model": p.config}).to_string(),
    )
    .unwrap();
    assert!(load_policy(&dir, &device)
        .unwrap_err()
        .to_string()
        .contains("format 99"));
    // Missing folder.
    assert!(load_policy(&scratch("absent"), &device)
        .unwrap_err()
        .to_string()
        .contains("cannot read"));
}

#[test]
fn validate_refuses_huge_dimensions_and_unknown_variants_naming_the_field() {
    let good = ModelConfig::variant(Variant::Hard, 28, 2);
    assert_eq!(good.validate(), Ok(()));
    for v in ["hard", "soft", "base", "custom"] {
        let c = ModelConfig {
            variant: v.into(),
            ..good.clone()
        };
        assert_eq!(c.validate(), Ok(()), "variant {v}");
    }
    let cases: Vec<(&str, ModelConfig)> = vec![
        (
            "hidden",
            ModelConfig {
                hidden: 4_000_000,
                ..good.clone()
            },
        ),
        (
            "hidden",
            ModelConfig {
                hidden: 1025,
                ..good.clone()
            },
        ),
        (
            "hidden",
            ModelConfig {
                hidden: 0,
                ..good.clone()
            },
        ),
        (
            "obs_len",
            ModelConfig {
                obs_len: 7 * 33,
                ..good.clone()
            },
        ),
        (
            "obs_len",
            ModelConfig {
                obs_len: 29,
                ..good.clone()
            },
        ),
        (
            "obs_len",
            ModelConfig {
                obs_len: 14,
                ..good.clone()
            },
        ),
        (
            "n_opponents",
            ModelConfig {
                n_opponents: 17,
                ..good.clone()
            },
        ),
        (
            "n_opponents",
            ModelConfig {
                n_opponents: usize::MAX,
                ..good.clone()
            },
        ),
        (
            "residual",
            ModelConfig {
                residual: 1025,
                ..good.clone()
            },
        ),
        (
            "iternorm_iterations",
            ModelConfig {
                iternorm_iterations: 11,
                ..good.clone()
            },
        ),
        (
            "iternorm_iterations",
            ModelConfig {
                iternorm_iterations: 0,
                ..good.clone()
            },
        ),
        (
            "iternorm_momentum",
            ModelConfig {
                iternorm_momentum: f64::NAN,
                ..good.clone()
            },
        ),
        (
            "iternorm_eps",
            ModelConfig {
                iternorm_eps: f64::NAN,
                ..good.clone()
            },
        ),
        (
            "iternorm_eps",
            ModelConfig {
                iternorm_eps: f64::INFINITY,
                ..good.clone()
            },
        ),
        (
            "variant",
            ModelConfig {
                variant: "evil".into(),
                ..good.clone()
            },
        ),
        (
            "variant",
            ModelConfig {
                variant: "".into(),
                ..good.clone()
            },
        ),
    ];
    for (field, c) in cases {
        let e = c.validate().expect_err(field);
        assert!(e.contains(&format!("`{field}`")), "{field}: {e}");
    }
    // The largest accepted shape still validates.
    let big = ModelConfig {
        hidden: ModelConfig::MAX_HIDDEN,
        residual: ModelConfig::MAX_RESIDUAL,
        iternorm_iterations: ModelConfig::MAX_ITERNORM_ITERATIONS,
        ..ModelConfig::variant(
            Variant::Hard,
            ModelConfig::MAX_OBS_LEN,
            ModelConfig::MAX_OPPONENTS,
        )
    };
    assert_eq!(big.validate(), Ok(()));
}

#[test]
fn a_checkpoint_with_a_huge_hidden_width_fails_fast_naming_the_file_and_field() {
    let device = dev();
    let p = ConceptPolicy::init(ModelConfig::variant(Variant::Hard, 28, 2), &device);
    let dir = scratch("huge");
    save_policy(&dir, &p).unwrap();
    for (field, value) in [
        ("hidden", serde_json::json!(4_000_000)),
        ("variant", serde_json::json!("evil")),
    ] {
        let mut file: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("model.json")).unwrap())
                .unwrap();
        file["model"][field] = value;
        let mut file_dir = dir.clone();
        file_dir.set_file_name(format!(
            "{}-{field}",
            dir.file_name().unwrap().to_string_lossy()
        ));
        save_policy(&file_dir, &p).unwrap();
        std::fs::write(file_dir.join("model.json"), file.to_string()).unwrap();
        let t0 = std::time::Instant::now();
        let e = load_policy(&file_dir, &device).unwrap_err().to_string();
        assert!(t0.elapsed() < std::time::Duration::from_secs(2), "fast");
        assert!(
            e.contains("model.json") && e.contains(&format!("`{field}`")),
            "{field}: {e}"
        );
    }
}

#[test]
fn a_model_knows_the_team_sizes_it_plays() {
    assert_eq!(
        ModelConfig::variant(Variant::Hard, 28, 2).teams(),
        intervene_sim::Teams::equal(2)
    );
    let unequal = ModelConfig::variant(Variant::Base, 35, 3).teams();
    assert_eq!((unequal.defenders, unequal.attackers), (2, 3));
}

#[test]
fn group_shifts_are_the_largest_preview_distance_from_the_plain_distribution() {
    use intervene_policy::agent::{group_options, PolicyAgent, Sampling};
    use intervene_sim::rng::Rng;
    use intervene_sim::{Env, GameConfig, StrategyChoice};
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let device = intervene_policy::device::cpu();
    let policy = intervene_policy::load_policy(&root.join("assets/models/hard-2v2"), &device)
        .expect("the shipped hard 2v2 model");
    let mut env = Env::new(
        GameConfig::sim(),
        policy.config.teams(),
        StrategyChoice::Sampled,
    )
    .unwrap();
    env.reset(3);
    let mut agent = PolicyAgent::new(&policy, 2, &device);
    let mut rng = Rng::new(1);
    let step = agent.act(&env, None, Sampling::Sample, &mut rng);
    let shifts = agent.last_group_shifts().unwrap();
    let schema = policy.schema();
    let groups = schema.groups.len();
    assert_eq!(shifts.len(), 2 * groups);
    for d in 0..2 {
        let plain = &step.probs[d * 6..(d + 1) * 6];
        for (gi, g) in schema.groups.iter().enumerate() {
            let options = group_options(g);
            let previews = agent.preview(d, &options).unwrap();
            let largest = previews
                .iter()
                .map(|p| {
                    0.5 * p
                        .iter()
                        .zip(plain)
                        .map(|(a, b)| (a - b).abs() as f64)
                        .sum::<f64>()
                })
                .fold(0.0, f64::max);
            let got = shifts[d * groups + gi];
            assert!(
                (got - largest).abs() < 1e-5,
                "defender {d}, {}: {got} against {largest}",
                g.label
            );
        }
    }
    assert!(
        shifts.iter().any(|&s| s > 0.01),
        "some group moves the actions: {shifts:?}"
    );
}
