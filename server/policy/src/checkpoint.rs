//! A policy on disk: a folder with `model.json` (format version and [`ModelConfig`]) and
//! `weights.bpk` (burn's burnpack record). Loading checks both and says what is wrong.

use crate::model::{ConceptPolicy, ModelConfig};
use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Version of the folder layout; bumped on incompatible changes.
pub const FORMAT_VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile {
    format: u32,
    model: ModelConfig,
}

/// Why a checkpoint could not be saved or loaded.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// A file is missing or unreadable.
    #[error("cannot read checkpoint file {path}: {1}", path = .0.display())]
    Io(PathBuf, std::io::Error),
    /// `model.json` is not a model description this version understands.
    #[error("invalid model description {path}: {1}", path = .0.display())]
    BadConfig(PathBuf, String),
    /// The weights are corrupt or do not fit the described model.
    #[error("weights {path} do not load: {1}", path = .0.display())]
    BadWeights(PathBuf, String),
}

/// Writes `policy` into `dir` (created if needed); the weights are written to a temporary name and
/// renamed, so an interrupted save never leaves a half-written checkpoint.
pub fn save_policy(dir: &Path, policy: &ConceptPolicy) -> Result<(), CheckpointError> {
    std::fs::create_dir_all(dir).map_err(|e| CheckpointError::Io(dir.into(), e))?;
    let weights = dir.join("weights.bpk");
    let tmp = dir.join("weights.bpk.tmp");
    policy
        .net
        .clone()
        .into_record()
        .save(&tmp)
        .map_err(|e| CheckpointError::BadWeights(tmp.clone(), e.to_string()))?;
    let model = dir.join("model.json");
    let text = serde_json::to_string_pretty(&ModelFile {
        format: FORMAT_VERSION,
        model: policy.config.clone(),
    })
    .expect("serialisable");
    std::fs::write(dir.join("model.json.tmp"), text)
        .map_err(|e| CheckpointError::Io(model.clone(), e))?;
    std::fs::rename(&tmp, &weights).map_err(|e| CheckpointError::Io(weights, e))?;
    std::fs::rename(dir.join("model.json.tmp"), &model)
        .map_err(|e| CheckpointError::Io(model, e))?;
    Ok(())
}

/// Reads the model description of a checkpoint folder.
pub fn load_model_config(dir: &Path) -> Result<ModelConfig, CheckpointError> {
    let path = dir.join("model.json");
    let text = std::fs::read_to_string(&path).map_err(|e| CheckpointError::Io(path.clone(), e))?;
    let file: ModelFile = serde_json::from_str(&text)
        .map_err(|e| CheckpointError::BadConfig(path.clone(), e.to_string()))?;
    if file.format != FORMAT_VERSION {
        return Err(CheckpointError::BadConfig(
            path,
            format!(
                "format {} is not the supported {FORMAT_VERSION}",
                file.format
            ),
        ));
    }
    file.model
        .validate()
        .map_err(|e| CheckpointError::BadConfig(path, e))?;
    Ok(file.model)
}

/// Loads a policy saved by [`save_policy`] onto `device`.
pub fn load_policy(dir: &Path, device: &Device) -> Result<ConceptPolicy, CheckpointError> {
    let config = load_model_config(dir)?;
    let path = dir.join("weights.bpk");
    if !path.exists() {
        return Err(CheckpointError::Io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "missing"),
        ));
    }
    let record = ModuleRecord::load(&path)
        .map_err(|e| CheckpointError::BadWeights(path.clone(), e.to_string()))?;
    let net = config
        .init(device)
        .try_load_record(record)
        .map_err(|e| CheckpointError::BadWeights(path.clone(), e.to_string()))?;
    Ok(ConceptPolicy::new(config, net))
}
