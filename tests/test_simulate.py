"""`dockxai simulate` from the command line: outputs, rates, and one-line errors for bad input."""

from __future__ import annotations

import pandas as pd
import pytest
import torch

from dockxai.agent.policy import DEFAULT_AGENT, DockingPolicy, PolicyArchitecture, load_policy, save_policy
from dockxai.storage import read_provenance


def test_shipped_agent_docks_from_the_table_4_1_pose(tmp_path, run_cli):
    code, _, stderr = run_cli("--quiet", "--data-dir", str(tmp_path), "simulate", "--seconds", "600")
    assert code == 0, stderr
    trace = pd.read_parquet(tmp_path / "simulate" / "trace.parquet")
    assert len(trace) == 601 and not trace["l"].any()
    last = trace.iloc[-1]
    assert abs(last["x_tilde"]) < 5 and abs(last["y_tilde"]) < 5  # at the berth within 600 s
    for name in ("trajectory.png", "actions.png", "states.png"):
        assert (tmp_path / "simulate" / name).stat().st_size > 10_000
    record = read_provenance(tmp_path / "simulate" / "trace.parquet")
    assert record["inputs"]["docking_agent.pt"] == load_policy(DEFAULT_AGENT).sha256


def test_episodes_summary(tmp_path, run_cli):
    # --steps is the hidden old name of --seconds
    code, stdout, stderr = run_cli("--quiet", "--data-dir", str(tmp_path), "simulate", "--episodes", "8", "--steps", "50")
    assert code == 0, stderr
    assert "Wilson" in stdout
    table = pd.read_parquet(tmp_path / "simulate" / "episodes.parquet")
    assert list(table["episode"]) == list(range(8))


@pytest.fixture
def other_agents(tmp_path):
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(DEFAULT_AGENT.read_bytes()[:5000])
    small = save_policy(DockingPolicy(PolicyArchitecture(hidden=(8, 8))), tmp_path / "small.pt", {})
    document = torch.load(small, weights_only=True)
    document["header"] = document["header"].replace("[8, 8]", "[8, 9]")
    torch.save(document, tmp_path / "mismatch.pt")
    return tmp_path


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--agent", "missing.pt"], "not found"),
        (["--agent", "corrupt.pt"], "not a readable dockxai agent file"),
        (["--agent", "mismatch.pt"], "do not fit the declared architecture"),
        (["--seconds", "0"], "--seconds must be at least 1"),
        (["--steps", "0"], "--seconds must be at least 1"),
        (["--pose", "100,100,0,0,0,0"], "outside the water"),
        (["--pose", "700,525,-0.116,0,0,0"], "touches land"),
        (["--pose", "700,650,0"], "--pose needs 6 comma-separated numbers x,y,psi,u,v,r"),
        (["--episodes", "0"], "--episodes must be at least 1"),
        (["--episodes", "3", "--phase", "LP0"], "unknown phase"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(other_agents, run_cli, arguments, message):
    data = other_agents / "data"
    code, _, stderr = run_cli("--data-dir", str(data), "simulate", *arguments, cwd=other_agents)
    assert code != 0
    assert message in stderr and "Traceback" not in stderr
    assert len(stderr.strip().splitlines()) == 1
    assert not (data / "simulate").exists() or not any((data / "simulate").iterdir())


def test_trees_over_many_starts_are_paired_with_the_agent(tmp_path, run_cli):
    """`--episodes N --replace ...` also sails the agent on the same starts: its half of the run is
    the agent-alone run of the same seed, and the paired difference is reported."""
    from dockxai.evaluation.models import ActionModel, Configuration, ModelRef
    from dockxai.stages import simulate

    agent = load_policy()
    code, stdout, stderr = run_cli("--quiet", "--seed", "5", "--data-dir", str(tmp_path), "simulate", "--episodes", "6",
                                   "--seconds", "120")
    assert code == 0, stderr
    alone = pd.read_parquet(tmp_path / "simulate" / "episodes.parquet")

    class Echo:  # the agent's own f3, so the "trees" sail exactly like the agent
        def predict(self, states):
            return agent.policy.act(states)[:, 2]

    echo = Configuration("echo", {"f3": ActionModel(ModelRef("ort", "f3", 1, None), "f3", Echo())})
    config = simulate.Config(episodes=6, seconds=120, seed=5)
    summary = simulate._many(config, simulate.DataDir(tmp_path), agent, [echo, Configuration("agent")], [], True)
    paired = pd.read_parquet(tmp_path / "simulate" / "episodes.parquet")
    pd.testing.assert_frame_equal(paired, alone)
    assert summary.agent["collision_diff"] == 0 and summary.agent["docked_diff"] == 0
    assert summary.agent["docked"] == alone["docked"].mean()
    assert any("docked - agent" in row[0] for row in summary.output()[0].rows)
