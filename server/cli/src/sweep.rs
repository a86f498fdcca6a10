//! `intervene eval --severity 0,0.5,1,1.5,2`: the severity sweep (game.md section 11, paper
//! Section 6). For each checkpoint and each severity of the shifted game (the `sim` rules at that
//! `reality.severity`), the plain win rate and the win rate with the oracle on all of the model's
//! concepts, with 95% Wilson intervals, McNemar's exact test between the two arms (the same
//! episodes), and the plain run's concept errors; written as a Markdown table, JSON and an SVG
//! plot of win rate against severity. The evaluations run on every core, in a fixed order of
//! results, so the output depends only on the arguments.

use anyhow::{bail, Context, Result};
use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressStyle};
use intervene_policy::agent::Sampling;
use intervene_policy::{load_policy, ConceptPolicy};
use intervene_sim::config::MAX_SEVERITY;
use intervene_sim::stats::{mcnemar_paired, Proportion};
use intervene_sim::{Concept, GameConfig, OracleMode, StrategyChoice, Teams};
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
    /// Write the plot (SVG) here.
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
struct SweepModel {
    checkpoint: String,
    label: String,
    teams: Teams,
    policy: ConceptPolicy,
}

/// One evaluation to run: a model at a severity, plain or with the oracle.
#[derive(Clone, Copy)]
struct Job {
    model: usize,
    severity: usize,
    intervened: bool,
}

#[derive(Serialize)]
struct SweepPoint {
    severity: f32,
    profile: String,
    plain: EvalReport,
    intervened: Option<EvalReport>,
    /// McNemar's exact test, plain against intervened on the same episodes.
    mcnemar_p_value: Option<f64>,
}

#[derive(Serialize)]
struct ModelSweep {
    checkpoint: String,
    model: String,
    concepts: Vec<Concept>,
    points: Vec<SweepPoint>,
}

#[derive(Serialize)]
struct SweepOutput {
    /// What each severity means.
    rules: &'static str,
    strategy: String,
    episodes: u64,
    seed: u64,
    sampling: &'static str,
    oracle_mode: OracleMode,
    severities: Vec<f32>,
    models: Vec<ModelSweep>,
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
        let dir = crate::learn::resolve_checkpoint(path)?;
        let policy =
            load_policy(&dir, &req.device).with_context(|| format!("loading {}", dir.display()))?;
        let teams = policy.config.teams();
        models.push(SweepModel {
            checkpoint: dir.display().to_string(),
            label: crate::learn::model_label(&policy.config, teams),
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
                .map(|iv: &EvalReport| mcnemar_paired(&plain.wins, &iv.wins));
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
        std::fs::write(p, plot_svg(&out)).with_context(|| format!("writing {}", p.display()))?;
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
        game: GameConfig::sim().with_severity(req.severities[job.severity]),
        teams: models[job.model].teams,
        strategy: req.strategy,
        episodes: req.episodes,
        seed: req.seed,
        oracle: if job.intervened {
            models[job.model].policy.config.concepts.clone()
        } else {
            Vec::new()
        },
        oracle_mode: req.oracle_mode,
        budget: None,
        sampling: if req.greedy {
            Sampling::Greedy
        } else {
            Sampling::Sample
        },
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
    let (concepts, concept_sep) = crate::learn::concept_columns();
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
                crate::learn::concept_cells(&p.plain.concept_errors),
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

/// Escapes text for SVG.
fn xml(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A tick step of 1, 2, 2.5 or 5 times a power of ten giving about `target` ticks over `span`.
fn tick_step(span: f64, target: f64) -> f64 {
    let raw = (span / target).max(1e-9);
    let pow = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 2.5, 5.0, 10.0]
        .into_iter()
        .map(|m| m * pow)
        .find(|&s| s >= raw)
        .unwrap_or(10.0 * pow)
}

const PALETTE: [&str; 6] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b",
];

/// Win rate against severity: one colour per model, solid for the plain policy and dashed for the
/// oracle-intervened one, 95% Wilson intervals as error bars, with ticks, grid, legend and labels.
fn plot_svg(out: &SweepOutput) -> String {
    let (w, h) = (940.0, 480.0);
    let (left, right, top, bottom) = (70.0, 330.0, 46.0, 62.0);
    let (pw, ph) = (w - left - right, h - top - bottom);
    let lo = out.severities.iter().copied().fold(f32::INFINITY, f32::min) as f64;
    let hi = out
        .severities
        .iter()
        .copied()
        .fold(f32::NEG_INFINITY, f32::max) as f64;
    let (x0, x1) = if hi - lo < 1e-9 {
        (lo - 0.5, hi + 0.5)
    } else {
        let pad = 0.04 * (hi - lo);
        (lo - pad, hi + pad)
    };
    let sx = |x: f64| left + (x - x0) / (x1 - x0) * pw;
    let sy = |y: f64| top + ph - y * ph;
    let mut svg = String::new();
    let _ = write!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    svg.push_str(r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = write!(
        svg,
        r#"<text x="{}" y="22" font-size="15" font-weight="bold">Defender win rate against severity ({} episodes per point)</text>"#,
        left, out.episodes
    );
    // Grid and ticks.
    for k in 0..=10 {
        let y = k as f64 / 10.0;
        let _ = write!(
            svg,
            r##"<line x1="{left}" x2="{}" y1="{:.1}" y2="{:.1}" stroke="#e3e3e3"/>"##,
            left + pw,
            sy(y),
            sy(y)
        );
        let _ = write!(
            svg,
            r#"<text x="{}" y="{:.1}" text-anchor="end">{y:.1}</text>"#,
            left - 6.0,
            sy(y) + 4.0
        );
    }
    let step = tick_step(x1 - x0, 6.0);
    let mut t = (x0 / step).ceil() * step;
    while t <= x1 + 1e-9 {
        let x = sx(t);
        let _ = write!(
            svg,
            r##"<line x1="{x:.1}" x2="{x:.1}" y1="{top}" y2="{}" stroke="#e3e3e3"/>"##,
            top + ph
        );
        let _ = write!(
            svg,
            r##"<line x1="{x:.1}" x2="{x:.1}" y1="{}" y2="{}" stroke="#333"/>"##,
            top + ph,
            top + ph + 5.0
        );
        let shown = if t.abs() < 1e-9 { 0.0 } else { t }; // no "-0"
        let label = if (shown - shown.round()).abs() < 1e-9 {
            format!("{shown:.0}")
        } else {
            format!("{}", (shown * 100.0).round() / 100.0)
        };
        let _ = write!(
            svg,
            r#"<text x="{x:.1}" y="{}" text-anchor="middle">{label}</text>"#,
            top + ph + 18.0
        );
        t += step;
    }
    let _ = write!(
        svg,
        r##"<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="none" stroke="#333"/>"##
    );
    let _ = write!(
        svg,
        r#"<text x="{}" y="{}" text-anchor="middle">severity (dimensionless: 0 = sim, 1 = real, 2 = twice real's shift)</text>"#,
        left + pw / 2.0,
        h - 18.0
    );
    let _ = write!(
        svg,
        r#"<text transform="translate(18 {}) rotate(-90)" text-anchor="middle">win rate (fraction of episodes won by the defenders)</text>"#,
        top + ph / 2.0
    );
    // Series: plain solid with dots, intervened dashed with squares, each with 95% bars.
    let mut legend = Vec::new();
    let n_series: usize = out
        .models
        .iter()
        .map(|m| 1 + m.points.iter().any(|p| p.intervened.is_some()) as usize)
        .sum();
    for (m, model) in out.models.iter().enumerate() {
        let colour = PALETTE[m % PALETTE.len()];
        let arms: [(&str, bool); 2] = [("plain", false), ("intervened", true)];
        for (arm, intervened) in arms {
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
            // Side by side at each severity, so that the bars do not hide each other.
            let nudge = (legend.len() as f64 - (n_series as f64 - 1.0) / 2.0) * 3.0;
            let dash = if intervened {
                r#" stroke-dasharray="7 4""#
            } else {
                ""
            };
            let line: Vec<String> = points
                .iter()
                .map(|(x, p)| format!("{:.1},{:.1}", sx(*x) + nudge, sy(p.rate)))
                .collect();
            let _ = write!(
                svg,
                r#"<polyline fill="none" stroke="{colour}" stroke-width="2"{dash} points="{}"/>"#,
                line.join(" ")
            );
            for (x, p) in &points {
                let cx = sx(*x) + nudge;
                let _ = write!(
                    svg,
                    r#"<path d="M{cx:.1} {:.1}V{:.1}M{:.1} {:.1}h6M{:.1} {:.1}h6" stroke="{colour}" stroke-width="1.2" fill="none"/>"#,
                    sy(p.low),
                    sy(p.high),
                    cx - 3.0,
                    sy(p.low),
                    cx - 3.0,
                    sy(p.high)
                );
                if intervened {
                    let _ = write!(
                        svg,
                        r#"<rect x="{:.1}" y="{:.1}" width="7" height="7" fill="white" stroke="{colour}" stroke-width="1.5"/>"#,
                        cx - 3.5,
                        sy(p.rate) - 3.5
                    );
                } else {
                    let _ = write!(
                        svg,
                        r#"<circle cx="{cx:.1}" cy="{:.1}" r="3.5" fill="{colour}"/>"#,
                        sy(p.rate)
                    );
                }
            }
            let name = if intervened {
                format!("{} {arm} (oracle, {})", model.model, out.oracle_mode)
            } else {
                format!("{} {arm}", model.model)
            };
            legend.push((colour, intervened, name));
        }
    }
    let lx = left + pw + 18.0;
    let _ = write!(
        svg,
        r#"<text x="{lx}" y="{}" font-weight="bold">legend</text>"#,
        top + 8.0
    );
    for (k, (colour, intervened, name)) in legend.iter().enumerate() {
        let y = top + 28.0 + 20.0 * k as f64;
        let dash = if *intervened {
            r#" stroke-dasharray="7 4""#
        } else {
            ""
        };
        let _ = write!(
            svg,
            r#"<line x1="{lx}" x2="{}" y1="{y}" y2="{y}" stroke="{colour}" stroke-width="2"{dash}/>"#,
            lx + 28.0
        );
        let _ = write!(
            svg,
            r#"<text x="{}" y="{}">{}</text>"#,
            lx + 34.0,
            y + 4.0,
            xml(name)
        );
    }
    let _ = write!(
        svg,
        r##"<text x="{lx}" y="{}" fill="#555">bars: 95% Wilson intervals</text>"##,
        top + 28.0 + 20.0 * legend.len() as f64 + 8.0
    );
    svg.push_str("</svg>\n");
    svg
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

    #[test]
    fn tick_steps_are_round() {
        for (span, step) in [(2.0, 0.5), (1.0, 0.2), (0.5, 0.1), (2.08, 0.5)] {
            assert!((tick_step(span, 6.0) - step).abs() < 1e-12, "{span}");
        }
    }
}
