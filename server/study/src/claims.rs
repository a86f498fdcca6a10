//! `claims.md`: the paper's claims against Table 1 and the other tables, each with its figures
//! and verdict.

use crate::evaluate::Row;
use crate::format::{mean_std, p_phrase, plural};
use crate::runs::teams_order;
use crate::table1::Comparison;
use crate::StudyRequest;
use anyhow::Result;
use intervene_stats::special::erfc;
use std::fmt::Write;

/// The paper's claims against Table 1: reproduced, not significant, or not reproduced (`claims.md`,
/// whose text it returns).
pub(crate) fn write_claims(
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
pub(crate) fn episode_gains(row: &Row) -> Vec<f64> {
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
pub(crate) fn gain_difference_p(a: &[f64], b: &[f64]) -> f64 {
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
