"""Aggregates across the suite's conditions, as the field reports them (Agarwal et al. 2021, the rliable protocol).

**The normalised score** of one episode (``normalised_score``), defined once here and used by every aggregate:

    score = log(E_HOVER / e) / log(E_HOVER / E_NMPC), clipped below at 0,

where e is the episode's final RMS formation error [cm] (``EpisodeMetrics.final_rms``: followers, last quarter of
the episode). A crashed episode scores 0. ``E_NMPC = 0.5 cm`` is the paper NMPC's nominal final error on paper-2
(0.48 cm in ``formation-env paper``, 0.47-0.49 cm over the suite's nominal episodes), so 1 means "as close to the
slots as the paper's NMPC in nominal conditions" (above 1 is closer); ``E_HOVER = 100 cm`` is where hovering
followers are after 20-40 s of the paper's path (the leader flies 1-2 m away at 0.05 m/s; hover followers end 1.0 m
(20 s) to 2.0 m (40 s) off their slots), so 0 means "no better than doing nothing". The scale is logarithmic
because the errors span three decades (0.3 cm to 2 m): on a linear scale 6 cm and 0.5 cm would both score about 1.

Across conditions (strata: conditions), per controller and leader:

* **IQM** (and the mean): the interquartile mean of the pooled episode scores (``scipy.stats.trim_mean(scores,
  0.25)``), with the bootstrap interval stratified by condition (``baselines.intervals``); for a seed set the
  training seeds are resampled first, one draw for every condition, then the episodes (``_seed_set_bootstrap``);
* **probability of improvement** P(A > B): per condition the probability that an episode of A scores above one of
  B (ties count half: the Mann-Whitney U statistic over n_A n_B, ``scipy.stats.mannwhitneyu``), averaged over the
  conditions, with a stratified bootstrap interval (A's and B's episodes resampled within each condition; where A
  or B is a seed set, the two-level bootstrap: each resample draws A's and B's training seeds with replacement, one
  draw for every condition, then the drawn seeds' episodes within each condition, ``_seed_set_draw``);
* **performance profile**: the share of episodes whose score exceeds tau, for tau in [0, 1.5], with a
  pointwise bootstrap band (``plot_profiles``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from baselines.intervals import DEFAULT_INTERVALS, IntervalSettings, percentile_interval, stratified_bootstrap
from baselines.metrics import EpisodeMetrics

E_NMPC_CM = 0.5
"""[cm] Score 1: the paper NMPC's nominal final RMS error on paper-2."""
E_HOVER_CM = 100.0
"""[cm] Score 0: hovering followers after the paper's path has carried the leader away."""
PROFILE_TAUS = np.linspace(0.0, 1.5, 61)


def normalised_score(metric: EpisodeMetrics) -> float:
    """The episode's normalised score (module docstring): 0 for a crash, else the log-scaled final error."""
    error_cm = 100.0 * metric.final_rms
    if metric.crashed or not math.isfinite(error_cm):
        return 0.0
    error_cm = max(error_cm, 1e-6)
    return max(0.0, math.log(E_HOVER_CM / error_cm) / math.log(E_HOVER_CM / E_NMPC_CM))


def iqm(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean (``scipy.stats.trim_mean`` with 25 % cut at each end)."""
    from scipy.stats import trim_mean

    return trim_mean(values, 0.25, axis=axis)


def _by_controller(metrics: dict[tuple[str, str, str], list[EpisodeMetrics]]
                   ) -> dict[tuple[str, str], dict[str, list[EpisodeMetrics]]]:
    """``(controller, leader) -> {condition: episodes}``."""
    out: dict[tuple[str, str], dict[str, list[EpisodeMetrics]]] = {}
    for (condition, controller, leader), items in metrics.items():
        out.setdefault((controller, leader), {})[condition] = list(items)
    return out


def _strata(by_condition: dict[str, list[EpisodeMetrics]]) -> list[list[float]]:
    """Scores per stratum: one per condition and training seed."""
    strata: list[list[float]] = []
    for items in by_condition.values():
        seeds: dict[str, list[float]] = {}
        for m in items:
            seeds.setdefault(m.train_seed, []).append(normalised_score(m))
        strata.extend(seeds.values())
    return strata


def _scores_by_seed(by_condition: dict[str, list[EpisodeMetrics]], conditions: Sequence[str]
                    ) -> tuple[list[str], list[dict[str, np.ndarray]]]:
    """The training seeds and, per condition, each seed's episode scores."""
    seeds = sorted({m.train_seed for c in conditions for m in by_condition[c]})
    scores = [{seed: np.array([normalised_score(m) for m in by_condition[c] if m.train_seed == seed])
               for seed in seeds} for c in conditions]
    return seeds, scores


def _seed_set_draw(seeds: list[str], scores: list[dict[str, np.ndarray]], rng: np.random.Generator
                   ) -> list[np.ndarray]:
    """One two-level resample of a seed set: the training seeds drawn with replacement (one draw for every
    condition: one training run is one policy under all of them), then each drawn seed's episodes within each
    condition; per condition the resampled scores."""
    drawn = [seeds[i] for i in rng.integers(len(seeds), size=len(seeds))]
    out = []
    for per_seed in scores:
        parts = [per_seed[seed][rng.integers(per_seed[seed].size, size=per_seed[seed].size)]
                 for seed in drawn if per_seed[seed].size]
        out.append(np.concatenate(parts) if parts else np.empty(0))
    return out


def _seed_set_bootstrap(by_condition: dict[str, list[EpisodeMetrics]], statistic: Callable[[np.ndarray], float],
                        settings: IntervalSettings) -> tuple[float, float, float]:
    """The aggregate of a seed set (several training seeds): the two-level bootstrap of ``_seed_set_draw``
    (stratified by condition). One seed: ``stratified_bootstrap`` over the conditions' episodes."""
    seeds, scores = _scores_by_seed(by_condition, list(by_condition))
    if len(seeds) < 2:
        return stratified_bootstrap(_strata(by_condition), statistic, settings)
    pooled = np.concatenate([a for per_seed in scores for a in per_seed.values()])
    estimate = float(statistic(pooled))
    rng = np.random.default_rng(settings.seed)
    values = np.empty(settings.n_resamples)
    for b in range(settings.n_resamples):
        values[b] = statistic(np.concatenate(_seed_set_draw(seeds, scores, rng)))
    return percentile_interval(values, estimate, settings.level)


def _p_greater(xs: Sequence[np.ndarray], ys: Sequence[np.ndarray]) -> np.ndarray:
    """Per pair of samples (one per condition) the probability that x scores above y, ties half (the Mann-Whitney U
    over n_x n_y), averaged over the pairs; vectorised over leading batch axes."""
    per_condition = []
    for x, y in zip(xs, ys):
        greater = (x[..., :, None] > y[..., None, :]).mean(axis=(-1, -2))
        ties = (x[..., :, None] == y[..., None, :]).mean(axis=(-1, -2))
        per_condition.append(greater + 0.5 * ties)
    return np.mean(per_condition, axis=0)


def _p_greater_1d(xs: Sequence[np.ndarray], ys: Sequence[np.ndarray]) -> float:
    """``_p_greater`` for one-dimensional samples by counting (sorted y: the y below each x and the ties), O(n log n)
    instead of the n_x n_y comparisons; the two-level bootstrap calls it once per resample. A condition in which a
    resample drew no episode of A or of B is left out of that resample's mean (NaN when none is left)."""
    per_condition = []
    for x, y in zip(xs, ys):
        if not (x.size and y.size):
            continue
        y_sorted = np.sort(y)
        below = np.searchsorted(y_sorted, x, side="left").sum()
        below_or_tied = np.searchsorted(y_sorted, x, side="right").sum()
        per_condition.append(0.5 * (below + below_or_tied) / (x.size * y.size))
    return float(np.mean(per_condition)) if per_condition else math.nan


def probability_of_improvement(a: dict[str, list[EpisodeMetrics]], b: dict[str, list[EpisodeMetrics]],
                               settings: IntervalSettings = DEFAULT_INTERVALS) -> tuple[float, float, float]:
    """P(A > B) over the conditions both flew (module docstring), ``(estimate, lo, hi)``. Where A or B holds
    several training seeds its seeds are resampled too (``_seed_set_draw``, percentile interval); else scipy's
    stratified bootstrap over the episodes."""
    from scipy.stats import bootstrap

    conditions = [c for c in a if c in b]
    if not conditions:
        return math.nan, math.nan, math.nan
    seeds_a, scores_a = _scores_by_seed(a, conditions)
    seeds_b, scores_b = _scores_by_seed(b, conditions)
    xs = [np.concatenate(list(s.values())) for s in scores_a]
    ys = [np.concatenate(list(s.values())) for s in scores_b]
    estimate = float(_p_greater(xs, ys))
    n_resamples = min(settings.n_resamples, 2000)
    if len(seeds_a) > 1 or len(seeds_b) > 1:
        rng = np.random.default_rng(settings.seed)
        values = np.empty(n_resamples)
        for k in range(n_resamples):
            values[k] = _p_greater_1d(_seed_set_draw(seeds_a, scores_a, rng), _seed_set_draw(seeds_b, scores_b, rng))
        return percentile_interval(values, estimate, settings.level)
    samples = [s for pair in zip(xs, ys) for s in pair]
    if any(s.size < 2 for s in samples) or all(np.all(s == s[0]) for s in samples):
        return estimate, estimate, estimate

    def prob(*zs: np.ndarray, axis: int = -1) -> np.ndarray:
        return _p_greater(zs[0::2], zs[1::2])

    result = bootstrap(tuple(samples), prob, n_resamples=n_resamples, vectorized=True,
                       paired=False, confidence_level=settings.level, method=settings.mean_method,
                       random_state=np.random.default_rng(settings.seed))
    lo, hi = float(result.confidence_interval.low), float(result.confidence_interval.high)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return estimate, estimate, estimate
    return estimate, min(lo, estimate), max(hi, estimate)


def aggregate_rows(metrics: dict[tuple[str, str, str], list[EpisodeMetrics]],
                   settings: IntervalSettings = DEFAULT_INTERVALS) -> list[dict[str, Any]]:
    """One row per controller and leader: episodes, conditions, the IQM and mean normalised score with their
    intervals, and ``P(> X)`` with its interval against every other controller of the same leader."""
    groups = _by_controller(metrics)
    rows = []
    for (controller, leader), by_condition in groups.items():
        strata = _strata(by_condition)
        est, lo, hi = _seed_set_bootstrap(by_condition, iqm, settings)
        mean, mean_lo, mean_hi = _seed_set_bootstrap(by_condition, np.mean, settings)
        row: dict[str, Any] = {"controller": controller, "leader": leader, "conditions": len(by_condition),
                               "episodes": sum(len(s) for s in strata), "iqm_score": est, "iqm_score_lo": lo,
                               "iqm_score_hi": hi, "mean_score": mean, "mean_score_lo": mean_lo,
                               "mean_score_hi": mean_hi}
        for (other, other_leader), other_by_condition in groups.items():
            if other_leader != leader or other == controller:
                continue
            p, p_lo, p_hi = probability_of_improvement(by_condition, other_by_condition, settings)
            row[f"p_better_than_{other}"], row[f"p_better_than_{other}_lo"], row[f"p_better_than_{other}_hi"] = \
                p, p_lo, p_hi
        rows.append(row)
    return rows


def aggregate_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """The aggregate rows as Markdown: IQM and mean score, then P(row > column) per leader."""
    from baselines.intervals import format_interval

    lines = ["| followers | leader | conditions | episodes | IQM score | mean score |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['controller']} | {r['leader']} | {r['conditions']} | {r['episodes']} | "
                     f"{format_interval(r['iqm_score'], r['iqm_score_lo'], r['iqm_score_hi'])} | "
                     f"{format_interval(r['mean_score'], r['mean_score_lo'], r['mean_score_hi'])} |")
    for leader in dict.fromkeys(r["leader"] for r in rows):
        names = [r["controller"] for r in rows if r["leader"] == leader]
        if len(names) < 2:
            continue
        lines += ["", f"P(row beats column), leader {leader} (0.5 = no difference; resolved where the interval "
                      "excludes 0.5):", "", "| | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
        for r in (r for r in rows if r["leader"] == leader):
            cells = [format_interval(r[f"p_better_than_{n}"], r[f"p_better_than_{n}_lo"], r[f"p_better_than_{n}_hi"])
                     if n != r["controller"] else "-" for n in names]
            lines.append(f"| {r['controller']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def profile(scores_by_stratum: list[list[float]], taus: np.ndarray = PROFILE_TAUS,
            settings: IntervalSettings = DEFAULT_INTERVALS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(share, lo, hi)`` per tau: the share of episodes scoring above tau and its pointwise stratified bootstrap
    band."""
    from scipy.stats import bootstrap

    samples = tuple(np.asarray(s, dtype=np.float64) for s in scores_by_stratum if len(s))

    def shares(*xs: np.ndarray, axis: int = -1) -> np.ndarray:
        pooled = np.concatenate(xs, axis=-1)
        # (tau, ...batch): scipy wants a vectorized statistic's several outputs on the leading axis
        return np.moveaxis((pooled[..., None, :] > taus[:, None]).mean(axis=-1), -1, 0)

    estimate = shares(*samples)
    usable = tuple(s for s in samples if s.size > 1 and not np.all(s == s[0]))
    if not usable:
        return estimate, estimate, estimate
    fixed = tuple(s for s in samples if not (s.size > 1 and not np.all(s == s[0])))

    def shares_with_fixed(*xs: np.ndarray, axis: int = -1) -> np.ndarray:
        constants = [np.broadcast_to(f, xs[0].shape[:-1] + f.shape) for f in fixed]
        return shares(*xs, *constants)

    result = bootstrap(usable, shares_with_fixed, n_resamples=min(settings.n_resamples, 2000), vectorized=True,
                       paired=False, confidence_level=settings.level, method="percentile",
                       random_state=np.random.default_rng(settings.seed))
    return estimate, np.minimum(result.confidence_interval.low, estimate), np.maximum(
        result.confidence_interval.high, estimate)


def plot_profiles(metrics: dict[tuple[str, str, str], list[EpisodeMetrics]], path: Path,
                  settings: IntervalSettings = DEFAULT_INTERVALS) -> Path:
    """Performance profiles (share of episodes with score > tau, pooled over the conditions) with their bands, one
    panel per leader."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    groups = _by_controller(metrics)
    leaders = list(dict.fromkeys(leader for _, leader in groups))
    fig, axes = plt.subplots(1, len(leaders), figsize=(6.5 * len(leaders), 4.2), squeeze=False)
    for ax, leader in zip(axes[0], leaders):
        for (controller, lead), by_condition in groups.items():
            if lead != leader:
                continue
            share, lo, hi = profile(_strata(by_condition), PROFILE_TAUS, settings)
            line, = ax.plot(PROFILE_TAUS, share, label=controller)
            ax.fill_between(PROFILE_TAUS, lo, hi, color=line.get_color(), alpha=0.2)
        ax.set_xlabel("normalised score tau (1 = the NMPC's nominal final error, 0 = hover)")
        ax.set_ylabel("share of episodes with score > tau")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.set_title(f"Performance profiles over every condition (leader {leader}; 95 % bands)", fontsize=9)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
