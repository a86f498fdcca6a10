//! The models a dashboard can play: every checkpoint folder under the models directory
//! (`assets/models/<name>/model.json` + `weights.bpk`), or freshly initialised stand-ins when a
//! team size has none, so that the dashboard runs on a fresh clone before any training.
//! A folder that does not load (a corrupt or hostile `model.json`, weights that do not fit) is
//! skipped with a warning naming the file and the field; the server starts with the rest.

use crate::calibration::Calibrations;
use anyhow::{Context, Result};
use burn::tensor::Device;
use intervene_policy::{load_policy, ConceptPolicy, ModelConfig, Variant};
use intervene_sim::Named;
use intervene_sim::Teams;
use std::path::Path;
use std::sync::Arc;

/// One playable model.
#[derive(Clone, Debug)]
pub struct Model {
    /// Name shown to users (the folder name).
    pub name: String,
    /// Team sizes it plays.
    pub teams: Teams,
    /// The policy (inference mode).
    pub policy: ConceptPolicy,
    /// Trained weights, or a fresh initialisation.
    pub trained: bool,
    /// Its miss rates per game, for the live suggestion (shared by its clones).
    pub calibrations: Arc<Calibrations>,
}

/// Every model folder in `dir`; untrained hard, soft and base 2v2 models are added for any variant
/// missing there. Sorted so that the first is the model a new session opens on. Folders that do
/// not load are skipped, each with a warning (`tracing`).
pub fn load_models(dir: &Path, device: &Device) -> Result<Vec<Model>> {
    let (models, skipped) = load_models_skipping(dir, device)?;
    for why in &skipped {
        tracing::warn!("skipping a model: {why}");
    }
    Ok(models)
}

/// [`load_models`], returning the reasons for the skipped folders instead of printing them.
pub fn load_models_skipping(dir: &Path, device: &Device) -> Result<(Vec<Model>, Vec<String>)> {
    let mut models = Vec::new();
    let mut skipped = Vec::new();
    if dir.exists() {
        let mut entries: Vec<_> = std::fs::read_dir(dir)
            .with_context(|| format!("reading {}", dir.display()))?
            .filter_map(|e| e.ok())
            .collect();
        entries.sort_by_key(|e| e.file_name());
        for entry in entries {
            let path = entry.path();
            if !path.join("model.json").exists() {
                continue;
            }
            // `load_policy` validates (and bounds) the description before allocating anything.
            let policy = match load_policy(&path, device) {
                Ok(p) => p,
                Err(e) => {
                    skipped.push(e.to_string());
                    continue;
                }
            };
            let teams = policy.config.teams();
            models.push(Model {
                name: entry.file_name().to_string_lossy().into_owned(),
                teams,
                policy: policy.valid(),
                trained: true,
                calibrations: Arc::default(),
            });
        }
    }
    let teams = Teams::equal(2);
    for &variant in Variant::all() {
        if !models
            .iter()
            .any(|m| m.policy.config.variant == variant.name() && m.teams == teams)
        {
            device.seed(7);
            let policy = ConceptPolicy::init(
                ModelConfig::variant(variant, teams.obs_len(), teams.attackers),
                device,
            );
            models.push(Model {
                name: format!("untrained-{}-{teams}", variant.name()),
                teams,
                policy: policy.valid(),
                trained: false,
                calibrations: Arc::default(),
            });
        }
    }
    // The first model is the one a session opens on: trained before untrained, then hard, soft,
    // base, custom (the richest concept layer first), then by name.
    let rank = |m: &Model| {
        (
            !m.trained,
            ["hard", "soft", "base"]
                .iter()
                .position(|v| *v == m.policy.config.variant)
                .unwrap_or(3),
            m.name.clone(),
        )
    };
    models.sort_by_key(rank);
    Ok((models, skipped))
}
