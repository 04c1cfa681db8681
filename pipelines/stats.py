"""The statistics of the tables: the two-sided Fisher exact test of two success counts."""

from __future__ import annotations

__all__ = ["fisher_p"]


def fisher_p(successes_a: int, trials_a: int, successes_b: int, trials_b: int) -> float:
    """Two-sided Fisher exact p of two success counts (the 2x2 table of a comparison the paper makes)."""
    from scipy.stats import fisher_exact

    table = [[successes_a, trials_a - successes_a], [successes_b, trials_b - successes_b]]
    return float(fisher_exact(table, alternative="two-sided").pvalue)
