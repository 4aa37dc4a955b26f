"""What a stage hands back to print: tables of formatted cells and lines of text."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ResultTable:
    """A table of a stage's result, every cell already formatted."""

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    labels: int = 1
    """Leading columns holding labels (left-aligned); the others hold numbers (right-aligned)."""


Output = list[ResultTable | str]
"""What a Summary's `output()` returns: tables and lines, printed in order."""


def rate(rate: float, low: float, high: float, digits: int = 1) -> str:
    """A rate with its interval: '2.0% [0.6%, 7.0%]'."""
    return f"{rate:.{digits}%} [{low:.{digits}%}, {high:.{digits}%}]"


def seconds(value: float) -> str:
    """Whole seconds, '-' for NaN."""
    return "-" if math.isnan(value) else f"{value:.0f}"


def difference(value: float, low: float, high: float) -> str:
    """A paired difference of rates in percentage points with its interval: '+1.2 pp [-0.3, +2.5]'."""
    if math.isnan(value):
        return "-"
    return f"{100 * value:+.1f} pp [{100 * low:+.1f}, {100 * high:+.1f}]"
