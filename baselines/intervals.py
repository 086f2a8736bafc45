"""Confidence intervals for the figures of ``formation-env evaluate`` and the suite (the rliable protocol's pieces).

Every rate and mean the project prints carries a 95 % interval computed here, with one setting for all of them
(``IntervalSettings``, written into every table and CSV):

* **rates** (share of episodes that reached the formation, crashed ...) of one policy: the Wilson score interval of
  k successes in n episodes (``scipy.stats.binomtest(k, n).proportion_ci(method="wilson")``);
* **means** (time to formation, final RMS error, speed violations, compute) of one policy: the percentile bootstrap
  of ``scipy.stats.bootstrap`` over episodes;
* a **seed set** (several training seeds of one recipe; rates, widened to contain the pooled Wilson interval, and
  means): the two-level bootstrap
  (``two_level_bootstrap``): each resample draws the training seeds with replacement, then each drawn seed's
  episodes with replacement (the hierarchical bootstrap of Davison and Hinkley, *Bootstrap Methods and their
  Application*, 1997, sec. 3.8, which scipy does not provide). The interval so covers the variation between
  training runs, not only between episodes: with 2 seeds it is wide, as it should be. (Resampling the episodes
  within each seed only, rliable's stratified bootstrap with the seeds as strata, would give an interval conditional
  on these seeds: the first version did so, and two seeds of 0.65 and 1.06 cm read "0.80 [0.79, 0.80]".) The
  per-seed spread of a figure is reported beside it (``baselines.evaluate.summarise``);
* ``stratified_bootstrap`` (each stratum resampled within itself) is the aggregate's tool across conditions
  (``baselines.aggregate``: the conditions are rliable's tasks).

The bootstrap draws from its own generator seeded with ``IntervalSettings.seed``: the same inputs give the same
interval. ``rliable`` itself is not used: version 1.2.0 caps ``arch`` below 8, and arch 7.2 does not import with the
pandas 3 that ray pulls (``TypeError: deprecate_kwarg() missing 1 required positional argument``); scipy provides
each piece used here.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class IntervalSettings:
    """How every interval is computed.

    Attributes:
        level: confidence level (0.95: a 95 % interval).
        n_resamples: bootstrap resamples per interval.
        seed: seed of the bootstrap's generator (the same inputs give the same interval).
        rate_method: ``"wilson"`` (one stratum) for rates.
        mean_method: scipy's bootstrap method for means (``"percentile"``, as rliable).
    """

    level: float = 0.95
    n_resamples: int = 5000
    seed: int = 0
    rate_method: str = "wilson"
    mean_method: str = "percentile"

    def __post_init__(self) -> None:
        if not (0.5 <= self.level < 1.0):
            raise ValueError(f"IntervalSettings.level must be in [0.5, 1), got {self.level!r}")
        if isinstance(self.n_resamples, bool) or not isinstance(self.n_resamples, int) or self.n_resamples < 100:
            raise ValueError(f"IntervalSettings.n_resamples must be an int >= 100, got {self.n_resamples!r}")
        if self.rate_method != "wilson":
            raise ValueError(f"IntervalSettings.rate_method must be 'wilson', got {self.rate_method!r}")
        if self.mean_method not in ("percentile", "basic", "BCa"):
            raise ValueError(f"IntervalSettings.mean_method must be percentile, basic or BCa, got {self.mean_method!r}")

    def describe(self) -> str:
        """One sentence for ``suite.md`` / ``table.md``."""
        return (f"Intervals: {self.level:.0%}; rates by the Wilson score interval, means by the percentile "
                f"bootstrap over episodes; a seed set (several training seeds) by the two-level bootstrap (training "
                f"seeds, then episodes within each, resampled), {self.n_resamples} resamples, generator seed "
                f"{self.seed} (`baselines.intervals`).")

    def columns(self) -> dict[str, object]:
        """The settings as CSV columns (one value per row)."""
        return {"ci_level": self.level, "ci_rates": self.rate_method, "ci_means": f"bootstrap-{self.mean_method}",
                "ci_resamples": self.n_resamples, "ci_seed": self.seed}


DEFAULT_INTERVALS = IntervalSettings()

Interval = tuple[float, float, float]
"""``(estimate, lo, hi)``; NaN where there is nothing to estimate."""
NAN_INTERVAL: Interval = (math.nan, math.nan, math.nan)


def wilson(successes: int, n: int, level: float = DEFAULT_INTERVALS.level) -> Interval:
    """``(k / n, lo, hi)``: the Wilson score interval of ``successes`` in ``n`` trials (scipy's ``binomtest``)."""
    from scipy.stats import binomtest

    if isinstance(n, bool) or n < 0 or successes < 0 or successes > n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes!r}, n={n!r}")
    if n == 0:
        return NAN_INTERVAL
    ci = binomtest(int(successes), int(n)).proportion_ci(confidence_level=level, method="wilson")
    return successes / n, float(ci.low), float(ci.high)


def _clean_strata(strata: Sequence[Sequence[float]]) -> list[np.ndarray]:
    arrays = [np.asarray(s, dtype=np.float64).ravel() for s in strata]
    arrays = [a[np.isfinite(a)] for a in arrays]
    return [a for a in arrays if a.size > 0]


def stratified_bootstrap(strata: Sequence[Sequence[float]], statistic: Callable[[np.ndarray], float] = np.mean,
                         settings: IntervalSettings = DEFAULT_INTERVALS) -> Interval:
    """``(statistic(all samples), lo, hi)``: the bootstrap interval of ``statistic`` over the pooled samples, each
    stratum resampled within itself (``scipy.stats.bootstrap`` with one sample per stratum, ``paired=False``).

    Non-finite samples are dropped (an undefined figure of an episode is not a sample); NaN with no sample left; a
    zero-width interval when every sample is equal, or when a single sample is left (no spread can be resampled).
    """
    from scipy.stats import bootstrap

    arrays = _clean_strata(strata)
    if not arrays:
        return NAN_INTERVAL
    pooled = np.concatenate(arrays)
    estimate = float(statistic(pooled))
    if pooled.size == 1 or np.all(pooled == pooled[0]):
        return estimate, estimate, estimate

    # scipy resamples strata of two or more samples; a stratum of one sample enters every resample as it is
    multi = [a for a in arrays if a.size > 1]
    single = [a for a in arrays if a.size == 1]
    if not multi:  # one sample per stratum (one figure per seed): resample the strata's values as one sample
        multi, single = [np.concatenate(single)], []
    fixed = np.concatenate(single) if single else np.empty(0)

    def pooled_statistic(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
        # vectorized: the resamples' batch axes lead, the observations are the last axis
        constant = np.broadcast_to(fixed, samples[0].shape[:-1] + fixed.shape)
        pooled = np.concatenate([*samples, constant], axis=-1)
        if statistic in (np.mean, np.median):
            return statistic(pooled, axis=-1)
        return np.apply_along_axis(statistic, -1, pooled)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # degenerate resamples of a stratum: scipy warns
        result = bootstrap(tuple(multi), pooled_statistic, n_resamples=settings.n_resamples,
                           confidence_level=settings.level, method=settings.mean_method, paired=False,
                           vectorized=True, random_state=np.random.default_rng(settings.seed))
    lo, hi = float(result.confidence_interval.low), float(result.confidence_interval.high)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return estimate, estimate, estimate
    return estimate, min(lo, estimate), max(hi, estimate)


def two_level_bootstrap(groups: Sequence[Sequence[float]], statistic: Callable[[np.ndarray], float] = np.mean,
                        settings: IntervalSettings = DEFAULT_INTERVALS) -> Interval:
    """``(statistic(all samples), lo, hi)`` for samples grouped by training seed: the percentile interval of the
    two-level bootstrap (module docstring): each of ``settings.n_resamples`` resamples draws as many groups as there
    are, with replacement, then each drawn group's samples with replacement, and pools them.

    Non-finite samples are dropped, and groups left empty; with one group left it is ``stratified_bootstrap``."""
    arrays = _clean_strata(groups)
    if len(arrays) < 2:
        return stratified_bootstrap(arrays, statistic, settings)
    pooled = np.concatenate(arrays)
    estimate = float(statistic(pooled))
    if np.all(pooled == pooled[0]):
        return estimate, estimate, estimate
    rng = np.random.default_rng(settings.seed)
    n_groups = len(arrays)
    values = np.empty(settings.n_resamples)
    for b in range(settings.n_resamples):
        drawn = rng.integers(n_groups, size=n_groups)
        values[b] = statistic(np.concatenate([arrays[g][rng.integers(arrays[g].size, size=arrays[g].size)]
                                              for g in drawn]))
    return percentile_interval(values, estimate, settings.level)


def percentile_interval(resampled: np.ndarray, estimate: float, level: float) -> Interval:
    """``(estimate, lo, hi)``: the percentile interval of a bootstrap's resampled statistics, widened to contain the
    estimate."""
    tail = 100.0 * (1.0 - level) / 2.0
    lo, hi = (float(v) for v in np.percentile(resampled, [tail, 100.0 - tail]))
    return estimate, min(lo, estimate), max(hi, estimate)


def rate_interval(outcomes_by_stratum: Sequence[Sequence[bool]], settings: IntervalSettings = DEFAULT_INTERVALS
                  ) -> Interval:
    """The share of True outcomes with its interval: Wilson for one group of episodes; for several (the training
    seeds of a seed set) the two-level bootstrap, widened to contain the Wilson interval of the pooled episodes (a
    bootstrap of outcomes that are all equal has no width: 40 of 40 would read [100, 100])."""
    strata = [np.asarray(s, dtype=bool).ravel() for s in outcomes_by_stratum]
    strata = [s for s in strata if s.size]
    if not strata:
        return NAN_INTERVAL
    if len(strata) == 1:
        return wilson(int(strata[0].sum()), int(strata[0].size), settings.level)
    est, lo, hi = two_level_bootstrap([s.astype(np.float64) for s in strata], np.mean, settings)
    pooled = np.concatenate(strata)
    _, w_lo, w_hi = wilson(int(pooled.sum()), int(pooled.size), settings.level)
    return est, min(lo, w_lo), max(hi, w_hi)


def scaled(interval: Interval, factor: float) -> Interval:
    """``interval`` times ``factor`` (a share to percent, metres to centimetres)."""
    return tuple(float(v) * factor for v in interval)  # type: ignore[return-value]


def format_interval(estimate: float, lo: float, hi: float, fmt: str = "{:.2f}", unit: str = "") -> str:
    """``0.48 cm [0.41, 0.55]``; ``-`` for an undefined estimate; the bracket left out when the interval is."""
    if not math.isfinite(estimate):
        return "-"
    text = fmt.format(estimate) + (f" {unit}" if unit else "")
    if math.isfinite(lo) and math.isfinite(hi):
        text += f" [{fmt.format(lo)}, {fmt.format(hi)}]"
    return text


def intervals_overlap(a: tuple[float, float], b: tuple[float, float]) -> bool:
    """Whether the closed intervals ``a = (lo, hi)`` and ``b`` share a point (False if either is undefined)."""
    if not all(math.isfinite(v) for v in (*a, *b)):
        return False
    return a[0] <= b[1] and b[0] <= a[1]
