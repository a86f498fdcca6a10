//! Statistics with the training seed as the unit of replication (Henderson et al. 2018, "Deep RL
//! that matters"; Colas et al. 2018, "How many random seeds?"; Agarwal et al. 2021, "Deep RL at
//! the edge of the statistical precipice" and its `rliable` library).
//!
//! Every function here takes one number per seed (a checkpoint's win rate over its episodes, say)
//! and never the episodes themselves: episodes pooled over seeds describe checkpoints, not a
//! model, and understate the spread between seeds.
//! - Two independent arms (two models, each trained on its own seeds): the difference of means
//!   with a stratified-bootstrap interval, Welch's t-test, an exact permutation test over seed
//!   labels and the probability of improvement P(X > Y) with its interval ([`compare`]).
//! - Paired arms (the same checkpoint evaluated two ways on the same episodes): the mean per-seed
//!   difference with a bootstrap interval over seeds, the paired t-test and the exact sign-flip
//!   permutation test ([`compare_paired`]).
//! - One arm: the mean and the interquartile mean, each with its interval ([`summarise`]).
//! - Spread: the Brown-Forsythe test of equal variances ([`brown_forsythe`]).
//! - Time to a threshold, with runs that never reach it right-censored: Gehan's generalised
//!   Wilcoxon statistic with an exact permutation p ([`gehan`]).
//!
//! Intervals are percentile bootstrap intervals (rliable's `StratifiedIndependentBootstrap` with
//! arch's `percentile` method): each arm's seeds are resampled with replacement on their own, and
//! the 2.5th and 97.5th percentiles (numpy's linear interpolation) of the statistic are its
//! bounds. Every resampling is seeded, so the same inputs give the same interval.

use crate::special::{f_upper_tail, student_t_two_sided};
use serde::Serialize;

/// Bootstrap resamples per interval (rliable's default is 50,000; 20,000 keeps the percentiles'
/// Monte-Carlo error under about 0.002 of the interval's width).
pub const BOOTSTRAP_REPS: usize = 20_000;
/// Above this many relabellings a permutation test samples this many at random instead.
pub const EXACT_PERMUTATIONS: u64 = 2_000_000;
/// Random relabellings where the exact test is too large.
pub const RANDOM_PERMUTATIONS: usize = 200_000;
/// Two differences of means closer than this count as equal in a permutation test (the sums are
/// of at most a few dozen rates, so rounding stays far below it).
const TIE: f64 = 1e-9;

/// A point estimate with its 95% interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Estimate {
    /// The estimate on the observed seeds.
    pub value: f64,
    /// Lower end of the 95% interval.
    pub low: f64,
    /// Upper end of the 95% interval.
    pub high: f64,
}

/// A test's statistic, degrees of freedom where it has them, and two-sided p-value.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TestResult {
    /// The statistic (t, F or Gehan's U).
    pub statistic: f64,
    /// Degrees of freedom (Welch's, or the F test's denominator); `None` for exact tests.
    pub df: Option<f64>,
    /// Two-sided p-value.
    pub p: f64,
}

/// One arm over seeds, as rliable reports it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// Seeds.
    pub n: usize,
    /// The per-seed values, in the order given.
    pub values: Vec<f64>,
    /// Mean over seeds with its bootstrap interval.
    pub mean: Estimate,
    /// Sample standard deviation over seeds (n - 1).
    pub std: f64,
    /// Interquartile mean (the mean of the middle half, `scipy.stats.trim_mean(x, 0.25)`) with
    /// its bootstrap interval.
    pub iqm: Estimate,
}

/// Two independent arms over their seeds: `x` against `y`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Comparison {
    /// Seeds of `x`.
    pub n_x: usize,
    /// Seeds of `y`.
    pub n_y: usize,
    /// mean(x) - mean(y), with the stratified-bootstrap interval.
    pub difference: Estimate,
    /// Welch's t-test on the per-seed values.
    pub welch: TestResult,
    /// The exact permutation test of the difference of means over seed labels (random
    /// relabellings where there are more than [`EXACT_PERMUTATIONS`]).
    pub permutation: TestResult,
    /// Whether `permutation` enumerated every relabelling.
    pub permutation_exact: bool,
    /// The smallest two-sided p any relabelling could give with these arm sizes
    /// (2 / C(n_x + n_y, n_x)): with 3 seeds an arm, 0.10.
    pub permutation_floor: f64,
    /// P(X > Y) + P(X = Y) / 2 over seed pairs, with its bootstrap interval.
    pub improvement: Estimate,
}

/// Paired arms: the same seeds measured two ways (`x` and `y`, in the same seed order).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PairedComparison {
    /// Seeds (pairs).
    pub n: usize,
    /// Mean of x - y over seeds, with the bootstrap interval over seeds.
    pub difference: Estimate,
    /// The paired t-test (a one-sample t-test of the differences).
    pub t_test: TestResult,
    /// The exact sign-flip permutation test of the mean difference.
    pub permutation: TestResult,
    /// Whether `permutation` enumerated every sign pattern.
    pub permutation_exact: bool,
    /// Fraction of seeds with x > y (ties count half).
    pub improved: f64,
}

/// A run's time to a threshold: the time, or the time it was last seen without reaching it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TimeToEvent {
    /// When the threshold was reached, or when observation ended without it.
    pub time: f64,
    /// Whether the threshold was reached (false: right-censored at `time`).
    pub reached: bool,
}

/// Mean of the values (NaN for none).
pub fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// Sample variance (n - 1; 0 for fewer than two values).
pub fn variance(xs: &[f64]) -> f64 {
    if xs.len() < 2 {
        return 0.0;
    }
    let m = mean(xs);
    xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (xs.len() - 1) as f64
}

/// Sample standard deviation (n - 1).
pub fn std_dev(xs: &[f64]) -> f64 {
    variance(xs).sqrt()
}

/// The interquartile mean: sort, drop `floor(n / 4)` values from each end, average the rest
/// (`scipy.stats.trim_mean(x, 0.25)`, rliable's IQM of one task).
pub fn iqm(xs: &[f64]) -> f64 {
    let mut s = xs.to_vec();
    s.sort_by(f64::total_cmp);
    let cut = s.len() / 4;
    mean(&s[cut..s.len() - cut])
}

/// The median (the mean of the two middle values for an even count).
pub fn median(xs: &[f64]) -> f64 {
    let mut s = xs.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

/// The `q`-quantile of sorted values with numpy's default linear interpolation.
fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    // Equal neighbours (infinite ones included, where inf - inf would be NaN) need no
    // interpolation.
    if sorted[lo] == sorted[hi] {
        return sorted[lo];
    }
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// SplitMix64 (Steele et al. 2014): the resampling's own small, seeded generator.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// A uniform index below `n` (Lemire's multiply-shift; the bias is below 2^-50 here).
    fn below(&mut self, n: usize) -> usize {
        ((self.next() as u128 * n as u128) >> 64) as usize
    }
}

/// The percentile bootstrap interval of `statistic` over groups of per-seed values, each group
/// resampled with replacement on its own (stratified by group).
pub fn bootstrap<F>(groups: &[&[f64]], statistic: F, reps: usize, seed: u64) -> Estimate
where
    F: Fn(&[Vec<f64>]) -> f64,
{
    let observed: Vec<Vec<f64>> = groups.iter().map(|g| g.to_vec()).collect();
    let value = statistic(&observed);
    if groups.iter().any(|g| g.is_empty()) || reps == 0 {
        return Estimate {
            value,
            low: f64::NAN,
            high: f64::NAN,
        };
    }
    let mut rng = SplitMix(seed);
    let mut sample = observed.clone();
    let mut stats = Vec::with_capacity(reps);
    for _ in 0..reps {
        for (g, s) in groups.iter().zip(sample.iter_mut()) {
            for x in s.iter_mut() {
                *x = g[rng.below(g.len())];
            }
        }
        stats.push(statistic(&sample));
    }
    stats.sort_by(f64::total_cmp);
    Estimate {
        value,
        low: quantile_sorted(&stats, 0.025),
        high: quantile_sorted(&stats, 0.975),
    }
}

/// One arm: mean, standard deviation and IQM, with bootstrap intervals (seeded by `seed`).
pub fn summarise(values: &[f64], seed: u64) -> Summary {
    Summary {
        n: values.len(),
        values: values.to_vec(),
        mean: bootstrap(&[values], |g| mean(&g[0]), BOOTSTRAP_REPS, seed),
        std: std_dev(values),
        iqm: bootstrap(&[values], |g| iqm(&g[0]), BOOTSTRAP_REPS, seed ^ 0x1a),
    }
}

/// Welch's unequal-variance t-test of mean(x) = mean(y) (Welch 1947), two-sided. Where both arms
/// have no spread, p is 1 for equal means and 0 otherwise.
pub fn welch(x: &[f64], y: &[f64]) -> TestResult {
    let (nx, ny) = (x.len() as f64, y.len() as f64);
    let (vx, vy) = (variance(x) / nx, variance(y) / ny);
    let diff = mean(x) - mean(y);
    let se2 = vx + vy;
    if x.len() < 2 || y.len() < 2 {
        return TestResult {
            statistic: f64::NAN,
            df: None,
            p: f64::NAN,
        };
    }
    // No spread: a standard error that is rounding next to the difference.
    if se2.sqrt() <= 1e-9 * diff.abs().max(1e-12) {
        // No spread in either arm: equal means differ by nothing; unequal ones leave the test
        // undefined (NaN), not certain.
        return TestResult {
            statistic: if diff == 0.0 { 0.0 } else { f64::NAN },
            df: None,
            p: if diff == 0.0 { 1.0 } else { f64::NAN },
        };
    }
    let t = diff / se2.sqrt();
    let df = se2 * se2 / (vx * vx / (nx - 1.0) + vy * vy / (ny - 1.0));
    TestResult {
        statistic: t,
        df: Some(df),
        p: student_t_two_sided(t, df),
    }
}

/// The one-sample t-test of mean(d) = 0, two-sided (the paired t-test on differences).
pub fn one_sample_t(d: &[f64]) -> TestResult {
    let n = d.len() as f64;
    if d.len() < 2 {
        return TestResult {
            statistic: f64::NAN,
            df: None,
            p: f64::NAN,
        };
    }
    let m = mean(d);
    let se = (variance(d) / n).sqrt();
    if se <= 1e-9 * m.abs().max(1e-12) {
        // Every difference the same: none at all is no difference; a constant nonzero one leaves
        // the test undefined (NaN).
        return TestResult {
            statistic: if m == 0.0 { 0.0 } else { f64::NAN },
            df: Some(n - 1.0),
            p: if m == 0.0 { 1.0 } else { f64::NAN },
        };
    }
    let t = m / se;
    TestResult {
        statistic: t,
        df: Some(n - 1.0),
        p: student_t_two_sided(t, n - 1.0),
    }
}

/// C(n, k) as a float (exact below 2^53).
fn choose(n: u64, k: u64) -> f64 {
    let k = k.min(n - k);
    (0..k).fold(1.0, |acc, i| acc * (n - i) as f64 / (i + 1) as f64)
}

/// Calls `visit` with every k-subset of 0..n (as a membership mask).
fn for_each_subset(n: usize, k: usize, visit: &mut impl FnMut(&[bool])) {
    fn rec(start: usize, left: usize, mask: &mut Vec<bool>, visit: &mut impl FnMut(&[bool])) {
        if left == 0 {
            visit(mask);
            return;
        }
        for i in start..=mask.len() - left {
            mask[i] = true;
            rec(i + 1, left - 1, mask, visit);
            mask[i] = false;
        }
    }
    let mut mask = vec![false; n];
    rec(0, k, &mut mask, visit);
}

/// A two-sample permutation test over group labels, two-sided on `|stat|`: the fraction of
/// relabellings (the first `n_x` of `pooled` being `x`) whose statistic is at least the observed
/// one's in absolute value. Exact when there are at most [`EXACT_PERMUTATIONS`] relabellings;
/// otherwise (count + 1) / (reps + 1) over [`RANDOM_PERMUTATIONS`] seeded random ones.
fn label_permutation(
    pooled: &[f64],
    n_x: usize,
    stat: impl Fn(&[bool]) -> f64,
    seed: u64,
) -> (f64, f64, bool) {
    let n = pooled.len();
    let mut observed_mask = vec![false; n];
    observed_mask[..n_x].iter_mut().for_each(|m| *m = true);
    let observed = stat(&observed_mask).abs();
    let total = choose(n as u64, n_x as u64);
    if total <= EXACT_PERMUTATIONS as f64 {
        let (mut hits, mut all) = (0u64, 0u64);
        for_each_subset(n, n_x, &mut |mask| {
            all += 1;
            if stat(mask).abs() >= observed - TIE {
                hits += 1;
            }
        });
        (observed, hits as f64 / all as f64, true)
    } else {
        let mut rng = SplitMix(seed);
        let mut idx: Vec<usize> = (0..n).collect();
        let mut mask = vec![false; n];
        let mut hits = 0usize;
        for _ in 0..RANDOM_PERMUTATIONS {
            // A partial Fisher-Yates shuffle picks the n_x members of x.
            for i in 0..n_x {
                let j = i + rng.below(n - i);
                idx.swap(i, j);
            }
            mask.iter_mut().for_each(|m| *m = false);
            idx[..n_x].iter().for_each(|&i| mask[i] = true);
            if stat(&mask).abs() >= observed - TIE {
                hits += 1;
            }
        }
        (
            observed,
            (hits + 1) as f64 / (RANDOM_PERMUTATIONS + 1) as f64,
            false,
        )
    }
}

/// The permutation test of mean(x) = mean(y) over seed labels (two-sided), and whether it was
/// exact.
pub fn permutation(x: &[f64], y: &[f64], seed: u64) -> (TestResult, bool) {
    let pooled: Vec<f64> = x.iter().chain(y).copied().collect();
    let total: f64 = pooled.iter().sum();
    let (nx, ny) = (x.len() as f64, y.len() as f64);
    let stat = |mask: &[bool]| {
        let sx: f64 = pooled
            .iter()
            .zip(mask)
            .filter(|(_, m)| **m)
            .map(|(v, _)| v)
            .sum();
        sx / nx - (total - sx) / ny
    };
    let (statistic, p, exact) = label_permutation(&pooled, x.len(), stat, seed);
    (
        TestResult {
            statistic,
            df: None,
            p,
        },
        exact,
    )
}

/// The sign-flip permutation test of mean(d) = 0 (two-sided): every pattern of signs of the
/// paired differences where there are at most 2^20, else [`RANDOM_PERMUTATIONS`] random ones.
pub fn sign_flip(d: &[f64], seed: u64) -> (TestResult, bool) {
    let n = d.len();
    let observed = mean(d).abs();
    let hit = |signs: u64| {
        let s: f64 = d
            .iter()
            .enumerate()
            .map(|(i, x)| if signs >> i & 1 == 1 { -x } else { *x })
            .sum();
        (s / n as f64).abs() >= observed - TIE
    };
    let (p, exact) = if n <= 20 {
        let all = 1u64 << n;
        (
            (0..all).filter(|&s| hit(s)).count() as f64 / all as f64,
            true,
        )
    } else {
        let mut rng = SplitMix(seed);
        let hits = (0..RANDOM_PERMUTATIONS).filter(|_| hit(rng.next())).count();
        ((hits + 1) as f64 / (RANDOM_PERMUTATIONS + 1) as f64, false)
    };
    (
        TestResult {
            statistic: mean(d),
            df: None,
            p,
        },
        exact,
    )
}

/// P(X > Y) + P(X = Y) / 2 over every pair of a seed of `x` and one of `y` (the Mann-Whitney U
/// statistic over n_x n_y; rliable's probability of improvement on one task).
pub fn probability_of_improvement(x: &[f64], y: &[f64]) -> f64 {
    let mut u = 0.0;
    for a in x {
        for b in y {
            u += if a > b {
                1.0
            } else if a == b {
                0.5
            } else {
                0.0
            };
        }
    }
    u / (x.len() * y.len()) as f64
}

/// The smallest two-sided p a permutation test over labels can give with arms of `n_x` and `n_y`:
/// one relabelling of C(n_x + n_y, n_x) is the observed one, and with equal arms its mirror is as
/// extreme (so 2 / C(6, 3) = 0.10 for 3 seeds an arm).
pub fn permutation_floor(n_x: usize, n_y: usize) -> f64 {
    let total = choose((n_x + n_y) as u64, n_x as u64);
    let extreme = if n_x == n_y { 2.0 } else { 1.0 };
    (extreme / total).min(1.0)
}

/// Two independent arms over their seeds (see [`Comparison`]); `seed` seeds the resampling.
pub fn compare(x: &[f64], y: &[f64], seed: u64) -> Comparison {
    let (permutation, permutation_exact) = permutation(x, y, seed);
    Comparison {
        n_x: x.len(),
        n_y: y.len(),
        difference: bootstrap(&[x, y], |g| mean(&g[0]) - mean(&g[1]), BOOTSTRAP_REPS, seed),
        welch: welch(x, y),
        permutation,
        permutation_exact,
        permutation_floor: permutation_floor(x.len(), y.len()),
        improvement: bootstrap(
            &[x, y],
            |g| probability_of_improvement(&g[0], &g[1]),
            BOOTSTRAP_REPS,
            seed ^ 0x9e,
        ),
    }
}

/// Paired arms over the same seeds (see [`PairedComparison`]); `x[i]` and `y[i]` are seed i's.
///
/// # Panics
/// If the arms have different lengths.
pub fn compare_paired(x: &[f64], y: &[f64], seed: u64) -> PairedComparison {
    assert_eq!(x.len(), y.len(), "paired arms need one value per seed each");
    let d: Vec<f64> = x.iter().zip(y).map(|(a, b)| a - b).collect();
    let (permutation, permutation_exact) = sign_flip(&d, seed);
    let improved = d
        .iter()
        .map(|v| {
            if *v > 0.0 {
                1.0
            } else if *v == 0.0 {
                0.5
            } else {
                0.0
            }
        })
        .sum::<f64>()
        / d.len() as f64;
    PairedComparison {
        n: d.len(),
        difference: bootstrap(&[&d], |g| mean(&g[0]), BOOTSTRAP_REPS, seed),
        t_test: one_sample_t(&d),
        permutation,
        permutation_exact,
        improved,
    }
}

/// One-way ANOVA's F test over groups: statistic F, denominator df and p.
fn anova(groups: &[Vec<f64>]) -> TestResult {
    let k = groups.len() as f64;
    let n: f64 = groups.iter().map(|g| g.len() as f64).sum();
    let all: Vec<f64> = groups.iter().flatten().copied().collect();
    let grand = mean(&all);
    let between: f64 = groups
        .iter()
        .map(|g| g.len() as f64 * (mean(g) - grand).powi(2))
        .sum();
    let within: f64 = groups
        .iter()
        .map(|g| {
            let m = mean(g);
            g.iter().map(|x| (x - m).powi(2)).sum::<f64>()
        })
        .sum();
    let (d1, d2) = (k - 1.0, n - k);
    if d1 <= 0.0 || d2 <= 0.0 {
        return TestResult {
            statistic: f64::NAN,
            df: None,
            p: f64::NAN,
        };
    }
    if within == 0.0 {
        let equal = between == 0.0;
        return TestResult {
            statistic: if equal { 0.0 } else { f64::INFINITY },
            df: Some(d2),
            p: if equal { 1.0 } else { 0.0 },
        };
    }
    let f = (between / d1) / (within / d2);
    TestResult {
        statistic: f,
        df: Some(d2),
        p: f_upper_tail(f, d1, d2),
    }
}

/// The Brown-Forsythe test of equal spread (Brown and Forsythe 1974; Levene's test centred on
/// the median, `scipy.stats.levene(x, y, center="median")`): ANOVA on the absolute deviations
/// from each group's median.
pub fn brown_forsythe(x: &[f64], y: &[f64]) -> TestResult {
    let dev = |g: &[f64]| {
        let m = median(g);
        g.iter().map(|v| (v - m).abs()).collect::<Vec<f64>>()
    };
    anova(&[dev(x), dev(y)])
}

/// Gehan's score of run `a` against run `b`: +1 when `a` surely reached the threshold first, -1
/// when `b` surely did, 0 when the censoring leaves it open or they tie.
fn gehan_score(a: &TimeToEvent, b: &TimeToEvent) -> f64 {
    match (a.reached, b.reached) {
        (true, true) => (b.time - a.time).signum() * ((a.time != b.time) as u8 as f64),
        (true, false) if a.time <= b.time => 1.0,
        (false, true) if b.time <= a.time => -1.0,
        _ => 0.0,
    }
}

/// Gehan's U of `x` against `y`: the sum of [`gehan_score`] over every pair of a run of each
/// (positive: `x` reached the threshold first more often).
pub fn gehan_u(x: &[TimeToEvent], y: &[TimeToEvent]) -> f64 {
    x.iter()
        .map(|a| y.iter().map(|b| gehan_score(a, b)).sum::<f64>())
        .sum()
}

/// Gehan's generalised Wilcoxon test (Gehan 1965) of equal times to a threshold, with runs that
/// never reach it right-censored at their last observation; the statistic is the sum of
/// [`gehan_score`] over every pair of a run of `x` and one of `y` (positive: `x` earlier), and the
/// p-value is the two-sided permutation test over run labels (exact up to
/// [`EXACT_PERMUTATIONS`] relabellings).
pub fn gehan(x: &[TimeToEvent], y: &[TimeToEvent], seed: u64) -> (TestResult, bool) {
    let pooled: Vec<TimeToEvent> = x.iter().chain(y).copied().collect();
    let n = pooled.len();
    let scores: Vec<Vec<f64>> = pooled
        .iter()
        .map(|a| pooled.iter().map(|b| gehan_score(a, b)).collect())
        .collect();
    let stat = |mask: &[bool]| {
        let mut u = 0.0;
        for i in 0..n {
            if !mask[i] {
                continue;
            }
            for j in 0..n {
                if !mask[j] {
                    u += scores[i][j];
                }
            }
        }
        u
    };
    let times: Vec<f64> = pooled.iter().map(|t| t.time).collect();
    let mut observed_mask = vec![false; n];
    observed_mask[..x.len()].iter_mut().for_each(|m| *m = true);
    let signed = stat(&observed_mask);
    let (_, p, exact) = label_permutation(&times, x.len(), stat, seed);
    (
        TestResult {
            statistic: signed,
            df: None,
            p,
        },
        exact,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} vs {b}");
    }

    #[test]
    fn welch_matches_scipy() {
        // scipy.stats.ttest_ind([0.948, 0.93, 0.97, 0.95, 0.94], [0.96, 0.92, 0.99, 0.955, 0.93],
        // equal_var=False): t = -0.243629, df = 6.138785, p = 0.815456.
        let x = [0.948, 0.93, 0.97, 0.95, 0.94];
        let y = [0.96, 0.92, 0.99, 0.955, 0.93];
        let w = welch(&x, &y);
        close(w.statistic, -0.243_629, 1e-5);
        close(w.df.unwrap(), 6.138_785, 1e-5);
        close(w.p, 0.815_456, 1e-5);
        // Equal arms without spread: no difference. Unequal ones: undefined, not certain.
        assert_eq!(welch(&[1.0, 1.0], &[1.0, 1.0]).p, 1.0);
        assert!(welch(&[1.0, 1.0], &[0.0, 0.0]).p.is_nan());
        assert!(one_sample_t(&[0.2, 0.2, 0.2]).p.is_nan());
        assert_eq!(one_sample_t(&[0.0, 0.0]).p, 1.0);
    }

    #[test]
    fn the_exact_permutation_test_counts_relabellings() {
        // 3 against 3 fully separated: only the observed split and its mirror are as extreme,
        // 2 of C(6, 3) = 20 relabellings.
        let (t, exact) = permutation(&[3.0, 4.0, 5.0], &[0.0, 1.0, 2.0], 1);
        assert!(exact);
        close(t.p, 0.1, 1e-12);
        let c = compare(&[3.0, 4.0, 5.0], &[0.0, 1.0, 2.0], 1);
        close(c.permutation_floor, 0.1, 1e-12);
        // 2 against 1: three relabellings, no mirror.
        close(permutation_floor(2, 1), 1.0 / 3.0, 1e-12);
        let (t, _) = permutation(&[1.0, 2.0], &[5.0], 1);
        close(t.p, 1.0 / 3.0, 1e-12);
        close(c.improvement.value, 1.0, 1e-12);
        // Identical arms: every relabelling is as extreme.
        let (t, _) = permutation(&[1.0, 2.0], &[1.0, 2.0], 1);
        close(t.p, 1.0, 1e-12);
        // 10 against 10 stays exact (184,756 relabellings).
        let x: Vec<f64> = (0..10).map(|i| i as f64).collect();
        let y: Vec<f64> = (0..10).map(|i| i as f64 + 0.5).collect();
        let (t, exact) = permutation(&x, &y, 1);
        assert!(exact && t.p > 0.5 && t.p < 1.0, "{t:?}");
    }

    #[test]
    fn random_permutations_agree_with_the_exact_test() {
        // 12 against 13: C(25, 12) = 5.2M relabellings, above the exact limit.
        let x: Vec<f64> = (0..12).map(|i| (i as f64 * 0.37).sin() + 0.4).collect();
        let y: Vec<f64> = (0..13).map(|i| (i as f64 * 0.53).cos()).collect();
        let (t, exact) = permutation(&x, &y, 7);
        assert!(!exact);
        // Welch's p is close to the permutation p for samples this size.
        let w = welch(&x, &y);
        assert!((t.p - w.p).abs() < 0.03, "{} vs {}", t.p, w.p);
    }

    #[test]
    fn sign_flips_enumerate_every_pattern() {
        // Four positive differences: only all-plus and all-minus are as extreme: 2 / 16.
        let (t, exact) = sign_flip(&[0.1, 0.2, 0.3, 0.4], 1);
        assert!(exact);
        close(t.p, 0.125, 1e-12);
        let p = compare_paired(&[0.9, 0.8, 0.7, 0.6], &[0.8, 0.6, 0.4, 0.2], 1);
        close(p.difference.value, 0.25, 1e-12);
        close(p.improved, 1.0, 1e-12);
        // scipy.stats.ttest_1samp([0.1, 0.2, 0.3, 0.4], 0): t = 3.873, p = 0.03047.
        close(p.t_test.p, 0.030_466, 1e-5);
    }

    #[test]
    fn the_bootstrap_interval_covers_the_mean_and_is_seeded() {
        let x = [0.1, 0.4, 0.35, 0.8, 0.5, 0.45];
        let a = bootstrap(&[&x], |g| mean(&g[0]), 5000, 3);
        let b = bootstrap(&[&x], |g| mean(&g[0]), 5000, 3);
        assert_eq!(a, b);
        assert!(a.low < a.value && a.value < a.high, "{a:?}");
        // numpy, 400,000 resamples: np.percentile(x[rng.integers(0, 6, (400000, 6))].mean(1),
        // [2.5, 97.5]) = [0.26667, 0.60833].
        close(a.low, 0.266_67, 0.01);
        close(a.high, 0.608_33, 0.01);
        // An unbounded statistic gives an unbounded end, not NaN.
        let ratio = bootstrap(
            &[&[0.1, 0.2, 0.3], &[0.5, 0.5, 0.6]],
            |g| std_dev(&g[0]) / std_dev(&g[1]).max(0.0),
            2000,
            5,
        );
        assert!(ratio.high.is_infinite() && !ratio.low.is_nan(), "{ratio:?}");
        // A constant arm has a point interval.
        let c = bootstrap(&[&[0.5, 0.5, 0.5]], |g| mean(&g[0]), 100, 1);
        assert_eq!((c.low, c.high), (0.5, 0.5));
    }

    #[test]
    fn iqm_trims_a_quarter_from_each_end() {
        // scipy.stats.trim_mean(range(10), 0.25) drops 2 at each end: mean(2..=7) = 4.5.
        close(iqm(&(0..10).map(f64::from).collect::<Vec<_>>()), 4.5, 1e-12);
        // Three values: nothing trimmed.
        close(iqm(&[1.0, 2.0, 9.0]), 4.0, 1e-12);
        close(iqm(&[1.0, 2.0, 3.0, 100.0]), 2.5, 1e-12);
        let s = summarise(&[0.2, 0.4, 0.6], 1);
        close(s.mean.value, 0.4, 1e-12);
        close(s.std, 0.2, 1e-12);
    }

    #[test]
    fn brown_forsythe_matches_scipy() {
        // scipy.stats.levene([1, 2, 3, 4, 5], [2, 4, 6, 8, 30], center="median"):
        // deviations [2, 1, 0, 1, 2] and [4, 2, 0, 2, 24]: F = 1.358794, p = 0.277322.
        let t = brown_forsythe(&[1.0, 2.0, 3.0, 4.0, 5.0], &[2.0, 4.0, 6.0, 8.0, 30.0]);
        close(t.statistic, 1.358_794, 1e-5);
        close(t.p, 0.277_322, 1e-5);
    }

    #[test]
    fn gehan_counts_censored_runs_as_later_where_they_surely_are() {
        let r = |time: f64| TimeToEvent {
            time,
            reached: true,
        };
        let c = |time: f64| TimeToEvent {
            time,
            reached: false,
        };
        // Three fast runs against three that never got there within 1000: x surely earlier in
        // all nine pairs, the most extreme of the 20 relabellings with its mirror.
        let (t, exact) = gehan(&[r(1.0), r(2.0), r(3.0)], &[c(1000.0); 3], 1);
        assert!(exact);
        close(t.statistic, 9.0, 1e-12);
        close(t.p, 0.1, 1e-12);
        close(
            gehan_u(&[r(1.0), r(2.0), r(3.0)], &[c(1000.0); 3]),
            9.0,
            1e-12,
        );
        // A run censored at 5 against one that reached at 10: undecided.
        assert_eq!(gehan_score(&c(5.0), &r(10.0)), 0.0);
        assert_eq!(gehan_score(&r(10.0), &c(5.0)), 0.0);
        assert_eq!(gehan_score(&r(4.0), &c(5.0)), 1.0);
        assert_eq!(gehan_score(&r(4.0), &r(4.0)), 0.0);
        assert_eq!(gehan_score(&r(6.0), &r(4.0)), -1.0);
    }
}
