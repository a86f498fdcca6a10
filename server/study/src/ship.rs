//! The choice of a model's best seed (`SEED_CHOICE_SEED`), and `--ship`: copying it into the
//! shipped models with its provenance.

use crate::cache::{load_checkpoint, EvalCache};
use crate::runs::{Run, VARIANTS};
use anyhow::{Context, Result};
use burn::tensor::Device;
use intervene_sim::GameConfig;
use intervene_train::RunDir;
use std::collections::BTreeMap;
use std::path::Path;

/// The selection win rate of a run's best checkpoint (`best/eval.json`), if it has one; a file
/// that does not parse is an error naming it, not a missing score.
pub(crate) fn selection_score(run: &Run) -> Result<Option<f64>> {
    Ok(RunDir::new(&run.dir)
        .read_selection()?
        .map(|s| s.report.win_rate.rate))
}

/// Seed family of the choice between a model's seeds (`--ship`): neither training's, the runs'
/// own selection's (`SELECTION_SEED`), the budget calibration's nor the evaluation's (`--seed`).
pub const SEED_CHOICE_SEED: u64 = 0x5eed_c401;

/// Scores of the seeds of `teams`/`variant` for the choice between them: each finished run's
/// checkpoint's plain win rate on `sim` over `episodes` episodes from [`SEED_CHOICE_SEED`]. The
/// selection episodes cannot decide it: they are 100, they picked each run's `best/` (so its
/// score there is its maximum), and several 2v2 seeds score 1.00 on them. A model with one seed
/// needs no choice and gets no score.
pub(crate) fn seed_choice(
    runs: &[Run],
    teams: &str,
    variant: &str,
    episodes: u64,
    device: &Device,
    cache: &EvalCache,
) -> Result<BTreeMap<u64, f64>> {
    let candidates: Vec<&Run> = runs
        .iter()
        .filter(|r| r.teams == teams && r.variant == variant)
        .collect();
    let mut scores = BTreeMap::new();
    if candidates.len() < 2 {
        return Ok(scores);
    }
    for run in candidates {
        let checkpoint = load_checkpoint(run, device)?;
        let config = &checkpoint.policy.config;
        let spec = intervene_train::EvalSpec::new(
            GameConfig::profile("sim")?.with_frame(config.observation_frame),
            config.teams(),
            episodes,
            SEED_CHOICE_SEED,
        );
        let report = cache.evaluate(&checkpoint, &spec, device)?;
        scores.insert(run.seed, report.win_rate);
    }
    Ok(scores)
}

/// The best seed of `teams`/`variant` by `score` (the lowest seed among equals, and when none has
/// a score).
pub(crate) fn best_run<'a>(
    runs: &'a [Run],
    teams: &str,
    variant: &str,
    score: impl Fn(&Run) -> Option<f64>,
) -> Option<&'a Run> {
    runs.iter()
        .filter(|r| r.teams == teams && r.variant == variant)
        .max_by(|a, b| {
            score(a)
                .unwrap_or(f64::MIN)
                .total_cmp(&score(b).unwrap_or(f64::MIN))
                .then(b.seed.cmp(&a.seed))
        })
}

/// The seed choice ([`seed_choice`]) of each model, for `--ship`.
pub struct SeedChoices<'a> {
    pub runs: &'a [Run],
    pub episodes: u64,
    pub device: &'a Device,
    pub cache: &'a EvalCache,
}

impl<'a> SeedChoices<'a> {
    pub fn new(runs: &'a [Run], episodes: u64, device: &'a Device, cache: &'a EvalCache) -> Self {
        Self {
            runs,
            episodes,
            device,
            cache,
        }
    }

    /// The best seed of `teams`/`variant`, with every seed's score.
    pub fn chosen(
        &self,
        teams: &str,
        variant: &str,
    ) -> Result<Option<(&'a Run, BTreeMap<u64, f64>)>> {
        let scores = seed_choice(
            self.runs,
            teams,
            variant,
            self.episodes,
            self.device,
            self.cache,
        )?;
        Ok(
            best_run(self.runs, teams, variant, |r| scores.get(&r.seed).copied())
                .map(|r| (r, scores)),
        )
    }
}

/// Copies a run's checkpoint into `to` as a shipped model: `model.json` and `weights.bpk`, the
/// run's config as `train.json`, the evaluation that selected the checkpoint within its run as
/// `selection-eval.json`, and `provenance`.
pub(crate) fn ship_run(run: &Run, to: &Path, provenance: &serde_json::Value) -> Result<()> {
    let from = RunDir::new(&run.dir).policy_dir()?;
    std::fs::create_dir_all(to).with_context(|| format!("creating {}", to.display()))?;
    for file in ["model.json", "weights.bpk"] {
        std::fs::copy(from.join(file), to.join(file)).with_context(|| {
            format!("copying {} to {}", from.join(file).display(), to.display())
        })?;
    }
    // One the run lacks is removed, not left stale from an earlier model.
    for (source, name) in [
        (run.dir.join("config.json"), "train.json"),
        (
            from.join(intervene_train::run_dir::SELECTION_FILE),
            "selection-eval.json",
        ),
    ] {
        if source.exists() {
            std::fs::copy(&source, to.join(name))
                .with_context(|| format!("copying {} to {}", source.display(), to.display()))?;
        } else if to.join(name).exists() {
            std::fs::remove_file(to.join(name))?;
        }
    }
    std::fs::write(
        to.join("provenance.json"),
        serde_json::to_string_pretty(provenance)?,
    )?;
    Ok(())
}

/// Copies the best seed (by [`seed_choice`]) of every Table 1 model that has a finished run into
/// `dir/<variant>-<teams>/` ([`ship_run`]), with a `provenance.json` naming the run, its seed,
/// its selection score and every seed's score in the choice. Returns one line per model shipped.
pub(crate) fn ship_best(choices: &SeedChoices, dir: &Path) -> Result<Vec<String>> {
    let (runs, episodes) = (choices.runs, choices.episodes);
    let mut keys: Vec<(String, String)> = runs
        .iter()
        .filter(|r| VARIANTS.contains(&r.variant.as_str()))
        .map(|r| (r.teams.clone(), r.variant.clone()))
        .collect();
    keys.sort();
    keys.dedup();
    let mut shipped = Vec::new();
    for (teams, variant) in keys {
        let Some((run, scores)) = choices.chosen(&teams, &variant)? else {
            continue;
        };
        let seeds = runs
            .iter()
            .filter(|r| r.teams == teams && r.variant == variant)
            .count();
        let provenance = serde_json::json!({
            "run": run.dir.display().to_string(),
            "seed": run.seed,
            "selection_win_rate": selection_score(run)?,
            "seeds_considered": seeds,
            "seed_choice": {
                "profile": "sim",
                "episodes": episodes,
                "seed": SEED_CHOICE_SEED,
                "win_rate_by_seed": scores,
            },
        });
        ship_run(run, &dir.join(format!("{variant}-{teams}")), &provenance)?;
        let choice = scores.get(&run.seed).map_or(String::new(), |s| {
            format!(", {s:.3} on {episodes} seed-choice episodes")
        });
        shipped.push(format!(
            "{variant}-{teams}: seed {} of {seeds}{choice}",
            run.seed
        ));
    }
    Ok(shipped)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runs::discover;

    #[test]
    fn runs_in_training_are_left_out_and_the_best_seed_is_the_top_scorer() {
        let root = std::env::temp_dir().join(format!("intervene-study-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let seed = |k: u64, score: Option<f64>, training: bool| {
            let dir = root.join(format!("2v2/hard/seed-{k}"));
            std::fs::create_dir_all(dir.join("best")).unwrap();
            if let Some(s) = score {
                let eval = serde_json::json!({"report": {"win_rate": {"rate": s}}});
                std::fs::write(dir.join("best/eval.json"), eval.to_string()).unwrap();
            }
            if training {
                std::fs::create_dir_all(dir.join("latest")).unwrap();
            }
        };
        seed(1, Some(0.80), false);
        seed(2, Some(0.93), false);
        seed(3, Some(0.99), true); // still training: left out
        seed(4, None, false);
        seed(5, Some(0.93), false); // level with seed 2: the lower seed wins
        let runs = discover(&root).unwrap().runs;
        let seeds: Vec<u64> = runs.iter().map(|r| r.seed).collect();
        assert_eq!(seeds, [1, 2, 4, 5]);
        assert_eq!(
            best_run(&runs, "2v2", "hard", |r| selection_score(r).unwrap())
                .unwrap()
                .seed,
            2
        );
        assert!(best_run(&runs, "3v3", "hard", |r| selection_score(r).unwrap()).is_none());
        assert_eq!(best_run(&runs, "2v2", "hard", |_| None).unwrap().seed, 1);
        std::fs::write(root.join("2v2/hard/seed-3/done"), "").unwrap();
        let runs = discover(&root).unwrap().runs;
        assert_eq!(
            best_run(&runs, "2v2", "hard", |r| selection_score(r).unwrap())
                .unwrap()
                .seed,
            3
        );
        // Shipping a run copies its checkpoint, its config and the selecting evaluation, and
        // replaces what an earlier model left.
        let best = root.join("2v2/hard/seed-3/best");
        std::fs::write(best.join("model.json"), "{\"seed\": 3}").unwrap();
        std::fs::write(best.join("weights.bpk"), [3u8]).unwrap();
        std::fs::write(root.join("2v2/hard/seed-3/config.json"), "{\"seed\": 3}").unwrap();
        let to = root.join("shipped/hard-2v2");
        std::fs::create_dir_all(&to).unwrap();
        std::fs::write(to.join("train.json"), "stale").unwrap();
        std::fs::write(to.join("selection-eval.json"), "stale").unwrap();
        let run = runs.iter().find(|r| r.seed == 3).unwrap();
        ship_run(run, &to, &serde_json::json!({"seed": 3})).unwrap();
        let read = |f: &str| std::fs::read_to_string(to.join(f)).unwrap();
        assert_eq!(read("model.json"), "{\"seed\": 3}");
        assert_eq!(read("train.json"), "{\"seed\": 3}");
        assert!(read("selection-eval.json").contains("0.99"));
        let provenance: serde_json::Value = serde_json::from_str(&read("provenance.json")).unwrap();
        assert_eq!(provenance["seed"], 3);
        // A run without a config leaves no stale train.json behind.
        let run1 = runs.iter().find(|r| r.seed == 1).unwrap();
        std::fs::write(root.join("2v2/hard/seed-1/best/model.json"), "{}").unwrap();
        std::fs::write(root.join("2v2/hard/seed-1/best/weights.bpk"), [1u8]).unwrap();
        ship_run(run1, &to, &serde_json::json!({"seed": 1})).unwrap();
        assert!(!to.join("train.json").exists());
        let _ = std::fs::remove_dir_all(&root);
    }
}
