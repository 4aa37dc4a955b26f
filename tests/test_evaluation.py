"""The closed-loop engine, configurations of trees and agent, rates and importances."""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest
import torch
from scipy.stats import binomtest

from dockxai import ACTION_COLUMNS, STATE_COLUMNS
from dockxai.agent.policy import DockingPolicy, PolicyArchitecture, load_policy, save_policy
from dockxai.errors import DockxaiError
from dockxai.evaluation import closed_loop as closed_loop_module
from dockxai.evaluation.closed_loop import closed_loop, sail
from dockxai.evaluation.depth_choice import Outcome
from dockxai.evaluation.metrics import independent_difference_interval, wilson_interval
from dockxai.evaluation.models import ActionModel, Configuration, GroupedController, ModelLibrary
from dockxai.layout import DataDir, ModelRef
from dockxai.simulation.phases import start_region
from dockxai.simulation.rollout import rollout
from dockxai.stages import collect, evaluate
from dockxai.trees.export import save_model
from dockxai.trees.lmt import LinearModelTreeRegressor
from dockxai.trees.structure import LEAF, TreeArrays


@pytest.fixture(scope="module")
def agent(tmp_path_factory):
    torch.manual_seed(1)
    policy = DockingPolicy(PolicyArchitecture(hidden=(32, 32)))
    policy.observation_std.fill_(50.0)
    return load_policy(save_policy(policy, tmp_path_factory.mktemp("agent") / "agent.pt", {}))


@pytest.fixture(scope="module")
def data_dir(agent, tmp_path_factory):
    """A tiny study: a dataset from the test agent and an LMT fitted on it."""
    directory = tmp_path_factory.mktemp("data")
    collect.run(collect.Config(episodes=12, seconds=80, agent=agent.path), DataDir(directory), quiet=True)
    episodes = pd.read_parquet(directory / "episodes.parquet")
    train = episodes[episodes["split"] == "train"]
    model = LinearModelTreeRegressor(max_leaves=8, min_samples_leaf=20, random_state=0)
    model.fit(train[list(STATE_COLUMNS)], train[list(ACTION_COLUMNS)])
    save_model(model, directory / "models" / "lmt.json", provenance={})
    return directory


class AgentEcho:
    """A 'model' that answers the agent's own action: replacing with it must change nothing."""

    def __init__(self, agent, column):
        self.agent, self.column = agent, column

    def predict(self, states):
        return self.agent.policy.act(states)[:, self.column]


def starts(n, seed=3):
    return start_region("LP4").sample(np.random.default_rng(seed), n)


def test_agent_configuration_reproduces_the_agents_own_episodes(agent):
    eta, nu, target = starts(6)
    alone = rollout(agent.policy.act, eta, nu, target, 150)
    grouped = rollout(GroupedController(agent.policy.act, [Configuration("agent")], 6), eta, nu, target, 150)
    np.testing.assert_array_equal(alone.states, grouped.states)
    np.testing.assert_array_equal(alone.actions, grouped.actions)
    np.testing.assert_array_equal(alone.collided, grouped.collided)


def test_a_model_echoing_the_agent_gives_the_agents_rates(agent):
    eta, nu, target = starts(40, seed=8)
    ref = ModelRef("ort", "f3", 1, None)
    echo = Configuration("echo", {a: ActionModel(ref, a, AgentEcho(agent, j)) for j, a in enumerate(ACTION_COLUMNS)})
    results = closed_loop(agent, [Configuration("agent"), echo], eta, nu, target, 200, quiet=True, description="test")
    assert results.loc[0, "collisions"] == results.loc[1, "collisions"]
    assert results.loc[0, "docked_rate"] == results.loc[1, "docked_rate"]
    assert results.loc[0, "collisions"] > 0  # a random policy hits the quay: the comparison means something


def test_a_configuration_sails_the_same_whatever_the_processes_and_its_company(agent, data_dir, monkeypatch):
    """Chunks of one configuration and a few starts: two local processes, this process, or the
    configuration sailed alone give the same rows."""
    monkeypatch.setattr(closed_loop_module, "EPISODES_PER_TASK", 4)
    library = ModelLibrary(DataDir(data_dir))
    one = Configuration("lmt:f3", {"f3": library.get("lmt", "f3")})
    five = Configuration("lmt:all", {a: library.get("lmt", a) for a in ACTION_COLUMNS})
    eta, nu, target = starts(10, seed=5)
    everything = [Configuration("agent"), one, five]
    here = sail(agent, everything, eta, nu, target, 60, quiet=True, description="test", jobs=1)
    pooled = sail(agent, everything, eta, nu, target, 60, quiet=True, description="test", jobs=2)
    alone = sail(agent, [one], eta, nu, target, 60, quiet=True, description="test", jobs=1)
    pd.testing.assert_frame_equal(pooled, here)
    pd.testing.assert_frame_equal(alone, here[here["configuration"] == "lmt:f3"].reset_index(drop=True))
    assert list(here["episode"]) == list(range(10)) * 3
    assert here.groupby("configuration", sort=False)["least_d_obs"].apply(tuple).nunique() == 3  # they differ


@pytest.mark.parametrize(("successes", "trials"), [(2, 100), (0, 100), (13, 100), (950, 1000), (7, 7)])
def test_wilson_interval_matches_scipy(successes, trials):
    reference = binomtest(successes, trials).proportion_ci(confidence_level=0.95, method="wilson")
    np.testing.assert_allclose(wilson_interval(successes, trials), (reference.low, reference.high), atol=1e-12)


def hand_made_tree() -> TreeArrays:
    """One split on u at 0.5; leaf 1 is linear in x_tilde and d_obs, leaf 2 is constant."""
    coef = np.zeros((3, 1, 9))
    coef[1, 0, 0], coef[1, 0, 6] = 0.02, -0.5
    return TreeArrays(
        children_left=np.array([1, LEAF, LEAF]), children_right=np.array([2, LEAF, LEAF]),
        feature=np.array([3, LEAF, LEAF]), threshold=np.array([0.5, np.nan, np.nan]),
        intercept=np.array([[0.0], [0.1], [0.3]]), coef=coef, n_node_samples=np.array([10, 6, 4]),
    )


class TreeModel:
    def __init__(self, tree):
        self.tree = tree

    def raw_tree(self):
        return self.tree


def test_importance_of_a_hand_made_leaf_is_equation_2_29():
    model = ActionModel(ModelRef("ort", "f3", 1, None), "f3", TreeModel(hand_made_tree()))
    state = np.array([[30.0, 4.0, 0.0, 0.2, 0.0, 0.0, 12.0, 1.0, 0.1], [30.0, 4.0, 0.0, 0.9, 0.0, 0.0, 12.0, 1.0, 0.1]])
    importance = model.importance(state)
    x_term, d_term = 0.02 * 30.0, -0.5 * 12.0  # a_f x_f by hand
    expected = np.zeros(9)
    expected[0], expected[6] = x_term / (abs(x_term) + abs(d_term)), d_term / (abs(x_term) + abs(d_term))
    np.testing.assert_allclose(importance[0], expected)
    assert np.isnan(importance[1]).all()  # constant leaf: importance undefined, a gap in the plot
    np.testing.assert_allclose(model.predict(state), np.clip([0.1 + x_term + d_term, 0.3], -1, 1))


def test_replacement_errors_list_what_exists(data_dir):
    library = ModelLibrary(DataDir(data_dir))
    with pytest.raises(DockxaiError, match=r"no ORT of depth 99 for f3 \(fitted depths: none\)"):
        library.controller("f3=ort:99")
    with pytest.raises(DockxaiError, match="unknown model kind 'cart'.*lmt, ort, nnrt"):
        library.controller("f3=cart:2")
    with pytest.raises(DockxaiError, match="unknown action 'f6'"):
        library.controller("f6=lmt")
    configuration = library.controller("all=lmt")
    assert set(configuration.models) == set(ACTION_COLUMNS) and configuration.replaced == "all"


def test_models_of_other_columns_are_refused(data_dir, tmp_path):
    episodes = pd.read_parquet(data_dir / "episodes.parquet")
    renamed = episodes[list(STATE_COLUMNS)].rename(columns={"d_obs": "distance"})
    model = LinearModelTreeRegressor(max_leaves=2, min_samples_leaf=20).fit(renamed, episodes[list(ACTION_COLUMNS)])
    save_model(model, tmp_path / "models" / "lmt.json", provenance={})
    with pytest.raises(DockxaiError, match="trained on columns .*distance.*refit"):
        ModelLibrary(DataDir(tmp_path)).get("lmt", "f1")


def test_evaluate_writes_every_table(agent, data_dir):
    def run(**options):
        return evaluate.run(evaluate.Config(**options, agent=agent.path), DataDir(data_dir), quiet=True)

    summary = run(episodes=6, seconds=60)
    names = list(summary.closed_loop["configuration"])
    assert names == ["agent", "lmt:f1", "lmt:f2", "lmt:f3", "lmt:a1", "lmt:a2", "lmt:all"]
    offline = summary.offline
    assert set(offline["action"]) == {*ACTION_COLUMNS, "all"}
    traces = pd.read_parquet(data_dir / "evaluation" / "scenarios.parquet")
    assert list(traces["configuration"].unique()) == ["agent", "lmt:all"]
    lmt_trace = traces[traces["configuration"] == "lmt:all"]
    importance = lmt_trace[[f"importance_f1_{s}" for s in STATE_COLUMNS]].to_numpy()[:-1]
    defined = ~np.isnan(importance).all(axis=1)
    np.testing.assert_allclose(np.abs(importance[defined]).sum(axis=1), 1.0)
    only = run(episodes=4, seconds=30, only=("lmt:f*",))
    assert list(only.closed_loop["configuration"]) == ["agent", "lmt:f1", "lmt:f2", "lmt:f3"]  # always paired
    with pytest.raises(DockxaiError, match="matches no configuration"):
        run(episodes=4, seconds=30, only=("ort:a9:*",))


def test_evaluate_judges_every_formula_of_a_front_and_the_five_best(agent, data_dir, tmp_path, run_cli):
    from sklearn.metrics import r2_score

    from dockxai.symbolic import parse_infix
    from tests.synthetic_formulas import write_front

    directory = tmp_path / "data"
    shutil.copytree(data_dir, directory)
    data = DataDir(directory)
    f3 = ["0.05", "0.5 * tanh(u)", "0.5 * tanh(u) - 0.001 * x_tilde"]  # lengths 1, 4, 8
    write_front(directory, "f3", f3, best=1)

    def run(*only):
        return evaluate.run(evaluate.Config(episodes=6, seconds=60, only=only, agent=agent.path), data, quiet=True)

    # One action's front: its members replace f3 one at a time; no five-formula controller without the other four.
    summary = run("agent", "sr:*")
    closed = summary.closed_loop.set_index("configuration")
    assert list(closed.index) == ["agent", "sr:f3:1", "sr:f3:4", "sr:f3:8"]
    assert list(closed.loc["sr:f3:1":, "depth"]) == [1, 4, 8] and set(closed.loc["sr:f3:1":, "kind"]) == {"sr"}
    assert set(closed.loc["sr:f3:1":, "replaced"]) == {"f3"}
    test = data.episodes.read().query("split == 'test'")
    formulas = summary.offline[summary.offline["model"] == "sr"]
    assert list(zip(formulas["action"], formulas["depth"])) == [("f3", 1), ("f3", 4), ("f3", 8)]
    for text, r2 in zip(f3, formulas["r2"]):
        expected = np.clip(parse_infix(text, STATE_COLUMNS).predict(test[list(STATE_COLUMNS)]), -1, 1)
        assert r2 == pytest.approx(r2_score(test["f3"], expected), abs=1e-12)
    assert "sr-best" not in set(summary.offline["model"])

    # Fronts for every action: `sr:all:best` drives each action by its best member, as simulate does.
    others = {"f1": ["0.1", "0.2 * tanh(0.01 * y_tilde)"], "f2": ["-0.1"], "a1": ["0.3 * tanh(r)"],
              "a2": ["0.0", "0.2 * tanh(0.01 * y_tilde)", "0.2 * tanh(0.01 * y_tilde) + 0.01 * u"]}
    for action, texts in others.items():
        write_front(directory, action, texts, best=0 if action == "a2" else -1)
    summary = run("agent", "sr:all:*")
    assert list(summary.closed_loop["configuration"]) == ["agent", "sr:all:best"]
    row = summary.closed_loop.iloc[1]
    assert row["kind"] == "sr" and row["replaced"] == "all" and row["depth"] == -1
    code, _, stderr = run_cli("--quiet", "--data-dir", str(directory), "simulate", "--agent", str(agent.path),
                              "--replace", "all=sr:best", "--episodes", "6", "--seconds", "60")
    assert code == 0, stderr
    alone = pd.read_parquet(directory / "simulate" / "episodes.parquet")
    paired = pd.read_parquet(directory / "evaluation" / "outcomes.parquet")
    paired = paired[paired["configuration"] == "sr:all:best"].sort_values("episode")
    np.testing.assert_array_equal(paired["collided"], alone["collided"])
    np.testing.assert_array_equal(paired["docked"], alone["docked"])
    best = {"f3": f3[1], "f1": others["f1"][-1], "f2": "-0.1", "a1": "0.3 * tanh(r)", "a2": "0.0"}
    prediction = np.column_stack([np.clip(parse_infix(best[a], STATE_COLUMNS).predict(test[list(STATE_COLUMNS)]), -1, 1)
                                  for a in ACTION_COLUMNS])
    pooled = summary.offline.set_index("model").loc["sr-best"]
    assert pooled["action"] == "all"
    assert pooled["r2"] == pytest.approx(r2_score(test[list(ACTION_COLUMNS)], prediction,
                                                  multioutput="variance_weighted"), abs=1e-12)


def test_shortest_passing_takes_the_least_passing_length_else_the_best_row():
    from dockxai.evaluation.closed_loop import shortest_passing

    def table(*rows):
        return pd.DataFrame(rows, columns=["configuration", "depth", "collision_rate", "docked_rate", "passes"])

    passing, best = shortest_passing(table(("sr:f3:12", 12, 0.01, 0.99, True), ("sr:f3:3", 3, 0.20, 0.50, False),
                                           ("sr:f3:8", 8, 0.02, 0.97, True), ("sr:f3:5", 5, 0.00, 0.99, False)))
    assert passing["configuration"] == "sr:f3:8"  # the shortest that passes, not the first listed
    assert best["configuration"] == "sr:f3:12"  # passing before fewer collisions
    passing, best = shortest_passing(table(("sr:a1:9", 9, 0.04, 0.90, False), ("sr:a1:4", 4, 0.04, 0.92, False),
                                           ("sr:a1:6", 6, 0.04, 0.92, False), ("sr:a1:2", 2, 0.03, 0.50, False)))
    assert passing is None and best["configuration"] == "sr:a1:2"  # fewest collisions first
    _, best = shortest_passing(table(("sr:a1:9", 9, 0.04, 0.90, False), ("sr:a1:6", 6, 0.04, 0.92, False),
                                     ("sr:a1:4", 4, 0.04, 0.92, False)))
    assert best["configuration"] == "sr:a1:4"  # then most docked, then the shortest
    assert shortest_passing(table()) == (None, None)


def _sailed_chunks(monkeypatch) -> list[tuple[str, int]]:
    """Records (configuration, starts) of every chunk the closed loop sails in this process."""
    calls = []
    original = closed_loop_module.sail_chunk

    def spy(policy, configuration, eta, *rest, **options):
        calls.append((configuration.name, len(eta)))
        return original(policy, configuration, eta, *rest, **options)

    monkeypatch.setattr(closed_loop_module, "sail_chunk", spy)
    return calls


def test_a_sequential_sail_is_the_full_sail_cut_at_its_looks(agent, data_dir, monkeypatch):
    """Every configuration sails the chunks of `sail(..., looks=...)`, so what it sailed before it
    stopped is the full run's first starts, and its verdict is the sequential test run on the full
    run's outcomes; the reference and `always_full` sail every start."""
    from dockxai.evaluation.closed_loop import outcome_of, sail_sequential, summarize
    from dockxai.evaluation.depth_choice import Margins, paired_verdict
    from dockxai.evaluation.sequential import SequentialDesign, sequential_verdict

    monkeypatch.setattr(closed_loop_module, "EPISODES_PER_TASK", 4)
    library = ModelLibrary(DataDir(data_dir))
    configurations = [Configuration("agent"), *(Configuration(f"lmt:{a}", {a: library.get("lmt", a)}) for a in ("f3", "a1")),
                      Configuration("lmt:all", {a: library.get("lmt", a) for a in ACTION_COLUMNS})]
    eta, nu, target = starts(10, seed=6)
    design = SequentialDesign((4, 10))
    full = sail(agent, configurations, eta, nu, target, 60, quiet=True, description="test", looks=design.looks)

    # margins nothing can miss: every configuration but the full ones passes at the first look
    calls = _sailed_chunks(monkeypatch)
    anything = Margins(collision=1.0, docked=1.0)
    early = sail_sequential(agent, configurations, eta, nu, target, 60, quiet=True, description="test", design=design,
                            margins=anything, always_full={"lmt:all"})
    stops = early.stops.set_index("configuration")
    assert list(stops.loc[["lmt:f3", "lmt:a1"], "episodes"]) == [4, 4] and stops.loc["lmt:f3", "stopped_early"]
    assert list(stops.loc[["agent", "lmt:all"], "episodes"]) == [10, 10] and set(stops.loc[["agent", "lmt:all"], "look"]) == {2}
    assert stops["passes"].all()
    assert sorted(calls) == sorted([("agent", 4), ("agent", 4), ("agent", 2), ("lmt:all", 4), ("lmt:all", 4),
                                    ("lmt:all", 2), ("lmt:f3", 4), ("lmt:a1", 4)])
    for name, episodes in stops["episodes"].items():
        mine = early.outcomes[early.outcomes["configuration"] == name].reset_index(drop=True)
        expected = full[full["configuration"] == name].iloc[:episodes].reset_index(drop=True)
        pd.testing.assert_frame_equal(mine, expected)
    table = summarize(early.outcomes, configurations, margins=anything, stops=early.stops).set_index("configuration")
    assert list(table.loc[["lmt:f3", "agent"], "look"]) == [1, 2] and table.loc["lmt:f3", "stopped_early"]
    assert table.loc["lmt:f3", "episodes"] == 4
    reference = outcome_of(full, "agent")
    four = Outcome(reference.collided[:4], reference.docked[:4])
    verdict = paired_verdict(outcome_of(early.outcomes, "lmt:f3"), four, anything)
    assert table.loc["lmt:f3", "collision_diff_high"] == verdict["collision_diff_high"]  # paired on its own 4 starts

    # today's margins: the verdicts are the sequential test on the full run's outcomes
    margins = Margins(collision=0.01, docked=0.02)
    judged = sail_sequential(agent, configurations, eta, nu, target, 60, quiet=True, description="test", design=design,
                             margins=margins)
    for row in judged.stops.itertuples(index=False):
        if row.configuration == "agent":
            assert (row.episodes, row.look, row.stopped_early) == (10, 2, False)
            continue
        expected = sequential_verdict(outcome_of(full, row.configuration), reference, design, margins)
        assert (row.look, row.episodes, row.passes, row.stopped_early) == (
            expected.look, expected.episodes, expected.passes, expected.stopped_early)
    def task_map(function, arguments, *, shared=(), name=""):  # a cluster's interface, run here
        return (function(*shared, *a) for a in arguments)

    tasks = sail_sequential(agent, configurations, eta, nu, target, 60, quiet=True, description="test", design=design,
                            margins=margins, task_map=task_map)
    pd.testing.assert_frame_equal(tasks.outcomes, judged.outcomes)
    pd.testing.assert_frame_equal(tasks.stops, judged.stops)
    everything = sail_sequential(agent, configurations, eta, nu, target, 60, quiet=True, description="test",
                                 design=design, margins=margins, full=True)
    pd.testing.assert_frame_equal(everything.outcomes, full)
    assert (everything.stops["episodes"] == 10).all() and not everything.stops["stopped_early"].any()
    assert list(everything.stops["passes"]) == [paired_verdict(outcome_of(full, c.name), reference, margins)["passes"]
                                                for c in configurations]


def test_evaluate_full_and_sequential_agree_on_the_same_starts(agent, data_dir, tmp_path):
    """`evaluate --full` sails every configuration every start; the sequential run sails each
    configuration a prefix of the same episodes, and its verdicts are the full run's wherever it
    sailed every start."""
    from dockxai.evaluation.closed_loop import outcome_of
    from dockxai.evaluation.sequential import sequential_verdict

    runs = {}
    for full in (True, False):
        directory = tmp_path / ("full" if full else "sequential")
        shutil.copytree(data_dir, directory)
        config = evaluate.Config(episodes=8, seconds=60, validation_episodes=4, confirmation_episodes=4, full=full, jobs=1,
                                 agent=agent.path)
        summary = evaluate.run(config, DataDir(directory), quiet=True)
        runs[full] = (summary.closed_loop.set_index("configuration"), DataDir(directory).outcomes.read(),
                      DataDir(directory).closed_loop.provenance())
    (whole, whole_outcomes, whole_record), (sequential, outcomes, record) = runs[True], runs[False]
    assert (whole["episodes"] == 8).all() and (whole["look"] == 2).all() and not whole["stopped_early"].any()
    assert whole_record["parameters"]["full"] and not record["parameters"]["full"]
    assert record["parameters"]["looks"] == [2, 8]
    assert list(sequential.index) == list(whole.index)
    assert sequential.loc["agent", "episodes"] == 8 and sequential.loc["lmt:all", "episodes"] == 8  # always full
    design = evaluate.Config(episodes=8).design
    reference = outcome_of(whole_outcomes, "agent")
    for name, row in sequential.iterrows():
        mine = outcomes[outcomes["configuration"] == name].reset_index(drop=True)
        theirs = whole_outcomes[whole_outcomes["configuration"] == name].iloc[:row["episodes"]].reset_index(drop=True)
        pd.testing.assert_frame_equal(mine, theirs)
        if not row["stopped_early"]:
            assert row["passes"] == whole.loc[name, "passes"]
        if name not in ("agent", "lmt:all"):
            assert row["passes"] == sequential_verdict(outcome_of(whole_outcomes, name), reference, design,
                                                       evaluate.Config().margins).passes


@pytest.mark.parametrize(("first", "second"), [((12, 100), (2, 100)), ((10, 100), (2, 100)), ((0, 40), (3, 60)),
                                               ((55, 70), (55, 70))])
def test_independent_difference_interval_matches_statsmodels(first, second):
    from statsmodels.stats.proportion import confint_proportions_2indep

    difference, low, high = independent_difference_interval(*first, *second)
    reference = confint_proportions_2indep(*first, *second, method="newcomb", compare="diff")
    assert difference == pytest.approx(first[0] / first[1] - second[0] / second[1])
    np.testing.assert_allclose((low, high), reference, atol=1e-12)
