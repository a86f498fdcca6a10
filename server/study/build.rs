//! Fingerprints the code that plays and scores the study's episodes, for the evaluation cache
//! (`src/cache.rs`): every file under the `src/` of the crates that simulate, act, evaluate,
//! blame and count (sim, policy, train, blame, stats) with their manifests, the study's own
//! modules that play or reduce episodes, and the workspace's `Cargo.lock` (the versions of burn
//! and everything else). Any change to them gives a new fingerprint, so a cache entry is never
//! reused by a program that could have computed it differently.

use std::path::{Path, PathBuf};

/// Folders and files, relative to this crate, whose contents make the fingerprint.
const INPUTS: &[&str] = &[
    "../sim/src",
    "../sim/Cargo.toml",
    "../policy/src",
    "../policy/Cargo.toml",
    "../train/src",
    "../train/Cargo.toml",
    "../blame/src",
    "../blame/Cargo.toml",
    "../stats/src",
    "../stats/Cargo.toml",
    "src/cache.rs",
    "src/effects.rs",
    "src/blame_table.rs",
    "../../Cargo.lock",
];

#[path = "src/fnv.rs"]
mod fnv;

use fnv::Fnv;

fn files_under(path: &Path, out: &mut Vec<PathBuf>) {
    if path.is_dir() {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(path)
            .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
            .map(|e| e.expect("a directory entry").path())
            .collect();
        entries.sort();
        for e in entries {
            files_under(&e, out);
        }
    } else {
        out.push(path.to_path_buf());
    }
}

fn main() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("CARGO_MANIFEST_DIR"));
    let mut hash = Fnv::default();
    for input in INPUTS {
        let path = root.join(input);
        println!("cargo:rerun-if-changed={}", path.display());
        let mut files = Vec::new();
        files_under(&path, &mut files);
        for file in files {
            let bytes =
                std::fs::read(&file).unwrap_or_else(|e| panic!("reading {}: {e}", file.display()));
            let name = file.strip_prefix(&root).unwrap_or(&file);
            hash.field(name.to_string_lossy().as_bytes());
            hash.field(&bytes);
        }
    }
    println!("cargo:rustc-env=INTERVENE_STUDY_CODE={:032x}", hash.0);
}
