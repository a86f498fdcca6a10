//! How the study's tables write numbers: p-values, spreads over seeds, step counts, concept
//! columns.

use intervene_policy::ModelConfig;
use intervene_sim::{Concept, Named, ObservationFrame, Teams};

pub(crate) fn mean_std(xs: &[f64]) -> (f64, f64) {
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
pub(crate) fn spread(std: f64, n: usize, cell: impl Fn(f64) -> String) -> String {
    if n > 1 {
        cell(std)
    } else {
        "-".into()
    }
}

/// [`spread`] of a win rate, to three decimals.
pub(crate) fn rate_spread(std: f64, n: usize) -> String {
    spread(std, n, |s| format!("{s:.3}"))
}

/// A p value as a table cell: four decimals, "< 0.0001" below what four decimals show, or "-"
/// where there is none (an undefined test).
pub(crate) fn p_cell(p: f64) -> String {
    if !p.is_finite() {
        "-".into()
    } else if p < 1e-4 {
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
pub(crate) fn plural(n: usize, word: &str) -> String {
    if n == 1 {
        word.to_string()
    } else {
        format!("{word}s")
    }
}

/// Environment steps in thousands: "1500k".
pub(crate) fn steps_k(x: f64) -> String {
    format!("{:.0}k", x / 1e3)
}

/// The steps a curve needed to reach a win rate, or that it never did.
pub(crate) fn steps_to(x: Option<f64>) -> String {
    x.map_or("not reached".into(), steps_k)
}

/// How a model is named in evaluation tables and plots: "hard 2v2", or for an ablation its
/// concepts and residual width, "custom 2v2 (range, target; residual 0)"; a model reading the
/// world frame says so, "hard 2v2, world frame".
pub fn model_label(model: &ModelConfig, teams: Teams) -> String {
    let frame = match model.observation_frame {
        ObservationFrame::Egocentric => String::new(),
        other => format!(", {other} frame"),
    };
    if model.variant != "custom" {
        return format!("{} {teams}{frame}", model.variant);
    }
    let concepts: Vec<&str> = model.concepts.iter().map(|c| c.name()).collect();
    format!(
        "custom {teams} ({}; residual {}){frame}",
        concepts.join(", "),
        model.residual
    )
}

/// The table columns of every concept (`| Range | Strategy | ... |` without the leading bar) and
/// their separator, from the simulator's list, so that a new concept gets its column.
pub fn concept_columns() -> (String, String) {
    let titles: Vec<&str> = Concept::all().iter().map(|c| c.title()).collect();
    (
        format!(" {} |", titles.join(" | ")),
        "---|".repeat(titles.len()),
    )
}

/// One row's concept cells (`{:.3}` or `-`), in [`concept_columns`]' order, without the leading
/// bar.
pub fn concept_cells(errors: &std::collections::BTreeMap<Concept, f64>) -> String {
    Concept::all()
        .iter()
        .map(|c| {
            errors
                .get(c)
                .map_or(" - |".to_string(), |e| format!(" {e:.3} |"))
        })
        .collect()
}

/// A resampling seed from words (FNV-1a over their bytes from `start`): the same for the same
/// words on every run and platform, so each claim or cell gets a stream of its own.
pub(crate) fn words_seed(start: u64, words: &[&str]) -> u64 {
    let mut h = start;
    for b in words.iter().flat_map(|w| w.bytes()) {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use intervene_policy::Variant;

    #[test]
    fn p_values_below_four_decimals_read_as_below_them() {
        assert_eq!(p_cell(0.0402), "0.0402");
        assert_eq!(p_cell(3e-9), "< 0.0001");
        assert_eq!(p_phrase("Holm p", 0.0009), "Holm p = 0.0009");
        assert_eq!(p_phrase("p", 0.0), "p < 0.0001");
    }

    #[test]
    fn ablations_are_labelled_by_their_concepts() {
        let teams = Teams::equal(2);
        let hard = ModelConfig::variant(Variant::Hard, 28, 2);
        assert_eq!(model_label(&hard, teams), "hard 2v2");
        let ablation = ModelConfig::custom(&[Concept::Target, Concept::Range], 0, 28, 2);
        assert_eq!(
            model_label(&ablation, teams),
            "custom 2v2 (range, target; residual 0)"
        );
        let world = hard.with_frame(ObservationFrame::World);
        assert_eq!(model_label(&world, teams), "hard 2v2, world frame");
    }
}
