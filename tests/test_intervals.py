"""``baselines.intervals`` against known cases, and ``baselines.aggregate``'s score and aggregates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from baselines import aggregate as ag
from baselines import intervals as iv
from baselines.evaluate import EpisodeMetrics


def test_wilson_interval_by_hand():
    # Wilson score interval, z = 1.959964: (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)
    k, n, z = 8, 10, 1.959963984540054
    p = k / n
    centre, half = p + z * z / (2 * n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    lo, hi = (centre - half) / (1 + z * z / n), (centre + half) / (1 + z * z / n)
    est, got_lo, got_hi = iv.wilson(k, n)
    assert est == 0.8 and got_lo == pytest.approx(lo, abs=1e-12) and got_hi == pytest.approx(hi, abs=1e-12)
    assert iv.wilson(0, 6)[1] == 0.0 and iv.wilson(6, 6)[2] == 1.0  # the interval stays inside [0, 1]
    assert iv.wilson(1, 6)[1:] == pytest.approx((0.0301, 0.5635), abs=1e-4)  # one episode of six (by the formula above)
    with pytest.raises(ValueError, match="successes"):
        iv.wilson(7, 6)


def test_bootstrap_of_a_fixed_sample_is_scipys_percentile_interval_and_reproducible():
    from scipy.stats import bootstrap

    x = np.array([0.41, 0.52, 0.47, 0.55, 0.44, 0.61, 0.39, 0.50, 0.48, 0.45])
    est, lo, hi = iv.stratified_bootstrap([x])
    ref = bootstrap((x,), np.mean, n_resamples=5000, method="percentile", confidence_level=0.95,
                    random_state=np.random.default_rng(0)).confidence_interval
    assert est == pytest.approx(x.mean()) and (lo, hi) == pytest.approx((ref.low, ref.high), abs=1e-12)
    assert iv.stratified_bootstrap([x]) == (est, lo, hi)  # the same inputs, the same interval
    # the percentile interval of the mean of n = 10 lies near mean -+ 1.96 s / sqrt(n) (normal approximation)
    half = 1.96 * x.std(ddof=0) / math.sqrt(len(x))
    assert lo == pytest.approx(x.mean() - half, abs=0.01) and hi == pytest.approx(x.mean() + half, abs=0.01)
    other = iv.stratified_bootstrap([x], settings=iv.IntervalSettings(seed=1))
    assert other[1:] != (lo, hi)  # the seed is used


def test_stratified_bootstrap_resamples_within_strata():
    # two strata with very different means: resampling within them keeps each one's share, so the pooled mean
    # varies far less than if the pooled sample were resampled as one
    a, b = np.zeros(10), np.full(10, 10.0)
    a[0], b[0] = 1.0, 11.0
    _, lo, hi = iv.stratified_bootstrap([a, b])
    _, lo1, hi1 = iv.stratified_bootstrap([np.concatenate([a, b])])
    assert hi - lo < 0.5 * (hi1 - lo1)
    assert iv.stratified_bootstrap([[1.0], [2.0, 3.0]])[0] == 2.0  # a one-sample stratum enters every resample


def test_degenerate_and_empty_samples():
    assert iv.stratified_bootstrap([[2.0, 2.0, 2.0]]) == (2.0, 2.0, 2.0)
    assert all(math.isnan(v) for v in iv.stratified_bootstrap([[np.nan]]))
    assert iv.rate_interval([[True, True, False]])[0] == pytest.approx(2 / 3)
    assert iv.format_interval(0.48, 0.41, 0.55, unit="cm") == "0.48 cm [0.41, 0.55]"
    assert iv.format_interval(math.nan, 0, 1) == "-"
    with pytest.raises(ValueError, match="n_resamples"):
        iv.IntervalSettings(n_resamples=10)


def _metric(final_rms: float, crashed: bool = False, seed: str = "") -> EpisodeMetrics:
    nan = float("nan")
    return EpisodeMetrics(seed=0, steps=10, crashed=crashed, termination_reason="", reached=not crashed,
                          outcome="held", time_to_formation=nan, final_rms=final_rms, mean_error=nan, connected=1.0,
                          speed_violations=0.0, peak_speed=0.0, peak_speed_time=0.0, effort=0.0,
                          follower_compute_ms=0.0, leader_compute_ms=0.0, train_seed=seed)


def test_normalised_score_is_one_at_the_nmpc_error_zero_at_hover_and_for_crashes():
    assert ag.normalised_score(_metric(ag.E_NMPC_CM / 100)) == pytest.approx(1.0)
    assert ag.normalised_score(_metric(ag.E_HOVER_CM / 100)) == pytest.approx(0.0)
    assert ag.normalised_score(_metric(5.0)) == 0.0  # worse than hover: clipped at 0
    assert ag.normalised_score(_metric(0.001, crashed=True)) == 0.0
    assert ag.normalised_score(_metric(0.0025)) > 1.0  # closer than the NMPC's nominal error


def test_probability_of_improvement_and_iqm():
    good = {"c1": [_metric(0.005)] * 5, "c2": [_metric(0.006)] * 5}
    bad = {"c1": [_metric(0.05)] * 5, "c2": [_metric(0.5)] * 5}
    assert ag.probability_of_improvement(good, bad)[0] == 1.0
    assert ag.probability_of_improvement(bad, good)[0] == 0.0
    assert ag.probability_of_improvement(good, good)[0] == 0.5  # ties count half
    mixed = {"c1": [_metric(0.005), _metric(0.05), _metric(0.005), _metric(0.05)]}
    p, lo, hi = ag.probability_of_improvement(mixed, {"c1": [_metric(0.01)] * 4})
    assert p == 0.5 and lo < 0.5 < hi  # not resolved
    assert ag.iqm(np.array([0.0, 1.0, 2.0, 3.0, 100.0, -100.0, 1.5, 2.5])) == pytest.approx(1.75)
    rows = ag.aggregate_rows({("c1", "a", "nmpc"): good["c1"], ("c2", "a", "nmpc"): good["c2"],
                              ("c1", "b", "nmpc"): bad["c1"], ("c2", "b", "nmpc"): bad["c2"]})
    a, b = rows
    assert a["controller"] == "a" and a["p_better_than_b"] == 1.0 and b["p_better_than_a"] == 0.0
    assert a["iqm_score_lo"] <= a["iqm_score"] <= a["iqm_score_hi"] and a["iqm_score"] > b["iqm_score"]
    share, lo, hi = ag.profile([[0.2, 0.4, 0.9, 1.1]], np.array([0.0, 0.5, 1.0, 2.0]))
    np.testing.assert_array_equal(share, [1.0, 0.5, 0.25, 0.0])
    assert np.all(lo <= share) and np.all(share <= hi)


def test_a_seed_set_interval_covers_the_variation_between_training_seeds():
    """Two training seeds whose episodes sit at 0.65 and 1.06 cm: the two-level bootstrap (seeds, then episodes)
    spans most of the gap between them, as the seeds disagree; resampling within each seed only (the stratified
    bootstrap) would be a few hundredths wide. One group is the ordinary bootstrap over episodes; reproducible."""
    rng = np.random.default_rng(3)
    seeds = [0.65 + 0.01 * rng.standard_normal(20), 1.06 + 0.01 * rng.standard_normal(20)]
    est, lo, hi = iv.two_level_bootstrap(seeds)
    assert est == pytest.approx(np.concatenate(seeds).mean())
    assert lo < 0.70 and hi > 1.00  # draws of (a, a) and (b, b) are a quarter of the resamples each
    _, s_lo, s_hi = iv.stratified_bootstrap(seeds)
    assert s_hi - s_lo < 0.02
    assert iv.two_level_bootstrap(seeds) == (est, lo, hi)
    assert iv.two_level_bootstrap(seeds[:1]) == iv.stratified_bootstrap(seeds[:1])
    # rates of a seed set: the same two-level bootstrap; a seed that always reached and one that never did
    r_est, r_lo, r_hi = iv.rate_interval([[True] * 10, [False] * 10])
    assert r_est == 0.5 and r_lo == 0.0 and r_hi == 1.0
    # all 40 reached: not a zero-width interval, at least Wilson's of the pooled episodes
    assert iv.rate_interval([[True] * 20, [True] * 20])[1:] == pytest.approx(iv.wilson(40, 40)[1:])


def test_the_aggregate_of_a_seed_set_resamples_its_training_seeds():
    """A seed set whose seed "0" scores about 1 and seed "1" about 0.3 in both conditions: its IQM interval spans
    the two seeds (the seeds are resampled, one draw for both conditions), not only the episodes around the pooled
    IQM; a single-seed controller keeps the stratified bootstrap over episodes."""
    import dataclasses

    rng = np.random.default_rng(5)

    def episodes(error_m: float, seed: str) -> list[EpisodeMetrics]:
        return [dataclasses.replace(_metric(error_m * (1 + 0.02 * rng.standard_normal())), train_seed=seed)
                for _ in range(10)]

    metrics = {(c, "set", "pd"): episodes(0.005, "0") + episodes(0.2, "1") for c in ("c1", "c2")}
    row = ag.aggregate_rows(metrics)[0]
    assert row["iqm_score_lo"] < 0.35 and row["iqm_score_hi"] > 0.95  # from "both draws seed 1" to "both seed 0"
    one = {(c, "one", "pd"): episodes(0.005, "") + episodes(0.2, "") for c in ("c1", "c2")}
    single = ag.aggregate_rows(one)[0]  # the same scores as one policy's episodes: resampled as episodes only
    assert single["iqm_score_hi"] - single["iqm_score_lo"] < row["iqm_score_hi"] - row["iqm_score_lo"] - 0.2


def test_probability_of_improvement_resamples_a_seed_sets_training_seeds():
    """A seed set whose seed "0" always beats B and seed "1" always loses to it: P(set > B) is 0.5, and its interval
    spans draws of (0, 0) to (1, 1), near [0, 1] (the seeds disagree); the same episodes as one policy's (no seed
    labels) give the episode-only bootstrap, far narrower. Reproducible."""
    import dataclasses

    rng = np.random.default_rng(7)

    def episodes(error_m: float, seed: str, n: int = 10) -> list[EpisodeMetrics]:
        return [dataclasses.replace(_metric(error_m * (1 + 0.02 * rng.standard_normal())), train_seed=seed)
                for _ in range(n)]

    b = {c: episodes(0.02, "", 20) for c in ("c1", "c2")}
    seed_set = {c: episodes(0.005, "0") + episodes(0.2, "1") for c in ("c1", "c2")}
    p, lo, hi = ag.probability_of_improvement(seed_set, b)
    assert p == pytest.approx(0.5) and lo < 0.1 and hi > 0.9
    assert ag.probability_of_improvement(seed_set, b) == (p, lo, hi)
    as_one = {c: [dataclasses.replace(m, train_seed="") for m in items] for c, items in seed_set.items()}
    p1, lo1, hi1 = ag.probability_of_improvement(as_one, b)
    assert p1 == pytest.approx(p) and hi1 - lo1 < 0.5 * (hi - lo)
    # the other side a seed set: the same symmetry
    q, q_lo, q_hi = ag.probability_of_improvement(b, seed_set)
    assert q == pytest.approx(0.5) and q_lo < 0.1 and q_hi > 0.9


def test_the_counting_probability_of_improvement_equals_the_pairwise_one():
    """``_p_greater_1d`` (sorted counts, used per bootstrap resample) gives the pairwise comparison's value, ties
    counted half, on samples with many ties and of unequal sizes."""
    rng = np.random.default_rng(11)
    for _ in range(50):
        xs = [np.round(rng.random(rng.integers(1, 40)), 1) for _ in range(3)]
        ys = [np.round(rng.random(rng.integers(1, 40)), 1) for _ in range(3)]
        assert ag._p_greater_1d(xs, ys) == pytest.approx(float(ag._p_greater(xs, ys)), abs=1e-12)
    assert ag._p_greater_1d([np.array([1.0, 1.0])], [np.array([1.0])]) == 0.5
    assert ag._p_greater_1d([np.array([1.0]), np.empty(0)], [np.array([0.0]), np.array([2.0])]) == 1.0
    assert math.isnan(ag._p_greater_1d([np.empty(0)], [np.array([1.0])]))
