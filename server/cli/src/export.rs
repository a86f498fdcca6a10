//! `intervene export`'s arguments; the export itself is `intervene_policy::export`, beside the
//! network it serialises (the Python package's PyTorch port reads its format).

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
