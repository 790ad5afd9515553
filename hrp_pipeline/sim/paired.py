"""Paired comparison of two policies evaluated from the same starts: is one better than the other?

:func:`paired_difference` (exact McNemar test, Newcombe's paired interval, a verdict) and
:func:`cluster_test` (the seed-aware sign-flip test of the pooled difference); :func:`describe` and
:func:`describe_clustered` put them in words.
Design notes (why these tests, what they assume): docs/design.md, section hrp_pipeline/sim/paired.py.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.stats import binomtest, norm

ALPHA = 0.05
#: How the text names each evaluated policy (evaluate's printout and the report).
POLICY_WORDS = {"hrp": "HRP", "base": "base", "proprio": "no image", "random": "random encoder", "pose": "true pose"}
EFFECT = 0.05  # the difference whose power each comparison reports
PLANNED_POWER = 0.8  # ... and the power whose number of clusters it reports (for planning a run)
EXACT_UP_TO = 16  # clusters: all 2^k sign flips; beyond, random flips
RANDOM_FLIPS = 20_000
BOOTSTRAP_ROUNDS = 10_000


def wilson(successes: int, n: int, z: float) -> tuple[float, float]:
    """Wilson score interval of a proportion."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def newcombe_paired(a: int, b: int, c: int, d: int, level: float = 0.95) -> tuple[float, float]:
    """Newcombe's method-10 interval of ``p1 - p2`` for paired binary outcomes (p1 = (a+b)/n)."""
    n = a + b + c + d
    if n == 0:
        return -1.0, 1.0
    z = float(norm.ppf(0.5 + level / 2))
    p1, p2 = (a + b) / n, (a + c) / n
    l1, u1 = wilson(a + b, n, z)
    l2, u2 = wilson(a + c, n, z)
    denominator = (a + b) * (c + d) * (a + c) * (b + d)
    phi = (a * d - b * c) / math.sqrt(denominator) if denominator else 0.0
    delta = p1 - p2
    lower = delta - math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    upper = delta + math.sqrt(max(0.0, (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2))
    return max(-1.0, lower), min(1.0, upper)


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value from the discordant counts (1.0 when there are none)."""
    return float(binomtest(b, b + c, 0.5).pvalue) if b + c else 1.0


def verdict(delta: float, p_value: float, alpha: float = ALPHA) -> str:
    if p_value < alpha:
        return "better" if delta > 0 else "worse"
    return "not distinguishable"


def paired_difference(first: Sequence[bool], second: Sequence[bool]) -> dict:
    """``first`` minus ``second`` over aligned pairs: the difference, its 95% interval, the exact
    McNemar p-value, the counts and the verdict (docs/design.md)."""
    if len(first) != len(second):
        raise ValueError(f"paired outcomes must align: {len(first)} vs {len(second)}")
    a = sum(1 for x, y in zip(first, second) if x and y)
    b = sum(1 for x, y in zip(first, second) if x and not y)
    c = sum(1 for x, y in zip(first, second) if not x and y)
    n = len(first)
    d = n - a - b - c
    delta = (b - c) / n if n else 0.0
    low, high = newcombe_paired(a, b, c, d)
    p_value = mcnemar_exact(b, c)
    return {"delta": delta, "ci_low": low, "ci_high": high, "p_value": p_value, "n": n,
            "only_first": b, "only_second": c, "both": a, "neither": d, "verdict": verdict(delta, p_value)}


def mcnemar_view(stats: dict) -> dict:
    """A cell of :func:`hrp_pipeline.evaluation.paired_table` with the exact McNemar verdict (the
    pooled cell's own ``verdict`` is the seed-aware test's)."""
    return {**stats, "verdict": stats["mcnemar_verdict"]} if "mcnemar_verdict" in stats else stats


def describe(stats: dict, first: str = "HRP", second: str = "base") -> str:
    """One sentence: the difference, its interval, the p-value and what they say."""
    head = (f"{first} − {second} = {stats['delta']:+.2f} (95% CI {stats['ci_low']:+.2f} to {stats['ci_high']:+.2f}; "
            f"exact McNemar p = {stats['p_value']:.3g}; {stats['only_first']} pairs only {first} succeeds, "
            f"{stats['only_second']} only {second}, n = {stats['n']} pairs)")
    if stats["verdict"] == "not distinguishable":
        return f"{head}: not distinguishable at this sample size."
    return f"{head}: {first} is {stats['verdict']} than {second} (p < {ALPHA:g})."


def cluster_test(clusters: Sequence[tuple[Sequence[bool], Sequence[bool]]], seed: int = 0) -> dict:
    """The seed-aware test of ``first`` minus ``second`` pooled over ``clusters`` (one ``(first
    outcomes, second outcomes)`` per (task, policy seed), aligned by start): the pooled
    difference, the sign-flip permutation p-value, a cluster-bootstrap 95% interval, the number of
    clusters, the smallest p-value they allow and the power against :data:`EFFECT` (module
    docstring)."""
    sums, sizes, within = [], [], []  # within: each cluster's variance of its pairs' differences
    for first, second in clusters:
        if len(first) != len(second) or not len(first):
            raise ValueError(f"a cluster's outcomes must align and be non-empty: {len(first)} vs {len(second)}")
        pairs = [int(x) - int(y) for x, y in zip(first, second)]
        sums.append(sum(pairs))
        sizes.append(len(first))
        if len(pairs) > 1:
            within.append(float(np.var(pairs, ddof=1)))
    k = len(sums)
    if k == 0:
        raise ValueError("cluster_test needs at least one cluster")
    d, n = np.asarray(sums, float), np.asarray(sizes, float)
    delta = float(d.sum() / n.sum())
    rng = np.random.default_rng(seed)
    exact = k <= EXACT_UP_TO
    if exact:
        signs = 1 - 2 * ((np.arange(2**k)[:, None] >> np.arange(k)) & 1)
    else:
        signs = rng.choice([-1, 1], size=(RANDOM_FLIPS, k))
    hits = int(np.sum(np.abs(signs @ d) / n.sum() >= abs(delta) - 1e-12))
    # Random flips count the observed signs as one of them, so p is never 0 (Phipson & Smyth 2010).
    p_value = hits / len(signs) if exact else (1 + hits) / (1 + len(signs))
    picks = rng.integers(0, k, size=(BOOTSTRAP_ROUNDS, k))
    boot = d[picks].sum(1) / n[picks].sum(1)
    low, high = (float(v) for v in np.quantile(boot, [0.025, 0.975]))
    per_cluster = d / n
    se = float(per_cluster.std(ddof=1) / math.sqrt(k)) if k > 1 else float("nan")
    z = float(norm.ppf(1 - ALPHA / 2))
    if k < 2 or not math.isfinite(se):
        power = None
    elif se == 0:
        power = 1.0
    else:
        power = float(norm.cdf(EFFECT / se - z) + norm.cdf(-EFFECT / se - z))
    parts = _variance_parts(per_cluster, n, within) if k > 1 else None
    smallest = 2.0 / 2**k if exact else 1.0 / (1 + RANDOM_FLIPS)
    if smallest >= ALPHA:
        call = "too few clusters"
    else:
        call = verdict(delta, p_value)
    return {"delta": delta, "p_value": p_value, "ci_low": low, "ci_high": high, "clusters": k,
            "smallest_p": smallest, "power_at_0.05": None if power is None else round(power, 4),
            "var_between": None if parts is None else round(parts[0], 6),
            "var_within": None if parts is None else round(parts[1], 6), "verdict": call}


def _variance_parts(per_cluster: np.ndarray, sizes: np.ndarray, within: list[float]) -> tuple[float, float]:
    """The variance of a cluster's mean difference split in two: ``between`` clusters (what a
    policy seed and a task add, whatever the episodes) and ``within`` (one pair's variance inside
    its cluster, the mean of ``within``, which more episodes average away):
    ``var(cluster means) = between + within / m``."""
    within_var = float(np.mean(within)) if within else 0.0
    between = float(per_cluster.var(ddof=1)) - within_var / float(sizes.mean())
    return max(between, 0.0), within_var


def clusters_needed(stats: dict, episodes: int, effect: float = EFFECT, power: float = PLANNED_POWER) -> int | None:
    """How many (task, seed) clusters of ``episodes`` pairs each the seed-aware test needs for
    ``power`` against a true difference ``effect`` (two-sided, ALPHA; normal approximation), if new
    seeds scatter as :func:`cluster_test`'s did (its ``var_between``, ``var_within``); ``None``
    where it had no spread to go by. For planning a run, not a result."""
    between, within = stats.get("var_between"), stats.get("var_within")
    if between is None or within is None:
        return None
    z = float(norm.ppf(1 - ALPHA / 2)) + float(norm.ppf(power))
    return max(2, math.ceil(z**2 * (between + within / episodes) / effect**2))


def describe_clustered(stats: dict, first: str = "HRP", second: str = "base", episodes: int | None = None) -> str:
    """One sentence for :func:`cluster_test`'s result; with ``episodes`` (the run's pairs per
    cluster) also the clusters that power 0.8 would take (:func:`clusters_needed`)."""
    power = "—" if stats["power_at_0.05"] is None else f"{stats['power_at_0.05']:.2f}"
    needed = clusters_needed(stats, episodes) if episodes else None
    if needed is not None:
        power += f", {PLANNED_POWER:g} at about {needed} clusters of {episodes} episodes"
    head = (f"{first} − {second} = {stats['delta']:+.2f} (cluster bootstrap 95% CI {stats['ci_low']:+.2f} to "
            f"{stats['ci_high']:+.2f}; seed-aware permutation p = {stats['p_value']:.3g} over {stats['clusters']} "
            f"(task, seed) clusters; power for a 0.05 difference {power})")
    if stats["verdict"] == "too few clusters":
        return f"{head}: too few clusters to test (smallest possible p = {stats['smallest_p']:.3g}; add seeds)."
    if stats["verdict"] == "not distinguishable":
        return f"{head}: not distinguishable at this sample size."
    return f"{head}: {first} is {stats['verdict']} than {second} (p < {ALPHA:g})."
