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
//!
//! [`import`] is the way back (`intervene import`): such a folder, written by `export` or by any
//! other framework in the same layout (the PyTorch port's `save_export`), becomes a checkpoint
//! that `serve`, `eval` and the rest load. Every tensor the model has must be in the file with its
//! shape, and every tensor in the file must be one the model has; anything else is refused,
//! naming the tensor or the field.

use crate::{load_policy, save_policy, ConceptPolicy, Intervention, LstmState, ModelConfig};
use anyhow::{bail, Context, Result};
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Tensor, TensorData};
use intervene_sim::rng::Rng;
use serde_json::{json, Value};
use std::collections::{BTreeMap, HashMap};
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

/// The largest `model.safetensors` header read (the shipped models' are about 2 KB).
const MAX_HEADER_BYTES: u64 = 1 << 20;

/// `config.json` of an export folder.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ExportConfig {
    format: u32,
    model: ModelConfig,
    schema: Value,
}

/// Reads the export folder `from` (`model.safetensors`, `config.json`) into a checkpoint at `out`
/// (`model.json`, `weights.bpk`); returns what it wrote, in words.
pub fn import(from: &Path, out: &Path) -> Result<String> {
    let config_path = from.join("config.json");
    let text = std::fs::read_to_string(&config_path)
        .with_context(|| format!("reading {}", config_path.display()))?;
    let config: ExportConfig = serde_json::from_str(&text)
        .with_context(|| format!("invalid export config {}", config_path.display()))?;
    if config.format != 1 {
        bail!(
            "{}: format {} is not the supported 1",
            config_path.display(),
            config.format
        );
    }
    config
        .model
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: model: {e}", config_path.display()))?;
    let weights = from.join("model.safetensors");
    let mut tensors = read_safetensors(&weights)?;
    let device = crate::device::cpu();
    let mut loader = Loader {
        path: Vec::new(),
        tensors: &mut tensors,
        device: device.clone(),
        loaded: 0,
        problems: Vec::new(),
    };
    let net = config.model.init(&device).map(&mut loader);
    let loaded = loader.loaded;
    let mut problems = loader.problems;
    problems.extend(
        tensors
            .keys()
            .map(|name| format!("tensor `{name}` is not part of the model")),
    );
    if !problems.is_empty() {
        bail!(
            "{} does not fit {}: {}",
            weights.display(),
            config_path.display(),
            problems.join("; ")
        );
    }
    let policy = ConceptPolicy::new(config.model, net);
    let schema = serde_json::to_value(policy.schema())?;
    if !same_layout(&schema, &config.schema) {
        bail!(
            "{}: schema is not the concept layout of its model (the one `export` writes for it)",
            config_path.display()
        );
    }
    save_policy(out, &policy).with_context(|| format!("writing {}", out.display()))?;
    Ok(format!(
        "imported {loaded} tensors from {} into the checkpoint {}",
        weights.display(),
        out.display()
    ))
}

/// Whether two JSON layouts are the same, numbers compared as the f32s they stand for (a writer
/// may print `3.1415927` where `export` prints `3.1415927410125732`).
fn same_layout(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => x as f32 == y as f32,
            _ => x == y,
        },
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same_layout(x, y))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len()
                && x.iter()
                    .all(|(k, v)| y.get(k).is_some_and(|w| same_layout(v, w)))
        }
        _ => a == b,
    }
}

/// Sets every float tensor of a module from the file's tensors of the same path, noting what does
/// not fit.
struct Loader<'a> {
    path: Vec<String>,
    tensors: &'a mut BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    device: burn::tensor::Device,
    loaded: usize,
    problems: Vec<String>,
}

impl ModuleMapper for Loader<'_> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let name = self.path.join(".");
        let want = param.val().dims().to_vec();
        match self.tensors.remove(&name) {
            None => self
                .problems
                .push(format!("tensor `{name}` {want:?} is missing")),
            Some((shape, _)) if shape != want => self.problems.push(format!(
                "tensor `{name}` has shape {shape:?}; the model's is {want:?}"
            )),
            Some((shape, data)) => {
                self.loaded += 1;
                let t = Tensor::<D>::from_data(TensorData::new(data, shape), &self.device);
                return param.map(|_| t);
            }
        }
        param
    }
}

/// Reads a safetensors file of float32 tensors (the format `write_safetensors` writes, from any
/// writer): every tensor by name with its shape and values. Refuses, naming what is wrong, a
/// header that is too large or not JSON, another dtype, offsets outside the data or overlapping
/// a shape's size, and a non-finite value.
fn read_safetensors(path: &Path) -> Result<BTreeMap<String, (Vec<usize>, Vec<f32>)>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let bad =
        |why: String| anyhow::anyhow!("{} is not a valid safetensors file: {why}", path.display());
    if bytes.len() < 8 {
        return Err(bad(format!(
            "{} bytes, shorter than its header length",
            bytes.len()
        )));
    }
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"));
    if n > MAX_HEADER_BYTES || 8 + n > bytes.len() as u64 {
        return Err(bad(format!(
            "header length {n} for a file of {} bytes",
            bytes.len()
        )));
    }
    let header: serde_json::Map<String, Value> = serde_json::from_slice(&bytes[8..8 + n as usize])
        .map_err(|e| bad(format!("header: {e}")))?;
    let data = &bytes[8 + n as usize..];
    #[derive(serde::Deserialize)]
    struct Entry {
        dtype: String,
        shape: Vec<usize>,
        data_offsets: [usize; 2],
    }
    let mut out = BTreeMap::new();
    for (name, v) in header {
        if name == "__metadata__" {
            continue;
        }
        let e: Entry =
            serde_json::from_value(v).map_err(|e| bad(format!("tensor `{name}`: {e}")))?;
        if e.dtype != "F32" {
            return Err(bad(format!(
                "tensor `{name}` is {}; only F32 is read",
                e.dtype
            )));
        }
        let [a, b] = e.data_offsets;
        let count = e
            .shape
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(d));
        if a > b || b > data.len() || count.and_then(|c| c.checked_mul(4)) != Some(b - a) {
            return Err(bad(format!(
                "tensor `{name}`: offsets [{a}, {b}] do not hold shape {:?} within {} bytes of data",
                e.shape,
                data.len()
            )));
        }
        let values: Vec<f32> = data[a..b]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        if let Some(i) = values.iter().position(|x| !x.is_finite()) {
            return Err(bad(format!("tensor `{name}`: value {i} is {}", values[i])));
        }
        out.insert(name, (e.shape, values));
    }
    Ok(out)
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
