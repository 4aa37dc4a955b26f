"""Training runs, checkpoints, resumes and exports; the exported policy acts like SB3's."""

from __future__ import annotations

from dataclasses import replace
import numpy as np
import pandas as pd
import pytest
import torch

from dockxai.agent import train as training
from dockxai.agent.policy import DockingPolicy, PolicyArchitecture, load_policy, save_policy
from dockxai.agent.train import PhasePlan, TrainConfig, build_model, exported_policy
from dockxai.errors import DockxaiError
from dockxai.simulation.phases import start_region

TINY = TrainConfig(
    plan=(PhasePlan("LP2", 512, 40), PhasePlan("LP4", 512, 40)),
    n_vessels=8, rollout_steps=32, batch_size=64, n_epochs=1, hidden=(32, 32),
    evaluation_episodes=4, chunk_steps=256, checkpoint_minutes=0.0,
)


@pytest.mark.parametrize("activation", ["relu", "tanh"])
def test_exported_policy_equals_sb3_deterministic_actions(activation):
    config = replace(TINY, activation=activation, hidden=(400, 400))
    model = build_model(config, start_region("LP4"), 40)
    model.learn(256)  # move the normalization statistics and weights away from their start
    venv = model.get_env()
    rng = np.random.default_rng(3)
    observations = np.c_[rng.normal(0, 200, (100, 2)), np.zeros(100), rng.normal(0, 0.3, (100, 3)),
                         np.abs(rng.normal(50, 30, 100)), rng.uniform(-3, 3, (100, 2))].astype(np.float32)
    expected, _ = model.predict(venv.normalize_obs(observations), deterministic=True)
    actual = exported_policy(model, config).act(observations)
    np.testing.assert_allclose(actual, expected, atol=1e-5)
    assert np.abs(actual).max() <= 1.0


def test_training_runs_saves_and_exports(tmp_path):
    path = training.train(TINY, tmp_path, quiet=True)
    agent = load_policy(path)
    assert agent.metadata["total_steps"] >= 1024
    log = pd.read_parquet(tmp_path / "training_log.parquet")
    assert list(log["phase"].unique()) == ["LP2", "LP4"]
    assert {"eval_docked", "eval_collided", "train_return"} <= set(log.columns)
    actions = agent.policy.act(np.zeros((3, 9)))
    assert actions.shape == (3, 5) and np.all(np.abs(actions) <= 1)


def test_a_killed_run_resumes_from_its_checkpoint(tmp_path, monkeypatch):
    calls = {"n": 0}
    real = training.evaluate_policy

    def dies_on_the_third_check(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(training, "evaluate_policy", dies_on_the_third_check)
    with pytest.raises(KeyboardInterrupt):
        training.train(TINY, tmp_path, quiet=True)
    _, _, progress = training.load_checkpoint(tmp_path / "checkpoint.pt")
    assert progress.total_steps == 512 and progress.phase == 1  # two chunks done, phase LP2 finished
    monkeypatch.setattr(training, "evaluate_policy", real)
    path = training.train(replace(TINY, seed=99), tmp_path, resume=True, quiet=True)
    agent = load_policy(path)
    assert agent.metadata["total_steps"] == 1024
    assert agent.metadata["config"]["seed"] == 0  # the checkpoint's configuration wins


def test_policy_file_round_trip_and_bad_files(tmp_path):
    policy = DockingPolicy(PolicyArchitecture(hidden=(16, 16)))
    torch.nn.init.normal_(policy.mean_network[0].weight)
    path = save_policy(policy, tmp_path / "p.pt", {"note": "test"})
    loaded = load_policy(path)
    states = np.random.default_rng(0).normal(size=(10, 9))
    np.testing.assert_array_equal(loaded.policy.act(states), policy.act(states))
    assert loaded.metadata == {"note": "test"}
    with pytest.raises(DockxaiError, match="not found"):
        load_policy(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(DockxaiError, match="not a readable"):
        load_policy(tmp_path / "junk.pt")
    document = torch.load(path, weights_only=True)
    document["state"]["mean_network.2.weight"] = torch.zeros(3, 3)
    torch.save(document, tmp_path / "other.pt")
    with pytest.raises(DockxaiError, match="architecture"):
        load_policy(tmp_path / "other.pt")


def test_resume_without_checkpoint_is_an_error(tmp_path):
    with pytest.raises(DockxaiError, match="no checkpoint"):
        training.train(TINY, tmp_path, resume=True, quiet=True)


def test_sb3_adapter_resets_finished_vessels_in_the_same_step():
    from dockxai.agent.vec_env import DockingSB3VecEnv
    from dockxai.simulation.core import RewardConfig

    venv = DockingSB3VecEnv(3, start_region("LP2"), max_steps=5, reward=RewardConfig(), seed=0)
    first = venv.reset()
    for step in range(5):
        venv.step_async(np.zeros((3, 5)))
        observation, reward, done, infos = venv.step_wait()
    assert done.all() and reward.shape == (3,)
    for i, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True and info["episode"]["l"] == 5 and not info["episode"]["collided"]
        assert not np.allclose(info["terminal_observation"], observation[i])  # a new episode has begun
    assert first.dtype == np.float32 and observation.shape == (3, 9)
