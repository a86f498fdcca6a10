"""The study's seed-level statistics, recomputed with scipy and rliable.

`intervene study` writes `docs/results/study/claims.json`: every claim with each arm's per-seed
values, its test's p-value, the exact permutation p, and bootstrap intervals. This test recomputes
them from the per-seed values alone: the parametric p-values with scipy (to 1e-6), the permutation
p-values exactly with scipy's `permutation_test`, and the bootstrap intervals with rliable's
`StratifiedIndependentBootstrap` (within Monte-Carlo tolerance).
"""

import json
import math
import pathlib

import numpy as np
import pytest
from scipy import stats

rly = pytest.importorskip("rliable.library")
metrics = pytest.importorskip("rliable.metrics")

# rliable hands `random_state` (a seeded RandomState, for a repeatable test) on to arch's
# bootstrap, which warns that the keyword will be renamed; the warning is arch's, not ours.
pytestmark = pytest.mark.filterwarnings("ignore:random_state is deprecated:FutureWarning")

ROOT = pathlib.Path(__file__).resolve().parents[3]
CLAIMS = ROOT / "docs" / "results" / "study" / "claims.json"
# Bootstrap resamples here (the study uses 20,000; rliable's bootstrap is a Python loop, so fewer
# keep this test under a minute). A percentile bound's Monte-Carlo error grows with the interval's
# width: at 2,000 resamples it stays well under a tenth of the width, plus 0.005.
REPS = 2_000


def bound_tol(low, high):
    return 0.005 + 0.1 * abs(high - low)


def atom_gap(values, bound):
    """With few seeds the bootstrap means take few values (atoms), and a percentile bound sits on
    one of them: two Monte-Carlo estimates of it can land on neighbouring atoms. The gap between
    the atoms on either side of ``bound`` (0 where the arm is too large to enumerate)."""
    n = len(values)
    if n > 6:
        return 0.0
    grids = np.meshgrid(*([values] * n), indexing="ij")
    atoms = np.unique(np.round(sum(grids).ravel() / n, 12))
    below, above = atoms[atoms <= bound + 1e-12], atoms[atoms >= bound - 1e-12]
    lo = below[-1] if len(below) else atoms[0]
    hi = above[0] if len(above) else atoms[-1]
    # The bound is on an atom (lo == hi): allow the larger gap to a neighbour.
    if hi - lo < 1e-12:
        k = int(np.searchsorted(atoms, lo - 1e-12))
        gaps = [atoms[k] - atoms[k - 1] if k > 0 else 0.0, atoms[k + 1] - atoms[k] if k + 1 < len(atoms) else 0.0]
        return max(gaps) + 1e-9
    return hi - lo + 1e-9


def load_claims():
    with CLAIMS.open() as f:
        return json.load(f)["claims"]


def claims_of(test):
    return [c for c in load_claims() if c["test"] == test and math.isfinite(c["p"] or math.nan)]


def arms(c):
    return np.array(c["x"]["values"], float), np.array(c["y"]["values"], float)


def ident(c):
    return f'{c["claim"]} / {c["setup"]}'


def test_the_study_wrote_claims_for_every_test():
    tests = {c["test"] for c in load_claims()}
    assert {"welch", "paired_t", "brown_forsythe", "gehan"} <= tests, tests


@pytest.mark.parametrize("c", claims_of("welch"), ids=ident)
def test_welch_p_and_permutation_p_match_scipy(c):
    x, y = arms(c)
    assert c["p"] == pytest.approx(stats.ttest_ind(x, y, equal_var=False).pvalue, abs=1e-6)
    # The study's two-sided permutation p: the share of relabellings with |mean difference| at
    # least the observed one's; scipy enumerates every relabelling when n_resamples is infinite.
    # Win rates are multiples of 1/1000, so many relabellings tie the observed difference exactly;
    # in floating point a tie can come out a hair below it, and scipy's tolerance (relative, 1e-14
    # of the statistic) misses such ties (2026-12-23: hard against soft in 3v3 `sim`, 10 seeds an
    # arm, scipy 0.2450; counted in exact fractions 46744 of 184756 = 0.2530, the study's figure).
    # Rounding the statistic to 9 decimals makes ties equal, as the study's tolerance of 1e-9 does.
    if math.comb(len(x) + len(y), len(x)) <= 2_000_000:
        res = stats.permutation_test(
            (x, y),
            lambda a, b, axis: np.round(
                np.abs(np.mean(a, axis=axis) - np.mean(b, axis=axis)), 9
            ),
            permutation_type="independent",
            alternative="greater",
            n_resamples=np.inf,
            vectorized=True,
        )
        assert c["permutation_p"] == pytest.approx(res.pvalue, abs=1e-9)


@pytest.mark.parametrize("c", claims_of("welch"), ids=ident)
def test_bootstrap_intervals_match_rliable(c):
    x, y = arms(c)
    bs = rly.StratifiedIndependentBootstrap(x[:, None], y[:, None], seed=0)
    low, high = bs.conf_int(
        lambda a, b: np.array([a.mean() - b.mean()]), reps=REPS, method="percentile"
    )[:, 0]
    assert c["effect"]["value"] == pytest.approx(x.mean() - y.mean(), abs=1e-12)
    tol = bound_tol(low, high)
    assert c["effect"]["low"] == pytest.approx(low, abs=tol)
    assert c["effect"]["high"] == pytest.approx(high, abs=tol)
    # The probability of improvement and its interval (rliable's metric on one task).
    point, interval = rly.get_interval_estimates(
        {"xy": (x[:, None], y[:, None])},
        metrics.probability_of_improvement,
        reps=REPS,
        random_state=np.random.RandomState(0),
    )
    assert c["improvement"]["value"] == pytest.approx(point["xy"], abs=1e-12)
    # P(X > Y) over n x m pairs moves in steps of 1 / (n m): allow one step, or the Monte-Carlo
    # tolerance of a bound where that is larger (with 10 seeds an arm the interval is about 0.5
    # wide, and two estimates of a bound from 2,000 and 20,000 resamples differ by more than one
    # step of 0.01: the study's lower bound 0.155 against rliable's 0.17 for hard against soft in
    # 3v3 `sim`, 2026-12-23, with rliable unseeded).
    lo, hi = (float(b) for b in np.ravel(interval["xy"]))
    tol = max(1.0 / (len(x) * len(y)) + 1e-9, bound_tol(lo, hi))
    assert c["improvement"]["low"] == pytest.approx(lo, abs=tol)
    assert c["improvement"]["high"] == pytest.approx(hi, abs=tol)
    # Each arm's mean and its interval.
    for arm, v in (("x", x), ("y", y)):
        point, interval = rly.get_interval_estimates(
            {"a": v[:, None]},
            lambda s: np.array([metrics.aggregate_mean(s)]),
            reps=REPS,
            random_state=np.random.RandomState(0),
        )
        assert c[arm]["mean"]["value"] == pytest.approx(point["a"][0], abs=1e-12)
        lo, hi = interval["a"][0, 0], interval["a"][1, 0]
        assert c[arm]["mean"]["low"] == pytest.approx(lo, abs=max(bound_tol(lo, hi), atom_gap(v, lo)))
        assert c[arm]["mean"]["high"] == pytest.approx(hi, abs=max(bound_tol(lo, hi), atom_gap(v, hi)))


@pytest.mark.parametrize("c", claims_of("paired_t"), ids=ident)
def test_paired_p_and_sign_flip_p_match_scipy(c):
    x, y = arms(c)
    d = x - y
    if np.ptp(d) == 0:
        pytest.skip("no spread in the differences")
    assert c["p"] == pytest.approx(stats.ttest_rel(x, y).pvalue, abs=1e-6)
    res = stats.permutation_test(
        (d,),
        # Rounded as above, so that ties are ties.
        lambda a, axis: np.round(np.abs(np.mean(a, axis=axis)), 9),
        permutation_type="samples",
        alternative="greater",
        n_resamples=np.inf,
        vectorized=True,
    )
    assert c["permutation_p"] == pytest.approx(res.pvalue, abs=1e-9)


@pytest.mark.parametrize("c", claims_of("brown_forsythe"), ids=ident)
def test_brown_forsythe_matches_scipy_levene_on_the_median(c):
    x, y = arms(c)
    assert c["p"] == pytest.approx(stats.levene(x, y, center="median").pvalue, abs=1e-6)


def test_holm_is_over_the_claims_and_nothing_else():
    claims = [c for c in load_claims() if c["p"] is not None and math.isfinite(c["p"])]
    p = np.array([c["p"] for c in claims])
    order = np.argsort(p, kind="stable")
    m = len(p)
    adjusted = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adjusted[i] = running
    for c, a in zip(claims, adjusted):
        assert c["holm_p"] == pytest.approx(a, abs=1e-12), ident(c)
        if c["verdict"] == "reproduced":
            assert a < 0.05
