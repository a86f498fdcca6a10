//! burn's wgpu backend against the CPU backend (built with `--features gpu`; CI runs it on Mesa's
//! software Vulkan): the same policy gives the same logits, values and concepts in inference and
//! in training mode, and the same concept loss, within 1e-4 of the outputs' scale.
#![cfg(feature = "gpu")]

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use intervene_policy::loss::{concept_loss, LossLayout};
use intervene_policy::{device, ConceptPolicy, ModelConfig, Variant};
use intervene_sim::Named;

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn close(a: &[f32], b: &[f32], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let scale = b.iter().fold(1e-3f32, |m, x| m.max(x.abs()));
    let err = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
        / scale;
    assert!(
        err < 1e-4,
        "{what}: gpu and cpu differ by {err} of the scale {scale}"
    );
}

#[test]
fn the_gpu_runs_the_policy_and_the_concept_loss_like_the_cpu() {
    let gpu = device::by_name("gpu").expect("a wgpu adapter (CI installs mesa-vulkan-drivers)");
    let cpu = device::cpu();
    for &variant in Variant::all() {
        for training in [false, true] {
            let (cpu_dev, gpu_dev) = if training {
                (cpu.clone().autodiff(), gpu.clone().autodiff())
            } else {
                (cpu.clone(), gpu.clone())
            };
            cpu_dev.seed(4);
            let config = ModelConfig::variant(variant, 28, 2);
            let on_cpu = ConceptPolicy::init(config.clone(), &cpu_dev);
            let on_gpu = ConceptPolicy::new(config.clone(), on_cpu.net.clone().to_device(&gpu_dev));
            let (b, t) = (4, 6);
            let obs = Tensor::<3>::random([b, t, 28], Distribution::Normal(0.0, 1.0), &cpu_dev);
            let mut starts = vec![0.0f32; b * t];
            starts[0] = 1.0;
            starts[9] = 1.0;
            let run = |p: &ConceptPolicy, dev: &Device| {
                let out = p.forward(
                    obs.clone().to_device(dev),
                    Tensor::from_data(TensorData::new(starts.clone(), [b, t]), dev),
                    p.initial_state(b, dev),
                    None,
                );
                let loss = out.concepts.clone().map(|c| {
                    let j = c.dims()[1];
                    concept_loss(
                        c,
                        Tensor::ones([b * t, j], dev).mul_scalar(0.5),
                        Tensor::ones([b * t, j], dev),
                        &LossLayout::new(p.schema(), dev),
                        2.0,
                    )
                });
                (out, loss)
            };
            let (a, la) = run(&on_cpu, &cpu_dev);
            let (g, lg) = run(&on_gpu, &gpu_dev);
            let what = format!(
                "{} ({})",
                variant.name(),
                if training { "training" } else { "inference" }
            );
            close(
                &values(g.logits),
                &values(a.logits),
                &format!("logits of {what}"),
            );
            close(
                &values(g.value),
                &values(a.value),
                &format!("values of {what}"),
            );
            if let (Some(cg), Some(ca)) = (g.concepts, a.concepts) {
                close(&values(cg), &values(ca), &format!("concepts of {what}"));
            }
            if let (Some(lg), Some(la)) = (lg, la) {
                close(&values(lg), &values(la), &format!("concept loss of {what}"));
            }
        }
    }
}

#[test]
fn an_unknown_device_is_refused_by_name() {
    let e = device::by_name("tpu").unwrap_err();
    assert!(e.contains("cpu, gpu"), "{e}");
}
