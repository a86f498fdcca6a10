//! One claim of the paper tested with the training seed as the unit: its two arms' per-seed
//! values, the test, the effect with its interval, and the verdict after Holm's correction over
//! every claim of the study (paper Section 6; issue "The study at the seed level").
//!
//! Each claim is oriented so that the paper expects `x` above `y`; a verdict is
//! - *reproduced* where the seed-level test, after Holm, is below 0.05 and the effect goes the
//!   paper's way;
//! - *the other way* where it is significant and goes against the paper;
//! - *level* where it is not significant, whichever way the means lean.

use intervene_stats::seeds::{
    self, brown_forsythe, compare, compare_paired, gehan, Estimate, TimeToEvent,
};
use serde::Serialize;

/// The significance level of every verdict, after Holm.
pub const ALPHA: f64 = 0.05;

/// Which test decides a claim.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Test {
    /// Welch's t-test on per-seed values of two independently trained models.
    Welch,
    /// The paired t-test on per-seed differences (one checkpoint measured two ways).
    PairedT,
    /// The Brown-Forsythe test of equal spread over seeds.
    BrownForsythe,
    /// Gehan's test of times to a threshold, with runs that never reach it censored.
    Gehan,
}

impl Test {
    /// The test's name in a verdict.
    pub fn name(self) -> &'static str {
        match self {
            Test::Welch => "Welch",
            Test::PairedT => "paired t",
            Test::BrownForsythe => "Brown-Forsythe",
            Test::Gehan => "Gehan",
        }
    }
}

/// One arm of a claim: a model (or setup) and its per-seed values.
#[derive(Clone, Debug, Serialize)]
pub struct Arm {
    /// What the arm is ("hard", "3v3 gain", ...).
    pub name: String,
    /// Training seeds, in the order of `values`.
    pub seeds: Vec<u64>,
    /// One value per seed (a win rate, a gain, a step count).
    pub values: Vec<f64>,
    /// Mean over seeds with its bootstrap interval (`None` for censored times).
    pub mean: Option<Estimate>,
}

/// How a claim came out.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Significant after Holm, the paper's way.
    Reproduced,
    /// Not significant after Holm.
    Level,
    /// Significant after Holm, against the paper.
    OtherWay,
    /// Too few seeds for the test (fewer than two in an arm), or no spread to test.
    Untestable,
}

/// A claim tested at the seed level.
#[derive(Clone, Debug, Serialize)]
pub struct Claim {
    /// The paper's claim, in words.
    pub claim: String,
    /// Where it is tested ("2v2 `sim`").
    pub setup: String,
    /// The test that decides it.
    pub test: Test,
    /// The arm the paper expects higher (or earlier, or more spread).
    pub x: Arm,
    /// The other arm.
    pub y: Arm,
    /// What `effect` measures.
    pub effect_name: String,
    /// The effect with its 95% bootstrap interval: mean(x) - mean(y); the ratio of standard
    /// deviations for spread; Gehan's U over pairs (P(x first) - P(y first)) for times.
    pub effect: Estimate,
    /// Whether the effect leans the paper's way.
    pub paper_way: bool,
    /// P(X > Y) over seed pairs with its interval, for independent arms.
    pub improvement: Option<Estimate>,
    /// The deciding test's two-sided p-value.
    pub p: f64,
    /// The exact permutation test's p (over seed labels, or sign flips for paired arms), as a
    /// check that does not assume normality.
    pub permutation_p: Option<f64>,
    /// The smallest p the permutation test could give with these seeds.
    pub permutation_floor: Option<f64>,
    /// `p` after Holm's correction over every claim.
    pub holm_p: f64,
    /// The verdict.
    pub verdict: Verdict,
}

/// The seed of the resampling of claim `i` (each claim its own stream, the same every run).
fn claim_seed(claim: &str, setup: &str) -> u64 {
    crate::format::words_seed(0xcbf2_9ce4_8422_2325, &[claim, setup])
}

fn arm(name: &str, seeds: &[u64], values: &[f64], seed: u64) -> Arm {
    Arm {
        name: name.into(),
        seeds: seeds.to_vec(),
        values: values.to_vec(),
        mean: Some(seeds::bootstrap(
            &[values],
            |g| seeds::mean(&g[0]),
            seeds::BOOTSTRAP_REPS,
            seed,
        )),
    }
}

fn untestable(x: &[f64], y: &[f64]) -> bool {
    x.len() < 2 || y.len() < 2
}

impl Claim {
    /// Two independently trained arms; the paper expects mean(x) > mean(y).
    pub fn independent(
        claim: &str,
        setup: &str,
        x: (&str, &[u64], &[f64]),
        y: (&str, &[u64], &[f64]),
    ) -> Self {
        let seed = claim_seed(claim, setup);
        let c = compare(x.2, y.2, seed);
        let mut out = Self {
            claim: claim.into(),
            setup: setup.into(),
            test: Test::Welch,
            x: arm(x.0, x.1, x.2, seed ^ 1),
            y: arm(y.0, y.1, y.2, seed ^ 2),
            effect_name: format!("mean {} - mean {}", x.0, y.0),
            effect: c.difference,
            paper_way: c.difference.value > 0.0,
            improvement: Some(c.improvement),
            p: c.welch.p,
            permutation_p: Some(c.permutation.p),
            permutation_floor: Some(c.permutation_floor),
            holm_p: f64::NAN,
            verdict: Verdict::Untestable,
        };
        if untestable(x.2, y.2) {
            out.p = f64::NAN;
        }
        out
    }

    /// One set of checkpoints measured two ways (`x[i]` and `y[i]` are seed i's); the paper
    /// expects x above y.
    pub fn paired(
        claim: &str,
        setup: &str,
        seeds: &[u64],
        x: (&str, &[f64]),
        y: (&str, &[f64]),
    ) -> Self {
        let seed = claim_seed(claim, setup);
        let c = compare_paired(x.1, y.1, seed);
        let mut out = Self {
            claim: claim.into(),
            setup: setup.into(),
            test: Test::PairedT,
            x: arm(x.0, seeds, x.1, seed ^ 1),
            y: arm(y.0, seeds, y.1, seed ^ 2),
            effect_name: format!("mean of {} - {} per seed", x.0, y.0),
            effect: c.difference,
            paper_way: c.difference.value > 0.0,
            improvement: None,
            p: c.t_test.p,
            permutation_p: Some(c.permutation.p),
            permutation_floor: Some((2.0 / 2f64.powi(seeds.len() as i32)).min(1.0)),
            holm_p: f64::NAN,
            verdict: Verdict::Untestable,
        };
        if seeds.len() < 2 {
            out.p = f64::NAN;
        }
        out
    }

    /// Spread over seeds; the paper expects x to spread more than y.
    pub fn spread(
        claim: &str,
        setup: &str,
        x: (&str, &[u64], &[f64]),
        y: (&str, &[u64], &[f64]),
    ) -> Self {
        let seed = claim_seed(claim, setup);
        let bf = brown_forsythe(x.2, y.2);
        // A resample whose second arm has no spread has an unbounded ratio (1 where neither has).
        let ratio_of = |a: &[f64], b: &[f64]| match (seeds::std_dev(a), seeds::std_dev(b)) {
            (sa, sb) if sb > 0.0 => sa / sb,
            (sa, _) if sa > 0.0 => f64::INFINITY,
            _ => 1.0,
        };
        let ratio = seeds::bootstrap(
            &[x.2, y.2],
            |g| ratio_of(&g[0], &g[1]),
            seeds::BOOTSTRAP_REPS,
            seed,
        );
        let mut out = Self {
            claim: claim.into(),
            setup: setup.into(),
            test: Test::BrownForsythe,
            x: arm(x.0, x.1, x.2, seed ^ 1),
            y: arm(y.0, y.1, y.2, seed ^ 2),
            effect_name: format!("std {} / std {}", x.0, y.0),
            effect: ratio,
            paper_way: seeds::std_dev(x.2) > seeds::std_dev(y.2),
            improvement: None,
            p: bf.p,
            permutation_p: None,
            permutation_floor: None,
            holm_p: f64::NAN,
            verdict: Verdict::Untestable,
        };
        if untestable(x.2, y.2) {
            out.p = f64::NAN;
        }
        out
    }

    /// Times to a threshold (runs that never reach it censored at their last evaluation); the
    /// paper expects x to get there first.
    pub fn earlier(
        claim: &str,
        setup: &str,
        x: (&str, &[u64], &[TimeToEvent]),
        y: (&str, &[u64], &[TimeToEvent]),
    ) -> Self {
        let seed = claim_seed(claim, setup);
        let (g, exact) = gehan(x.2, y.2, seed);
        let pairs = (x.2.len() * y.2.len()).max(1) as f64;
        // The bootstrap of U over pairs: resample each arm's runs.
        let to_f = |t: &[TimeToEvent]| -> Vec<f64> {
            // Encode a censored time as its negative (times are positive step counts).
            t.iter()
                .map(|e| if e.reached { e.time } else { -e.time })
                .collect()
        };
        let decode = |v: &[f64]| -> Vec<TimeToEvent> {
            v.iter()
                .map(|&t| TimeToEvent {
                    time: t.abs(),
                    reached: t > 0.0,
                })
                .collect()
        };
        let (xf, yf) = (to_f(x.2), to_f(y.2));
        let effect = seeds::bootstrap(
            &[&xf, &yf],
            |gr| {
                let (a, b) = (decode(&gr[0]), decode(&gr[1]));
                seeds::gehan_u(&a, &b) / (a.len() * b.len()) as f64
            },
            seeds::BOOTSTRAP_REPS,
            seed,
        );
        let times = |t: &[TimeToEvent]| -> Vec<f64> { t.iter().map(|e| e.time).collect() };
        let mut out = Self {
            claim: claim.into(),
            setup: setup.into(),
            test: Test::Gehan,
            x: Arm {
                name: x.0.into(),
                seeds: x.1.to_vec(),
                values: times(x.2),
                mean: None,
            },
            y: Arm {
                name: y.0.into(),
                seeds: y.1.to_vec(),
                values: times(y.2),
                mean: None,
            },
            effect_name: format!("P({} first) - P({} first) over pairs", x.0, y.0),
            effect: Estimate {
                value: g.statistic / pairs,
                ..effect
            },
            paper_way: g.statistic > 0.0,
            improvement: None,
            p: g.p,
            permutation_p: None,
            permutation_floor: exact.then(|| seeds::permutation_floor(x.2.len(), y.2.len())),
            holm_p: f64::NAN,
            verdict: Verdict::Untestable,
        };
        if x.2.len() < 2 || y.2.len() < 2 {
            out.p = f64::NAN;
        }
        out
    }

    /// The verdict's words: "reproduced (Welch, Holm p = 0.0030)".
    pub fn verdict_text(&self) -> String {
        let p = crate::format::p_phrase("Holm p", self.holm_p);
        let test = self.test.name();
        match self.verdict {
            Verdict::Reproduced => format!("reproduced ({test}, {p})"),
            Verdict::OtherWay => format!("the other way, significantly ({test}, {p})"),
            Verdict::Level => format!(
                "level: {} ({test}, {p})",
                if self.effect.value == 0.0 {
                    "no difference"
                } else if self.paper_way {
                    "the paper's way, not significantly"
                } else {
                    "the other way, not significantly"
                }
            ),
            Verdict::Untestable => {
                "untestable: fewer than 2 seeds in an arm, or no spread over seeds".into()
            }
        }
    }
}

/// Holm's correction over every testable claim, then each claim's verdict.
pub fn decide(claims: &mut [Claim]) {
    let testable: Vec<usize> = (0..claims.len())
        .filter(|&i| claims[i].p.is_finite())
        .collect();
    let adjusted =
        intervene_stats::holm(&testable.iter().map(|&i| claims[i].p).collect::<Vec<_>>());
    for (&i, a) in testable.iter().zip(adjusted) {
        let c = &mut claims[i];
        c.holm_p = a;
        c.verdict = match (a < ALPHA, c.paper_way) {
            (true, true) => Verdict::Reproduced,
            (true, false) => Verdict::OtherWay,
            (false, _) => Verdict::Level,
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holm_runs_over_the_claims_and_the_verdict_follows_direction_and_significance() {
        let seeds: Vec<u64> = (1..=6).collect();
        let high = [0.90, 0.92, 0.91, 0.93, 0.90, 0.92];
        let low = [0.50, 0.52, 0.55, 0.49, 0.51, 0.53];
        let same = [0.70, 0.74, 0.69, 0.72, 0.71, 0.73];
        let mut claims = vec![
            Claim::independent("x above y", "a", ("x", &seeds, &high), ("y", &seeds, &low)),
            Claim::independent("x above y", "b", ("x", &seeds, &low), ("y", &seeds, &high)),
            Claim::independent("x above y", "c", ("x", &seeds, &same), ("y", &seeds, &same)),
            Claim::independent(
                "x above y",
                "d",
                ("x", &seeds[..1], &high[..1]),
                ("y", &seeds, &low),
            ),
        ];
        decide(&mut claims);
        assert_eq!(claims[0].verdict, Verdict::Reproduced);
        assert_eq!(claims[1].verdict, Verdict::OtherWay);
        assert_eq!(claims[2].verdict, Verdict::Level);
        assert_eq!(claims[3].verdict, Verdict::Untestable);
        // Holm over the three testable claims: the smallest p is multiplied by 3.
        let p: Vec<f64> = claims[..3].iter().map(|c| c.p).collect();
        let adjusted = intervene_stats::holm(&p);
        for (c, a) in claims.iter().zip(adjusted) {
            assert_eq!(c.holm_p, a);
        }
        assert!(claims[0].holm_p >= claims[0].p * 2.0);
        assert!(claims[0]
            .verdict_text()
            .starts_with("reproduced (Welch, Holm p"));
        assert!(
            claims[2].verdict_text().contains("no difference"),
            "{}",
            claims[2].verdict_text()
        );
        // Paired: the same checkpoints measured two ways.
        let mut paired = vec![Claim::paired(
            "forced above unforced",
            "e",
            &seeds,
            ("forced", &high),
            ("unforced", &low),
        )];
        decide(&mut paired);
        assert_eq!(paired[0].test, Test::PairedT);
        assert_eq!(paired[0].verdict, Verdict::Reproduced);
        assert_eq!(paired[0].permutation_p, Some(2.0 / 64.0));
    }
}
