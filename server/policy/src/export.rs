//! A checkpoint's weights as safetensors (`intervene export`), with its config beside them, for
//! other frameworks (the PyTorch port in `server/py/python/intervene/torch_model.py` loads it).
//!
//! The folder written holds:
//! - `model.safetensors`: every parameter and running statistic, float32, row-major, named by its
//!   path in burn's module tree:
//!   - `fc1.weight` `[obs_len, h]`, `fc1.bias` `[h]`; `fc2.weight` `[h, h]`, `fc2.bias` `[h]`;
//!   - `lstm.input.weight` `[h, 4h]`, `lstm.input.bias` `[4h]`, `lstm.recurrent.weight` `[h, 4h]`
//!     (no bias); the four gate blocks along the last axis in the order input, forget, cell, output;
//!   - `bottleneck.weight` `[h, j + k]`, `bottleneck.bias` `[j + k]` (concept nodes first, then
//!     the residual);
//!   - `norm.gamma`, `norm.beta`, `norm.running_mean` `[j + k]`, `norm.running_whitening`
//!     `[j + k, j + k]` (IterNorm);
//!   - `policy.{l1,l2,out}.{weight,bias}` and `value.{l1,l2,out}.{weight,bias}`: `l1` `[j + k, h]`,
//!     `l2` `[h, h]`, `out` `[h, 6]` (policy) or `[h, 1]` (value).
//!
//!   Weights are burn's `[in, out]` (a layer computes `x @ weight + bias`), the transpose of
//!   `torch.nn.Linear.weight`. The header's metadata carries `format` = `intervene-export/1`.
//! - `config.json`: `{"format": 1, "model": ModelConfig, "schema": ConceptSchema}`, the model's
//!   shape (as in the checkpoint's `model.json`) and its concept layout (groups, labels).
//!
//! With a parity path (the CLI's hidden `--parity FILE`) it also writes fixed inputs and burn's outputs on them as JSON
//! (inference with and without an intervention, the LSTM state, and one training-mode forward
//! with IterNorm's updated running statistics), for the Python parity test.

use crate::{load_policy, ConceptPolicy, Intervention, LstmState};
use anyhow::{Context, Result};
use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Tensor, TensorData};
use intervene_sim::rng::Rng;
use serde_json::{json, Value};
use std::collections::HashMap;
use std::path::Path;

/// Exports the checkpoint at `checkpoint` into `out` (`model.safetensors`, `config.json`), and
/// with `parity` the fixed inputs and burn's outputs on them; returns what it wrote, in words.
pub fn export(checkpoint: &Path, out: &Path, parity_path: Option<&Path>) -> Result<String> {
    let device = crate::device::cpu();
    let policy = load_policy(checkpoint, &device)
        .with_context(|| format!("loading checkpoint {}", checkpoint.display()))?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let tensors = collect(&policy.net);
    let weights = out.join("model.safetensors");
    write_safetensors(&tensors, &weights)?;
    let config = json!({
        "format": 1,
        "model": policy.config,
        "schema": policy.schema(),
    });
    let config_path = out.join("config.json");
    std::fs::write(&config_path, serde_json::to_string_pretty(&config)?)
        .with_context(|| format!("writing {}", config_path.display()))?;
    let mut said = format!(
        "exported {} tensors ({} floats) to {} and {}",
        tensors.len(),
        tensors.iter().map(|t| t.data.len()).sum::<usize>(),
        weights.display(),
        config_path.display()
    );
    if let Some(path) = parity_path {
        let doc = parity(checkpoint, &policy)?;
        std::fs::write(path, serde_json::to_string(&doc)?)
            .with_context(|| format!("writing {}", path.display()))?;
        said.push_str(&format!(
            "\nwrote burn's outputs on fixed inputs to {}",
            path.display()
        ));
    }
    Ok(said)
}

/// One named float tensor.
struct Named {
    name: String,
    shape: Vec<usize>,
    data: Vec<f32>,
}

/// Collects every float tensor of a module (parameters and running statistics) by path.
#[derive(Default)]
struct Collector {
    path: Vec<String>,
    out: Vec<Named>,
}

impl ModuleVisitor for Collector {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        self.out.push(Named {
            name: self.path.join("."),
            shape: t.dims().to_vec(),
            data: floats(t.to_data()),
        });
    }
}

fn floats(data: TensorData) -> Vec<f32> {
    data.convert::<f32>()
        .try_to_vec::<f32>()
        .expect("float32 data")
}

fn collect<M: Module>(module: &M) -> Vec<Named> {
    let mut c = Collector::default();
    module.visit(&mut c);
    c.out
}

/// Writes `tensors` in the safetensors format: an 8-byte little-endian header length, a JSON
/// header (`{name: {dtype, shape, data_offsets}}` and `__metadata__`), then the raw little-endian
/// data in header order. Written here rather than with the `safetensors` crate: that crate turns
/// on hashbrown's `serde` feature, which would rebuild burn, cubecl and rerun (about 25 minutes
/// of cold build) for a few dozen lines.
fn write_safetensors(tensors: &[Named], path: &Path) -> Result<()> {
    let mut header = serde_json::Map::new();
    header.insert(
        "__metadata__".into(),
        json!({ "format": "intervene-export/1" }),
    );
    let mut offset = 0usize;
    for t in tensors {
        anyhow::ensure!(
            t.shape.iter().product::<usize>() == t.data.len(),
            "tensor {} has {} values for shape {:?}",
            t.name,
            t.data.len(),
            t.shape
        );
        let end = offset + 4 * t.data.len();
        header.insert(
            t.name.clone(),
            json!({ "dtype": "F32", "shape": t.shape, "data_offsets": [offset, end] }),
        );
        offset = end;
    }
    let mut head = serde_json::to_vec(&Value::Object(header))?;
    // Pad the header with spaces so that the data starts 8-byte aligned (as the format allows).
    while (8 + head.len()) % 8 != 0 {
        head.push(b' ');
    }
    let mut bytes = Vec::with_capacity(8 + head.len() + offset);
    bytes.extend_from_slice(&(head.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&head);
    for t in tensors {
        for x in &t.data {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
    }
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// Fixed inputs (from a seeded generator) and burn's outputs on them.
fn parity(checkpoint: &Path, policy: &ConceptPolicy) -> Result<Value> {
    let device = crate::device::cpu();
    let (batch, seq) = (4usize, 6usize);
    let (obs_len, h, j) = (
        policy.config.obs_len,
        policy.config.hidden,
        policy.n_concepts(),
    );
    let rows = batch * seq;
    let mut rng = Rng::new(20221214);
    let mut uniform =
        |n: usize, lo: f32, hi: f32| -> Vec<f32> { (0..n).map(|_| rng.uniform(lo, hi)).collect() };
    let obs = uniform(batch * seq * obs_len, -1.0, 1.0);
    let h0 = uniform(batch * h, -0.5, 0.5);
    let c0 = uniform(batch * h, -0.5, 0.5);
    // Episode starts: every row at t = 0 except row 2 (which carries the given state in), and
    // row 1 again at t = 3 (an episode end inside the sequence).
    let mut starts = vec![0.0f32; batch * seq];
    for b in 0..batch {
        if b != 2 {
            starts[b * seq] = 1.0;
        }
    }
    starts[seq + 3] = 1.0;
    let mask: Vec<f32> = uniform(rows * j, 0.0, 1.0)
        .into_iter()
        .map(|u| (u < 0.3) as u8 as f32)
        .collect();
    let values = uniform(rows * j, 0.0, 1.0);

    let run = |p: &ConceptPolicy, dev: &burn::tensor::Device, iv: bool| {
        let obs_t = Tensor::<1>::from_floats(obs.as_slice(), dev).reshape([batch, seq, obs_len]);
        let starts_t = Tensor::<1>::from_floats(starts.as_slice(), dev).reshape([batch, seq]);
        let state = LstmState {
            hidden: Tensor::<1>::from_floats(h0.as_slice(), dev).reshape([batch, h]),
            cell: Tensor::<1>::from_floats(c0.as_slice(), dev).reshape([batch, h]),
        };
        let intervention = (iv && j > 0).then(|| Intervention {
            mask: Tensor::<1>::from_floats(mask.as_slice(), dev).reshape([rows, j]),
            values: Tensor::<1>::from_floats(values.as_slice(), dev).reshape([rows, j]),
        });
        let out = p.forward(obs_t, starts_t, state, intervention.as_ref());
        let opt = |t: Option<Tensor<2>>| t.map_or(Value::Null, |t| json!(floats(t.to_data())));
        json!({
            "logits": floats(out.logits.to_data()),
            "value": floats(out.value.to_data()),
            "concepts": opt(out.concepts),
            "applied": opt(out.applied),
            "hidden": floats(out.state.hidden.to_data()),
            "cell": floats(out.state.cell.to_data()),
        })
    };
    let inference = policy.valid();
    let plain = run(&inference, &device, false);
    let intervened = run(&inference, &device, true);
    // Training mode: the same checkpoint on the autodiff device, so that IterNorm uses the
    // batch's statistics and updates its running ones.
    let ad = device.clone().autodiff();
    let train_policy = load_policy(checkpoint, &ad)
        .with_context(|| format!("loading checkpoint {}", checkpoint.display()))?;
    let train = run(&train_policy, &ad, false);
    // `valid()` folds the pending running-statistics update in.
    let stats: HashMap<String, Vec<f32>> = collect(&train_policy.net.valid())
        .into_iter()
        .filter(|t| t.name.starts_with("norm.running_"))
        .map(|t| (t.name, t.data))
        .collect();
    Ok(json!({
        "batch": batch,
        "seq": seq,
        "inputs": {
            "obs": obs, "starts": starts, "hidden": h0, "cell": c0,
            "mask": mask, "values": values,
        },
        "inference": plain,
        "intervened": intervened,
        "train": train,
        "train_running_stats": stats,
    }))
}
