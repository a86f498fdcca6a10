//! `intervene study`: the reproduction study's tables and figures from trained runs over seeds
//! (issue "The reproduction study"; paper Section 6, Table 1 and Figure 3).
//!
//! Runs are found at `RUNS/<teams>/<variant>/seed-<k>/`, each with a checkpoint (`best/`, else
//! `latest/`, else the folder itself) and, for the learning curves, `metrics.jsonl`. What it writes
//! into `OUT/`:
//! - `table1.md`, `table1.json`: per team size, profile (`sim`, and `real` at severity 1) and
//!   model, the win rate as mean (std) over seeds, the win rate with the paper's corrective oracle
//!   on every concept the model has, and the concept errors; Fisher's exact test of hard against
//!   base and against soft, seed by seed (the k-th seed of each) and pooled over seeds; McNemar's
//!   exact test of intervened against plain on the same episodes, pooled over seeds; every p-value
//!   of the table also after Holm's correction across the table;
//! - `fig3-<teams>.svg` / `.png`: the evaluation win rate during training against environment
//!   steps, mean over seeds with a band from the lowest to the highest seed, per model;
//!   `fig3.md`: steps to a win rate of 0.8 (sample efficiency) and the spread of the final win
//!   rates over seeds (stability).
//!
//! - `claims.md`: each of the paper's claims that these runs can test, reproduced or not, with
//!   its figures and its Holm-adjusted p-value, and the claims they cannot test yet;
//! - `table3-interventions.md`: the paper's intervention ablation (Table 3, right): the hard
//!   model's win rate with the corrective oracle on a subset of its concepts (none; R, S, T;
//!   R, T, P, O; P, O; all), mean (std) over seeds, on `sim` and `real`.
//!
//! - `table3-concepts.md`: the concept ablations (hard models trained on R, S, T; R, T, P, O;
//!   P, O; runs named `abl-rst`, `abl-rtpo`, `abl-po`) against the full hard model;
//! - `frame.md`: the observation-frame ablation (`hard-world`, `base-world` against the
//!   egocentric `hard` and `base`);
//! - `summary.md`: the runs the tables rest on (and those left out), Table 1's win rates in one
//!   table, and the claims; with `--readme FILE` it also replaces the section of FILE between
//!   the `<!-- intervene study: begin -->` and `<!-- intervene study: end -->` lines, so the
//!   README's results come from this output;
//! - `fig4.md`, `fig4-strategy.svg` / `.png`, `budget.md`, `budget.svg` / `.png`: the behavioural
//!   effects of interventions and the intervention-budget curves ([`crate::study_effects`]), on
//!   the best seed of each hard (and soft) model.
//!
//! A run still training (a `latest/` checkpoint but no `done` marker) is left out, and said so.
//! The best seed of a model (the shipped one, and the one Figure 4 and the budget curves use) is
//! the one whose checkpoint wins most often on `sim` over `-n` episodes of its own seed family,
//! `SEED_CHOICE_SEED` ([`seed_choice`]); each run's `best/` itself was picked within the run on
//! the selection episodes (`best/eval.json`, seed family `SELECTION_SEED`).
//!
//! Evaluation episodes take their seeds from `--seed` (default 2027), a family training (which
//! uses the run's seed), selection (`SELECTION_SEED`) and the choice between seeds never use.

use anyhow::{bail, Context, Result};
use burn::tensor::Device;
use intervene_policy::agent::Sampling;
use intervene_policy::load_policy;
use intervene_sim::stats::{fisher_exact, holm, mcnemar_paired};
use intervene_sim::{Concept, GameConfig, OracleMode, StrategyChoice};
use intervene_train::plot::{write_figure, Chart, Series};
use intervene_train::run::read_metrics;
use intervene_train::{evaluate, EvalSpec};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// What `intervene study` was asked.
pub struct StudyRequest {
    /// Root of the runs.
    pub runs: PathBuf,
    /// Output folder.
    pub out: PathBuf,
    /// Evaluation episodes per seed, profile and arm.
    pub episodes: u64,
    /// Seed of the evaluation episodes.
    pub seed: u64,
    /// Compute device.
    pub device: Device,
    /// A markdown file (the README) whose section between [`README_BEGIN`] and [`README_END`]
    /// is rewritten with `summary.md`.
    pub readme: Option<PathBuf>,
    /// Where `--ship` copies the best seed of every Table 1 model, before the tables.
    pub ship: Option<PathBuf>,
}

/// The models of Table 1, in table order.
const VARIANTS: [&str; 3] = ["hard", "soft", "base"];

/// Where a model goes in the tables: Table 1's order, then anything else.
fn variant_order(variant: &str) -> usize {
    VARIANTS
        .iter()
        .position(|v| *v == variant)
        .unwrap_or(VARIANTS.len())
}

/// Where a team size goes in the tables: by the number of agents (an unknown one first).
fn teams_order(teams: &str) -> usize {
    teams
        .parse::<intervene_sim::Teams>()
        .map_or(0, |t| t.total())
}

/// The concept ablations of Table 3: run name, label, concepts.
const CONCEPT_ABLATIONS: [(&str, &str); 3] = [
    ("abl-rst", "R, S, T"),
    ("abl-rtpo", "R, T, P, O"),
    ("abl-po", "P, O"),
];

/// The observation-frame ablation: run name and the egocentric run it is compared with.
const FRAME_ABLATIONS: [(&str, &str); 2] = [("hard-world", "hard"), ("base-world", "base")];

/// One trained run.
struct Run {
    teams: String,
    variant: String,
    seed: u64,
    dir: PathBuf,
}

/// What `discover` found under a runs root.
struct Discovered {
    /// Finished runs (and bare checkpoints), sorted.
    runs: Vec<Run>,
    /// Runs still training (`<teams>/<variant>/seed-<k>`), left out of every table.
    training: Vec<String>,
}

/// Every `RUNS/<teams>/<variant>/seed-<k>` folder, sorted.
fn discover(root: &Path) -> Result<Discovered> {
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
                let has_checkpoint = dir.join("latest").exists()
                    || crate::study_train::checkpoint_state(&dir).is_some();
                if has_checkpoint && !dir.join("done").exists() {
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

/// One seed's evaluation on one profile.
#[derive(Clone, Debug, Serialize)]
struct SeedResult {
    seed: u64,
    win_rate: f64,
    intervened_win_rate: Option<f64>,
    concept_errors: BTreeMap<Concept, f64>,
    #[serde(skip)]
    wins: Vec<bool>,
    #[serde(skip)]
    intervened_wins: Vec<bool>,
}

/// A model's row of Table 1.
#[derive(Clone, Debug, Serialize)]
struct Row {
    teams: String,
    profile: String,
    variant: String,
    seeds: Vec<SeedResult>,
    win_rate_mean: f64,
    win_rate_std: f64,
    intervened_mean: Option<f64>,
    intervened_std: Option<f64>,
    concept_errors_mean: BTreeMap<Concept, f64>,
    /// McNemar's exact test of intervened against plain, all seeds' episodes pooled.
    mcnemar_p: Option<f64>,
}

/// A test in Table 1.
#[derive(Clone, Debug, Serialize)]
struct Comparison {
    teams: String,
    profile: String,
    what: String,
    p_value: f64,
    holm_p_value: f64,
}

/// The study's evaluation of `model` on `game`: `req.episodes` episodes from `req.seed`, sampled
/// attackers and actions, the corrective oracle on `oracle`.
fn eval_spec(
    req: &StudyRequest,
    game: &GameConfig,
    model: &intervene_policy::ModelConfig,
    oracle: Vec<Concept>,
) -> EvalSpec {
    EvalSpec {
        game: game.clone().with_frame(model.observation_frame),
        teams: model.teams(),
        strategy: StrategyChoice::Sampled,
        episodes: req.episodes,
        seed: req.seed,
        oracle,
        oracle_mode: OracleMode::Corrective,
        sampling: Sampling::Sample,
        budget: None,
    }
}

fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len().max(1) as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = if xs.len() > 1 {
        xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

/// A spread over `n` seeds as a table cell: "-" for one seed, which has none (not 0).
fn spread(std: f64, n: usize, cell: impl Fn(f64) -> String) -> String {
    if n > 1 {
        cell(std)
    } else {
        "-".into()
    }
}

/// [`spread`] of a win rate, to three decimals.
fn rate_spread(std: f64, n: usize) -> String {
    spread(std, n, |s| format!("{s:.3}"))
}

fn fisher_of(a: &[bool], b: &[bool]) -> f64 {
    let wins = |v: &[bool]| v.iter().filter(|&&w| w).count() as u64;
    let (wa, wb) = (wins(a), wins(b));
    fisher_exact(wa, a.len() as u64 - wa, wb, b.len() as u64 - wb)
}

/// Runs `intervene study`.
pub fn study(req: StudyRequest) -> Result<()> {
    if let Some(readme) = &req.readme {
        // Refused before the evaluations, not after.
        let text = std::fs::read_to_string(readme)
            .with_context(|| format!("reading {}", readme.display()))?;
        marked_section(&text, readme)?;
    }
    let Discovered { runs, training } = discover(&req.runs)?;
    let choices = SeedChoices::new(&runs, req.episodes, &req.device);
    if let Some(dir) = &req.ship {
        for line in ship_best(&choices, dir)? {
            println!("study: shipped {line}");
        }
    }
    std::fs::create_dir_all(&req.out).with_context(|| format!("creating {}", req.out.display()))?;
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
                let dir = crate::learn::resolve_checkpoint(&run.dir)?;
                let policy = load_policy(&dir, &req.device)?;
                let model = policy.config.clone();
                let spec = |oracle: Vec<Concept>| eval_spec(&req, &game, &model, oracle);
                let plain = evaluate(&policy, &spec(Vec::new()), &req.device)?;
                let intervened = if model.concepts.is_empty() {
                    None
                } else {
                    Some(evaluate(
                        &policy,
                        &spec(model.concepts.clone()),
                        &req.device,
                    )?)
                };
                results.push(SeedResult {
                    seed: run.seed,
                    win_rate: plain.win_rate.rate,
                    intervened_win_rate: intervened.as_ref().map(|r| r.win_rate.rate),
                    concept_errors: plain.concept_errors.clone(),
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
            let pooled = |f: fn(&SeedResult) -> &Vec<bool>| -> Vec<bool> {
                results.iter().flat_map(|s| f(s).iter().copied()).collect()
            };
            let mcnemar_p = (!iv.is_empty())
                .then(|| mcnemar_paired(&pooled(|s| &s.intervened_wins), &pooled(|s| &s.wins)));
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
                mcnemar_p,
            });
        }
    }

    // The table's tests, then Holm across all of them.
    let mut tests: Vec<Comparison> = Vec::new();
    let find = |teams: &str, profile: &str, variant: &str| {
        rows.iter()
            .find(|r| r.teams == teams && r.profile == profile && r.variant == variant)
    };
    for r in rows
        .iter()
        .filter(|r| VARIANTS.contains(&r.variant.as_str()))
    {
        if let Some(p) = r.mcnemar_p {
            tests.push(Comparison {
                teams: r.teams.clone(),
                profile: r.profile.clone(),
                what: format!("{} intervened vs plain (McNemar, pooled)", r.variant),
                p_value: p,
                holm_p_value: f64::NAN,
            });
        }
        if r.variant != "hard" {
            continue;
        }
        for other in ["base", "soft"] {
            let Some(o) = find(&r.teams, &r.profile, other) else {
                continue;
            };
            for (a, b) in r.seeds.iter().zip(&o.seeds) {
                tests.push(Comparison {
                    teams: r.teams.clone(),
                    profile: r.profile.clone(),
                    what: format!("hard seed {} vs {other} seed {} (Fisher)", a.seed, b.seed),
                    p_value: fisher_of(&a.wins, &b.wins),
                    holm_p_value: f64::NAN,
                });
            }
            let pool = |row: &Row| -> Vec<bool> {
                row.seeds
                    .iter()
                    .flat_map(|s| s.wins.iter().copied())
                    .collect()
            };
            tests.push(Comparison {
                teams: r.teams.clone(),
                profile: r.profile.clone(),
                what: format!("hard vs {other}, seeds pooled (Fisher)"),
                p_value: fisher_of(&pool(r), &pool(o)),
                holm_p_value: f64::NAN,
            });
        }
    }
    let adjusted = holm(&tests.iter().map(|t| t.p_value).collect::<Vec<_>>());
    for (t, a) in tests.iter_mut().zip(adjusted) {
        t.holm_p_value = a;
    }
    let (table_rows, ablation_rows): (Vec<Row>, Vec<Row>) = rows
        .into_iter()
        .partition(|r| VARIANTS.contains(&r.variant.as_str()));
    let tests: Vec<Comparison> = tests;
    write_table1(&req, &table_rows, &tests)?;
    let concept_ablation = write_concept_ablation(&req, &table_rows, &ablation_rows)?;
    write_frame_ablation(&req, &table_rows, &ablation_rows)?;
    let learning = write_figure3(&req, &runs)?;
    write_intervention_ablation(&req, &table_rows, &runs)?;
    let effects = write_effects(&req, &choices)?;
    let more: Vec<String> = learning
        .into_iter()
        .chain(concept_ablation)
        .chain(effects)
        .collect();
    let claims = write_claims(&req, &table_rows, &tests, &more)?;
    let summary = write_summary(&req, &table_rows, &runs, &training, &claims)?;
    if let Some(readme) = &req.readme {
        replace_marked_section(readme, &summary)?;
        println!("study: results section of {} rewritten", readme.display());
    }
    println!("study: tables and figures in {}", req.out.display());
    Ok(())
}

/// The markers around the README's study section, which `--readme` rewrites.
const README_BEGIN: &str = "<!-- intervene study: begin -->";
const README_END: &str = "<!-- intervene study: end -->";

/// `summary.md`: the runs the tables rest on, Table 1's win rates in one table, and the claims
/// (the README's results section, `--readme`). Returns the text.
fn write_summary(
    req: &StudyRequest,
    rows: &[Row],
    runs: &[Run],
    training: &[String],
    claims: &str,
) -> Result<String> {
    // Runs per setup and model, in table order.
    let mut per_model: BTreeMap<(usize, &str, usize, &str), usize> = BTreeMap::new();
    for r in runs {
        *per_model
            .entry((
                teams_order(&r.teams),
                &r.teams,
                variant_order(&r.variant),
                &r.variant,
            ))
            .or_default() += 1;
    }
    let listed: Vec<String> = per_model
        .iter()
        .map(|((_, t, _, v), n)| format!("{t} {v} x{n}"))
        .collect();
    let mut md = format!(
        "Written by `intervene study --runs {} --out {} -n {} --seed {}`. {} finished runs: {}.",
        req.runs.display(),
        req.out.display(),
        req.episodes,
        req.seed,
        runs.len(),
        listed.join(", ")
    );
    if training.is_empty() {
        md.push_str(" No run is still training.\n\n");
    } else {
        let _ = write!(
            md,
            " Still training, so left out: {}.\n\n",
            training.join(", ")
        );
    }
    let _ = writeln!(
        md,
        "Win rates (mean (std) over seeds, {} episodes per seed and arm; \"oracle\": the paper's corrective oracle on every concept the model has; details in `{}/table1.md`):\n\n| teams | model | seeds | `sim` | `sim`, oracle | `real` | `real`, oracle |\n|---|---|---|---|---|---|---|",
        req.episodes,
        req.out.display()
    );
    let mut keys: Vec<(usize, &str, usize, &str)> = rows
        .iter()
        .map(|r| {
            (
                teams_order(&r.teams),
                r.teams.as_str(),
                variant_order(&r.variant),
                r.variant.as_str(),
            )
        })
        .collect();
    keys.sort();
    keys.dedup();
    let cell = |teams: &str, variant: &str, profile: &str| {
        let row = rows
            .iter()
            .find(|r| r.teams == teams && r.variant == variant && r.profile == profile);
        let mean_std = |m: f64, s: Option<f64>, n: usize| match s {
            Some(s) if n > 1 => format!("{m:.3} ({s:.3})"),
            _ => format!("{m:.3}"),
        };
        let plain = row.map_or("-".into(), |r| {
            mean_std(r.win_rate_mean, Some(r.win_rate_std), r.seeds.len())
        });
        let oracle = row
            .and_then(|r| {
                r.intervened_mean
                    .map(|m| mean_std(m, r.intervened_std, r.seeds.len()))
            })
            .unwrap_or_else(|| "-".into());
        (plain, oracle, row.map_or(0, |r| r.seeds.len()))
    };
    for (_, teams, _, variant) in keys {
        let (sim, sim_o, n) = cell(teams, variant, "sim");
        let (real, real_o, _) = cell(teams, variant, "real");
        let _ = writeln!(
            md,
            "| {teams} | {variant} | {n} | {sim} | {sim_o} | {real} | {real_o} |"
        );
    }
    // The claims table, without its title.
    let body = claims.split_once("\n\n").map_or(claims, |(_, rest)| rest);
    let _ = write!(
        md,
        "\n**The paper's claims** (`{}/claims.md`). {body}",
        req.out.display()
    );
    std::fs::write(req.out.join("summary.md"), &md)?;
    Ok(md)
}

/// Where [`README_BEGIN`] and [`README_END`] lie in `text` (read from `path`).
fn marked_section(text: &str, path: &Path) -> Result<(usize, usize)> {
    // The markers count only as lines of their own (a sentence may quote them).
    let line_at = |marker: &str, from: usize| -> Option<usize> {
        let mut offset = 0;
        for line in text.split_inclusive('\n') {
            if offset >= from && line.trim() == marker {
                return Some(offset);
            }
            offset += line.len();
        }
        None
    };
    let Some(begin) = line_at(README_BEGIN, 0) else {
        bail!(
            "{} has no study section: put the lines {README_BEGIN} and {README_END} where the results go",
            path.display()
        );
    };
    let Some(end) = line_at(README_END, begin) else {
        bail!(
            "{}: no line {README_END} after the line {README_BEGIN}",
            path.display()
        );
    };
    Ok((begin, end))
}

/// Replaces the lines between the [`README_BEGIN`] and [`README_END`] lines of `path` with
/// `text`.
fn replace_marked_section(path: &Path, text: &str) -> Result<()> {
    let old =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let (begin, end) = marked_section(&old, path)?;
    let new = format!(
        "{}{README_BEGIN}\n{}\n{}",
        &old[..begin],
        text.trim_end(),
        &old[end..]
    );
    std::fs::write(path, new).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

fn write_table1(req: &StudyRequest, rows: &[Row], tests: &[Comparison]) -> Result<()> {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Table 1: win rates over seeds\n\n{} evaluation episodes per seed, profile and arm, episode seeds from {} (never used by training or selection); `real` is `sim` at `reality.severity` 1. The intervened arm is the paper's corrective oracle on every concept the model has. Concept errors: 1 - accuracy for Range, Strategy, Target; mean squared error for Orientation and Position; the mean over seeds.\n",
        req.episodes, req.seed
    );
    let mut teams: Vec<&str> = rows.iter().map(|r| r.teams.as_str()).collect();
    teams.sort_by_key(|t| (teams_order(t), *t));
    teams.dedup();
    for t in teams {
        for profile in ["sim", "real"] {
            let _ = writeln!(md, "## {t}, `{profile}`\n");
            let (concepts, concept_sep) = crate::learn::concept_columns();
            let _ = writeln!(
                md,
                "| model | seeds | win rate, mean (std) | intervened, mean (std) | McNemar p (Holm) |{concepts}\n|---|---|---|---|---|{concept_sep}"
            );
            let mut ordered: Vec<&Row> = rows
                .iter()
                .filter(|r| r.teams == t && r.profile == profile)
                .collect();
            ordered.sort_by_key(|r| variant_order(&r.variant));
            for r in ordered {
                let std = |s: f64| rate_spread(s, r.seeds.len());
                let iv = match (r.intervened_mean, r.intervened_std) {
                    (Some(m), Some(s)) => format!("{m:.3} ({})", std(s)),
                    _ => "-".into(),
                };
                let mc = r.mcnemar_p.map_or("-".into(), |p| {
                    let holm = tests
                        .iter()
                        .find(|c| {
                            c.teams == r.teams
                                && c.profile == r.profile
                                && c.what.starts_with(&format!("{} intervened", r.variant))
                        })
                        .map_or(f64::NAN, |c| c.holm_p_value);
                    format!("{} ({})", p_cell(p), p_cell(holm))
                });
                let _ = writeln!(
                    md,
                    "| {} | {} | {:.3} ({}) | {iv} | {mc} |{}",
                    r.variant,
                    r.seeds.len(),
                    r.win_rate_mean,
                    std(r.win_rate_std),
                    crate::learn::concept_cells(&r.concept_errors_mean),
                );
            }
            let _ = writeln!(md, "\n| test | p | Holm-adjusted p |\n|---|---|---|");
            for c in tests
                .iter()
                .filter(|c| c.teams == t && c.profile == profile)
            {
                let _ = writeln!(
                    md,
                    "| {} | {} | {} |",
                    c.what,
                    p_cell(c.p_value),
                    p_cell(c.holm_p_value)
                );
            }
            md.push('\n');
        }
    }
    let _ = writeln!(
        md,
        "Holm's correction runs over all {} tests of this table together.",
        tests.len()
    );
    std::fs::write(req.out.join("table1.md"), md)?;
    std::fs::write(
        req.out.join("table1.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "episodes": req.episodes,
            "seed": req.seed,
            "rows": rows,
            "tests": tests,
        }))?,
    )?;
    Ok(())
}

/// The pooled wins of a row's seeds.
fn pooled_wins(row: &Row) -> Vec<bool> {
    row.seeds
        .iter()
        .flat_map(|s| s.wins.iter().copied())
        .collect()
}

/// Table 3's concept ablations against the full hard model; returns the claims lines it can
/// decide ("dropping Orientation and Position hurts most").
fn write_concept_ablation(
    req: &StudyRequest,
    table: &[Row],
    ablations: &[Row],
) -> Result<Vec<String>> {
    let mut md = format!(
        "# Table 3 (concepts): hard models trained on concept subsets

Win rate, mean (std) over seeds, {} episodes per seed; Fisher's exact test of each ablation against the full hard model, seeds pooled (uncorrected).

| teams | profile | model | concepts | seeds | win rate, mean (std) | vs hard: p |
|---|---|---|---|---|---|---|
",
        req.episodes
    );
    let mut claims = Vec::new();
    let mut keys: Vec<(&str, &str)> = ablations
        .iter()
        .map(|r| (r.teams.as_str(), r.profile.as_str()))
        .collect();
    // One section per setup whatever order the rows come in (team size, then `sim` before `real`).
    keys.sort_by_key(|&(t, p)| (teams_order(t), t, p != "sim"));
    keys.dedup();
    if keys.is_empty() {
        md.push_str("\nNo concept-ablation runs yet (folders `<teams>/abl-rst/seed-<k>`, `abl-rtpo`, `abl-po`).\n");
    }
    for (teams, profile) in keys {
        let hard = table
            .iter()
            .find(|r| r.teams == teams && r.profile == profile && r.variant == "hard");
        if let Some(h) = hard {
            let _ = writeln!(
                md,
                "| {teams} | `{profile}` | hard | all five | {} | {:.3} ({}) | - |",
                h.seeds.len(),
                h.win_rate_mean,
                rate_spread(h.win_rate_std, h.seeds.len())
            );
        }
        let mut found = Vec::new();
        for (name, label) in CONCEPT_ABLATIONS {
            let Some(a) = ablations
                .iter()
                .find(|r| r.teams == teams && r.profile == profile && r.variant == name)
            else {
                continue;
            };
            let p = hard.map(|h| fisher_of(&pooled_wins(a), &pooled_wins(h)));
            let _ = writeln!(
                md,
                "| {teams} | `{profile}` | {name} | {label} | {} | {:.3} ({}) | {} |",
                a.seeds.len(),
                a.win_rate_mean,
                rate_spread(a.win_rate_std, a.seeds.len()),
                p.map_or("-".into(), p_cell)
            );
            found.push((name, label, a));
        }
        // The paper's concept ablations are in simulation only (Table 3's caption); the `real`
        // rows stay in the table, beyond the claim.
        if found.len() == CONCEPT_ABLATIONS.len() && profile == "sim" {
            // "Hurts most" is tested against the next lowest ablation, not against the full model:
            // R, S, T must be the lowest and significantly below the runner-up.
            let mut ranked: Vec<_> = found.iter().collect();
            ranked.sort_by(|a, b| a.2.win_rate_mean.total_cmp(&b.2.win_rate_mean));
            let (worst, next) = (ranked[0], ranked[1]);
            let p_next = fisher_of(&pooled_wins(worst.2), &pooled_wins(next.2));
            let verdict = match (worst.0 == "abl-rst", p_next < 0.05) {
                (true, true) => "reproduced",
                (true, false) => "lowest, but not significantly below the next lowest",
                (false, _) => "not reproduced",
            };
            let mut figures: Vec<String> = found
                .iter()
                .map(|f| format!("{} {:.3}", f.1, f.2.win_rate_mean))
                .collect();
            figures.push(format!(
                "lowest ({}) vs next lowest ({}): {}",
                worst.1,
                next.1,
                p_phrase("p", p_next)
            ));
            claims.push(format!(
                "| dropping Orientation and Position hurts most | {teams} `{profile}` | {} (R, S, T drops O and P; Fisher, seeds pooled) | {verdict} |",
                figures.join("; ")
            ));
        }
    }
    std::fs::write(req.out.join("table3-concepts.md"), md)?;
    Ok(claims)
}

/// The observation-frame ablation: world-frame runs against the egocentric ones.
fn write_frame_ablation(req: &StudyRequest, table: &[Row], ablations: &[Row]) -> Result<()> {
    let mut md = format!(
        "# Observation frame: egocentric against FortAttack's world frame

Win rate, mean (std) over seeds, {} episodes per seed; Fisher's exact test, seeds pooled (uncorrected).

| teams | profile | model | egocentric | world | p |
|---|---|---|---|---|---|
",
        req.episodes
    );
    let mut written = 0;
    for w in ablations {
        let Some((_, ego_name)) = FRAME_ABLATIONS.iter().find(|f| f.0 == w.variant) else {
            continue;
        };
        let Some(e) = table
            .iter()
            .find(|r| r.teams == w.teams && r.profile == w.profile && r.variant == *ego_name)
        else {
            continue;
        };
        let _ = writeln!(
            md,
            "| {} | `{}` | {ego_name} | {:.3} ({}), {} {} | {:.3} ({}), {} {} | {} |",
            w.teams,
            w.profile,
            e.win_rate_mean,
            rate_spread(e.win_rate_std, e.seeds.len()),
            e.seeds.len(),
            plural(e.seeds.len(), "seed"),
            w.win_rate_mean,
            rate_spread(w.win_rate_std, w.seeds.len()),
            w.seeds.len(),
            plural(w.seeds.len(), "seed"),
            p_cell(fisher_of(&pooled_wins(w), &pooled_wins(e)))
        );
        written += 1;
    }
    if written == 0 {
        md.push_str("\nNo observation-frame runs yet (folders `<teams>/hard-world/seed-<k>`, `base-world`, beside the egocentric `hard` and `base`).\n");
    }
    std::fs::write(req.out.join("frame.md"), md)?;
    Ok(())
}

/// The selection win rate of a run's best checkpoint (`best/eval.json`: `report.win_rate.rate`),
/// if it has one.
fn selection_score(run: &Run) -> Option<f64> {
    let text = std::fs::read_to_string(run.dir.join("best/eval.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v["report"]["win_rate"]["rate"].as_f64()
}

/// Seed family of the choice between a model's seeds (`--ship`, and the seeds Figure 4 and the
/// budget curves use): neither training's, the runs' own selection's (`SELECTION_SEED`), the
/// budget calibration's nor the evaluation's (`--seed`).
pub const SEED_CHOICE_SEED: u64 = 0x5eed_c401;

/// Scores of the seeds of `teams`/`variant` for the choice between them: each finished run's
/// checkpoint's plain win rate on `sim` over `episodes` episodes from [`SEED_CHOICE_SEED`]. The
/// selection episodes cannot decide it: they are 100, they picked each run's `best/` (so its
/// score there is its maximum), and several 2v2 seeds score 1.00 on them. A model with one seed
/// needs no choice and gets no score.
fn seed_choice(
    runs: &[Run],
    teams: &str,
    variant: &str,
    episodes: u64,
    device: &Device,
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
        let dir = crate::learn::resolve_checkpoint(&run.dir)?;
        let policy = load_policy(&dir, device)?;
        let spec = intervene_train::EvalSpec {
            game: GameConfig::profile("sim")?.with_frame(policy.config.observation_frame),
            teams: policy.config.teams(),
            strategy: StrategyChoice::Sampled,
            episodes,
            seed: SEED_CHOICE_SEED,
            oracle: Vec::new(),
            oracle_mode: OracleMode::Corrective,
            sampling: Sampling::Sample,
            budget: None,
        };
        let report = intervene_train::evaluate(&policy, &spec, device)?;
        scores.insert(run.seed, report.win_rate.rate);
    }
    Ok(scores)
}

/// The best seed of `teams`/`variant` by `score` (the lowest seed among equals, and when none has
/// a score).
fn best_run<'a>(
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

/// The seed choice ([`seed_choice`]) of each model, computed once on first asking and shared by
/// `--ship` and Figure 4, which both want the best seed.
struct SeedChoices<'a> {
    runs: &'a [Run],
    episodes: u64,
    device: &'a Device,
    scores: std::cell::RefCell<BTreeMap<(String, String), BTreeMap<u64, f64>>>,
}

impl<'a> SeedChoices<'a> {
    fn new(runs: &'a [Run], episodes: u64, device: &'a Device) -> Self {
        Self {
            runs,
            episodes,
            device,
            scores: Default::default(),
        }
    }

    /// The best seed of `teams`/`variant`, with every seed's score.
    fn chosen(&self, teams: &str, variant: &str) -> Result<Option<(&'a Run, BTreeMap<u64, f64>)>> {
        let key = (teams.to_string(), variant.to_string());
        let cached = self.scores.borrow().get(&key).cloned();
        let scores = match cached {
            Some(s) => s,
            None => {
                let s = seed_choice(self.runs, teams, variant, self.episodes, self.device)?;
                self.scores.borrow_mut().insert(key, s.clone());
                s
            }
        };
        Ok(
            best_run(self.runs, teams, variant, |r| scores.get(&r.seed).copied())
                .map(|r| (r, scores)),
        )
    }
}

/// Copies a run's checkpoint into `to` as a shipped model: `model.json` and `weights.bpk`, the
/// run's config as `train.json`, the evaluation that selected the checkpoint within its run as
/// `selection-eval.json`, and `provenance`.
fn ship_run(run: &Run, to: &Path, provenance: &serde_json::Value) -> Result<()> {
    let from = crate::learn::resolve_checkpoint(&run.dir)?;
    std::fs::create_dir_all(to).with_context(|| format!("creating {}", to.display()))?;
    for file in ["model.json", "weights.bpk"] {
        std::fs::copy(from.join(file), to.join(file)).with_context(|| {
            format!("copying {} to {}", from.join(file).display(), to.display())
        })?;
    }
    // One the run lacks is removed, not left stale from an earlier model.
    for (source, name) in [
        (run.dir.join("config.json"), "train.json"),
        (from.join("eval.json"), "selection-eval.json"),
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
fn ship_best(choices: &SeedChoices, dir: &Path) -> Result<Vec<String>> {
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
            "selection_win_rate": selection_score(run),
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

/// Figure 4 and the budget curves on the best seeds; returns the claims lines of Figure 4.
fn write_effects(req: &StudyRequest, choices: &SeedChoices) -> Result<Vec<String>> {
    let load =
        |teams: &str, variant: &str| -> Result<Option<(intervene_policy::ConceptPolicy, String)>> {
            let Some((run, _)) = choices.chosen(teams, variant)? else {
                return Ok(None);
            };
            let dir = crate::learn::resolve_checkpoint(&run.dir)?;
            let name = format!("{variant} {teams} seed {}", run.seed);
            Ok(Some((load_policy(&dir, &req.device)?, name)))
        };
    let hard2 = load("2v2", "hard")?;
    let hard3 = load("3v3", "hard")?;
    let soft2 = load("2v2", "soft")?;
    fn as_ref(
        m: &Option<(intervene_policy::ConceptPolicy, String)>,
    ) -> Option<(&intervene_policy::ConceptPolicy, String)> {
        m.as_ref().map(|(p, n)| (p, n.clone()))
    }
    let effects = crate::study_effects::figure4(
        as_ref(&hard2),
        as_ref(&hard3),
        &req.out,
        req.episodes,
        req.seed,
        &req.device,
    )?;
    let budget_models: Vec<_> = [as_ref(&hard2), as_ref(&soft2)]
        .into_iter()
        .flatten()
        .collect();
    if !budget_models.is_empty() {
        crate::study_effects::budget_curves(
            &budget_models,
            &req.out,
            req.episodes,
            req.seed,
            CALIBRATION_SEED,
            &req.device,
        )?;
    }
    Ok(effects.claims)
}

/// Seed of the budget curves' calibration episodes (neither training's, selection's nor the
/// evaluation's).
const CALIBRATION_SEED: u64 = 0xca11b;

/// The paper's claims against Table 1: reproduced, not significant, or not reproduced (`claims.md`,
/// whose text it returns).
fn write_claims(
    req: &StudyRequest,
    rows: &[Row],
    tests: &[Comparison],
    more: &[String],
) -> Result<String> {
    let find = |teams: &str, profile: &str, variant: &str| {
        rows.iter()
            .find(|r| r.teams == teams && r.profile == profile && r.variant == variant)
    };
    let holm_of = |teams: &str, profile: &str, what: &str| {
        tests
            .iter()
            .find(|c| c.teams == teams && c.profile == profile && c.what == what)
            .map(|c| c.holm_p_value)
    };
    let mut teams: Vec<&str> = rows.iter().map(|r| r.teams.as_str()).collect();
    teams.sort_by_key(|t| (teams_order(t), *t));
    teams.dedup();
    let mut md = format!(
        "# The paper's claims against these runs\n\nFrom `table1.md` ({} episodes per seed and arm). A comparison is *reproduced* when it goes the paper's way with a Holm-adjusted p below 0.05 (Fisher's exact test, seeds pooled), *not significant* when it goes that way without, and *not reproduced* when it goes the other way. The claims about the oracle's gain compare its per-episode gain (intervened minus plain win, on the same episodes, seeds pooled) between two setups or models with a two-sided z-test (uncorrected). Under the shift the paper saw the opposite of \"hard beats base\" (its plain concept models fell, the baseline held up: Sec. 5, Real-world), so `real` is tested that way round.\n\n| claim | setup | figures | verdict |\n|---|---|---|---|\n",
        req.episodes
    );
    // Which way the paper's results go: hard above base and soft in simulation; under the shift,
    // its plain concept models fall and the baseline holds up (Sec. 5, "Real-world": "the win
    // rates are drastically reduced for the concept policy models, but surprisingly not for the
    // baseline model"; Table 1 lines 10-12: hard 0.25, soft 0.10, base 0.35).
    let pairs: [(&str, &str, &[&str], bool); 3] = [
        ("hard beats base", "base", &["sim"], true),
        (
            "base holds up better than plain hard under the shift",
            "base",
            &["real"],
            false,
        ),
        ("hard beats soft", "soft", &["sim", "real"], true),
    ];
    for (claim, other, profiles, hard_above) in pairs {
        for t in &teams {
            for &profile in profiles {
                let (Some(h), Some(o)) = (find(t, profile, "hard"), find(t, profile, other)) else {
                    continue;
                };
                let p = holm_of(
                    t,
                    profile,
                    &format!("hard vs {other}, seeds pooled (Fisher)"),
                );
                let order = h.win_rate_mean.total_cmp(&o.win_rate_mean);
                let paper_way = if hard_above {
                    std::cmp::Ordering::Greater
                } else {
                    std::cmp::Ordering::Less
                };
                let significant = p.is_some_and(|p| p < 0.05);
                let verdict = if order == std::cmp::Ordering::Equal {
                    "not reproduced (equal)"
                } else if order == paper_way {
                    if significant {
                        "reproduced"
                    } else {
                        "not significant"
                    }
                } else if significant {
                    "not reproduced (significantly the other way)"
                } else {
                    "not reproduced (the other way, not significant)"
                };
                let _ = writeln!(
                    md,
                    "| {claim} | {t} `{profile}` | hard {:.3} ({} {}) vs {other} {:.3} ({} {}), {} | {verdict} |",
                    h.win_rate_mean,
                    h.seeds.len(),
                    plural(h.seeds.len(), "seed"),
                    o.win_rate_mean,
                    o.seeds.len(),
                    plural(o.seeds.len(), "seed"),
                    p.map_or("Holm p = -".into(), |p| p_phrase("Holm p", p)),
                );
            }
        }
    }
    for t in &teams {
        for profile in ["sim", "real"] {
            let (Some(h), Some(s)) = (find(t, profile, "hard"), find(t, profile, "soft")) else {
                continue;
            };
            if h.seeds.len() < 2 || s.seeds.len() < 2 {
                continue;
            }
            let verdict = if s.win_rate_std > h.win_rate_std {
                "reproduced (descriptive)"
            } else {
                "not reproduced (descriptive)"
            };
            let _ = writeln!(
                md,
                "| soft is less stable over seeds | {t} `{profile}` | std of held-out win rates over seeds: soft {:.3}, hard {:.3} | {verdict} |",
                s.win_rate_std, h.win_rate_std
            );
        }
    }
    // Intervention gain (intervened - plain, hard) by setup, and its per-episode values for the
    // test between setups.
    let gain_of = |t: &str, profile: &str, variant: &str| {
        find(t, profile, variant).and_then(|h| {
            h.intervened_mean
                .map(|m| (m - h.win_rate_mean, episode_gains(h), h.seeds.len()))
        })
    };
    let gain = |t: &str, profile: &str| gain_of(t, profile, "hard");
    let verdict_of = |more: bool, p: f64| match (more, p < 0.05) {
        (true, true) => "reproduced",
        (true, false) => "not significant",
        (false, true) => "not reproduced (significantly the other way)",
        (false, false) => "not reproduced (the other way, not significant)",
    };
    for t in &teams {
        if let (Some((sim, gs, n)), Some((real, gr, _))) = (gain(t, "sim"), gain(t, "real")) {
            let p = gain_difference_p(&gr, &gs);
            let _ = writeln!(
                md,
                "| intervention helps more under the shift | {t} | gain of the oracle (hard, {n} {}): `sim` {sim:+.3}, `real` {real:+.3}, {} | {} |",
                plural(n, "seed"),
                p_phrase("p", p),
                verdict_of(real > sim, p)
            );
        }
    }
    // Under the shift the paper's oracle lifted hard (0.25 -> 0.95) and not soft (0.10 -> 0.00),
    // whose residual carries the shifted features past any correction (appendix, Table 1 notes).
    for t in &teams {
        if let (Some((hard, gh, n)), Some((soft, gs, m))) =
            (gain(t, "real"), gain_of(t, "real", "soft"))
        {
            let p = gain_difference_p(&gh, &gs);
            let _ = writeln!(
                md,
                "| under the shift the oracle lifts hard more than soft | {t} `real` | gain of the oracle: hard {hard:+.3} ({n} {}), soft {soft:+.3} ({m} {}), {} | {} |",
                plural(n, "seed"),
                plural(m, "seed"),
                p_phrase("p", p),
                verdict_of(hard > soft, p)
            );
        }
    }
    if let Some((base_t, (base_g, base_e, base_n))) =
        teams.first().and_then(|t| gain(t, "sim").map(|g| (*t, g)))
    {
        for t in teams.iter().skip(1) {
            if let Some((g, e, n)) = gain(t, "sim") {
                let p = gain_difference_p(&e, &base_e);
                let _ = writeln!(
                    md,
                    "| intervention helps more in larger teams | {t} vs {base_t} `sim` | gain of the oracle (hard): {g:+.3} ({n} {}) vs {base_g:+.3} ({base_n} {}), {} | {} |",
                    plural(n, "seed"),
                    plural(base_n, "seed"),
                    p_phrase("p", p),
                    verdict_of(g > base_g, p)
                );
            }
        }
    }
    for line in more {
        let _ = writeln!(md, "{line}");
    }
    if !more.iter().any(|l| l.contains("Orientation and Position")) {
        md.push_str("\nNot tested by these runs yet: dropping Orientation and Position hurts most (needs every concept-ablation run of a setup).\n");
    }
    std::fs::write(req.out.join("claims.md"), &md)?;
    Ok(md)
}

/// The oracle's gain on each episode of a row (intervened win minus plain win: -1, 0 or 1), all
/// seeds' episodes in turn.
fn episode_gains(row: &Row) -> Vec<f64> {
    row.seeds
        .iter()
        .flat_map(|s| {
            s.intervened_wins
                .iter()
                .zip(&s.wins)
                .map(|(&i, &w)| f64::from(u8::from(i)) - f64::from(u8::from(w)))
        })
        .collect()
}

/// Two-sided p-value of a z-test that two sets of per-episode gains have the same mean (Welch's
/// standard error; the normal approximation, fine for hundreds of episodes or more). 1 when
/// there is no spread to test.
fn gain_difference_p(a: &[f64], b: &[f64]) -> f64 {
    if a.len() < 2 || b.len() < 2 {
        return 1.0;
    }
    let ((ma, sa), (mb, sb)) = (mean_std(a), mean_std(b));
    let se = (sa * sa / a.len() as f64 + sb * sb / b.len() as f64).sqrt();
    if se == 0.0 {
        return if ma == mb { 1.0 } else { 0.0 };
    }
    erfc(((ma - mb) / se).abs() / std::f64::consts::SQRT_2).min(1.0)
}

/// The complementary error function (Numerical Recipes' `erfcc`, relative error below 1.2e-7).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

/// A p value as a table cell: four decimals, or "< 0.0001" below what four decimals show.
pub(crate) fn p_cell(p: f64) -> String {
    if p < 1e-4 {
        "< 0.0001".into()
    } else {
        format!("{p:.4}")
    }
}

/// A p value in a sentence: "`name` = 0.0402", or "`name` < 0.0001".
pub(crate) fn p_phrase(name: &str, p: f64) -> String {
    if p < 1e-4 {
        format!("{name} < 0.0001")
    } else {
        format!("{name} = {p:.4}")
    }
}

/// `n` and `word`, plural when `n` is not 1.
fn plural(n: usize, word: &str) -> String {
    if n == 1 {
        word.to_string()
    } else {
        format!("{word}s")
    }
}

/// Environment steps in thousands: "1500k".
fn steps_k(x: f64) -> String {
    format!("{:.0}k", x / 1e3)
}

/// The steps a curve needed to reach a win rate, or that it never did.
fn steps_to(x: Option<f64>) -> String {
    x.map_or("not reached".into(), steps_k)
}

/// Learning curves over seeds, steps to 0.8 and the spread of final win rates; returns the claims
/// lines on sample efficiency (hard against base and soft, by the mean curve's steps to 0.8).
fn write_figure3(req: &StudyRequest, runs: &[Run]) -> Result<Vec<String>> {
    let mut md = String::from(
        "# Figure 3: learning over seeds\n\nThe evaluation win rate during training (each run's own evaluations, 100 episodes each by default), against environment steps. Steps to 0.8: the first evaluation at which the mean over seeds reaches 0.8, and per seed (mean (std) over the seeds that reach it). Final: the last evaluation's win rate, mean (std, min, max) over seeds.\n\n| teams | model | seeds | steps to 0.8 (mean curve) | steps to 0.8 per seed, mean (std) [reached] | final win rate, mean (std) [min, max] |\n|---|---|---|---|---|---|\n",
    );
    let mut by_teams: BTreeMap<&str, BTreeMap<&str, Vec<&Run>>> = BTreeMap::new();
    for r in runs {
        by_teams
            .entry(&r.teams)
            .or_default()
            .entry(&r.variant)
            .or_default()
            .push(r);
    }
    let mut claims = Vec::new();
    for (teams, variants) in by_teams {
        let mut series = Vec::new();
        // Per model: the mean curve's steps to 0.8 (None: not reached) and its seeds.
        let mut reach: BTreeMap<&str, (Option<f64>, usize)> = BTreeMap::new();
        let mut ordered: Vec<(&str, Vec<&Run>)> = variants.into_iter().collect();
        ordered.sort_by_key(|(v, _)| variant_order(v));
        for (variant, seeds) in ordered {
            // Each seed's evaluations as (env steps, win rate), by evaluation index.
            let mut curves: Vec<Vec<(f64, f64)>> = Vec::new();
            for run in &seeds {
                let path = run.dir.join("metrics.jsonl");
                if !path.exists() {
                    continue;
                }
                let lines = read_metrics(&path)?;
                let per_defender = teams
                    .parse::<intervene_sim::Teams>()
                    .map_or(1, |t| t.defenders) as f64;
                curves.push(
                    lines
                        .iter()
                        .filter_map(|l| {
                            let x = if l.metrics.env_steps > 0 {
                                l.metrics.env_steps as f64
                            } else {
                                l.metrics.global_step as f64 / per_defender
                            };
                            l.eval_win_rate.map(|w| (x, w))
                        })
                        .collect(),
                );
            }
            if curves.is_empty() {
                continue;
            }
            let len = curves.iter().map(Vec::len).min().unwrap_or(0);
            let mut points = Vec::new();
            let mut band = Vec::new();
            for i in 0..len {
                let x = curves.iter().map(|c| c[i].0).sum::<f64>() / curves.len() as f64;
                let ys: Vec<f64> = curves.iter().map(|c| c[i].1).collect();
                let mean = ys.iter().sum::<f64>() / ys.len() as f64;
                let lo = ys.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                points.push((x, mean));
                band.push((x, lo, hi));
            }
            let to_08 = points.iter().find(|p| p.1 >= 0.8).map(|p| p.0);
            let per_seed: Vec<f64> = curves
                .iter()
                .filter_map(|c| c.iter().find(|p| p.1 >= 0.8).map(|p| p.0))
                .collect();
            let (ps_mean, ps_std) = mean_std(&per_seed);
            let finals: Vec<f64> = curves
                .iter()
                .filter_map(|c| c.last().map(|p| p.1))
                .collect();
            let (f_mean, f_std) = mean_std(&finals);
            let f_min = finals.iter().copied().fold(f64::INFINITY, f64::min);
            let f_max = finals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            reach.insert(variant, (to_08, curves.len()));
            let _ = writeln!(
                md,
                "| {teams} | {variant} | {} | {} | {} [{} of {}] | {f_mean:.3} ({}) [{f_min:.2}, {f_max:.2}] |",
                curves.len(),
                steps_to(to_08),
                if per_seed.is_empty() {
                    "-".into()
                } else {
                    format!(
                        "{} ({})",
                        steps_k(ps_mean),
                        spread(ps_std, per_seed.len(), steps_k)
                    )
                },
                per_seed.len(),
                curves.len(),
                rate_spread(f_std, finals.len()),
            );
            series.push(Series {
                name: format!(
                    "{variant} ({} {})",
                    curves.len(),
                    plural(curves.len(), "seed")
                ),
                points,
                band,
            });
        }
        for other in ["base", "soft"] {
            let (Some(&(hard, n)), Some(&(theirs, m))) = (reach.get("hard"), reach.get(other))
            else {
                continue;
            };
            let verdict = match (hard, theirs) {
                (Some(h), Some(o)) if h < o => "reproduced (descriptive)",
                (Some(_), None) => "reproduced (descriptive)",
                (None, None) => "neither reaches 0.8",
                _ => "not reproduced (descriptive)",
            };
            claims.push(format!(
                "| hard learns faster than {other} | {teams} `sim` | environment steps until the mean evaluation curve reaches 0.8: hard {} ({n} {}), {other} {} ({m} {}) | {verdict} |",
                steps_to(hard),
                plural(n, "seed"),
                steps_to(theirs),
                plural(m, "seed"),
            ));
        }
        if series.is_empty() {
            continue;
        }
        let chart = Chart {
            title: format!("{teams}: evaluation win rate during training"),
            x_label: "environment steps".into(),
            y_label: "defender win rate (mean, band: min to max over seeds)".into(),
            series,
            y_range: Some((0.0, 1.0)),
        };
        write_figure(&req.out.join(format!("fig3-{teams}")), &[chart], 1)?;
    }
    std::fs::write(req.out.join("fig3.md"), md)?;
    Ok(claims)
}

/// The oracle subsets of the paper's intervention ablation between none and all, as labels and
/// concepts (none and all are Table 1's plain and intervened arms).
fn intervention_subsets() -> Vec<(&'static str, Vec<Concept>)> {
    use Concept::*;
    vec![
        ("R, S, T", vec![Range, Strategy, Target]),
        ("R, T, P, O", vec![Range, Target, Position, Orientation]),
        ("P, O", vec![Position, Orientation]),
    ]
}

/// Table 3's intervention ablation on every hard run; the columns none and all are Table 1's
/// plain and intervened arms of the same runs and episodes, not evaluated again.
fn write_intervention_ablation(req: &StudyRequest, rows: &[Row], runs: &[Run]) -> Result<()> {
    let subsets = intervention_subsets();
    let labels: Vec<&str> = std::iter::once("none")
        .chain(subsets.iter().map(|s| s.0))
        .chain(std::iter::once("all"))
        .collect();
    let mut md = format!(
        "# Table 3 (interventions): the hard model with the corrective oracle on concept subsets\n\nWin rate, mean (std) over seeds; {} episodes per seed and arm, episode seeds from {}.\n\n| teams | profile | seeds | {} |\n|---|---|---|{}\n",
        req.episodes,
        req.seed,
        labels.join(" | "),
        "---|".repeat(labels.len())
    );
    let mut by_teams: BTreeMap<&str, Vec<&Run>> = BTreeMap::new();
    for r in runs.iter().filter(|r| r.variant == "hard") {
        by_teams.entry(&r.teams).or_default().push(r);
    }
    for (teams, seeds) in by_teams {
        for profile in ["sim", "real"] {
            let Some(row) = rows
                .iter()
                .find(|r| r.teams == teams && r.profile == profile && r.variant == "hard")
            else {
                continue;
            };
            let game = GameConfig::profile(profile)?;
            let mut rates: Vec<Vec<f64>> = vec![row.seeds.iter().map(|s| s.win_rate).collect()];
            rates.extend(std::iter::repeat_with(Vec::new).take(subsets.len()));
            for run in &seeds {
                let dir = crate::learn::resolve_checkpoint(&run.dir)?;
                let policy = load_policy(&dir, &req.device)?;
                for (i, (_, concepts)) in subsets.iter().enumerate() {
                    let spec = eval_spec(req, &game, &policy.config, concepts.clone());
                    rates[i + 1].push(evaluate(&policy, &spec, &req.device)?.win_rate.rate);
                }
            }
            rates.push(
                row.seeds
                    .iter()
                    .filter_map(|s| s.intervened_win_rate)
                    .collect(),
            );
            let cells: Vec<String> = rates
                .iter()
                .map(|r| {
                    let (m, s) = mean_std(r);
                    format!("{m:.3} ({})", rate_spread(s, r.len()))
                })
                .collect();
            let _ = writeln!(
                md,
                "| {teams} | `{profile}` | {} | {} |",
                seeds.len(),
                cells.join(" | ")
            );
        }
    }
    std::fs::write(req.out.join("table3-interventions.md"), md)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_study_section_is_found_by_its_marker_lines_only() {
        let p = Path::new("README.md");
        let text = format!("quoted: `{README_BEGIN}` and `{README_END}`\n\n{README_BEGIN}\nold\n{README_END}\nafter\n");
        let (begin, end) = marked_section(&text, p).unwrap();
        assert_eq!(&text[begin..end], format!("{README_BEGIN}\nold\n"));
        let err = marked_section("no markers\n", p).unwrap_err().to_string();
        assert!(err.contains("has no study section"), "{err}");
        let err = marked_section(&format!("{README_END}\n{README_BEGIN}\n"), p).unwrap_err();
        assert!(err.to_string().contains("after the line"), "{err}");
    }

    #[test]
    fn p_values_below_four_decimals_read_as_below_them() {
        assert_eq!(p_cell(0.0402), "0.0402");
        assert_eq!(p_cell(3e-9), "< 0.0001");
        assert_eq!(p_phrase("Holm p", 0.0009), "Holm p = 0.0009");
        assert_eq!(p_phrase("p", 0.0), "p < 0.0001");
    }

    #[test]
    fn the_gain_test_tells_a_real_difference_from_noise() {
        // erfc against known values.
        for (x, want) in [
            (0.0, 1.0),
            (1.0, 0.157_299_207),
            (1.959_964 / std::f64::consts::SQRT_2, 0.05),
        ] {
            assert!((erfc(x) - want).abs() < 1e-6, "erfc({x}) = {}", erfc(x));
        }
        assert!((erfc(-1.0) - (2.0 - 0.157_299_207)).abs() < 1e-6);
        // Gains of 0.8 against 0.01 on 1000 episodes each: certain; equal sets: p = 1.
        let gains = |n: usize, ones: usize| -> Vec<f64> {
            (0..n).map(|i| if i < ones { 1.0 } else { 0.0 }).collect()
        };
        assert!(gain_difference_p(&gains(1000, 800), &gains(1000, 10)) < 1e-12);
        assert!((gain_difference_p(&gains(1000, 100), &gains(1000, 100)) - 1.0).abs() < 1e-9);
        // 0.10 against 0.08 on 1000 each: z = 1.57, p = 0.12.
        let p = gain_difference_p(&gains(1000, 100), &gains(1000, 80));
        assert!((p - 0.1165).abs() < 0.002, "{p}");
        assert_eq!(gain_difference_p(&[1.0], &gains(10, 5)), 1.0);
    }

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
            best_run(&runs, "2v2", "hard", selection_score)
                .unwrap()
                .seed,
            2
        );
        assert!(best_run(&runs, "3v3", "hard", selection_score).is_none());
        assert_eq!(best_run(&runs, "2v2", "hard", |_| None).unwrap().seed, 1);
        std::fs::write(root.join("2v2/hard/seed-3/done"), "").unwrap();
        let runs = discover(&root).unwrap().runs;
        assert_eq!(
            best_run(&runs, "2v2", "hard", selection_score)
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
