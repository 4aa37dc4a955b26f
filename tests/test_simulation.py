"""The simulator against the original one's recorded run, and its own faces against each other."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, VectorEnv

from dockxai import ACTION_COLUMNS, STATE_COLUMNS
from dockxai.simulation import BERTH, ENV_ID, DockingCore, DockingEnv, DockingVectorEnv, Harbour, observe, start_region
from dockxai.simulation.core import DockingCriterion, RewardConfig
from dockxai.simulation.vessel import (
    ACTION_HIGH,
    ACTION_LOW,
    DAMPING,
    MASS,
    normalized_actions,
    physical_actions,
)
from tests.conftest import reference_file

RECORDED_BERTH = np.array([800.0, 517.8, -0.11635528346628864])
STATE_NAMES = [{"l": "on_land"}.get(name, name) for name in STATE_COLUMNS]  # the recorded files' column names


def col(*names: str) -> list[int] | int:
    """Positions of states in an observation row."""
    found = [STATE_COLUMNS.index(name) for name in names]
    return found[0] if len(found) == 1 else found


def replay(trajectory: pd.DataFrame, actions: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Feed the recorded actions open loop from the first recorded state: (poses, observations)."""
    core = DockingCore(1)
    first = trajectory.iloc[0]
    eta, nu = first[["eta_x", "eta_y", "eta_psi"]].to_numpy()[None], first[["nu_u", "nu_v", "nu_r"]].to_numpy()[None]
    core.reset(slice(None), eta, nu, RECORDED_BERTH)
    normalized = normalized_actions(actions[["f_1", "f_2", "f_3", "a_1", "a_2"]].to_numpy())
    poses, observations = [core.eta[0].copy()], [core.observe()[0]]
    for k in range(1, len(trajectory)):
        observations.append(core.step(normalized[k : k + 1]).observation[0])
        poses.append(core.eta[0].copy())
    return np.array(poses), np.array(observations)


def test_open_loop_replay_matches_the_recorded_run(recorded_run):
    trajectory, actions = recorded_run
    poses, observations = replay(trajectory, actions)
    recorded = trajectory[STATE_NAMES].to_numpy()
    position_error = np.hypot(*(poses[:, :2] - trajectory[["eta_x", "eta_y"]].to_numpy()).T)
    assert position_error.max() < 0.1
    error = np.abs(observations - recorded)
    assert error[:, col("x_tilde", "y_tilde")].max() < 0.02
    assert error[:, col("u", "v", "r", "psi_tilde")].max() < 0.01
    assert np.all(observations[:, col("l")] == recorded[:, col("l")])  # no land contact in the run
    # d_obs and its bearing: near-ties between edges or hull corners are decided differently.
    matching = (error[:, col("d_obs")] < 0.05) & (error[:, col("psi_tilde_obs")] < 0.01)
    assert matching.mean() >= 0.98
    assert error[:, col("d_obs")].max() < 3.0


def test_replay_velocities_follow_the_documented_model(recorded_run):
    """nu[k] = nu[k-1] + inv(M)(tau(action[k]) - D nu[k-1]) with the unrounded recorded nu."""
    trajectory, actions = recorded_run
    from dockxai.simulation.vessel import generalized_forces

    nu = trajectory[["nu_u", "nu_v", "nu_r"]].to_numpy()
    tau = generalized_forces(actions[["f_1", "f_2", "f_3", "a_1", "a_2"]].to_numpy())
    predicted = nu[:-1] + np.linalg.solve(MASS, (tau[1:] - nu[:-1] @ DAMPING.T).T).T
    assert np.abs(predicted - nu[1:]).max() < 2e-5


def test_observation_reproduces_the_original_lp2_starts():
    starts = pd.read_csv(reference_file("original-lp4-run", "lp2_initial_states.csv"))
    harbour = Harbour()
    eta = starts[["x", "y", "psi"]].to_numpy()
    nu = starts[["u", "v", "r"]].to_numpy()
    states = observe(harbour, eta, nu, np.array([700.0, 529.5, -0.11635528346628864]), harbour.on_land(eta))
    expected = starts[STATE_NAMES].to_numpy()
    error = np.abs(states - expected)
    assert error[:, col("d_obs")].max() < 0.01
    assert np.delete(error, col("d_obs"), axis=1).max() < 1e-6


def test_scalar_and_vectorized_faces_agree():
    rng = np.random.default_rng(7)
    n, steps = 4, 300
    actions = rng.uniform(-1, 1, size=(steps, n, 5))
    vector = DockingVectorEnv(n, phase="LP2", max_episode_steps=10_000)
    vector_observations = [vector.reset(seed=11)[0]]
    for k in range(steps):
        observation, _, terminated, truncated, infos = vector.step(actions[k])
        if "final_obs" in infos:
            observation = observation.copy()
            observation[infos["_final_obs"]] = np.stack(infos["final_obs"][infos["_final_obs"]])
        vector_observations.append(observation)
    # Rebuild each vessel alone from the same starts.
    starts_rng = np.random.default_rng(11)
    eta, nu, target = start_region("LP2").sample(starts_rng, n)
    for i in range(n):
        env = DockingEnv(phase="LP2", max_episode_steps=10_000)
        env.reset(options={"state": np.r_[eta[i], nu[i]]})
        trace = [env.core.observe()[0]]
        for k in range(steps):
            observation, _, terminated, _, _ = env.step(actions[k, i])
            trace.append(observation.astype(float))
            if terminated:
                break
        vector_trace = np.array(vector_observations)[: len(trace), i]
        np.testing.assert_allclose(np.array(trace), vector_trace, rtol=0, atol=1e-4)  # float32 observations


def test_hull_pushed_into_the_quay_collides_and_the_berth_does_not():
    env = DockingEnv(max_episode_steps=200)
    x, y, psi = BERTH
    observation, _ = env.reset(options={"state": [x, y, psi, 0.0, 0.0, 0.0]})
    assert observation[col("l")] == 0.0 and observation[col("d_obs")] > 0.5
    for _ in range(200):  # holding position at the berth does not touch land
        _, _, terminated, truncated, _ = env.step(np.array([-15 / 85, -15 / 85, 0.0, 0.0, 0.0]))
        assert not terminated
        if truncated:
            break
    env.reset(options={"state": [x, y, psi, 0.0, 0.0, 0.0]})
    for step in range(200):  # noqa: B007 (read after the loop). Full sideways thrust towards port, the quay
        observation, reward, terminated, _, _ = env.step(np.array([1.0, 1.0, -1.0, -1.0, -1.0]))
        if terminated:
            break
    assert terminated and observation[col("l")] == 1.0 and reward < -500
    assert step < 60


def test_import_dockxai_registers_the_environment_without_loading_the_simulator():
    code = (
        "import sys, gymnasium as gym, dockxai\n"
        "spec = gym.spec('dockxai/Docking-v0')\n"
        "loaded = sorted(m for m in sys.modules if m.startswith(('dockxai.', 'numba', 'torch', 'scipy', 'pandas')))\n"
        "print(spec.max_episode_steps, spec.vector_entry_point, loaded)\n"
        "env = gym.make('dockxai/Docking-v0')\n"
        "print(type(env.unwrapped).__name__, env.reset(seed=0)[0].shape)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    first, second = result.stdout.splitlines()
    assert first == "1000 dockxai.simulation.env:DockingVectorEnv []"
    assert second == "DockingEnv (9,)"


def test_gym_make_passes_the_environment_checker_and_renders():
    env = gym.make(ENV_ID, phase="LP2", berth=BERTH)
    assert isinstance(env.unwrapped, DockingEnv) and env.spec.max_episode_steps == 1000
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert not caught, [str(w.message) for w in caught]
    check_env(env)  # through the wrappers gym.make adds (it only warns that they are there)
    env.reset(seed=0, options={"state": [*BERTH, 0.0, 0.0, 0.0]})
    hold = np.array([-15 / 85, -15 / 85, 0.0, 0.0, 0.0], dtype=np.float32)  # no thrust: lie at the berth
    steps, truncated = 0, False
    while not truncated:  # TimeLimit ends a collision-free episode after max_episode_steps
        _, _, terminated, truncated, info = env.step(hold)
        steps += 1
        assert not terminated
    assert steps == 1000 and info.keys() == {"pose", "velocity", "docked"} and info["docked"]
    frame = gym.make(ENV_ID, render_mode="rgb_array")
    frame.reset(seed=0)
    image = frame.render()
    assert image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8 and image.std() > 0


def test_make_vec_gives_a_gymnasium_vector_env():
    envs = gym.make_vec(ENV_ID, num_envs=8, vectorization_mode="vector_entry_point")
    assert isinstance(envs, VectorEnv) and isinstance(envs.unwrapped, DockingVectorEnv)
    assert envs.num_envs == 8 and envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert envs.single_observation_space == DockingEnv().observation_space
    assert envs.single_action_space.shape == (len(ACTION_COLUMNS),)
    assert envs.observation_space.shape == (8, 9) and envs.action_space.shape == (8, 5)
    assert envs.unwrapped.max_episode_steps == 1000
    observation, infos = envs.reset(seed=3)
    assert observation in envs.observation_space and infos["pose"].shape == (8, 3)
    envs.action_space.seed(3)
    observation, reward, terminated, truncated, infos = envs.step(envs.action_space.sample())
    assert observation in envs.observation_space and reward.shape == terminated.shape == truncated.shape == (8,)
    again = gym.make_vec(ENV_ID, num_envs=8)
    np.testing.assert_array_equal(again.reset(seed=3)[0], envs.reset(seed=3)[0])  # seeded starts


def test_same_step_autoreset_reports_as_gymnasiums_sync_vector_env():
    """Against gymnasium's own SyncVectorEnv in same-step mode over the single-vessel face."""
    n, limit = 3, 40
    x, y, psi = BERTH
    start = {"state": [x, y, psi, 0.0, 0.0, 0.0]}
    ours = DockingVectorEnv(n, max_episode_steps=limit)
    reference = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync", max_episode_steps=limit,
                             vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})
    ours_observation, ours_infos = ours.reset(seed=0, options=start)
    reference_observation, reference_infos = reference.reset(seed=0, options=start)
    np.testing.assert_array_equal(ours_observation, reference_observation)
    actions = np.zeros((n, 5))
    actions[0] = [1.0, 1.0, -1.0, -1.0, -1.0]  # vessel 0 is pushed into the quay, the others idle
    endings = set()
    for _ in range(limit):
        ours_step = ours.step(actions)
        reference_step = reference.step(actions)
        ours_infos, reference_infos = ours_step[4], reference_step[4]
        assert ours_infos.keys() == reference_infos.keys()
        for k in (1, 2, 3):  # rewards, terminated, truncated
            np.testing.assert_allclose(ours_step[k], reference_step[k], rtol=0, atol=1e-9)
        if "final_obs" not in reference_infos:
            np.testing.assert_allclose(ours_step[0], reference_step[0], atol=1e-6)
            continue
        ended = reference_infos["_final_obs"]
        np.testing.assert_array_equal(ours_infos["_final_obs"], ended)
        np.testing.assert_array_equal(ours_infos["_final_info"], reference_infos["_final_info"])
        assert ours_infos["final_obs"].dtype == object
        np.testing.assert_allclose(np.stack(ours_infos["final_obs"][ended]),
                                   np.stack(reference_infos["final_obs"][ended]), atol=1e-6)
        for key in ("pose", "velocity", "docked", "_pose", "_velocity", "_docked"):
            np.testing.assert_allclose(ours_infos["final_info"][key], reference_infos["final_info"][key], atol=1e-9)
        assert ours_step[0] in ours.observation_space
        endings.update("collided" if t else "truncated" for t in ours_step[2][ended])
        actions[ended] = 0.0
        # The new episodes start from random states: let both faces restart from the same one.
        ours.core.reset(ended, np.array([[x, y, psi]]), np.zeros((1, 3)), np.array(BERTH))
        for i in np.flatnonzero(ended):
            reference.envs[i].reset(options=start)
    assert endings == {"collided", "truncated"}


def test_state_columns_name_the_observed_quantities():
    harbour = Harbour()
    eta = np.array([[650.0, 700.0, 0.4], [900.0, 600.0, -1.0]])
    nu = np.array([[0.3, -0.1, 0.01], [-0.2, 0.05, -0.02]])
    berth = np.array(BERTH)
    states = observe(harbour, eta, nu, berth, np.array([False, True]))
    d_obs, bearing = harbour.nearest_obstacle(eta)
    offset = berth[:2] - eta[:, :2]
    body = np.stack([np.cos(eta[:, 2]) * offset[:, 0] + np.sin(eta[:, 2]) * offset[:, 1],
                     -np.sin(eta[:, 2]) * offset[:, 0] + np.cos(eta[:, 2]) * offset[:, 1]], axis=1)
    np.testing.assert_allclose(states[:, col("x_tilde", "y_tilde")], body)
    np.testing.assert_array_equal(states[:, col("l")], [0.0, 1.0])
    np.testing.assert_array_equal(states[:, col("u", "v", "r")], nu)
    np.testing.assert_array_equal(states[:, col("d_obs")], d_obs)
    np.testing.assert_array_equal(states[:, col("psi_tilde_obs")], bearing)
    np.testing.assert_allclose(states[:, col("psi_tilde")], np.angle(np.exp(1j * (eta[:, 2] - berth[2]))))
    space = DockingEnv().observation_space
    assert space.low[col("l")] == 0.0 and space.high[col("l")] == 1.0 and space.low[col("d_obs")] < 0


def test_bad_actions_and_phase_are_named():
    env = DockingEnv()
    env.reset(seed=1)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="LP1, LP2, LP3, LP4"):
        DockingEnv(phase="LP9")


def test_actions_outside_the_range_are_clipped():
    physical = physical_actions(np.array([[2.0, -3.0, 1.5, -1.2, 9.0]]))
    np.testing.assert_allclose(physical, [[ACTION_HIGH[0], ACTION_LOW[1], ACTION_HIGH[2], ACTION_LOW[3], ACTION_HIGH[4]]])
    a, b = DockingCore(1), DockingCore(1)
    for core in (a, b):
        core.reset(slice(None), np.array([[700.0, 650.0, 0.0]]), np.zeros((1, 3)), np.array(BERTH))
    a.step(np.array([[5.0, 5.0, 5.0, 5.0, 5.0]]))
    b.step(np.ones((1, 5)))
    np.testing.assert_array_equal(a.eta, b.eta)


def test_start_regions_lie_in_the_water_with_clearance():
    harbour = Harbour()
    for phase in ("LP1", "LP2", "LP3", "LP4"):
        region = start_region(phase)
        eta, nu, target = region.sample(np.random.default_rng(0), 500)
        assert not harbour.on_land(eta).any()
        d_obs, _ = harbour.nearest_obstacle(eta)
        assert (d_obs > region.min_clearance).all()
        assert np.all(np.abs(nu[:, 0]) <= 0.5) and np.all(nu[:, 1:] == 0)
    eta, _, target = start_region("LP2").sample(np.random.default_rng(1), 2000)
    offset = eta[:, :2] - target[:, :2]
    heading = target[0, 2]
    along = offset @ [np.cos(heading), np.sin(heading)]
    off = offset @ [-np.sin(heading), np.cos(heading)]
    assert np.abs(along).max() <= 120 and off.min() >= 0 and off.max() <= 80
    assert np.abs(eta[:, 2]).max() <= np.pi / 4


def test_reward_terms():
    core = DockingCore(1, reward=RewardConfig())
    x, y, psi = BERTH
    core.reset(slice(None), np.array([[x, y, psi]]), np.zeros((1, 3)), np.array(BERTH))
    hold = np.array([[-15 / 85, -15 / 85, 0.0, 0.0, 0.0]])  # zero thrust
    result = core.step(hold)
    d_obs = result.observation[0, col("d_obs")]
    change = np.abs(hold).sum()
    expected = 2.5 + 2.5 - 2 * np.exp(-d_obs**2 / 2) - 0.5 * change
    assert result.reward[0] == pytest.approx(expected, abs=1e-9)


def test_docking_criterion_matches_its_definition():
    rng = np.random.default_rng(5)
    n = 20_000
    berth = np.array(BERTH)
    eta = berth + rng.normal(0.0, [3.0, 3.0, 0.06], (n, 3))
    eta[::7, 2] += 2 * np.pi  # the same headings a turn apart
    nu = rng.normal(0.0, 0.07, (n, 3))
    criterion = DockingCriterion()
    heading = np.abs(np.angle(np.exp(1j * (eta[:, 2] - berth[2]))))
    expected = ((np.hypot(*(eta[:, :2] - berth[:2]).T) < 5.0) & (heading < np.deg2rad(5.0))
                & (np.hypot(nu[:, 0], nu[:, 1]) < 0.1))
    assert 0.2 < expected.mean() < 0.8
    np.testing.assert_array_equal(criterion.holds(eta, nu, berth), expected)
    np.testing.assert_array_equal(criterion.holds(eta, nu, np.tile(berth, (n, 1))), expected)


def test_nearest_obstacle_is_the_least_clearance_over_every_shore_edge():
    """Against the definition evaluated for every edge in numpy (the kernel skips edges that
    cannot be nearest): poses spread over the basin, near its shore and on land."""
    harbour = Harbour()
    rng = np.random.default_rng(5)
    low, high = harbour.water.min(axis=0) - 50, harbour.water.max(axis=0) + 50
    eta = np.c_[rng.uniform(low, high, (3000, 2)), rng.uniform(-np.pi, np.pi, 3000)]
    corners = harbour.hull_corners(eta)
    start, vector = harbour.water, np.roll(harbour.water, -1, axis=0) - harbour.water
    clearances, bearings = [], []
    for s, v in zip(start, vector):
        fraction = np.clip(((corners - s) @ v) / (v @ v), 0.0, 1.0)
        points = s + fraction[..., None] * v  # (N, corners, 2): each corner's nearest point on the edge
        nearest = points[np.arange(len(eta)), np.argmin(((corners - points) ** 2).sum(axis=2), axis=1)]
        offset = nearest - eta[:, :2]
        bearing = (np.arctan2(offset[:, 1], offset[:, 0]) - eta[:, 2] + np.pi) % (2 * np.pi) - np.pi
        along = np.cos(bearing)[:, None] * harbour._hull_normal[:, 0] + np.sin(bearing)[:, None] * harbour._hull_normal[:, 1]
        reach = np.where(along > 1e-12, harbour._hull_offset / np.where(along > 1e-12, along, 1.0), np.inf).min(axis=1)
        clearances.append(np.hypot(offset[:, 0], offset[:, 1]) - reach)
        bearings.append(bearing)
    clearances, bearings = np.array(clearances), np.array(bearings)
    d_obs, bearing = harbour.nearest_obstacle(eta)
    edge = np.argmin(clearances, axis=0)
    np.testing.assert_allclose(d_obs, clearances.min(axis=0), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(bearing, bearings[edge, np.arange(len(eta))], rtol=1e-12, atol=1e-12)
