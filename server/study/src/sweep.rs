//! `intervene eval --severity 0,0.5,1,1.5,2`: the severity sweep (game.md section 11, paper
//! Section 6). For each checkpoint and each severity of the shifted game (the `sim` rules at that
//! `reality.severity`), the plain win rate and the win rate with the oracle on all of the model's
//! concepts, with 95% Wilson intervals, McNemar's exact test between the two arms (the same
//! episodes), and the plain run's concept errors; written as a Markdown table, JSON and a plot of
//! win rate against severity (SVG and PNG, through `intervene_train::plot`). The evaluations run on every core, in a fixed order of
//! results, so the output depends only on the arguments.

use anyhow::{bail, Context, Result};
use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressStyle};
use intervene_plot::{write_figure, Chart, Series};
use intervene_policy::agent::Sampling;
use intervene_policy::{load_policy, ConceptPolicy};
use intervene_sim::config::MAX_SEVERITY;
use intervene_sim::{Concept, GameConfig, OracleMode, StrategyChoice, Teams};
use intervene_stats::{paired_arms, Proportion};
use intervene_train::{evaluate, EvalReport, EvalSpec};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Most checkpoints one sweep takes (hard, soft and base of one team size, and a few more).
pub const MAX_SWEEP_CHECKPOINTS: usize = 6;

/// What a severity sweep was asked.
pub struct SweepRequest {
    /// Checkpoint or run folders.
    pub checkpoints: Vec<PathBuf>,
    /// Severities, in the order given (each validated, see [`parse_severities`]).
    pub severities: Vec<f32>,
    /// Attackers.
    pub strategy: StrategyChoice,
    /// Episodes per cell (model, severity, arm).
    pub episodes: u64,
    /// Seed of the episode seeds (the same for every cell).
    pub seed: u64,
    /// How the oracle intervenes in the intervened arm.
    pub oracle_mode: OracleMode,
    /// Greedy instead of sampled actions.
    pub greedy: bool,
    /// Write the results as JSON here.
    pub json: Option<PathBuf>,
    /// Write the Markdown table here too.
    pub markdown: Option<PathBuf>,
    /// Write the plot here (SVG, and a PNG beside it).
    pub plot: Option<PathBuf>,
    /// Compute device.
    pub device: Device,
}

/// Parses `--severity`: comma-separated numbers, each a valid `reality.severity` (finite, in
/// [0, [`MAX_SEVERITY`]]); the error names the field and the value.
pub fn parse_severities(text: &str) -> Result<Vec<f32>> {
    let mut out = Vec::new();
    for part in text.split(',').map(str::trim) {
        let s: f32 = part.parse().map_err(|_| {
            anyhow::anyhow!(
                "invalid --severity `{part}`: field `reality.severity` must be a number in [0, {MAX_SEVERITY}]"
            )
        })?;
        GameConfig::sim()
            .with_severity(s)
            .validate()
            .map_err(|e| anyhow::anyhow!("invalid --severity `{part}`: {e}"))?;
        out.push(s);
    }
    Ok(out)
}

/// One model's place in the sweep.
pub struct SweepModel {
    pub checkpoint: String,
    pub label: String,
    pub teams: Teams,
    pub policy: ConceptPolicy,
}

/// One evaluation to run: a model at a severity, plain or with the oracle.
#[derive(Clone, Copy)]
pub struct Job {
    pub model: usize,
    pub severity: usize,
    pub intervened: bool,
}

#[derive(Serialize)]
pub struct SweepPoint {
    pub severity: f32,
    pub profile: String,
    pub plain: EvalReport,
    pub intervened: Option<EvalReport>,
    /// McNemar's exact test, plain against intervened on the same episodes.
    pub mcnemar_p_value: Option<f64>,
}

#[derive(Serialize)]
pub struct ModelSweep {
    pub checkpoint: String,
    pub model: String,
    pub concepts: Vec<Concept>,
    pub points: Vec<SweepPoint>,
}

#[derive(Serialize)]
pub struct SweepOutput {
    /// What each severity means.
    pub rules: &'static str,
    pub strategy: String,
    pub episodes: u64,
    pub seed: u64,
    pub sampling: &'static str,
    pub oracle_mode: OracleMode,
    pub severities: Vec<f32>,
    pub models: Vec<ModelSweep>,
}

/// Runs the sweep and writes its outputs.
pub fn sweep(req: SweepRequest) -> Result<()> {
    if req.checkpoints.len() > MAX_SWEEP_CHECKPOINTS {
        bail!(
            "a severity sweep takes at most {MAX_SWEEP_CHECKPOINTS} checkpoints (got {})",
            req.checkpoints.len()
        );
    }
    if req.severities.is_empty() {
        bail!("invalid --severity: field `reality.severity`: give at least one severity");
    }
    let mut models = Vec::new();
    for path in &req.checkpoints {
        let dir = intervene_train::RunDir::new(path).policy_dir()?;
        let policy =
            load_policy(&dir, &req.device).with_context(|| format!("loading {}", dir.display()))?;
        let teams = policy.config.teams();
        models.push(SweepModel {
            checkpoint: dir.display().to_string(),
            label: crate::format::model_label(&policy.config, teams),
            teams,
            policy,
        });
    }
    let jobs: Vec<Job> = (0..models.len())
        .flat_map(|m| {
            let has_concepts = !models[m].policy.config.concepts.is_empty();
            (0..req.severities.len()).flat_map(move |s| {
                [false, true]
                    .into_iter()
                    .filter(move |&iv| !iv || has_concepts)
                    .map(move |intervened| Job {
                        model: m,
                        severity: s,
                        intervened,
                    })
            })
        })
        .collect();
    let reports = run_jobs(&req, &models, &jobs)?;

    let mut out = SweepOutput {
        rules: "the sim rules at reality.severity S: 0 = sim, 1 = real, 2 = twice real's shift (game.md section 11)",
        strategy: req.strategy.to_string(),
        episodes: req.episodes,
        seed: req.seed,
        sampling: if req.greedy { "greedy" } else { "sample" },
        oracle_mode: req.oracle_mode,
        severities: req.severities.clone(),
        models: Vec::new(),
    };
    let mut reports = jobs.iter().zip(reports).peekable();
    for (m, model) in models.iter().enumerate() {
        let mut points = Vec::new();
        for (s, &severity) in req.severities.iter().enumerate() {
            let mut plain = None;
            let mut intervened = None;
            while let Some((job, _)) = reports.peek() {
                if job.model != m || job.severity != s {
                    break;
                }
                let (job, report) = reports.next().expect("peeked");
                if job.intervened {
                    intervened = Some(report);
                } else {
                    plain = Some(report);
                }
            }
            let plain = plain.expect("every cell has a plain run");
            let mcnemar_p_value = intervened
                .as_ref()
                .map(|iv: &EvalReport| paired_arms(&plain.wins, &iv.wins).mcnemar_p);
            points.push(SweepPoint {
                severity,
                profile: GameConfig::sim().with_severity(severity).profile,
                plain,
                intervened,
                mcnemar_p_value,
            });
        }
        out.models.push(ModelSweep {
            checkpoint: model.checkpoint.clone(),
            model: model.label.clone(),
            concepts: model.policy.config.concepts.clone(),
            points,
        });
    }

    let md = markdown(&out);
    print!("{md}");
    if let Some(p) = &req.markdown {
        std::fs::write(p, &md).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = &req.json {
        std::fs::write(p, serde_json::to_string_pretty(&out)? + "\n")
            .with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = &req.plot {
        write_figure(&p.with_extension(""), &[sweep_chart(&out)], 1)?;
    }
    Ok(())
}

/// Runs every job on a pool of one thread per core; the reports come back in job order.
fn run_jobs(req: &SweepRequest, models: &[SweepModel], jobs: &[Job]) -> Result<Vec<EvalReport>> {
    let bar = ProgressBar::new(jobs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} evaluations  eta {eta}  {msg}")
            .expect("valid template"),
    );
    let spec = |job: &Job| EvalSpec {
        strategy: req.strategy,
        oracle: if job.intervened {
            models[job.model].policy.config.concepts.clone()
        } else {
            Vec::new()
        },
        oracle_mode: req.oracle_mode,
        sampling: if req.greedy {
            Sampling::Greedy
        } else {
            Sampling::Sample
        },
        ..EvalSpec::new(
            GameConfig::sim().with_severity(req.severities[job.severity]),
            models[job.model].teams,
            req.episodes,
            req.seed,
        )
    };
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(jobs.len())
        .max(1);
    let next = AtomicUsize::new(0);
    let mut done: Vec<(usize, Result<EvalReport>)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::SeqCst);
                        let Some(job) = jobs.get(i) else { break };
                        let model = &models[job.model];
                        let report =
                            evaluate(&model.policy, &spec(job), &req.device).with_context(|| {
                                format!(
                                    "evaluating {} at severity {}",
                                    model.label, req.severities[job.severity]
                                )
                            });
                        bar.set_message(format!(
                            "{} at severity {}{}",
                            model.label,
                            req.severities[job.severity],
                            if job.intervened { ", oracle" } else { "" }
                        ));
                        bar.inc(1);
                        mine.push((i, report));
                    }
                    mine
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|w| w.join().expect("an evaluation thread panicked"))
            .collect()
    });
    bar.finish_and_clear();
    done.sort_by_key(|(i, _)| *i);
    done.into_iter().map(|(_, r)| r).collect()
}

fn interval(p: &Proportion) -> String {
    format!("{:.3} [{:.3}, {:.3}]", p.rate, p.low, p.high)
}

fn markdown(out: &SweepOutput) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Severity sweep: the `sim` rules at each severity (0 = `sim`, 1 = `real`, 2 = twice `real`'s shift; game.md section 11), \
         {} episodes per cell, episode seeds from {}, attackers {}, {} actions; intervened: the oracle on all of the model's concepts, {} \
         ({}).\n",
        out.episodes,
        out.seed,
        out.strategy,
        if out.sampling == "greedy" { "greedy" } else { "sampled" },
        out.oracle_mode,
        match out.oracle_mode {
            OracleMode::Corrective => "mispredicted groups set to the truth, the paper's protocol",
            OracleMode::Overwrite => "every group set to the truth at every step",
        }
    );
    let (concepts, concept_sep) = crate::format::concept_columns();
    let _ = writeln!(
        s,
        "| model | severity | profile | plain win rate [95% CI] | intervened win rate [95% CI] | groups corrected | McNemar p |{concepts}\n|---|---|---|---|---|---|---|{concept_sep}"
    );
    for m in &out.models {
        for p in &m.points {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} |{}",
                m.model,
                p.severity,
                p.profile,
                interval(&p.plain.win_rate),
                p.intervened
                    .as_ref()
                    .map_or("-".into(), |r| interval(&r.win_rate)),
                p.intervened
                    .as_ref()
                    .map_or("-".into(), |r| format!("{:.3}", r.oracle_rate)),
                p.mcnemar_p_value.map_or("-".into(), |v| format!("{v:.4}")),
                crate::format::concept_cells(&p.plain.concept_errors),
            );
        }
    }
    s.push_str(
        "\nIntervals: 95% Wilson. Groups corrected: the fraction of the oracle's concept groups it replaced, over defender steps. \
         McNemar p: exact test of plain against intervened on the same episodes. \
         Concept errors are of the plain run's predictions: 1 - accuracy for Range, Strategy, Target; mean squared error for Orientation (radians squared) and Position (scaled units squared).\n",
    );
    s
}

/// Win rate against severity as a figure (`plot::write_figure`: SVG and PNG, ticks, grid,
/// legend, units): one line per model and arm (plain, and oracle-intervened), each with its 95%
/// Wilson interval as a band.
fn sweep_chart(out: &SweepOutput) -> Chart {
    let mut series = Vec::new();
    for model in &out.models {
        for intervened in [false, true] {
            let points: Vec<(f64, &Proportion)> = model
                .points
                .iter()
                .filter_map(|p| {
                    let r = if intervened {
                        p.intervened.as_ref()?
                    } else {
                        &p.plain
                    };
                    Some((p.severity as f64, &r.win_rate))
                })
                .collect();
            if points.is_empty() {
                continue;
            }
            series.push(Series {
                name: if intervened {
                    format!("{} intervened (oracle, {})", model.model, out.oracle_mode)
                } else {
                    format!("{} plain", model.model)
                },
                points: points.iter().map(|(x, p)| (*x, p.rate)).collect(),
                band: points.iter().map(|(x, p)| (*x, p.low, p.high)).collect(),
            });
        }
    }
    Chart {
        title: format!(
            "Defender win rate against severity ({} episodes per point; bands: 95% Wilson)",
            out.episodes
        ),
        x_label: "severity (dimensionless: 0 = sim, 1 = real, 2 = twice real's shift)".into(),
        y_label: "win rate (fraction of episodes won by the defenders)".into(),
        series,
        y_range: Some((0.0, 1.0)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn severities_are_parsed_and_checked_naming_the_field() {
        assert_eq!(
            parse_severities("0, 0.5,1,1.5,2").unwrap(),
            vec![0.0, 0.5, 1.0, 1.5, 2.0]
        );
        for bad in ["3", "-1", "NaN", "inf", "high", "0,,1", ""] {
            let e = parse_severities(bad).unwrap_err().to_string();
            assert!(e.contains("reality.severity"), "{bad}: {e}");
        }
    }
}
