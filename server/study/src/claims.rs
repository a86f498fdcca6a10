//! `claims.md` and `claims.json`: the paper's claims, built from the study's per-seed figures and
//! tested with the training seed as the unit ([`crate::verdict`]), with Holm's correction over the
//! claims and nothing else.
//!
//! Which way the paper's results go: hard above base and soft in simulation; under the shift its
//! plain concept models fall and the baseline holds up (Sec. 5, "Real-world"; Table 1 lines
//! 10-12: hard 0.25, soft 0.10, base 0.35); the oracle lifts hard more under the shift, and more
//! than soft there; more in larger teams; hard learns faster; soft is less stable over seeds;
//! dropping Orientation and Position hurts most (Table 3); forcing a concept changes behaviour as
//! it says (Figure 4).

use crate::evaluate::Row;
use crate::format::{p_cell, plural};
use crate::runs::teams_order;
use crate::verdict::{Arm, Claim, Test, Verdict};
use crate::StudyRequest;
use anyhow::Result;
use intervene_stats::seeds::{Estimate, TimeToEvent};
use std::collections::BTreeMap;
use std::fmt::Write;

/// What the claims rest on, besides Table 1's rows.
pub struct ClaimInputs<'a> {
    /// Table 1's rows.
    pub rows: &'a [Row],
    /// The concept ablations' rows.
    pub ablations: &'a [Row],
    /// Per team size and model: each seed's environment steps to a win rate of 0.8.
    pub learning: &'a BTreeMap<(String, String), Vec<(u64, TimeToEvent)>>,
    /// Figure 4's claims, tested over the seeds of hard 2v2 and 3v3.
    pub effects: Vec<Claim>,
}

fn find<'a>(rows: &'a [Row], teams: &str, profile: &str, variant: &str) -> Option<&'a Row> {
    rows.iter()
        .find(|r| r.teams == teams && r.profile == profile && r.variant == variant)
}

/// A row's seeds and plain win rates.
fn plain(row: &Row) -> (Vec<u64>, Vec<f64>) {
    (
        row.seeds.iter().map(|s| s.seed).collect(),
        row.seeds.iter().map(|s| s.win_rate).collect(),
    )
}

/// A row's seeds and the oracle's gain per seed (intervened minus plain win rate, the same
/// checkpoint on the same episodes).
fn gains(row: &Row) -> (Vec<u64>, Vec<f64>) {
    row.seeds
        .iter()
        .filter_map(|s| s.intervened_win_rate.map(|i| (s.seed, i - s.win_rate)))
        .unzip()
}

/// Every claim the runs can test, undecided (see [`crate::verdict::decide`]).
pub fn build(inputs: ClaimInputs) -> Vec<Claim> {
    let rows = inputs.rows;
    let mut teams: Vec<&str> = rows.iter().map(|r| r.teams.as_str()).collect();
    teams.sort_by_key(|t| (teams_order(t), *t));
    teams.dedup();
    let mut out = Vec::new();
    let mut versus = |claim: &str, t: &str, profile: &str, hi: &str, lo: &str| {
        if let (Some(h), Some(l)) = (find(rows, t, profile, hi), find(rows, t, profile, lo)) {
            let ((hs, hv), (ls, lv)) = (plain(h), plain(l));
            out.push(Claim::independent(
                claim,
                &format!("{t} `{profile}`"),
                (hi, &hs, &hv),
                (lo, &ls, &lv),
            ));
        }
    };
    for t in &teams {
        versus("hard beats base", t, "sim", "hard", "base");
    }
    for t in &teams {
        versus(
            "base holds up better than plain hard under the shift",
            t,
            "real",
            "base",
            "hard",
        );
    }
    for t in &teams {
        for profile in ["sim", "real"] {
            versus("hard beats soft", t, profile, "hard", "soft");
        }
    }
    for t in &teams {
        for profile in ["sim", "real"] {
            if let (Some(s), Some(h)) = (
                find(rows, t, profile, "soft"),
                find(rows, t, profile, "hard"),
            ) {
                let ((ss, sv), (hs, hv)) = (plain(s), plain(h));
                out.push(Claim::spread(
                    "soft is less stable over seeds",
                    &format!("{t} `{profile}`"),
                    ("soft", &ss, &sv),
                    ("hard", &hs, &hv),
                ));
            }
        }
    }
    // The oracle's gain on `real` against `sim`, per hard checkpoint: paired by seed.
    for t in &teams {
        if let (Some(sim), Some(real)) =
            (find(rows, t, "sim", "hard"), find(rows, t, "real", "hard"))
        {
            let (ss, sg) = gains(sim);
            let (rs, rg) = gains(real);
            let by_seed: BTreeMap<u64, f64> = ss.into_iter().zip(sg).collect();
            let (mut seeds, mut x, mut y) = (Vec::new(), Vec::new(), Vec::new());
            for (s, g) in rs.into_iter().zip(rg) {
                if let Some(&gs) = by_seed.get(&s) {
                    seeds.push(s);
                    x.push(g);
                    y.push(gs);
                }
            }
            if !seeds.is_empty() {
                out.push(Claim::paired(
                    "intervention helps more under the shift",
                    &format!("{t} hard"),
                    &seeds,
                    ("gain on `real`", &x),
                    ("gain on `sim`", &y),
                ));
            }
        }
    }
    for t in &teams {
        if let (Some(h), Some(s)) = (find(rows, t, "real", "hard"), find(rows, t, "real", "soft")) {
            let ((hs, hg), (ss, sg)) = (gains(h), gains(s));
            out.push(Claim::independent(
                "under the shift the oracle lifts hard more than soft",
                &format!("{t} `real`"),
                ("hard's gain", &hs, &hg),
                ("soft's gain", &ss, &sg),
            ));
        }
    }
    if let Some(first) = teams.first() {
        if let Some(small) = find(rows, first, "sim", "hard") {
            let (ss, sg) = gains(small);
            for t in teams.iter().skip(1) {
                if let Some(large) = find(rows, t, "sim", "hard") {
                    let (ls, lg) = gains(large);
                    out.push(Claim::independent(
                        "intervention helps more in larger teams",
                        &format!("{t} vs {first} `sim`, hard"),
                        (&format!("{t} gain"), &ls, &lg),
                        (&format!("{first} gain"), &ss, &sg),
                    ));
                }
            }
        }
    }
    for t in &teams {
        let Some(hard) = inputs.learning.get(&(t.to_string(), "hard".to_string())) else {
            continue;
        };
        for other in ["base", "soft"] {
            let Some(o) = inputs.learning.get(&(t.to_string(), other.to_string())) else {
                continue;
            };
            let split = |v: &[(u64, TimeToEvent)]| -> (Vec<u64>, Vec<TimeToEvent>) {
                v.iter().copied().unzip()
            };
            let ((hs, ht), (os, ot)) = (split(hard), split(o));
            out.push(Claim::earlier(
                &format!("hard learns faster than {other}"),
                &format!("{t} `sim`"),
                ("hard", &hs, &ht),
                (other, &os, &ot),
            ));
        }
    }
    // "Dropping O and P hurts most": R, S, T (which drops them) below the lowest of the other
    // two ablations, in simulation (Table 3's setting).
    for t in &teams {
        let abl = |name: &str| find(inputs.ablations, t, "sim", name);
        let (Some(rst), Some(rtpo), Some(po)) = (abl("abl-rst"), abl("abl-rtpo"), abl("abl-po"))
        else {
            continue;
        };
        let other = if rtpo.win_rate_mean <= po.win_rate_mean {
            (rtpo, "R, T, P, O")
        } else {
            (po, "P, O")
        };
        let ((os, ov), (rs, rv)) = (plain(other.0), plain(rst));
        out.push(Claim::independent(
            "dropping Orientation and Position hurts most",
            &format!("{t} `sim`"),
            (&format!("{} (the lower of the others)", other.1), &os, &ov),
            ("R, S, T", &rs, &rv),
        ));
    }
    out.extend(inputs.effects);
    out
}

/// "0.948 [0.931, 0.962]".
fn estimate(e: &Estimate, decimals: usize) -> String {
    if !e.value.is_finite() {
        return "-".into();
    }
    let n = |v: f64| {
        if v.is_infinite() {
            "unbounded".to_string()
        } else {
            format!("{v:.decimals$}")
        }
    };
    format!("{} [{}, {}]", n(e.value), n(e.low), n(e.high))
}

/// The figures cell of a claim.
fn figures(c: &Claim) -> String {
    let n = |a: &Arm| format!("{} {}", a.values.len(), plural(a.values.len(), "seed"));
    let steps = matches!(c.test, Test::Gehan);
    let side = |a: &Arm| match (&a.mean, steps) {
        (Some(m), false) => format!("{} {} ({})", a.name, estimate(m, 3), n(a)),
        _ => {
            let v: Vec<String> = a
                .values
                .iter()
                .map(|v| format!("{:.0}k", v / 1e3))
                .collect();
            format!("{} [{}] ({})", a.name, v.join(", "), n(a))
        }
    };
    let mut s = format!(
        "{} vs {}; {}: {}",
        side(&c.x),
        side(&c.y),
        c.effect_name,
        estimate(&c.effect, 3)
    );
    if let Some(i) = &c.improvement {
        let _ = write!(s, "; P({} > {}) = {}", c.x.name, c.y.name, estimate(i, 2));
    }
    if steps {
        s.push_str(" (steps to 0.8; a run that never reaches it counts as censored at its last evaluation)");
    }
    s
}

/// Writes `claims.md` and `claims.json` from decided claims; returns the Markdown.
pub fn write_claims(req: &StudyRequest, claims: &[Claim]) -> Result<String> {
    let count = |v: Verdict| claims.iter().filter(|c| c.verdict == v).count();
    let mut md = format!(
        "# The paper's claims against these runs, with the training seed as the unit\n\n\
Each claim compares per-seed figures ({} evaluation episodes per seed and arm make one figure per seed): independently trained models with Welch's t-test, one checkpoint measured two ways (the oracle's gain on `real` against `sim`; Figure 4's forced arms against unforced, on the same episodes) with the paired t-test, spread over seeds with the Brown-Forsythe test, and steps to a win rate of 0.8 with Gehan's test (runs that never reach it censored). Intervals are 95% percentile bootstrap intervals over seeds (each arm resampled on its own, as rliable's `StratifiedIndependentBootstrap`); P(x > y) is the probability of improvement over seed pairs. The exact permutation test over seed labels (sign flips for paired arms) is given beside each p as a check that assumes no normality; with 3 seeds an arm it cannot go below 0.10. Holm's correction runs over these {} claims and nothing else. A claim is *reproduced* where its test, after Holm, is below 0.05 the paper's way, *the other way* where it is below 0.05 against it, and *level* otherwise. Episodes pooled over seeds never decide a claim: they describe one checkpoint (`table1.md`).\n\n\
{} reproduced, {} level, {} the other way{}.\n\n\
| claim | setup | figures (mean [95% CI] over seeds) | test p; permutation p | verdict |\n|---|---|---|---|---|\n",
        req.episodes,
        claims.iter().filter(|c| c.p.is_finite()).count(),
        count(Verdict::Reproduced),
        count(Verdict::Level),
        count(Verdict::OtherWay),
        match count(Verdict::Untestable) {
            0 => String::new(),
            k => format!(", {k} untestable"),
        }
    );
    for c in claims {
        let perm = c.permutation_p.map_or("-".into(), |p| {
            let floor = c
                .permutation_floor
                .map_or(String::new(), |f| format!(" (floor {})", p_cell(f)));
            format!("{}{floor}", p_cell(p))
        });
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} {}; {perm} | {} |",
            c.claim,
            c.setup,
            figures(c),
            c.test.name(),
            if c.p.is_finite() {
                p_cell(c.p)
            } else {
                "-".into()
            },
            c.verdict_text()
        );
    }
    std::fs::write(req.out.join("claims.md"), &md)?;
    std::fs::write(
        req.out.join("claims.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "episodes": req.episodes,
            "seed": req.seed,
            "alpha": crate::verdict::ALPHA,
            "claims": claims,
        }))?,
    )?;
    Ok(md)
}
