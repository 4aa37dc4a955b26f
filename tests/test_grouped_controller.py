"""The grouped controller asks the agent only where it drives, and skips ended episodes."""

from __future__ import annotations

import numpy as np

from dockxai import ACTION_COLUMNS
from dockxai.evaluation.models import ActionModel, Configuration, GroupedController, ModelRef


class CountingAgent:
    def __init__(self) -> None:
        self.rows = 0

    def __call__(self, states: np.ndarray) -> np.ndarray:
        self.rows += len(states)
        return np.tanh(states[:, :5] / 10)


class Constant:
    def __init__(self, value: float) -> None:
        self.value = value

    def predict(self, states):
        return np.full(len(states), self.value)


def model(action: str, value: float) -> ActionModel:
    return ActionModel(ModelRef("ort", action, 1, None), action, Constant(value))


def test_agent_is_asked_only_for_groups_it_drives_and_vessels_still_sailing():
    agent = CountingAgent()
    configurations = [Configuration("agent"), Configuration("f3", {"f3": model("f3", 0.5)}),
                      Configuration("all", {a: model(a, 0.25) for a in ACTION_COLUMNS})]
    controller = GroupedController(agent, configurations, 4)
    states = np.random.default_rng(0).normal(size=(12, 9)) * 10
    alive = np.ones(12, dtype=bool)
    alive[[1, 6]] = False
    actions = controller(states, alive)
    assert agent.rows == 6  # groups 0 and 1, minus one ended vessel in each; never group 2
    expected = np.tanh(states[:, :5] / 10)
    sailing = np.flatnonzero(alive[:8])
    np.testing.assert_array_equal(actions[sailing[sailing < 4]], expected[sailing[sailing < 4]])
    group_1 = [i for i in range(4, 8) if alive[i]]
    np.testing.assert_array_equal(actions[group_1][:, [0, 1, 3, 4]], expected[group_1][:, [0, 1, 3, 4]])
    assert (actions[group_1, 2] == 0.5).all() and (actions[8:] == 0.25).all()


def test_recording_asks_the_agent_everywhere_and_keeps_its_answers():
    agent = CountingAgent()
    controller = GroupedController(agent, [Configuration("all", {a: model(a, 0.0) for a in ACTION_COLUMNS})], 3,
                                   record_agent=True)
    states = np.ones((3, 9))
    controller(states)
    assert agent.rows == 3
    np.testing.assert_array_equal(controller.last_agent_actions, np.tanh(states[:, :5] / 10))
