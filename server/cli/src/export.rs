//! `intervene export` and `intervene import`'s arguments; the export and import themselves are
//! `intervene_policy::export`, beside the network they serialise (the Python package's PyTorch
//! port reads and writes its format).

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

/// Arguments of `intervene export`.
#[derive(Args, Debug)]
pub struct ExportArgs {
    /// Checkpoint folder (`model.json` + `weights.bpk`).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Folder to write `model.safetensors` and `config.json` into (created if needed).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write fixed inputs and burn's outputs on them to this JSON file (parity tests).
    #[arg(long, hide = true)]
    pub parity: Option<PathBuf>,
}

/// Runs `intervene export`.
pub fn run(a: ExportArgs) -> Result<()> {
    let said = intervene_policy::export::export(&a.checkpoint, &a.out, a.parity.as_deref())?;
    println!("{said}");
    Ok(())
}

/// Arguments of `intervene import`.
#[derive(Args, Debug)]
pub struct ImportArgs {
    /// Export folder (`model.safetensors` + `config.json`, as `intervene export` or the PyTorch
    /// port's `save_export` writes it).
    #[arg(long)]
    pub from: PathBuf,
    /// Checkpoint folder to write (`model.json` + `weights.bpk`; created if needed), which
    /// `serve --models`, `eval --checkpoint` and the rest load.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `intervene import`.
pub fn import(a: ImportArgs) -> Result<()> {
    println!("{}", intervene_policy::export::import(&a.from, &a.out)?);
    Ok(())
}
