"""The paired test of HRP vs base: counts, exact p-values and interval values derived by hand."""

import numpy as np
import pytest

from hrp_pipeline.sim.paired import newcombe_paired, paired_difference, wilson


def test_counts_difference_and_exact_mcnemar_by_hand():
    first = [1, 1, 1, 1, 0, 0, 1, 0]
    second = [1, 0, 0, 0, 0, 1, 1, 0]
    s = paired_difference(first, second)
    assert (s["both"], s["only_first"], s["only_second"], s["neither"], s["n"]) == (2, 3, 1, 2, 8)
    assert s["delta"] == pytest.approx(2 / 8)
    # two-sided binomial(4, 1/2) at 3: P(X >= 3) + P(X <= 1) = 2 * 5/16
    assert s["p_value"] == pytest.approx(10 / 16) and s["verdict"] == "not distinguishable"
    assert s["ci_low"] < s["delta"] < s["ci_high"]


def test_verdict_follows_the_exact_test_in_both_directions():
    better = paired_difference([1] * 7 + [0] * 3, [0] * 10)
    assert better["p_value"] == pytest.approx(2 * 0.5**7) and better["verdict"] == "better"
    worse = paired_difference([0] * 10, [1] * 7 + [0] * 3)
    assert worse["verdict"] == "worse"
    assert (worse["ci_low"], worse["ci_high"]) == pytest.approx((-better["ci_high"], -better["ci_low"]))
    assert paired_difference([1, 0], [1, 0])["p_value"] == 1.0  # no discordant pair


def test_newcombe_interval_when_every_pair_agrees_is_the_wilson_half_width():
    # p1 = p2 = 1, no correlation term: the interval is +-(1 - Wilson lower bound of n/n) = +-z^2/(n + z^2).
    n, z = 20, 1.959963984540054
    low, high = newcombe_paired(n, 0, 0, 0)
    assert low == pytest.approx(-z * z / (n + z * z)) and high == pytest.approx(z * z / (n + z * z))
    assert wilson(n, n, z)[0] == pytest.approx(n / (n + z * z))


def test_the_interval_covers_the_true_difference_about_95_percent_of_the_time_at_small_n():
    rng = np.random.default_rng(0)
    n, reps, covered = 20, 1500, 0
    probs = np.array([0.35, 0.25, 0.1, 0.3])  # both, only first, only second, neither: true delta 0.15
    for _ in range(reps):
        a, b, c, d = rng.multinomial(n, probs)
        low, high = newcombe_paired(int(a), int(b), int(c), int(d))
        covered += low <= 0.15 <= high
    assert 0.92 <= covered / reps <= 0.99


def test_cluster_test_by_hand():
    """Sign flips of per-cluster sums: (+2, +1, -1) of 4 pairs each is +2/12; |sum| >= 2 in 6 of
    the 8 flips, p = 0.75; 3 clusters cannot reach 0.05 (smallest p 2/8)."""
    from hrp_pipeline.sim.paired import cluster_test, clusters_needed

    def cluster(only_first: int, only_second: int, n: int = 4):
        first = [True] * only_first + [False] * only_second + [True] * (n - only_first - only_second)
        second = [False] * only_first + [True] * only_second + [True] * (n - only_first - only_second)
        return first, second

    stats = cluster_test([cluster(2, 0), cluster(1, 0), cluster(0, 1)])
    assert stats["delta"] == pytest.approx(2 / 12) and stats["p_value"] == pytest.approx(0.75)
    assert stats["clusters"] == 3 and stats["smallest_p"] == pytest.approx(0.25)
    assert stats["verdict"] == "too few clusters"
    # The spread split in two: within a cluster the pairs' differences (1,1,0,0), (1,0,0,0), (-1,0,0,0)
    # have variances 1/3, 1/4, 1/4: within = 5/18. The cluster means (1/2, 1/4, -1/4) have variance
    # 7/48, of which within / 4 pairs is 5/72: between = 11/144.
    assert stats["var_within"] == pytest.approx(5 / 18, abs=1e-6)
    assert stats["var_between"] == pytest.approx(11 / 144, abs=1e-6)
    # Power 0.8 against 0.05 takes k = ((1.960 + 0.842) / 0.05)^2 x (between + within / m) clusters of m
    # pairs: at m = 4 that is 3139.6 x 7/48 = 457.9, so 458; at m = 40, 3139.6 x 1/12 = 261.6, so 262.
    assert clusters_needed(stats, 4) == 458 and clusters_needed(stats, 40) == 262
    # Six clusters, each +2 of 4: only the all-plus and all-minus flips reach 12: p = 2/64.
    stats = cluster_test([cluster(2, 0)] * 6)
    assert stats["p_value"] == pytest.approx(2 / 64) and stats["verdict"] == "better"
    assert stats["ci_low"] == stats["ci_high"] == pytest.approx(0.5) and stats["power_at_0.05"] == 1.0
    # The same 24 pairs as one cluster would be "significant" to McNemar, not to the seed-aware test.
    assert cluster_test([cluster(12, 0, 24)])["verdict"] == "too few clusters"


def test_random_flips_never_give_p_zero():
    """Beyond 16 clusters the flips are drawn at random; the observed signs count as one of the
    20,000 + 1, so 25 clusters all one way read p = 1 / 20,001 (the smallest it allows), not 0."""
    from hrp_pipeline.sim.paired import RANDOM_FLIPS, cluster_test

    clusters = [([True] * 12, [False] * 12)] * 25
    stats = cluster_test(clusters)
    assert stats["p_value"] == pytest.approx(1 / (1 + RANDOM_FLIPS)) == stats["smallest_p"]
    assert stats["verdict"] == "better"
    # 17 clusters of unequal differences: the random flips' p is the exact one (all 2^17 flips,
    # enumerated here) up to Monte Carlo error, and of the form (1 + hits) / (1 + 20,000).
    wins = [6, 5, 4, 3, 3, 2, 2, 1, 1, 0, 0, 0, 1, 0, 2, 0, 1]
    losses = [0, 1, 1, 2, 0, 2, 1, 2, 0, 1, 0, 0, 0, 3, 0, 2, 0]
    clusters = [([True] * w + [False] * (12 - w), [False] * w + [True] * l + [False] * (12 - w - l))
                for w, l in zip(wins, losses)]
    d = np.subtract(wins, losses)
    signs = 1 - 2 * ((np.arange(2 ** len(d))[:, None] >> np.arange(len(d))) & 1)
    exact = float(np.mean(np.abs(signs @ d) >= abs(d.sum())))
    stats = cluster_test(clusters)
    assert 0.02 < exact < 0.2  # neither end: a case where the flips' count matters
    assert abs(stats["p_value"] - exact) < 4 * np.sqrt(exact * (1 - exact) / RANDOM_FLIPS)
    hits = stats["p_value"] * (1 + RANDOM_FLIPS) - 1
    assert hits == pytest.approx(round(hits), abs=1e-6)
