"""The joint depth search on a synthetic catalogue of configurations with known outcomes."""

from __future__ import annotations

import numpy as np
import pytest

from dockxai.evaluation.depth_choice import (
    Margins,
    Outcome,
    choose_single_depths,
    confirm_choice,
    paired_verdict,
    search_joint_depths,
    search_single_depths,
)

ACTIONS = ("f1", "f2", "f3", "a1", "a2")
DEPTHS = tuple(range(1, 9))
RNG = np.random.default_rng(7)
COLLIDE, DOCK = RNG.random(2000), RNG.random(2000)  # one draw per start: outcomes are paired


def outcome(collision_probability: float) -> Outcome:
    collided = COLLIDE < collision_probability
    return Outcome(collided, ~collided & (DOCK < 0.98))


AGENT = outcome(0.01)


class Catalogue:
    """Joint sets whose collision rate is the agent's plus a penalty per too-shallow action."""

    def __init__(self, needs: dict[str, int], penalty: float = 0.04) -> None:
        self.needs, self.penalty, self.sailed = needs, penalty, []

    def __call__(self, sets: list[dict[str, int]]) -> list[Outcome]:
        self.sailed += sets
        return [outcome(0.01 + self.penalty * sum(s[a] < d for a, d in self.needs.items())) for s in sets]


def test_the_search_deepens_the_action_that_fails_jointly_and_stops():
    catalogue = Catalogue({"f3": 4})
    choice = search_joint_depths(dict.fromkeys(ACTIONS, 2), dict.fromkeys(ACTIONS, DEPTHS), catalogue, AGENT)
    assert choice.passed
    assert choice.depths == {**dict.fromkeys(ACTIONS, 2), "f3": 4}  # f3 to 4, not deeper, nothing else
    assert choice.steps["round"].max() == 1
    accepted = choice.steps[choice.steps["accepted"] & (choice.steps["round"] > 0)]
    assert list(zip(accepted["action"], accepted["depth"])) == [("f3", 4)]


def test_two_failing_actions_are_fixed_one_round_each_cheapest_first():
    catalogue = Catalogue({"f3": 4, "a1": 3})
    choice = search_joint_depths(dict.fromkeys(ACTIONS, 2), dict.fromkeys(ACTIONS, DEPTHS), catalogue, AGENT)
    assert choice.passed and choice.depths == {**dict.fromkeys(ACTIONS, 2), "f3": 4, "a1": 3}
    accepted = choice.steps[choice.steps["accepted"] & (choice.steps["round"] > 0)]
    assert list(zip(accepted["action"], accepted["depth"])) == [("a1", 3), ("f3", 4)]


def test_a_passing_start_is_kept_without_sailing_moves():
    catalogue = Catalogue({})
    choice = search_joint_depths(dict.fromkeys(ACTIONS, 3), dict.fromkeys(ACTIONS, DEPTHS), catalogue, AGENT)
    assert choice.passed and choice.depths == dict.fromkeys(ACTIONS, 3) and len(catalogue.sailed) == 1


def test_no_improving_move_stops_the_search_and_says_it_failed():
    def hopeless(sets):
        return [outcome(0.2) for _ in sets]

    deeper = tuple(range(2, 9))  # every move is deeper than the start and no better
    choice = search_joint_depths(dict.fromkeys(ACTIONS, 2), dict.fromkeys(ACTIONS, deeper), hopeless, AGENT)
    assert not choice.passed and choice.depths == dict.fromkeys(ACTIONS, 2)
    assert choice.steps["round"].max() == 1 and not choice.steps.loc[choice.steps["round"] == 1, "accepted"].any()


def test_the_round_budget_is_respected():
    catalogue = Catalogue({"f1": 5, "f2": 5, "f3": 5}, penalty=0.03)
    choice = search_joint_depths(dict.fromkeys(ACTIONS, 2), dict.fromkeys(ACTIONS, DEPTHS), catalogue, AGENT,
                                 max_rounds=2)
    assert not choice.passed and choice.steps["round"].max() == 2
    assert sum(choice.depths[a] == 5 for a in ("f1", "f2", "f3")) == 2


def test_single_choice_is_the_shallowest_passing_depth_else_the_best():
    single = {
        "f3": {1: outcome(0.3), 2: outcome(0.01), 3: outcome(0.01), 4: outcome(0.005)},
        "a1": {1: outcome(0.3), 2: outcome(0.1), 3: outcome(0.05), 4: outcome(0.08)},
    }
    assert choose_single_depths(single, AGENT) == {"f3": 2, "a1": 3}


def test_single_search_sails_only_what_the_rule_reads():
    rates = {"f1": [0.3, 0.01, 0.2, 0.0], "f3": [0.3, 0.2, 0.1, 0.05], "a1": [0.0, 0.3, 0.3, 0.3]}
    catalogue = {a: {d: outcome(r) for d, r in enumerate(values, start=1)} for a, values in rates.items()}
    rounds = []

    def sail(pairs):
        rounds.append(pairs)
        return AGENT, [catalogue[a][d] for a, d in pairs]

    chosen, sailed = search_single_depths(dict.fromkeys(catalogue, [4, 2, 3, 1]), sail)
    assert chosen == choose_single_depths(catalogue, AGENT) == {"f1": 2, "f3": 4, "a1": 1}
    assert rounds == [[("f1", 1), ("f3", 1), ("a1", 1)], [("f1", 2), ("f3", 2)], [("f3", 3)], [("f3", 4)]]
    assert {a: sorted(s) for a, s in sailed.items()} == {"f1": [1, 2], "f3": [1, 2, 3, 4], "a1": [1]}
    assert search_single_depths({}, sail) == ({}, {})


def test_the_verdict_uses_both_margins():
    assert paired_verdict(AGENT, AGENT)["passes"]
    assert not paired_verdict(outcome(0.05), AGENT)["passes"]
    lazy = Outcome(AGENT.collided, AGENT.docked & (DOCK < 0.9))  # as safe, docks 8 pp less
    verdict = paired_verdict(lazy, AGENT)
    assert verdict["collision_diff"] == 0 and not verdict["passes"]
    assert paired_verdict(lazy, AGENT, Margins(docked=0.2))["passes"]
    assert verdict["docked_diff"] == pytest.approx(lazy.dockings / 2000 - AGENT.dockings / 2000)


class Confirmation:
    """Confirmation starts: the searched set's collision rate there, uniform sets by `uniform(d)`."""

    def __init__(self, searched_rate: float, uniform, searched: dict[str, int]) -> None:
        self.searched_rate, self.uniform, self.searched, self.sailed = searched_rate, uniform, searched, []

    def __call__(self, sets):
        self.sailed.append(sets)
        rates = [self.searched_rate if s == self.searched else self.uniform(next(iter(s.values()))) for s in sets]
        return AGENT, [outcome(r) for r in rates]


def searched_choice(depths):
    catalogue = Catalogue({})
    return search_joint_depths(depths, dict.fromkeys(ACTIONS, DEPTHS), catalogue, AGENT)


def test_a_set_that_passes_on_the_confirmation_starts_is_kept_without_sailing_uniform_sets():
    depths = {**dict.fromkeys(ACTIONS, 3), "f3": 5}
    confirmation = Confirmation(0.01, lambda d: 0.3, depths)
    choice = confirm_choice(searched_choice(depths), confirmation, DEPTHS)
    assert choice.passed and choice.depths == depths and confirmation.sailed == [[depths]]
    last = choice.steps.iloc[-1]
    assert last["action"] == "confirm" and last["accepted"] and last["episodes"] == len(COLLIDE)


def test_a_set_that_fails_confirmation_gives_way_to_the_shallowest_passing_uniform_depth():
    depths = {**dict.fromkeys(ACTIONS, 3), "f3": 5}
    # uniform depths 1-4 fail, 5 and deeper pass: depth 5 is chosen, not a deeper one
    confirmation = Confirmation(0.08, lambda d: 0.01 if d >= 5 else 0.2, depths)
    choice = confirm_choice(searched_choice(depths), confirmation, DEPTHS)
    assert choice.passed and choice.depths == dict.fromkeys(ACTIONS, 5)
    confirm = choice.steps[choice.steps["action"] == "confirm"]
    assert len(confirm) == 1 + len(DEPTHS) and confirm["accepted"].sum() == 1
    assert not confirm.iloc[0]["passes"] and confirm.loc[confirm["accepted"], "depth_f2"].item() == 5


def test_when_nothing_passes_confirmation_the_best_set_is_kept_and_said_to_fail():
    depths = dict.fromkeys(ACTIONS, 4)
    confirmation = Confirmation(0.06, lambda d: 0.05 + 0.01 * abs(d - 6), depths)
    choice = confirm_choice(searched_choice(depths), confirmation, DEPTHS)
    assert not choice.passed and choice.depths == dict.fromkeys(ACTIONS, 6)  # fewest collisions of all
