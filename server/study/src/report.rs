//! `summary.md`, and the README section it replaces (`--readme`).

use crate::evaluate::Row;
use crate::runs::{teams_order, variant_order, Run};
use crate::StudyRequest;
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::Path;

/// The markers around the README's study section, which `--readme` rewrites.
pub(crate) const README_BEGIN: &str = "<!-- intervene study: begin -->";

pub(crate) const README_END: &str = "<!-- intervene study: end -->";

/// `summary.md`: the runs the tables rest on, Table 1's win rates in one table, and the claims
/// (the README's results section, `--readme`). Returns the text.
pub(crate) fn write_summary(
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
pub(crate) fn marked_section(text: &str, path: &Path) -> Result<(usize, usize)> {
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
pub(crate) fn replace_marked_section(path: &Path, text: &str) -> Result<()> {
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
}
