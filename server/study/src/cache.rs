//! The study's evaluation cache (`intervene study --cache DIR`): what one checkpoint measured in
//! one evaluation, kept on disk, so that `intervene study` over runs it has seen before (one more
//! seed per cell, a table rewritten) plays only the evaluations it has not played yet.
//!
//! An entry is keyed by what decides its result: the checkpoint's contents (a digest of its
//! `model.json` and `weights.bpk`, not its path), everything the evaluation was asked (the
//! `Debug` form of its spec: rules, teams, episodes, seeds, oracle, budget), the device, and a
//! fingerprint of the code that plays and scores episodes (`build.rs`: the sim, policy, train,
//! blame and stats crates, the study's modules that play or reduce episodes, and `Cargo.lock`).
//! Entries live in `DIR/<code fingerprint>/`, so a program built from other code never reads the
//! entries of this one; each stores its whole key, which is checked on reading. Values are CBOR,
//! which keeps every `f64` exact, so a table written from the cache is byte for byte the table
//! written without it (`tests::a_table_from_the_cache_is_the_table_without_it`).
//!
//! A damaged entry (a truncated write, a stray file) is reported and evaluated again; an entry
//! that cannot be written is reported and the study goes on without it. Without `--cache`
//! nothing is read or written.

use crate::fnv::Fnv;
use crate::runs::Run;
use anyhow::{Context, Result};
use burn::tensor::Device;
use intervene_policy::{load_policy, ConceptPolicy};
use intervene_sim::Concept;
use intervene_train::{evaluate, EvalSpec, RunDir};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// The fingerprint of the code the cache's entries depend on (`build.rs`).
pub const CODE_FINGERPRINT: &str = env!("INTERVENE_STUDY_CODE");

/// One run's checkpoint, loaded, with the digest of its files that keys its cache entries.
pub struct Checkpoint {
    /// The run's training seed.
    pub seed: u64,
    pub policy: ConceptPolicy,
    /// FNV-1a (128 bits) of `model.json` and `weights.bpk`.
    pub digest: u128,
}

/// Loads the checkpoint a run is evaluated on (`best/`, else `latest/`) and digests it.
pub fn load_checkpoint(run: &Run, device: &Device) -> Result<Checkpoint> {
    let dir = RunDir::new(&run.dir).policy_dir()?;
    let policy = load_policy(&dir, device).with_context(|| format!("loading {}", dir.display()))?;
    Ok(Checkpoint {
        seed: run.seed,
        policy,
        digest: digest_checkpoint(&dir)?,
    })
}

/// The digest of the files `load_policy` reads from `dir`.
fn digest_checkpoint(dir: &Path) -> Result<u128> {
    let mut h = Fnv::default();
    for name in ["model.json", "weights.bpk"] {
        let path = dir.join(name);
        let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        h.field(name.as_bytes());
        h.field(&bytes);
    }
    Ok(h.0)
}

/// What the study reads from one [`evaluate`] call.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// The defenders' win rate.
    pub win_rate: f64,
    /// Whether each episode was won, in seed order.
    pub wins: Vec<bool>,
    /// Concept errors of the predictions, per concept.
    pub concept_errors: BTreeMap<Concept, f64>,
    /// Per concept, the fraction of its groups the corrective oracle counts as mispredicted.
    pub miss_rates: BTreeMap<Concept, f64>,
}

#[derive(Serialize, Deserialize)]
struct Entry<T> {
    key: String,
    value: T,
}

/// The cache, or its absence; counts what it reused and what it computed.
pub struct EvalCache {
    /// `DIR/<code fingerprint>/`, or none without `--cache`.
    dir: Option<PathBuf>,
    reused: AtomicU64,
    computed: AtomicU64,
}

impl EvalCache {
    /// No cache: every evaluation is played.
    pub fn off() -> Self {
        Self {
            dir: None,
            reused: AtomicU64::new(0),
            computed: AtomicU64::new(0),
        }
    }

    /// The cache in `root` (created if missing), for this program's code.
    pub fn at(root: &Path) -> Result<Self> {
        let dir = root.join(CODE_FINGERPRINT);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("creating the evaluation cache {}", dir.display()))?;
        Ok(Self {
            dir: Some(dir),
            ..Self::off()
        })
    }

    /// `compute()`'s value for `what` on the checkpoint whose [`Checkpoint::digest`] is
    /// `checkpoint`, with `params` (a full description of its other inputs besides the device),
    /// from the cache when it holds it.
    pub fn memo<T: Serialize + DeserializeOwned>(
        &self,
        what: &str,
        checkpoint: u128,
        params: &str,
        device: &Device,
        compute: impl FnOnce() -> Result<T>,
    ) -> Result<T> {
        let Some(dir) = &self.dir else {
            self.computed.fetch_add(1, Ordering::Relaxed);
            return compute();
        };
        let key = format!("{what}\ncheckpoint {checkpoint:032x}\ndevice {device:?}\n{params}");
        let mut h = Fnv::default();
        h.field(key.as_bytes());
        let path = dir.join(format!("{:032x}.cbor", h.0));
        if let Some(value) = read_entry(&path, &key) {
            self.reused.fetch_add(1, Ordering::Relaxed);
            return Ok(value);
        }
        let value = compute()?;
        self.computed.fetch_add(1, Ordering::Relaxed);
        if let Err(e) = write_entry(&path, &Entry { key, value: &value }) {
            eprintln!(
                "study: warning: could not write the cache entry {}: {e:#}; going on without it",
                path.display()
            );
        }
        Ok(value)
    }

    /// [`evaluate`] of `model` under `spec`, from the cache when it holds it.
    pub fn evaluate(
        &self,
        model: &Checkpoint,
        spec: &EvalSpec,
        device: &Device,
    ) -> Result<Evaluation> {
        self.memo(
            "evaluate",
            model.digest,
            &format!("{spec:?}"),
            device,
            || {
                let r = evaluate(&model.policy, spec, device)?;
                Ok(Evaluation {
                    win_rate: r.win_rate.rate,
                    wins: r.wins,
                    concept_errors: r.concept_errors,
                    miss_rates: r.miss_rates,
                })
            },
        )
    }

    /// A line for the end of the study: how many evaluations came from the cache; none without one.
    pub fn summary(&self) -> Option<String> {
        let dir = self.dir.as_ref()?;
        Some(format!(
            "study: evaluation cache {}: {} of {} evaluations reused, {} played",
            dir.display(),
            self.reused.load(Ordering::Relaxed),
            self.reused.load(Ordering::Relaxed) + self.computed.load(Ordering::Relaxed),
            self.computed.load(Ordering::Relaxed)
        ))
    }

    /// Evaluations played (not reused) so far.
    pub fn computed(&self) -> u64 {
        self.computed.load(Ordering::Relaxed)
    }
}

/// The value of the entry at `path` if it is there, readable and for `key`; a damaged entry is
/// reported (and will be overwritten).
fn read_entry<T: DeserializeOwned>(path: &Path, key: &str) -> Option<T> {
    let file = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return None,
        Err(e) => {
            eprintln!(
                "study: warning: cannot read the cache entry {} ({e}); evaluating again",
                path.display()
            );
            return None;
        }
    };
    match ciborium::from_reader::<Entry<T>, _>(std::io::BufReader::new(file)) {
        Ok(entry) if entry.key == key => Some(entry.value),
        // Another key with the same file name: evaluated again, and this key takes the file.
        Ok(_) => None,
        Err(e) => {
            eprintln!(
                "study: warning: the cache entry {} is damaged ({e}); evaluating again",
                path.display()
            );
            None
        }
    }
}

/// Writes an entry whole or not at all (a temporary file renamed into place).
fn write_entry<T: Serialize>(path: &Path, entry: &Entry<&T>) -> Result<()> {
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    let result = (|| {
        let mut file = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
        ciborium::into_writer(entry, &mut file)?;
        use std::io::Write;
        file.flush()?;
        std::fs::rename(&tmp, path)?;
        anyhow::Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("intervene-cache-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn an_entry_is_reused_only_for_the_same_checkpoint_params_and_code() {
        let root = scratch("reuse");
        let cache = EvalCache::at(&root).unwrap();
        let device = Device::default();
        let (a, b) = (1u128, 2u128);
        let mut calls = 0;
        let mut get = |m: u128, params: &str| {
            cache
                .memo("t", m, params, &device, || {
                    calls += 1;
                    Ok(vec![
                        1.0f64 / 3.0 + calls as f64,
                        std::f64::consts::PI / 7.0,
                    ])
                })
                .unwrap()
        };
        let first = get(a, "x");
        assert_eq!(
            get(a, "x"),
            first,
            "the second call reads the entry, exactly"
        );
        get(b, "x");
        get(a, "y");
        assert_eq!(
            calls, 3,
            "another checkpoint or other params are evaluated again"
        );
        // Entries live under this program's code fingerprint.
        let entries = std::fs::read_dir(root.join(CODE_FINGERPRINT))
            .unwrap()
            .count();
        assert_eq!(entries, 3);
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn a_damaged_entry_is_evaluated_again_and_replaced() {
        let root = scratch("damaged");
        let cache = EvalCache::at(&root).unwrap();
        let device = Device::default();
        let m = 7u128;
        let value = cache.memo("t", m, "p", &device, || Ok(42u64)).unwrap();
        assert_eq!(value, 42);
        let dir = root.join(CODE_FINGERPRINT);
        let file = std::fs::read_dir(&dir)
            .unwrap()
            .next()
            .unwrap()
            .unwrap()
            .path();
        let bytes = std::fs::read(&file).unwrap();
        std::fs::write(&file, &bytes[..bytes.len() / 2]).unwrap();
        let again = cache.memo("t", m, "p", &device, || Ok(43u64)).unwrap();
        assert_eq!(again, 43, "a truncated entry is not trusted");
        assert_eq!(cache.memo("t", m, "p", &device, || Ok(44u64)).unwrap(), 43);
        // A value of another type under the same key is damaged too, not misread.
        let other: Vec<String> = cache
            .memo("t", m, "p", &device, || Ok(vec!["s".to_string()]))
            .unwrap();
        assert_eq!(other, vec!["s".to_string()]);
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn without_a_folder_nothing_is_kept() {
        let cache = EvalCache::off();
        let device = Device::default();
        let m = 1u128;
        let mut calls = 0;
        for _ in 0..2 {
            cache
                .memo("t", m, "p", &device, || {
                    calls += 1;
                    Ok(())
                })
                .unwrap();
        }
        assert_eq!(calls, 2);
        assert!(cache.summary().is_none());
    }

    #[test]
    fn an_unwritable_cache_folder_is_a_clear_error() {
        let root = scratch("unwritable");
        std::fs::write(&root, "a file, not a folder").unwrap();
        let err = EvalCache::at(&root).err().expect("refused");
        assert!(
            format!("{err:#}").contains("creating the evaluation cache"),
            "{err:#}"
        );
        let _ = std::fs::remove_file(&root);
    }
}
