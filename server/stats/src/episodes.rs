//! Statistics of one checkpoint's episodes: win rates with Wilson score intervals, Fisher's and
//! McNemar's exact tests, and the paired comparison of two arms played on the same episodes.
//! These describe a checkpoint (its episodes are the trials); comparing models takes seeds as the
//! unit ([`crate::seeds`]).

/// A proportion with its 95% Wilson score interval.
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Proportion {
    /// Successes.
    pub successes: u64,
    /// Trials.
    pub trials: u64,
    /// successes / trials (0 when there are no trials).
    pub rate: f64,
    /// Lower end of the 95% interval.
    pub low: f64,
    /// Upper end of the 95% interval.
    pub high: f64,
}

impl Proportion {
    /// The rate and its 95% Wilson interval (Wilson 1927), which stays inside [0, 1] and behaves
    /// at rates of 0 and 1, unlike the normal approximation.
    pub fn wilson(successes: u64, trials: u64) -> Self {
        if trials == 0 {
            return Self {
                successes,
                trials,
                rate: 0.0,
                low: 0.0,
                high: 1.0,
            };
        }
        let z = 1.959_963_984_540_054_f64;
        let n = trials as f64;
        let p = successes as f64 / n;
        let denom = 1.0 + z * z / n;
        let centre = (p + z * z / (2.0 * n)) / denom;
        let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
        Self {
            successes,
            trials,
            rate: p,
            low: (centre - half).max(0.0),
            high: (centre + half).min(1.0),
        }
    }
}

impl std::fmt::Display for Proportion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:.3} [{:.3}, {:.3}] ({}/{})",
            self.rate, self.low, self.high, self.successes, self.trials
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_hand_computed_values() {
        // 8 of 10: centre (0.8 + 0.19207) / 1.38415 = 0.71679, half 0.22657 -> [0.4902, 0.9433].
        let p = Proportion::wilson(8, 10);
        assert!((p.low - 0.4902).abs() < 1e-3, "{p}");
        assert!((p.high - 0.9433).abs() < 1e-3, "{p}");
        let zero = Proportion::wilson(0, 50);
        assert!(zero.low.abs() < 1e-12);
        assert!(zero.high > 0.05 && zero.high < 0.08);
        assert_eq!(Proportion::wilson(0, 0).high, 1.0);
    }
}

/// Two-sided p-value of Fisher's exact test on the 2x2 table `[[a, b], [c, d]]` (rows: two
/// models; columns: wins, losses): the probability, under equal win rates and fixed margins, of a
/// table no more likely than the observed one.
pub fn fisher_exact(a: u64, b: u64, c: u64, d: u64) -> f64 {
    let (row1, col1, n) = (a + b, a + c, a + b + c + d);
    let ln_fact = |k: u64| -> f64 { (1..=k).map(|i| (i as f64).ln()).sum() };
    let ln_p = |x: u64| -> f64 {
        // Hypergeometric probability of a table with `x` in the top-left cell.
        let (b, c) = (row1 - x, col1 - x);
        let d = n - row1 - c;
        ln_fact(row1) + ln_fact(n - row1) + ln_fact(col1) + ln_fact(n - col1)
            - ln_fact(n)
            - ln_fact(x)
            - ln_fact(b)
            - ln_fact(c)
            - ln_fact(d)
    };
    let observed = ln_p(a);
    let lo = col1.saturating_sub(n - row1);
    let hi = row1.min(col1);
    let p: f64 = (lo..=hi)
        .map(ln_p)
        .filter(|&lp| lp <= observed + 1e-7)
        .map(f64::exp)
        .sum();
    p.min(1.0)
}

#[cfg(test)]
mod fisher_tests {
    use super::*;

    #[test]
    fn fisher_matches_known_values() {
        // The tea-tasting table [[3, 1], [1, 3]]: two-sided p = 0.4857.
        assert!((fisher_exact(3, 1, 1, 3) - 0.485_714).abs() < 1e-5);
        // [[10, 0], [0, 10]]: p = 2 / C(20, 10) = 1.0825e-5.
        assert!((fisher_exact(10, 0, 0, 10) - 1.082_5e-5).abs() < 1e-8);
        // Identical rows: p = 1.
        assert!((fisher_exact(5, 5, 5, 5) - 1.0).abs() < 1e-9);
    }
}

/// Two-sided p-value of McNemar's exact test for paired outcomes (the same episodes played two
/// ways): `b` pairs won only by the first arm, `c` only by the second. Under no difference the
/// discordant pairs split as Binomial(b + c, 1/2); the p-value doubles the smaller tail.
pub fn mcnemar_exact(b: u64, c: u64) -> f64 {
    let n = b + c;
    if n == 0 {
        return 1.0;
    }
    let k = b.min(c);
    let ln_fact = |k: u64| -> f64 { (1..=k).map(|i| (i as f64).ln()).sum() };
    let ln_n = ln_fact(n);
    let tail: f64 = (0..=k)
        .map(|i| (ln_n - ln_fact(i) - ln_fact(n - i) - n as f64 * std::f64::consts::LN_2).exp())
        .sum();
    (2.0 * tail).min(1.0)
}

/// [`mcnemar_exact`] on two arms' per-episode wins over the same episodes.
pub fn mcnemar_paired(first: &[bool], second: &[bool]) -> f64 {
    let b = first
        .iter()
        .zip(second)
        .filter(|(a, b)| **a && !**b)
        .count() as u64;
    let c = first
        .iter()
        .zip(second)
        .filter(|(a, b)| !**a && **b)
        .count() as u64;
    mcnemar_exact(b, c)
}

#[cfg(test)]
mod mcnemar_tests {
    use super::*;

    #[test]
    fn mcnemar_matches_the_binomial_by_hand() {
        // 1 vs 9 discordant: 2 * (1 + 10) / 1024 = 0.021484.
        assert!((mcnemar_exact(1, 9) - 0.021_484).abs() < 1e-5);
        assert!((mcnemar_exact(9, 1) - 0.021_484).abs() < 1e-5);
        assert_eq!(mcnemar_exact(5, 5), 1.0);
        assert_eq!(mcnemar_exact(0, 0), 1.0);
        let p = mcnemar_paired(&[true, true, false, false], &[true, false, true, true]);
        assert!((p - mcnemar_exact(1, 2)).abs() < 1e-12);
    }
}

/// Holm's step-down correction of a family of p-values (Holm 1979): adjusted p-values in the
/// input's order, each at most 1. Reject where the adjusted value is below the level.
pub fn holm(p_values: &[f64]) -> Vec<f64> {
    let m = p_values.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&a, &b| p_values[a].total_cmp(&p_values[b]));
    let mut adjusted = vec![0.0; m];
    let mut running = 0.0f64;
    for (rank, &i) in order.iter().enumerate() {
        running = running.max(((m - rank) as f64 * p_values[i]).min(1.0));
        adjusted[i] = running;
    }
    adjusted
}

#[cfg(test)]
mod holm_tests {
    use super::*;

    #[test]
    fn holm_steps_down_and_keeps_order() {
        // p = 0.01, 0.04, 0.03 (m = 3): sorted 0.01 x 3 = 0.03, 0.03 x 2 = 0.06, 0.04 x 1 -> 0.06.
        let a = holm(&[0.01, 0.04, 0.03]);
        let want = [0.03, 0.06, 0.06];
        for (x, y) in a.iter().zip(want) {
            assert!((x - y).abs() < 1e-12, "{a:?}");
        }
        assert_eq!(holm(&[0.9, 0.8]), vec![1.0, 1.0]);
        assert!(holm(&[]).is_empty());
    }
}

/// Two arms played on the same episodes (the same seeds, one episode each): each arm's win rate
/// and the tests between them.
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct PairedArms {
    /// The first arm's win rate.
    pub first: Proportion,
    /// The second arm's win rate.
    pub second: Proportion,
    /// Fisher's exact test of the two rates, as if the arms were independent.
    pub fisher_p: f64,
    /// McNemar's exact test on the paired episodes: the test that uses the pairing.
    pub mcnemar_p: f64,
}

/// Compares two arms' per-episode wins over the same episodes (the one paired comparison that
/// `eval`, the severity sweep, the study and the dashboard's batch use).
///
/// # Panics
/// If the arms have different lengths.
pub fn paired_arms(first: &[bool], second: &[bool]) -> PairedArms {
    assert_eq!(
        first.len(),
        second.len(),
        "paired arms play the same episodes"
    );
    let n = first.len() as u64;
    let wins = |w: &[bool]| w.iter().filter(|&&x| x).count() as u64;
    let (a, c) = (wins(first), wins(second));
    PairedArms {
        first: Proportion::wilson(a, n),
        second: Proportion::wilson(c, n),
        fisher_p: fisher_exact(a, n - a, c, n - c),
        mcnemar_p: mcnemar_paired(first, second),
    }
}

#[cfg(test)]
mod paired_tests {
    use super::*;

    #[test]
    fn paired_arms_count_wins_and_test_both_ways() {
        let first = [true, true, true, false, true];
        let second = [false, true, false, false, false];
        let c = paired_arms(&first, &second);
        assert_eq!((c.first.successes, c.second.successes), (4, 1));
        assert_eq!(c.fisher_p, fisher_exact(4, 1, 1, 4));
        assert_eq!(c.mcnemar_p, mcnemar_exact(3, 0));
    }
}
