"""Group-sequential paired test: a configuration sails in looks and stops once its verdict is known.

Each configuration sails the agent's starts in looks of cumulative sizes n_1 < ... < n_K = N
(`SequentialDesign.looks`; by default a quarter and all of the starts, `LOOK_FRACTIONS`). At each
look the paired differences to the agent over the first n_k starts (collisions, docked) get
Newcombe's interval (`dockxai.evaluation.paired`) with Wilson's z widened from the fixed test's
1.96 to the look's critical value: a repeated confidence interval (Jennison & Turnbull 2000,
ch. 9) whose two sides have boundaries of their own, each spending the one-sided
alpha_1 = (1 - confidence) / 2 = 0.025 of the fixed test by a Lan & DeMets (1983) function of the
information fraction t_k = n_k / N:

- the 'passes' side spends by the O'Brien-Fleming-type function
  alpha_1(t) = 2 (1 - Phi(z_{1 - alpha_1 / 2} / sqrt(t))), which spends almost nothing early;
- the early 'fails' side spends by the Pocock-type function alpha_1 ln(1 + (e - 1) t).

Each side's critical values c_1 .. c_K solve P(Z_1 < c_1, ..., Z_{k-1} < c_{k-1}, Z_k >= c_k) =
alpha_1(t_k) - alpha_1(t_{k-1}) for the canonical joint distribution of the looks' statistics
(independent increments, corr(Z_j, Z_k) = sqrt(t_j / t_k)), computed by recursive numerical
integration of the score's sub-density on a grid (Simpson's rule; Jennison & Turnbull ch. 19),
not by a Bonferroni bound. Each side is computed ignoring the other (a non-binding boundary), so
neither side's stops can raise the other's error.

The stopping rule, with the margins m_c (collisions) and m_d (docked) of `Margins`:

- at an early look (k < K) the configuration stops with "passes" when, at the 'passes' side's
  c_k, the upper bound of its collision difference is <= m_c and the lower bound of its docked
  difference is >= -m_d; it stops with "fails" when, at the 'fails' side's c_k, the collision
  lower bound is > m_c or the docked upper bound is < -m_d; else it sails the next look's starts;
- at the last look the verdict is today's fixed-sample rule (`paired_verdict`: the 95 % intervals
  over all N starts) when `final="fixed"` (the default), so that a configuration that did not
  stop early gets exactly the verdict of a run without looks; `final="spent"` uses the 'passes'
  side's own c_K instead.

A controller whose true collision difference is at its margin is wrongly passed only if its
statistic crosses the 'passes' side at some look. With `final="spent"` that probability is
alpha_1 for the normal statistic, as for the fixed test. With `final="fixed"` it exceeds alpha_1
by the chance of crossing early on a path that would fail at the end (`SequentialDesign.error_rate`
computes it): for the default looks, c_1 = 4.33 at a quarter of the starts, the excess is 3e-6 and
the 'spent' c_K would be 1.96001 instead of 1.95996, so the two choices agree on every verdict but
one whose bound lies within 5e-5 standard errors of its margin. More looks cost more: at 0.25, 0.5
and 1 the excess is 5e-4 and the 'spent' c_K 1.969. Both endpoints must pass
(an intersection-union test), so the bound holds for each endpoint at its margin. Early "fails"
stops only lower the chance of passing; a controller at least as good as its margins stops early
with "fails" with probability at most the 'fails' side's spending before the last look
(0.025 ln(1 + (e - 1) / 4) = 0.009 for the default looks). The tests check these rates by
simulating paired trials with known rates.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.optimize import brentq
from scipy.stats import norm

from dockxai.evaluation.depth_choice import Margins, Outcome, paired_verdict
from dockxai.evaluation.metrics import newcombe_interval


def obrien_fleming_spending(t: np.ndarray | float, alpha: float) -> np.ndarray:
    """Lan-DeMets O'Brien-Fleming-type spending: alpha spent by information fraction t in (0, 1]."""
    t = np.asarray(t, dtype=float)
    return 2 * norm.sf(norm.isf(alpha / 2) / np.sqrt(t))


def pocock_spending(t: np.ndarray | float, alpha: float) -> np.ndarray:
    """Lan-DeMets Pocock-type spending: alpha ln(1 + (e - 1) t)."""
    return alpha * np.log1p((math.e - 1) * np.asarray(t, dtype=float))


SPENDING_FUNCTIONS: dict[str, Callable[[np.ndarray | float, float], np.ndarray]] = {
    "obrien-fleming": obrien_fleming_spending, "pocock": pocock_spending}
"""Alpha-spending functions by name."""

_GRID_STEP = 1 / 24
"""Grid step of the numerical integration, as a fraction of the smallest increment's standard
deviation (at most 4001 points per look)."""


class _Recursion:
    """The sub-density of the score B_k = Z_k sqrt(t_k) on the paths that have not stopped by look
    k, on a Simpson grid; B is a Brownian motion with drift `drift` per unit information fraction."""

    def __init__(self, fractions: np.ndarray, drift: float) -> None:
        self.fractions, self.drift = fractions, drift
        increments = np.diff(np.r_[0.0, fractions])
        self.step = _GRID_STEP * math.sqrt(increments.min())
        self.look = 0
        self.grid = self.weights = self.density = None

    def _increment(self) -> tuple[float, float]:
        t = self.fractions[self.look]
        before = self.fractions[self.look - 1] if self.look else 0.0
        return self.drift * (t - before), math.sqrt(t - before)

    def exits(self, upper: float, lower: float) -> tuple[float, float]:
        """P(stop through the upper, lower boundary at the next look), boundaries on the Z scale."""
        root = math.sqrt(self.fractions[self.look])
        mean, sd = self._increment()
        high, low = upper * root, lower * root
        if self.grid is None:
            return float(norm.sf((high - mean) / sd)), float(norm.cdf((low - mean) / sd))
        mass = self.weights * self.density
        return (float(mass @ norm.sf((high - self.grid - mean) / sd)),
                float(mass @ norm.cdf((low - self.grid - mean) / sd)))

    def advance(self, upper: float, lower: float) -> None:
        """Move to the next look, keeping the paths inside (lower, upper) there."""
        t = self.fractions[self.look]
        root = math.sqrt(t)
        mean, sd = self._increment()
        centre = self.drift * t
        high = min(upper * root, centre + 12 * root) if math.isfinite(upper) else centre + 12 * root
        low = max(lower * root, centre - 12 * root) if math.isfinite(lower) else centre - 12 * root
        high = max(high, low)  # boundaries that stop every path leave an empty interval
        count = min(4001, max(101, int(math.ceil((high - low) / self.step)) | 1))  # odd, for Simpson's rule
        grid = np.linspace(low, high, count)
        h = (high - low) / (count - 1)
        weights = np.full(count, 2.0)
        weights[1::2] = 4.0
        weights[0] = weights[-1] = 1.0
        weights *= h / 3
        if self.grid is None:
            density = norm.pdf((grid - mean) / sd) / sd
        else:
            kernel = norm.pdf((grid[:, None] - self.grid[None, :] - mean) / sd) / sd
            density = kernel @ (self.weights * self.density)
        self.grid, self.weights, self.density = grid, weights, density
        self.look += 1


def _as_fractions(fractions: Sequence[float]) -> np.ndarray:
    t = np.asarray(fractions, dtype=float)
    if t.ndim != 1 or len(t) == 0 or t[0] <= 0 or t[-1] > 1 + 1e-12 or np.any(np.diff(t) <= 0):
        raise ValueError(f"information fractions must increase within (0, 1], got {list(fractions)}")
    return t


def exit_probabilities(fractions: Sequence[float], upper: Sequence[float], lower: Sequence[float],
                       drift: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Per look, the probability of stopping there through the upper and through the lower
    boundary (Z scale, +-inf for none) when the looks' statistics are Z_k = B(t_k) / sqrt(t_k) of a
    Brownian motion B with drift `drift` (E Z_k = drift sqrt(t_k))."""
    t = _as_fractions(fractions)
    upper, lower = np.asarray(upper, dtype=float), np.asarray(lower, dtype=float)
    if upper.shape != t.shape or lower.shape != t.shape:
        raise ValueError("one upper and one lower boundary per look")
    recursion = _Recursion(t, drift)
    up, down = np.zeros(len(t)), np.zeros(len(t))
    for k in range(len(t)):
        up[k], down[k] = recursion.exits(upper[k], lower[k])
        if k + 1 < len(t):
            recursion.advance(upper[k], lower[k])
    return up, down


def spending_boundary(fractions: Sequence[float], alpha: float = 0.05, spending: str = "obrien-fleming",
                      sides: int = 2) -> np.ndarray:
    """Critical values c_k (Z scale) of the Lan-DeMets spending boundary at the given information
    fractions: two-sided (stop when |Z_k| >= c_k) spends `alpha` in total over both sides, one-sided
    (stop when Z_k >= c_k) over the upper side alone. Fractions ending below 1 spend alpha(t_K) only."""
    t = _as_fractions(fractions)
    if spending not in SPENDING_FUNCTIONS:
        raise ValueError(f"unknown spending function {spending!r}; known: {', '.join(SPENDING_FUNCTIONS)}")
    if sides not in (1, 2) or not 0 < alpha < 1:
        raise ValueError(f"need sides 1 or 2 and alpha in (0, 1), got {sides} and {alpha}")
    spent = np.diff(np.r_[0.0, SPENDING_FUNCTIONS[spending](t, alpha)])
    recursion = _Recursion(t, 0.0)
    critical = np.zeros(len(t))
    for k, share in enumerate(spent):
        def excess(c: float, share: float = share) -> float:
            up, down = recursion.exits(c, -c if sides == 2 else -math.inf)
            return up + down - share

        if excess(0.0) <= 0:
            critical[k] = 0.0
        elif excess(40.0) >= 0:
            critical[k] = math.inf  # nothing left to spend at this look
        else:
            critical[k] = brentq(excess, 0.0, 40.0, xtol=1e-12)
        if k + 1 < len(t):
            recursion.advance(critical[k], -critical[k] if sides == 2 else -math.inf)
    return critical


def shape_boundary(fractions: Sequence[float], alpha: float = 0.05, delta: float = 0.0, sides: int = 2) -> np.ndarray:
    """Critical values c_k = C t_k^(delta - 1/2) of Wang & Tsiatis' family with total error `alpha`:
    delta 0 is O'Brien & Fleming's test, delta 1/2 Pocock's (a constant c_k = C)."""
    t = _as_fractions(fractions)
    shape = t ** (delta - 0.5)

    def excess(constant: float) -> float:
        up, down = exit_probabilities(t, constant * shape, -constant * shape if sides == 2 else np.full(len(t), -np.inf))
        return float(up.sum() + down.sum()) - alpha

    return brentq(excess, 0.5, 20.0, xtol=1e-12) * shape


LOOK_FRACTIONS = (0.25, 1.0)
"""Default looks as fractions of the starts. A chunk below `dockxai.agent.policy.MIN_BATCH` (256)
starts costs an agent-driven rollout as much as one of 256, so a first look at a quarter of 1000
starts costs no more than one at a tenth and holds 2.5 times the evidence; every further look
adds a chunk to each configuration that sails to the end and, with the fixed last look, error
(see the module docstring)."""


@dataclass(frozen=True)
class SequentialDesign:
    """Looks and boundaries of the group-sequential paired test (see the module docstring)."""

    looks: tuple[int, ...]
    """Cumulative starts at each look; the last is the full count."""
    confidence: float = 0.95
    """Of the fixed-sample test: each side of the sequential test spends (1 - confidence) / 2."""
    spending: str = "obrien-fleming"
    """Spending function of the 'passes' side (`SPENDING_FUNCTIONS`)."""
    futility: str = "pocock"
    """Spending function of the early 'fails' side (`SPENDING_FUNCTIONS`)."""
    final: str = "fixed"
    """'fixed': the last look is the fixed-sample rule at `confidence`; 'spent': the 'passes' side's last c_K."""

    def __post_init__(self) -> None:
        looks = tuple(int(n) for n in self.looks)
        if not looks or looks[0] < 1 or any(b <= a for a, b in zip(looks, looks[1:])):
            raise ValueError(f"looks must be increasing positive counts of starts, got {self.looks}")
        object.__setattr__(self, "looks", looks)
        if not 0 < self.confidence < 1:
            raise ValueError(f"confidence must lie in (0, 1), got {self.confidence}")
        for name in (self.spending, self.futility):
            if name not in SPENDING_FUNCTIONS:
                raise ValueError(f"unknown spending function {name!r}; known: {', '.join(SPENDING_FUNCTIONS)}")
        if self.final not in ("fixed", "spent"):
            raise ValueError(f"final must be 'fixed' or 'spent', got {self.final!r}")

    @classmethod
    def for_episodes(cls, episodes: int, fractions: Sequence[float] = LOOK_FRACTIONS, **options) -> SequentialDesign:
        """Looks at the given fractions of `episodes` starts (rounded, at least 1, duplicates dropped)."""
        looks = sorted({min(episodes, max(1, round(f * episodes))) for f in fractions} | {episodes})
        return cls(tuple(looks), **options)

    @property
    def episodes(self) -> int:
        return self.looks[-1]

    @property
    def fractions(self) -> np.ndarray:
        return np.asarray(self.looks, dtype=float) / self.episodes

    @property
    def side_alpha(self) -> float:
        return (1 - self.confidence) / 2

    @cached_property
    def pass_values(self) -> tuple[float, ...]:
        """Wilson's z of the 'passes' side at each look (one-sided spending, the other side ignored);
        the last is the fixed test's z when `final` is 'fixed'."""
        critical = spending_boundary(self.fractions, self.side_alpha, self.spending, sides=1)
        if self.final == "fixed":
            critical[-1] = norm.isf(self.side_alpha)
        return tuple(float(c) for c in critical)

    @cached_property
    def fail_values(self) -> tuple[float, ...]:
        """Wilson's z of the early 'fails' side at each look but the last (one-sided spending)."""
        return tuple(float(c) for c in spending_boundary(self.fractions, self.side_alpha, self.futility, sides=1)[:-1])

    def error_rate(self, drift: float = 0.0) -> float:
        """P(the 'passes' side is ever crossed) for a normal statistic whose mean at the full count
        is `drift` (0: the truth at the margin): a bound on the one-sided error whatever stops the
        'fails' side or the other endpoint make."""
        none = np.full(len(self.looks), -np.inf)
        up, _ = exit_probabilities(self.fractions, np.asarray(self.pass_values), none, drift)
        return float(up.sum())


def paired_bounds(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray,
                  z: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised `dockxai.evaluation.paired.paired_difference_interval` at Wilson's z (not the
    confidence): (difference, low, high) of rate(first) - rate(second) for paired tables a, b, c, d."""
    a, b, c, d = (np.asarray(x, dtype=float) for x in (a, b, c, d))
    n = a + b + c + d
    with np.errstate(divide="ignore", invalid="ignore"):
        def wilson(successes):
            rate = successes / n
            centre = (rate + z * z / (2 * n)) / (1 + z * z / n)
            half = z * np.sqrt(rate * (1 - rate) / n + z * z / (4 * n * n)) / (1 + z * z / n)
            return rate, np.maximum(0.0, centre - half), np.minimum(1.0, centre + half)

        p1, l1, u1 = wilson(a + b)
        p2, l2, u2 = wilson(a + c)
        denominator = (a + b) * (c + d) * (a + c) * (b + d)
        cross = a * d - b * c
        cross = np.where(cross > 0, np.maximum(cross - n / 2, 0.0), cross)
        phi = np.where(denominator == 0, 0.0, cross / np.sqrt(np.where(denominator == 0, 1.0, denominator)))
        difference, low, high = newcombe_interval(p1, (l1, u1), p2, (l2, u2), phi)
        return difference, np.maximum(-1.0, low), np.minimum(1.0, high)


PASSES, FAILS, CONTINUES = 1, -1, 0
"""Codes of `look_decisions`."""

_TIE = 1e-12
"""As in `paired_verdict`: a bound equal to its margin up to rounding passes."""


def look_decisions(collision: tuple[np.ndarray, ...], docked: tuple[np.ndarray, ...], z_pass: float,
                   z_fail: float | None = None, margins: Margins = Margins()) -> np.ndarray:
    """The rule at one look for many paired tables at once: PASSES, FAILS or CONTINUES.

    `collision` and `docked` are the tables' (a, b, c, d) count arrays (configuration first, agent
    second). A table passes when its intervals at Wilson's `z_pass` put the collision difference's
    upper bound at most the collision margin and the docked difference's lower bound at least
    minus the docked margin; it fails early when its intervals at `z_fail` put the collision
    lower bound above its margin or the docked upper bound below minus its margin. `z_fail` None
    is the last look: whatever does not pass fails.
    """
    _, collision_low, collision_high = paired_bounds(*collision, z_pass)
    _, docked_low, docked_high = paired_bounds(*docked, z_pass)
    passes = (collision_high <= margins.collision + _TIE) & (docked_low >= -margins.docked - _TIE)
    if z_fail is None:
        return np.where(passes, PASSES, FAILS)
    if z_fail != z_pass:
        _, collision_low, _ = paired_bounds(*collision, z_fail)
        _, _, docked_high = paired_bounds(*docked, z_fail)
    fails = (collision_low > margins.collision + _TIE) | (docked_high < -margins.docked - _TIE)
    return np.where(passes, PASSES, np.where(fails, FAILS, CONTINUES))


def _counts(first: np.ndarray, second: np.ndarray) -> tuple[np.ndarray, ...]:
    return (np.count_nonzero(first & second), np.count_nonzero(first & ~second),
            np.count_nonzero(~first & second), np.count_nonzero(~first & ~second))


def decide(outcome: Outcome, agent: Outcome, design: SequentialDesign, look: int,
           margins: Margins = Margins()) -> bool | None:
    """The verdict at `look` (1-based) from the first `design.looks[look - 1]` starts of the paired
    outcomes: True passes, False fails, None sails on (early looks only). The last look with
    `final='fixed'` is `paired_verdict` itself."""
    n = design.looks[look - 1]
    if len(outcome.collided) < n or len(agent.collided) < n:
        raise ValueError(f"look {look} needs {n} paired starts, got {len(outcome.collided)} and {len(agent.collided)}")
    mine, theirs = Outcome(outcome.collided[:n], outcome.docked[:n]), Outcome(agent.collided[:n], agent.docked[:n])
    last = look == len(design.looks)
    if last and design.final == "fixed":
        if abs(design.confidence - 0.95) > 1e-15:
            raise ValueError("the fixed last look is paired_verdict's 95 % rule; use final='spent' for other levels")
        return bool(paired_verdict(mine, theirs, margins)["passes"])
    code = look_decisions(_counts(mine.collided, theirs.collided), _counts(mine.docked, theirs.docked),
                          design.pass_values[look - 1], None if last else design.fail_values[look - 1], margins)
    return None if code == CONTINUES else bool(code == PASSES)


@dataclass(frozen=True)
class SequentialVerdict:
    """Where a configuration's sequential test ended."""

    look: int
    """1-based look at which the verdict was reached (the last look when it sailed every start)."""
    episodes: int
    """Starts sailed."""
    passes: bool
    stopped_early: bool


def sequential_verdict(outcome: Outcome, agent: Outcome, design: SequentialDesign,
                       margins: Margins = Margins()) -> SequentialVerdict:
    """The test run look by look on outcomes of (at least) every start: where it stops and its verdict."""
    for look in range(1, len(design.looks) + 1):
        verdict = decide(outcome, agent, design, look, margins)
        if verdict is not None:
            return SequentialVerdict(look, design.looks[look - 1], verdict, look < len(design.looks))
    raise AssertionError("the last look always decides")  # pragma: no mutate (unreachable: the last look decides)
