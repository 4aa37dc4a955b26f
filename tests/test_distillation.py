"""DAgger distillation: drift of plain imitation and its cure, the mixture schedule, the split
bookkeeping, criticality weights on the docking simulator, and the choice of iteration."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from sklearn.neighbors import KNeighborsRegressor
from sklearn.tree import DecisionTreeRegressor

from dockxai import ACTION_COLUMNS, POSE_COLUMNS, STATE_COLUMNS
from dockxai.agent.policy import load_policy, use_one_thread
from dockxai.distillation import (
    CriticalityConfig,
    DaggerConfig,
    DockingEnvironment,
    MixturePolicy,
    action_spread,
    dagger,
    normalise_weights,
    proximity,
    select_iteration,
    sklearn_learner,
)
from dockxai.distillation.criticality import episode_criticality
from dockxai.distillation.dagger import Learner, assign_new_splits, capped_rows, labelled_episodes, weighted_resample
from dockxai.simulation.rollout import Rollout

# ---------------------------------------------------------------------------------------------
# A toy problem: an unstable 1-D plant with a wall


class UnstablePlant:
    """x' = x + DT (A x + u), |u| <= 1; docked when |x_T| < TOLERANCE; the hull hits a wall at
    x <= WALL and stops there. Starts lie in [0.5, 1.5], where the saturated expert still wins
    against the instability (it could not beyond x = 1 / A)."""

    A, DT, TOLERANCE, WALL = 0.5, 0.1, 0.2, -1.0
    state_columns, action_columns, pose_columns = ("x",), ("u",), ()

    def sample_starts(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(0.5, 1.5, n)

    def rollout(self, controller, starts, seconds, *, record=True, on_step=None) -> Rollout:
        x = np.array(starts, dtype=float)
        n = len(x)
        states = np.zeros((seconds + 1, n, 1))
        alive = np.ones((seconds + 1, n), dtype=bool)
        states[0, :, 0] = x
        collision_time = np.full(n, -1)
        for k in range(seconds):
            u = np.clip(controller(states[k]), -1.0, 1.0)[:, 0]
            moving = alive[k]
            x = np.where(moving, x + self.DT * (self.A * x + u), x)
            hit = moving & (x <= self.WALL)
            collision_time[hit] = k + 1
            alive[k + 1] = moving & ~hit
            states[k + 1, :, 0] = x
            if on_step:
                on_step(k + 1)
        collided = collision_time >= 0
        near = np.abs(states[:, :, 0]) < self.TOLERANCE
        docked = ~collided & near[-1]
        last_away = np.where(near.all(axis=0), -1, seconds - np.argmax(~near[::-1], axis=0))
        time_to_dock = np.where(docked, last_away + 1, np.nan)
        return Rollout(states=states, actions=None, poses=None, rewards=None, alive=alive, collided=collided,
                       docked=docked, time_to_dock=time_to_dock, least_d_obs=np.zeros(n), returns=np.zeros(n))

    def weigh(self, kind, rows, expert, rng):
        return np.abs(rows["x"].to_numpy())  # a stand-in: only the bookkeeping is tested with it


def deadbeat_expert(states: np.ndarray) -> np.ndarray:
    """The minimum-time controller: full thrust, then the one step that lands exactly on 0."""
    return np.clip(-(1.0 / UnstablePlant.DT + UnstablePlant.A) * states[:, :1], -1.0, 1.0)


def expert_dataset(environment, expert, n_episodes: int, seconds: int, seed: int,
                   splits: tuple[int, int, int]) -> pd.DataFrame:
    """The expert's own episodes as `collect` records them, split by episode."""
    rng = np.random.default_rng(seed)
    result = environment.rollout(expert, environment.sample_starts(rng, n_episodes), seconds)
    labels = np.array(["train"] * splits[0] + ["validation"] * splits[1] + ["test"] * splits[2], dtype=object)
    frame = labelled_episodes(result, np.ones((seconds, n_episodes), dtype=bool), expert, rng.permutation(labels),
                              environment, 0, "agent")
    return frame.drop(columns=["expert_acted", "source"])


TOY = DaggerConfig(iterations=4, episodes=10, seconds=100, beta=0.2, validation_episodes=50, seed=0)


def depth_one_tree():
    return sklearn_learner(DecisionTreeRegressor(max_depth=1), frames=False)


@pytest.fixture(scope="module")
def toy_run():
    plant = UnstablePlant()
    initial = expert_dataset(plant, deadbeat_expert, 20, TOY.seconds, seed=1, splits=(14, 2, 4))
    result = dagger(initial, deadbeat_expert, depth_one_tree(), plant, TOY)
    return initial, result


def test_dagger_cures_the_drift_of_plain_imitation(toy_run):
    """The expert is the minimum-time (deadbeat) controller of an unstable plant: full thrust
    towards 0, then the one proportional step that lands exactly on 0, where u = 0 holds it. It
    never overshoots, so its episodes hold no state with x < 0. A depth-1 tree cannot express the
    proportional last step: its upper leaf thrusts at about -1 to the end and overshoots 0 by up
    to DT. The lower leaf learnt "u = 0" from the rest at x = 0, right there but wrong anywhere
    below, where the instability then pushes the plant into the wall: plain imitation fits the
    expert's states almost perfectly (test R^2 > 0.99) and still collides. The cure exists in
    the tree class (a lower leaf with u > 0 catches the overshoot), but only data from x < 0 can
    show it, and only the tree's own mistakes visit there: DAgger's aggregated episodes, labelled
    by the expert, hold them, and the refit tree docks from every validation start."""
    _, result = toy_run
    table = result.table.set_index("iteration")
    assert result.expert["docked"] == 50 and result.expert["collisions"] == 0
    plain = table.loc[0]
    assert plain["test_r2_u"] > 0.99
    assert plain["docked"] <= 10 and plain["collisions"] >= 25
    assert result.kept_iteration >= 1
    kept = table.loc[result.kept_iteration]
    assert kept["docked"] == 50 and kept["collisions"] == 0
    # The kept tree catches an overshoot: it thrusts upwards just below 0.
    controller_action = result.models["u"].predict(np.array([[-0.05]]))[0]
    assert controller_action > 0 and deadbeat_expert(np.array([[-0.05]]))[0, 0] > 0


def test_same_seed_same_run(toy_run):
    initial, result = toy_run
    again = dagger(initial, deadbeat_expert, depth_one_tree(), UnstablePlant(), TOY)
    timing = [c for c in result.table.columns if c.endswith("_seconds")]
    pd.testing.assert_frame_equal(result.table.drop(columns=timing), again.table.drop(columns=timing))
    pd.testing.assert_frame_equal(result.aggregate, again.aggregate)


def test_a_run_resumed_after_an_iteration_is_the_same_run(toy_run):
    initial, result = toy_run
    states = []
    dagger(initial, deadbeat_expert, depth_one_tree(), UnstablePlant(), TOY, on_iteration=states.append)
    assert [s.iteration for s in states] == list(range(TOY.iterations + 1))
    assert [len(s.records) for s in states] == [i + 1 for i in range(TOY.iterations + 1)]
    resumed = dagger(initial, deadbeat_expert, depth_one_tree(), UnstablePlant(), TOY, resume=states[1])
    timing = [c for c in result.table.columns if c.endswith("_seconds")]
    pd.testing.assert_frame_equal(resumed.table.drop(columns=timing), result.table.drop(columns=timing))
    pd.testing.assert_frame_equal(resumed.aggregate, result.aggregate)
    assert resumed.kept_iteration == result.kept_iteration
    with pytest.raises(ValueError, match="cannot resume"):
        dagger(initial, deadbeat_expert, depth_one_tree(), UnstablePlant(), DaggerConfig(**{**TOY.__dict__, "iterations": 1}),
               resume=states[3])


# ---------------------------------------------------------------------------------------------
# The mixture schedule


@pytest.mark.parametrize("iteration", [1, 2, 3])
def test_mixture_expert_share_is_beta_to_the_iteration(iteration):
    beta, n, steps = 0.6, 400, 250
    p = DaggerConfig(beta=beta).expert_probability(iteration)
    assert p == pytest.approx(beta**iteration)

    def make(seed: int) -> MixturePolicy:
        return MixturePolicy(lambda s: np.ones((len(s), 2)), lambda s: np.zeros((len(s), 2)), p,
                             np.random.default_rng(seed))

    mixture = make(7)
    states = np.zeros((n, 3))
    actions = np.stack([mixture(states) for _ in range(steps)])
    choices = np.stack(mixture.choices)
    # Every vessel-step answers the policy that was chosen for it.
    assert np.array_equal(actions[:, :, 0] == 1.0, choices) and np.all(actions[:, :, 1] == actions[:, :, 0])
    trials = n * steps
    assert abs(choices.mean() - p) <= 4 * math.sqrt(p * (1 - p) / trials)
    twin = make(7)
    for _ in range(steps):
        twin(states)
    assert np.array_equal(np.stack(twin.choices), choices)
    other = make(8)
    other(states)
    assert not np.array_equal(other.choices[0], choices[0])


def test_dagger_records_the_expert_share_of_each_iteration(toy_run):
    _, result = toy_run
    table = result.table.set_index("iteration")
    aggregate = result.aggregate
    for iteration in range(1, TOY.iterations + 1):
        p = TOY.beta**iteration
        rows = aggregate[aggregate["source"] == f"iteration {iteration}"]
        share = rows["expert_acted"].mean()
        assert share == pytest.approx(table.loc[iteration, "expert_share"])
        assert abs(share - p) <= 4 * math.sqrt(p * (1 - p) / len(rows)) + 1e-12


# ---------------------------------------------------------------------------------------------
# Split bookkeeping


def test_splits_by_episode_test_fixed_and_source(toy_run):
    initial, result = toy_run
    aggregate, table = result.aggregate, result.table
    assert aggregate.groupby("episode")["split"].nunique().max() == 1
    assert aggregate.groupby("episode")["source"].nunique().max() == 1
    # The test split is the initial one, row for row.
    test = aggregate[aggregate["split"] == "test"].drop(columns=["source"]).reset_index(drop=True)
    pd.testing.assert_frame_equal(test[initial.columns], initial[initial["split"] == "test"].reset_index(drop=True))
    assert set(aggregate.loc[aggregate["source"] == "agent", "episode"]) == set(initial["episode"])
    assert (aggregate["source"] == "agent").sum() == len(initial)
    counts = aggregate.groupby("source").size()
    assert set(counts.index) == {"agent", *(f"iteration {i}" for i in range(1, TOY.iterations + 1))}
    new_validation = round(TOY.validation_fraction * TOY.episodes)
    for iteration in range(1, TOY.iterations + 1):
        episodes = aggregate[aggregate["source"] == f"iteration {iteration}"].groupby("episode")["split"].first()
        assert len(episodes) == TOY.episodes
        assert set(episodes) <= {"train", "validation"}
        assert (episodes == "validation").sum() == new_validation
    assert table["rows"].tolist() == np.cumsum([len(initial), *(counts[f"iteration {i}"]
                                                                for i in range(1, TOY.iterations + 1))]).tolist()
    assert (table["train_rows"] + table["validation_rows"] + len(test) == table["rows"]).all()


def test_new_split_assignment_is_seeded_and_exact():
    a = assign_new_splits(100, 1 / 17, np.random.default_rng(3))
    assert (a == "validation").sum() == 6 and (a == "train").sum() == 94
    assert np.array_equal(a, assign_new_splits(100, 1 / 17, np.random.default_rng(3)))


def test_initial_dataset_is_checked():
    plant = UnstablePlant()
    initial = expert_dataset(plant, deadbeat_expert, 6, 20, seed=0, splits=(4, 1, 1))
    learner = depth_one_tree()
    config = DaggerConfig(iterations=0, seconds=20, validation_episodes=2)
    with pytest.raises(ValueError, match="more than one split"):
        broken = initial.copy()
        broken.loc[broken.index[0], "split"] = "test" if broken["split"].iloc[0] != "test" else "train"
        dagger(broken, deadbeat_expert, learner, plant, config)
    with pytest.raises(ValueError, match="no 'test' rows"):
        dagger(initial[initial["split"] != "test"], deadbeat_expert, learner, plant, config)
    with pytest.raises(ValueError, match="lacks the columns u"):
        dagger(initial.drop(columns=["u"]), deadbeat_expert, learner, plant, config)
    with pytest.raises(ValueError, match="beta"):
        DaggerConfig(beta=1.5)


# ---------------------------------------------------------------------------------------------
# Weights


def test_learner_passes_sample_weight_or_resamples():
    rng = np.random.default_rng(0)
    frame = pd.DataFrame({"x": rng.uniform(-1, 1, 300)})
    frame["u"] = np.sign(frame["x"]) + rng.normal(0, 0.3, 300)
    weights = normalise_weights(rng.exponential(size=300))
    empty = frame.iloc[:0]
    # An estimator that takes sample_weight gets it, unchanged.
    tree = sklearn_learner(DecisionTreeRegressor(max_depth=2)).fit(frame, empty, ["x"], ["u"], weights, rng)["u"]
    truth = DecisionTreeRegressor(max_depth=2).fit(frame[["x"]], frame["u"], sample_weight=weights)
    assert np.array_equal(tree.tree_.threshold, truth.tree_.threshold)
    # One that does not (k-nearest neighbours) is fit on a weighted resample drawn from the rng.
    knn = Learner(lambda target: KNeighborsRegressor(n_neighbors=3), joint=True)
    fitted = knn.fit(frame, empty, ["x"], ["u"], weights, np.random.default_rng(5))["all"]
    rows = weighted_resample(weights, np.random.default_rng(5))
    expected = KNeighborsRegressor(n_neighbors=3).fit(frame[["x"]].iloc[rows], frame[["u"]].iloc[rows])
    probe = pd.DataFrame({"x": np.linspace(-1, 1, 50)})
    np.testing.assert_allclose(fitted.predict(probe), expected.predict(probe))


def test_weighted_resample_draws_in_proportion():
    weights = np.array([0.2, 0.3, 2.5, 1.0] * 2500)
    weights /= weights.mean()
    drawn = np.bincount(weighted_resample(weights, np.random.default_rng(1)) % 4, minlength=4) / len(weights)
    expected = np.array([0.2, 0.3, 2.5, 1.0]) / 4.0
    assert np.all(np.abs(drawn - expected) <= 4 * np.sqrt(expected * (1 - expected) / len(weights)))


def test_normalise_weights_floor_ceiling_mean():
    raw = np.array([0.0, 0.0, 1.0, 2.0, 1000.0])
    weights = normalise_weights(raw, floor=0.1, ceiling=2.0)
    assert weights.mean() == pytest.approx(1.0) and np.all(weights > 0)
    mean = raw.mean()
    clipped = np.clip(raw, 0.1 * mean, 2.0 * mean)
    np.testing.assert_allclose(weights, clipped / clipped.mean())
    assert np.array_equal(normalise_weights(np.zeros(4)), np.ones(4))
    with pytest.raises(ValueError):
        normalise_weights(np.array([1.0, -1.0]))


@pytest.fixture(scope="module")
def agent_episodes():
    """The shipped agent's own episodes from 30 LP4 starts, 400 s, as collect records them."""
    use_one_thread()
    agent = load_policy()
    environment = DockingEnvironment()
    rng = np.random.default_rng(11)
    result = environment.rollout(agent.policy.act, environment.sample_starts(rng, 30), 400)
    frame = labelled_episodes(result, np.ones((400, 30), dtype=bool), agent.policy.act,
                              np.array(["train"] * 20 + ["validation"] * 2 + ["test"] * 8, dtype=object),
                              environment, 0, "agent")
    return agent, environment, frame.drop(columns=["expert_acted", "source"])


def test_the_starts_read_back_from_episode_rows_sail_the_same_episodes(agent_episodes):
    agent, environment, frame = agent_episodes
    starts = environment.sample_starts(np.random.default_rng(11), 30)  # the fixture's starts
    first = frame[frame["t"] == 0].sort_values("episode")
    again = environment.starts_of(first)
    for original, read in zip(starts, again):
        np.testing.assert_allclose(read, original, rtol=0, atol=1e-12)
    sailed = environment.rollout(agent.policy.act, again, 400, record=False)
    assert sailed.collided.tolist() == frame.groupby("episode")["collided"].first().tolist()
    assert sailed.docked.tolist() == frame.groupby("episode")["docked"].first().tolist()


def test_criticality_is_higher_near_the_quay_than_in_open_water(agent_episodes):
    agent, environment, frame = agent_episodes
    rng = np.random.default_rng(0)
    near = frame[frame["d_obs"] < 15].sample(60, random_state=1)
    far = frame[frame["d_obs"] > 100].sample(60, random_state=1)

    def spread(rows: pd.DataFrame) -> np.ndarray:
        return action_spread(agent.policy.act, rows[list(POSE_COLUMNS)].to_numpy(), rows[["u", "v", "r"]].to_numpy(),
                             environment.region.target(), rng)

    near_spread, far_spread = spread(near), spread(far)
    assert np.all(near_spread >= 0) and np.all(far_spread >= 0)
    assert near_spread.mean() > 10 * far_spread.mean() and np.median(near_spread) > np.median(far_spread)
    # The proximity baseline orders them alike, by construction from d_obs.
    assert proximity(near["d_obs"]).min() > proximity(far["d_obs"]).max()


def test_criticality_weights_positive_mean_one_and_seeded(agent_episodes):
    agent, environment, frame = agent_episodes
    rows = frame[frame["episode"] < 6]
    config = CriticalityConfig(stride=20)
    raw = episode_criticality(agent.policy.act, rows, environment.region.target(), np.random.default_rng(4), config)
    again = episode_criticality(agent.policy.act, rows, environment.region.target(), np.random.default_rng(4), config)
    other = episode_criticality(agent.policy.act, rows, environment.region.target(), np.random.default_rng(5), config)
    assert np.array_equal(raw, again) and not np.array_equal(raw, other)
    # One estimate per 20-second stretch of an episode, shared by its rows.
    stretch = rows["episode"].to_numpy() * 1000 + rows["t"].to_numpy() // 20
    assert all(len(set(raw[stretch == s])) == 1 for s in np.unique(stretch))
    weights = normalise_weights(raw)
    assert weights.mean() == pytest.approx(1.0) and np.all(weights > 0)


def test_docking_run_end_to_end(agent_episodes):
    """A tiny run on the simulator with criticality weights and a learner without sample_weight."""
    agent, _, frame = agent_episodes
    environment = DockingEnvironment(criticality=CriticalityConfig(stride=50, horizon=10, hold=3))
    initial = frame[frame["t"] < 120]
    config = DaggerConfig(iterations=1, episodes=4, seconds=120, validation_episodes=6, weighting="criticality",
                          validation_fraction=0.25, seed=2)
    events = []
    learner = Learner(lambda target: KNeighborsRegressor(n_neighbors=5), joint=True, frames=False)
    result = dagger(initial, agent.policy.act, learner, environment, config, progress=events.append)
    assert result.table["iteration"].tolist() == [0, 1]
    new = result.aggregate[result.aggregate["source"] == "iteration 1"]
    assert new["episode"].nunique() == 4 and new[list(POSE_COLUMNS + STATE_COLUMNS + ACTION_COLUMNS)].notna().all().all()
    np.testing.assert_allclose(new[list(ACTION_COLUMNS)], agent.policy.act(new[list(STATE_COLUMNS)].to_numpy()))
    assert (result.aggregate["criticality"] >= 0).all()
    assert {"test_r2_f1", "collision_low", "docked_high", "fit_seconds"} <= set(result.table.columns)
    assert {e.phase for e in events} >= {"expert", "rollout", "label", "weights", "fit", "validate"}
    assert set(result.models) == {"all"}


# ---------------------------------------------------------------------------------------------
# Choosing the iteration


def test_an_adversarial_run_keeps_the_iteration_that_fares_best_near_the_failures_its_searches_drew():
    from dockxai.distillation import ModelController

    plant = FailingPlant(start=1.45)  # the far end of the toy's starts, where a weak tree fails first
    initial = expert_dataset(plant, deadbeat_expert, 20, TOY.seconds, seed=1, splits=(14, 2, 4))
    config = replace(TOY, iterations=2, adversarial=0.4)
    result = dagger(initial, deadbeat_expert, depth_one_tree(), plant, config)
    # Every iteration's search plus one of the last iteration's trees, which no iteration searched.
    assert len(plant.searched) == config.iterations + 1
    per_iteration = round(config.adversarial * config.episodes)
    table = result.table
    assert (table["failure_episodes"] == per_iteration * (config.iterations + 1)).all()
    for i, models in enumerate(result.iteration_models):  # the counts are the iterations' own trees from there
        outcome = plant.rollout(ModelController(models, ["x"], ["u"]), np.full(per_iteration, 1.45), config.judged_seconds)
        assert table.loc[i, "failure_docked"] == per_iteration * (config.iterations + 1) * outcome.docked.mean()
        assert table.loc[i, "failure_collisions"] == per_iteration * (config.iterations + 1) * outcome.collided.mean()
    assert result.kept_iteration == select_iteration(table)
    # A share too small to start any episode near failures searches nothing and judges as plain DAgger.
    plant = FailingPlant(start=1.45)
    few = dagger(initial, deadbeat_expert, depth_one_tree(), plant, replace(config, adversarial=0.01))
    assert plant.searched == [] and "failure_docked" not in few.table.columns


def test_selection_near_failures_puts_docking_first_over_both_sets_of_starts():
    table = pd.DataFrame({
        "iteration": [0, 1, 2, 3],
        "collisions": [1, 0, 2, 2],
        "docked": [190, 20, 195, 195],
        "mean_time_to_dock": [300.0, 300.0, 310.0, 300.0],
        "failure_collisions": [40, 5, 30, 30],
        "failure_docked": [100, 10, 100, 100],
    })
    # 1 collides least on both sets but hardly docks; 2 and 3 dock most and tie on collisions, 3 docks sooner.
    assert select_iteration(table) == 3
    assert select_iteration(table.drop(columns=["failure_collisions", "failure_docked"])) == 1


def test_selection_rule():
    table = pd.DataFrame({
        "iteration": [0, 1, 2, 3, 4, 5],
        "collisions": [9, 2, 1, 1, 1, 1],
        "docked": [150, 190, 185, 190, 190, 190],
        "mean_time_to_dock": [400.0, 300.0, 200.0, 350.0, 320.0, 320.0],
    })
    assert select_iteration(table) == 4  # fewest collisions, then most docked, then shortest, then earliest
    table.loc[4, "mean_time_to_dock"] = math.nan
    assert select_iteration(table) == 5
    table["docked"] = 0
    table["mean_time_to_dock"] = math.nan
    assert select_iteration(table) == 2


def test_controller_reads_a_dockxai_tree_through_its_raw_arrays():
    from dockxai.distillation import ModelController
    from dockxai.trees.ort import OptimalTreeRegressor

    rng = np.random.default_rng(0)
    X = pd.DataFrame(rng.normal(size=(400, len(STATE_COLUMNS))) * 50, columns=list(STATE_COLUMNS))
    models = {a: OptimalTreeRegressor(max_depth=2, cp=0.0, n_restarts=1, random_state=0).fit(
        X, pd.Series(np.tanh(X.iloc[:, k] / 40) + 0.1 * X.iloc[:, 0] / 50, name=a))
        for k, a in enumerate(ACTION_COLUMNS)}
    controller = ModelController(models, STATE_COLUMNS, ACTION_COLUMNS)
    states = rng.normal(size=(50, len(STATE_COLUMNS))) * 80
    expected = np.column_stack([models[a].predict(pd.DataFrame(states, columns=list(STATE_COLUMNS)))
                                for a in ACTION_COLUMNS])
    np.testing.assert_allclose(controller.raw_predict(states), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(controller(states), np.clip(expected, -1, 1))


def test_capped_rows_keep_the_weighted_distribution():
    weights = np.array([0.2, 0.3, 2.5, 1.0] * 5000)
    weights /= weights.mean()
    rows, after = capped_rows(len(weights), weights, 8000, np.random.default_rng(2))
    assert after is None and rows.size == 8000 and np.all(np.diff(rows) >= 0)
    drawn = np.bincount(rows % 4, minlength=4) / rows.size
    expected = np.array([0.2, 0.3, 2.5, 1.0]) / 4.0
    assert np.all(np.abs(drawn - expected) <= 4 * np.sqrt(expected * (1 - expected) / rows.size))
    plain, none = capped_rows(20000, None, 8000, np.random.default_rng(2))
    assert none is None and np.unique(plain).size == 8000  # without replacement


def test_a_capped_learner_fits_on_max_rows_and_a_warm_one_on_a_copy_of_the_last_model():
    from dockxai.trees.ort import OptimalTreeRegressor

    rng = np.random.default_rng(0)
    frame = pd.DataFrame({"x": rng.uniform(-1, 1, 3000), "z": rng.uniform(-1, 1, 3000)})
    frame["u"] = np.where(frame["x"] > 0, frame["z"], -frame["z"]) + rng.normal(0, 0.1, 3000)
    seen = []

    class Counting(DecisionTreeRegressor):
        def fit(self, X, y, sample_weight=None):
            seen.append((len(X), sample_weight))
            return super().fit(X, y, sample_weight=sample_weight)

    weights = normalise_weights(rng.exponential(size=3000))
    sklearn_learner(Counting(max_depth=2)).fit(frame, frame.iloc[:0], ["x", "z"], ["u"], weights,
                                               np.random.default_rng(1), max_rows=500)
    assert seen[-1][0] == 500 and seen[-1][1] is None  # a weighted draw of 500 rows, then equal weights
    sklearn_learner(Counting(max_depth=2)).fit(frame, frame.iloc[:0], ["x", "z"], ["u"], weights,
                                               np.random.default_rng(1), max_rows=5000)
    assert seen[-1][0] == 3000 and seen[-1][1] is weights  # under the cap: every row, its weights
    ort = Learner(lambda target: OptimalTreeRegressor(max_depth=2, cp=0.001, n_restarts=1, random_state=0))
    first = ort.fit(frame, frame.iloc[:0], ["x", "z"], ["u"], None, np.random.default_rng(1))
    again = ort.fit(frame, frame.iloc[:0], ["x", "z"], ["u"], None, np.random.default_rng(1), previous=first)
    assert again["u"].warm_started_ and again["u"] is not first["u"] and not first["u"].warm_start
    assert again["u"].objective_ <= first["u"].objective_ + 1e-12


class FailingPlant(UnstablePlant):
    """The toy plant whose failure search returns the starts nearest the wall, and says so."""

    def __init__(self, start: float = 0.99) -> None:
        self.start, self.searched = start, []

    def failure_starts(self, controller, rng, n, seconds, budget):
        self.asked = (n, seconds, budget)
        self.searched.append(controller)
        return np.full(n, self.start), {"rollouts": budget, "failures": 3, "basins": 1}

    def join(self, parts):
        return np.concatenate(parts)

    def starts_of(self, first):
        return first["x"].to_numpy()


def test_an_adversarial_iteration_starts_its_share_of_episodes_where_the_search_found_failures():
    plant = FailingPlant()
    initial = expert_dataset(plant, deadbeat_expert, 20, TOY.seconds, seed=1, splits=(14, 2, 4))
    config = replace(TOY, iterations=1, adversarial=0.3, adversarial_budget=17)
    result = dagger(initial, deadbeat_expert, depth_one_tree(), plant, config)
    assert plant.asked == (3, config.judged_seconds, 17)
    new = result.aggregate[result.aggregate["source"] == "iteration 1"]
    starts = new[new["t"] == 0].sort_values("episode")["x"].to_numpy()
    assert len(starts) == 10 and np.all(starts[-3:] == 0.99) and not np.any(starts[:-3] == 0.99)
    row = result.table.set_index("iteration").loc[1]
    assert (row["adversarial_rollouts"], row["adversarial_failures"], row["adversarial_basins"]) == (17, 3, 1)
    assert new.groupby("episode")["failure_start"].first().sum() == 3
    assert not result.aggregate.loc[result.aggregate["source"] != "iteration 1", "failure_start"].any()
    with pytest.raises(ValueError, match="adversarial"):
        DaggerConfig(adversarial=1.5)
