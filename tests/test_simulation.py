"""The simulator against the original one's recorded run, and its own faces against each other."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
from gymnasium.utils.env_checker import check_env

from dockxai.simulation import ENV_ID, BERTH, DockingCore, DockingEnv, DockingVectorEnv, Harbour, observe, start_region
from dockxai.simulation.core import RewardConfig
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
STATE_NAMES = ["x_tilde", "y_tilde", "on_land", "u", "v", "r", "d_obs", "psi_tilde_obs", "psi_tilde"]


def replay(trajectory: pd.DataFrame, actions: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Feed the recorded actions open loop from the first recorded state: (poses, observations)."""
    core = DockingCore(1)
    first = trajectory.iloc[0]
    core.reset(slice(None), first[["eta_x", "eta_y", "eta_psi"]].to_numpy()[None], first[["nu_u", "nu_v", "nu_r"]].to_numpy()[None], RECORDED_BERTH)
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
    assert error[:, 0:2].max() < 0.02  # x_tilde, y_tilde
    assert error[:, [3, 4, 5, 8]].max() < 0.01  # u, v, r, psi_tilde
    assert np.all(observations[:, 2] == recorded[:, 2])  # no land contact in the run
    # d_obs and its bearing: near-ties between edges or hull corners are decided differently.
    matching = (error[:, 6] < 0.05) & (error[:, 7] < 0.01)
    assert matching.mean() >= 0.98
    assert error[:, 6].max() < 3.0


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
    assert error[:, 6].max() < 0.01
    assert np.delete(error, 6, axis=1).max() < 1e-6


def test_scalar_and_vectorized_faces_agree():
    rng = np.random.default_rng(7)
    n, steps = 4, 300
    actions = rng.uniform(-1, 1, size=(steps, n, 5))
    vector = DockingVectorEnv(n, phase="LP2", seed=11, max_steps=10_000)
    vector_observations = [vector.reset()]
    for k in range(steps):
        observation, _, terminated, truncated, final = vector.step(actions[k])
        ended = terminated | truncated
        vector_observations.append(np.where(ended[:, None], final, observation))
    # Rebuild each vessel alone from the same starts.
    starts_rng = np.random.default_rng(11)
    eta, nu, target = start_region("LP2").sample(starts_rng, n)
    for i in range(n):
        env = DockingEnv(phase="LP2", max_steps=10_000)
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
    env = DockingEnv(max_steps=200)
    x, y, psi = BERTH
    observation, _ = env.reset(options={"state": [x, y, psi, 0.0, 0.0, 0.0]})
    assert observation[2] == 0.0 and observation[6] > 0.5
    for _ in range(200):  # holding position at the berth does not touch land
        _, _, terminated, truncated, _ = env.step(np.array([-15 / 85, -15 / 85, 0.0, 0.0, 0.0]))
        assert not terminated
        if truncated:
            break
    env.reset(options={"state": [x, y, psi, 0.0, 0.0, 0.0]})
    for step in range(200):  # full sideways thrust towards port: towards the quay
        observation, reward, terminated, _, _ = env.step(np.array([1.0, 1.0, -1.0, -1.0, -1.0]))
        if terminated:
            break
    assert terminated and observation[2] == 1.0 and reward < -500
    assert step < 60


def test_gymnasium_registration_and_checker():
    env = gym.make(ENV_ID, phase="LP2", berth=BERTH)
    check_env(env.unwrapped, skip_render_check=True)
    image = DockingEnv(render_mode="rgb_array")
    image.reset(seed=0)
    frame = image.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8 and frame.std() > 0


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
    d_obs = result.observation[0, 6]
    change = np.abs(hold).sum()
    expected = 2.5 + 2.5 - 2 * np.exp(-d_obs**2 / 2) - 0.5 * change
    assert result.reward[0] == pytest.approx(expected, abs=1e-9)
