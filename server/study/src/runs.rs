//! The runs a study rests on: `RUNS/<teams>/<variant>/seed-<k>/` folders, the models they
//! train and their order in the tables.

use anyhow::{bail, Context, Result};
use intervene_train::RunDir;
use std::path::{Path, PathBuf};

/// The models of Table 1, in table order.
pub(crate) const VARIANTS: [&str; 3] = ["hard", "soft", "base"];

/// Where a model goes in the tables: Table 1's order, then anything else.
pub(crate) fn variant_order(variant: &str) -> usize {
    VARIANTS
        .iter()
        .position(|v| *v == variant)
        .unwrap_or(VARIANTS.len())
}

/// Where a team size goes in the tables: by the number of agents (an unknown one first).
pub(crate) fn teams_order(teams: &str) -> usize {
    teams
        .parse::<intervene_sim::Teams>()
        .map_or(0, |t| t.total())
}

/// The concept ablations of Table 3: run name, label, concepts.
pub(crate) const CONCEPT_ABLATIONS: [(&str, &str); 3] = [
    ("abl-rst", "R, S, T"),
    ("abl-rtpo", "R, T, P, O"),
    ("abl-po", "P, O"),
];

/// The observation-frame ablation: run name and the egocentric run it is compared with.
pub(crate) const FRAME_ABLATIONS: [(&str, &str); 2] =
    [("hard-world", "hard"), ("base-world", "base")];

/// One trained run.
pub struct Run {
    pub teams: String,
    pub variant: String,
    pub seed: u64,
    pub dir: PathBuf,
}

/// What `discover` found under a runs root.
pub struct Discovered {
    /// Finished runs (and bare checkpoints), sorted.
    pub runs: Vec<Run>,
    /// Runs still training (`<teams>/<variant>/seed-<k>`), left out of every table.
    pub training: Vec<String>,
}

/// Every `RUNS/<teams>/<variant>/seed-<k>` folder, sorted.
pub(crate) fn discover(root: &Path) -> Result<Discovered> {
    let mut runs = Vec::new();
    let mut training = Vec::new();
    // The sub-folders of `p` with their names, sorted.
    let entries = |p: &Path| -> Result<Vec<(PathBuf, String)>> {
        let mut v: Vec<(PathBuf, String)> = std::fs::read_dir(p)
            .with_context(|| format!("reading {}", p.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir())
            .map(|p| {
                let name = p
                    .file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .to_string();
                (p, name)
            })
            .collect();
        v.sort();
        Ok(v)
    };
    for (teams_dir, teams) in entries(root)? {
        if teams.parse::<intervene_sim::Teams>().is_err() {
            continue;
        }
        for (variant_dir, variant) in entries(&teams_dir)? {
            for (dir, name) in entries(&variant_dir)? {
                let Some(seed) = name.strip_prefix("seed-").and_then(|s| s.parse().ok()) else {
                    continue;
                };
                if RunDir::new(&dir).is_training() {
                    println!("study: leaving out {} (still training)", dir.display());
                    training.push(format!("{teams}/{variant}/{name}"));
                    continue;
                }
                runs.push(Run {
                    teams: teams.clone(),
                    variant: variant.clone(),
                    seed,
                    dir,
                });
            }
        }
    }
    runs.sort_by(|a, b| (&a.teams, &a.variant, a.seed).cmp(&(&b.teams, &b.variant, b.seed)));
    if runs.is_empty() {
        bail!(
            "{} holds no runs (expected <teams>/<variant>/seed-<k>/ folders, such as 2v2/hard/seed-1)",
            root.display()
        );
    }
    Ok(Discovered { runs, training })
}
