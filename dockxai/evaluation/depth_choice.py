"""Choosing one tree depth per action so that the five trees together drive like the agent.

The thesis (Table 4.9) picks each action's depth from its single replacement alone. Closed-loop
results are not monotone in depth, and trees that are each harmless alone can fail together, so
the choice here is made for the whole controller:

1. per action, the shallowest depth whose single replacement passes the paired test against the
   agent (`Margins`); where none passes, the depth with the best single result
   (`search_single_depths` sails the depths shallowest first and stops at the first that passes);
2. the joint set of those depths is sailed; while it fails, every move that changes one action's
   depth to another fitted depth is sailed, and the best move (fewest collisions, then most
   docked, then shallowest in total) is taken if it beats the current set; the search stops when
   the set passes, when no move improves it, or when the round budget is spent;
3. the search ends on the set that happened to pass on its starts, so its pass is checked on
   confirmation starts it never saw (`confirm_choice`): if it fails there, the shallowest
   uniform-depth set that passes there is chosen instead (else the best of them all).

Every outcome here must come from validation (and confirmation) starts; the chosen set is then
reported on separate evaluation starts, so that the rates shown are not those it was selected on.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from dockxai.evaluation.paired import paired_difference


@dataclass(frozen=True)
class Outcome:
    """Closed-loop outcome of one configuration, per episode of the shared starts."""

    collided: np.ndarray
    """(n,) bool: the hull touched land."""
    docked: np.ndarray
    """(n,) bool: docked at the end of the episode."""

    @property
    def collisions(self) -> int:
        return int(np.count_nonzero(self.collided))

    @property
    def dockings(self) -> int:
        return int(np.count_nonzero(self.docked))


@dataclass(frozen=True)
class Margins:
    """Non-inferiority margins of the paired test against the agent (fractions of episodes)."""

    collision: float = 0.01
    """The upper 95 % bound of (collision rate - the agent's) may be at most this."""
    docked: float = 0.02
    """The lower 95 % bound of (docked rate - the agent's) may be no lower than minus this."""


def paired_verdict(outcome: Outcome, agent: Outcome, margins: Margins = Margins()) -> dict[str, float | bool]:
    """Paired differences to the agent (collision and docked, with 95 % intervals) and `passes`."""
    collision = paired_difference(outcome.collided, agent.collided)
    docked = paired_difference(outcome.docked, agent.docked)
    passes = collision["diff_high"] <= margins.collision + 1e-12 and docked["diff_low"] >= -margins.docked - 1e-12
    return {
        "collision_diff": collision["diff"], "collision_diff_low": collision["diff_low"],
        "collision_diff_high": collision["diff_high"],
        "docked_diff": docked["diff"], "docked_diff_low": docked["diff_low"], "docked_diff_high": docked["diff_high"],
        "passes": bool(passes),
    }


def _rank(outcome: Outcome, agent: Outcome, depths: Mapping[str, int], margins: Margins) -> tuple:
    """Smaller is better: passing first, then fewest collisions, most docked, shallowest in total."""
    return (not paired_verdict(outcome, agent, margins)["passes"], outcome.collisions, -outcome.dockings,
            sum(depths.values()))


def choose_single_depths(single: Mapping[str, Mapping[int, Outcome]], agent: Outcome,
                         margins: Margins = Margins()) -> dict[str, int]:
    """Per action, the shallowest depth whose single replacement passes; else its best depth."""
    chosen = {}
    for action, by_depth in single.items():
        if not by_depth:
            continue
        passing = [d for d, o in by_depth.items() if paired_verdict(o, agent, margins)["passes"]]
        chosen[action] = min(passing) if passing else min(by_depth, key=lambda d: _rank(by_depth[d], agent, {action: d}, margins))
    return chosen


def search_single_depths(
    fitted: Mapping[str, Sequence[int]],
    sail: Callable[[list[tuple[str, int]]], tuple[Outcome, list[Outcome]]],
    margins: Margins = Margins(),
) -> tuple[dict[str, int], dict[str, dict[int, Outcome]]]:
    """`choose_single_depths`, sailing only the single replacements its rule reads.

    Each round sails, for every action without a passing depth yet, its next fitted depth
    (shallowest first): an action stops at its first passing depth, and only an action where none
    passes has all its depths sailed. `sail(pairs)` runs each (action, depth)'s single replacement
    on the validation starts and returns (the agent's outcome there, their outcomes in order).
    Returns (the chosen depths, every outcome sailed, by action and depth).
    """
    sailed: dict[str, dict[int, Outcome]] = {action: {} for action in fitted}
    pending = {action: sorted(depths) for action, depths in fitted.items() if depths}
    agent = None
    while pending:
        pairs = [(action, depths.pop(0)) for action, depths in pending.items()]
        agent, outcomes = sail(pairs)
        for (action, depth), outcome in zip(pairs, outcomes):
            sailed[action][depth] = outcome
            if paired_verdict(outcome, agent, margins)["passes"]:
                pending[action] = []
        pending = {action: depths for action, depths in pending.items() if depths}
    return (choose_single_depths(sailed, agent, margins) if agent is not None else {}), sailed


@dataclass(frozen=True)
class JointChoice:
    """The chosen depth per action, whether that set passed, and every set sailed on the way."""

    depths: dict[str, int]
    passed: bool
    steps: pd.DataFrame
    """One row per sailed set: round, the move (action, depth), the depths, counts, verdict, accepted."""


def search_joint_depths(
    start: Mapping[str, int],
    fitted: Mapping[str, Sequence[int]],
    sail: Callable[[list[dict[str, int]]], list[Outcome]],
    agent: Outcome,
    *,
    margins: Margins = Margins(),
    max_rounds: int = 4,
) -> JointChoice:
    """Improve the joint depth set `start` one action at a time (see the module docstring).

    `sail(sets)` runs the five-tree controllers of the given depth sets on the validation starts
    (paired with `agent`) and returns their outcomes in order; `fitted` lists each action's
    available depths. At most `max_rounds` rounds of moves are sailed.
    """
    actions = list(start)
    current = dict(start)
    rows: list[dict] = []

    def record(round_: int, move: tuple[str, int] | None, depths: dict[str, int], outcome: Outcome,
               accepted: bool) -> None:
        verdict = paired_verdict(outcome, agent, margins)
        rows.append({"round": round_, "action": move[0] if move else "", "depth": move[1] if move else -1,
                     **{f"depth_{a}": depths[a] for a in actions}, "episodes": len(outcome.collided),
                     "collisions": outcome.collisions, "dockings": outcome.dockings, **verdict, "accepted": accepted})

    (outcome,) = sail([current])
    record(0, None, current, outcome, True)
    rank = _rank(outcome, agent, current, margins)
    for round_ in range(1, max_rounds + 1):
        if not rank[0]:  # passes
            break
        moves = [(a, d) for a in actions for d in fitted[a] if d != current[a]]
        if not moves:
            break
        sets = [{**current, a: d} for a, d in moves]
        outcomes = sail(sets)
        ranks = [_rank(o, agent, s, margins) for o, s in zip(outcomes, sets)]
        best = min(range(len(moves)), key=lambda i: ranks[i])
        improves = ranks[best] < rank
        for i, (move, depths, outcome) in enumerate(zip(moves, sets, outcomes)):
            record(round_, move, depths, outcome, improves and i == best)
        if not improves:
            break
        current, rank = sets[best], ranks[best]
    return JointChoice(current, not rank[0], pd.DataFrame(rows))


def confirm_choice(
    searched: JointChoice,
    sail: Callable[[list[dict[str, int]]], tuple[Outcome, list[Outcome]]],
    uniform_depths: Sequence[int],
    *,
    margins: Margins = Margins(),
) -> JointChoice:
    """Check the searched set on confirmation starts; fall back to a uniform-depth set if it fails.

    `sail(sets)` runs the agent and the given depth sets on the confirmation starts and returns
    (the agent's outcome, the sets' outcomes in order). The searched set is kept if it passes
    there; else the uniform sets (every action at one of `uniform_depths`) are sailed too and the
    shallowest that passes is chosen, or, when none passes, the best of all by the search's order.
    The confirmation rows (round = the search's last + 1, action "confirm") follow the search's.
    """
    actions = list(searched.depths)
    round_ = int(searched.steps["round"].max()) + 1 if len(searched.steps) else 0
    agent, (outcome,) = sail([searched.depths])
    sets, outcomes = [dict(searched.depths)], [outcome]
    if not paired_verdict(outcome, agent, margins)["passes"]:
        uniform = [depths for depths in (dict.fromkeys(actions, d) for d in uniform_depths) if depths != searched.depths]
        sets += uniform
        outcomes += sail(uniform)[1] if uniform else []
    verdicts = [paired_verdict(o, agent, margins) for o in outcomes]
    passing = [i for i, verdict in enumerate(verdicts) if verdict["passes"]]
    if passing:  # the searched set (index 0) if it passes, else the shallowest uniform set that does
        chosen = 0 if passing[0] == 0 else min(passing, key=lambda i: sum(sets[i].values()))
    else:
        chosen = min(range(len(sets)), key=lambda i: _rank(outcomes[i], agent, sets[i], margins))
    rows = [{"round": round_, "action": "confirm", "depth": -1, **{f"depth_{a}": depths[a] for a in actions},
             "episodes": len(o.collided), "collisions": o.collisions, "dockings": o.dockings,
             **verdict, "accepted": i == chosen}
            for i, (depths, o, verdict) in enumerate(zip(sets, outcomes, verdicts))]
    steps = pd.concat([searched.steps, pd.DataFrame(rows)], ignore_index=True) if len(searched.steps) else pd.DataFrame(rows)
    return JointChoice(sets[chosen], bool(verdicts[chosen]["passes"]), steps)
