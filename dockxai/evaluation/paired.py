"""Paired comparison of a controller with the agent on the same starts.

Every configuration sails the agent's own starts, so its collisions (or dockings) and the agent's
form a paired 2x2 table over episodes: `a` both, `b` the configuration only, `c` the agent only,
`d` neither. The difference of rates `(b - c) / n` gets Newcombe's interval for paired
proportions (Newcombe 1998, Statistics in Medicine 17:2635, method 10): the Wilson intervals of
the two marginal rates combined with the estimated correlation phi of the pairs, which narrows the
interval when both controllers fail on the same starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dockxai.evaluation.metrics import newcombe_interval, wilson_interval


@dataclass(frozen=True)
class PairedTable:
    """Counts of a paired 2x2 table: `a` both events, `b` first only, `c` second only, `d` neither."""

    a: int
    b: int
    c: int
    d: int

    @classmethod
    def of(cls, first: np.ndarray, second: np.ndarray) -> PairedTable:
        """The table of two boolean outcome vectors over the same episodes."""
        first, second = np.asarray(first, dtype=bool), np.asarray(second, dtype=bool)
        if first.shape != second.shape or first.ndim != 1:
            raise ValueError(f"paired outcomes need equal 1-D shapes, got {first.shape} and {second.shape}")
        return cls(int(np.sum(first & second)), int(np.sum(first & ~second)),
                   int(np.sum(~first & second)), int(np.sum(~first & ~second)))

    @property
    def n(self) -> int:
        return self.a + self.b + self.c + self.d


def _phi(table: PairedTable) -> float:
    """Correlation of the pairs, with Newcombe's continuity correction when it is positive."""
    a, b, c, d = table.a, table.b, table.c, table.d
    denominator = (a + b) * (c + d) * (a + c) * (b + d)
    if denominator == 0:
        return 0.0
    cross = a * d - b * c
    if cross > 0:
        cross = max(cross - table.n / 2, 0.0)
    return cross / math.sqrt(denominator)


def paired_difference_interval(table: PairedTable, confidence: float = 0.95) -> tuple[float, float, float]:
    """(difference, low, high) of the first rate minus the second, Newcombe's method 10.

    (nan, nan, nan) for an empty table.
    """
    n = table.n
    if n == 0:
        return (math.nan, math.nan, math.nan)
    first, second = table.a + table.b, table.a + table.c
    difference, low, high = newcombe_interval(first / n, wilson_interval(first, n, confidence), second / n,
                                              wilson_interval(second, n, confidence), _phi(table))
    return (difference, max(-1.0, low), min(1.0, high))


def paired_difference(first: np.ndarray, second: np.ndarray, confidence: float = 0.95) -> dict[str, float]:
    """`diff`, `diff_low`, `diff_high` of rate(first) - rate(second) over the same episodes."""
    difference, low, high = paired_difference_interval(PairedTable.of(first, second), confidence)
    return {"diff": difference, "diff_low": low, "diff_high": high}
