//! The study's evaluations: every run on `sim` and `real`, plain and with the corrective oracle,
//! one [`Row`] per team size, profile and model.

use crate::cache::{load_checkpoint, EvalCache};
use crate::format::mean_std;
use crate::runs::{Run, CONCEPT_ABLATIONS, FRAME_ABLATIONS, VARIANTS};
use crate::StudyRequest;
use anyhow::Result;
use intervene_sim::{Concept, GameConfig};
use intervene_stats::paired_arms;
use intervene_train::EvalSpec;
use serde::Serialize;
use std::collections::BTreeMap;

/// One seed's evaluation on one profile.
#[derive(Clone, Debug, Serialize)]
pub struct SeedResult {
    pub seed: u64,
    pub win_rate: f64,
    pub intervened_win_rate: Option<f64>,
    pub concept_errors: BTreeMap<Concept, f64>,
    /// McNemar's exact test of intervened against plain on this checkpoint's episodes (a
    /// description of the checkpoint, never a comparison of models).
    pub mcnemar_p: Option<f64>,
    #[serde(skip)]
    pub wins: Vec<bool>,
    #[serde(skip)]
    pub intervened_wins: Vec<bool>,
}

/// A model's row of Table 1.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub teams: String,
    pub profile: String,
    pub variant: String,
    pub seeds: Vec<SeedResult>,
    pub win_rate_mean: f64,
    pub win_rate_std: f64,
    pub intervened_mean: Option<f64>,
    pub intervened_std: Option<f64>,
    pub concept_errors_mean: BTreeMap<Concept, f64>,
}

impl Row {
    /// Each seed's plain win rate, in seed order.
    pub fn seed_win_rates(&self) -> Vec<f64> {
        self.seeds.iter().map(|s| s.win_rate).collect()
    }
}

/// The study's evaluation of `model` on `game`: `req.episodes` episodes from `req.seed`, sampled
/// attackers and actions, the corrective oracle on `oracle`.
pub(crate) fn eval_spec(
    req: &StudyRequest,
    game: &GameConfig,
    model: &intervene_policy::ModelConfig,
    oracle: Vec<Concept>,
) -> EvalSpec {
    EvalSpec {
        oracle,
        ..EvalSpec::new(
            game.clone().with_frame(model.observation_frame),
            model.teams(),
            req.episodes,
            req.seed,
        )
    }
}

/// Evaluates every run of Table 1's models and of the ablations on `sim` and `real`: one row per
/// team size, profile and model, its seeds in order.
pub fn evaluate_rows(req: &StudyRequest, cache: &EvalCache, runs: &[Run]) -> Result<Vec<Row>> {
    let mut rows: Vec<Row> = Vec::new();
    for profile in ["sim", "real"] {
        let game = GameConfig::profile(profile)?;
        let mut groups: BTreeMap<(String, String), Vec<&Run>> = BTreeMap::new();
        // Table 1's models and the ablations are evaluated alike; the ablations get their own
        // tables.
        let evaluated = |v: &str| {
            VARIANTS.contains(&v)
                || CONCEPT_ABLATIONS.iter().any(|a| a.0 == v)
                || FRAME_ABLATIONS.iter().any(|a| a.0 == v)
        };
        for r in runs.iter().filter(|r| evaluated(&r.variant)) {
            groups
                .entry((r.teams.clone(), r.variant.clone()))
                .or_default()
                .push(r);
        }
        for ((teams, variant), seeds) in groups {
            let mut results = Vec::new();
            for run in seeds {
                let checkpoint = load_checkpoint(run, &req.device)?;
                let model = &checkpoint.policy.config;
                let spec = |oracle: Vec<Concept>| eval_spec(req, &game, model, oracle);
                let plain = cache.evaluate(&checkpoint, &spec(Vec::new()), &req.device)?;
                let intervened = if model.concepts.is_empty() {
                    None
                } else {
                    Some(cache.evaluate(&checkpoint, &spec(model.concepts.clone()), &req.device)?)
                };
                results.push(SeedResult {
                    seed: run.seed,
                    win_rate: plain.win_rate,
                    intervened_win_rate: intervened.as_ref().map(|r| r.win_rate),
                    concept_errors: plain.concept_errors.clone(),
                    mcnemar_p: intervened
                        .as_ref()
                        .map(|r| paired_arms(&r.wins, &plain.wins).mcnemar_p),
                    wins: plain.wins.clone(),
                    intervened_wins: intervened.map(|r| r.wins).unwrap_or_default(),
                });
            }
            let (win_rate_mean, win_rate_std) =
                mean_std(&results.iter().map(|s| s.win_rate).collect::<Vec<_>>());
            let iv: Vec<f64> = results
                .iter()
                .filter_map(|s| s.intervened_win_rate)
                .collect();
            let (im, is) = mean_std(&iv);
            let mut concept_errors_mean = BTreeMap::new();
            for s in &results {
                for (c, e) in &s.concept_errors {
                    *concept_errors_mean.entry(*c).or_insert(0.0) += e / results.len() as f64;
                }
            }
            rows.push(Row {
                teams,
                profile: profile.into(),
                variant,
                seeds: results,
                win_rate_mean,
                win_rate_std,
                intervened_mean: (!iv.is_empty()).then_some(im),
                intervened_std: (!iv.is_empty()).then_some(is),
                concept_errors_mean,
            });
        }
    }

    Ok(rows)
}
