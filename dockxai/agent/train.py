"""PPO training of the docking agent through learning phases, with checkpoints and resume.

One path: build the SB3 PPO model on the batched simulator, then for each learning phase (LP1 ->
LP4, each warm-started from the last) train in chunks; after each chunk the deterministic policy
is tried on fixed starts of the phase's current region, and the region widens (then the phase
ends) once the promotion criterion holds. A checkpoint of plain tensors is written every few
minutes; `resume` continues from it. The result is exported with `export_policy`.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import VecNormalize
from torch import nn

from dockxai.agent.policy import ACTIVATIONS, DockingPolicy, PolicyArchitecture, save_policy
from dockxai.agent.vec_env import DockingSB3VecEnv
from dockxai.errors import DockxaiError
from dockxai.progress import progress_bar
from dockxai.simulation.core import RewardConfig
from dockxai.simulation.harbour import BERTH
from dockxai.simulation.phases import PHASES, StartRegion
from dockxai.simulation.rollout import rollout
from dockxai.storage import atomic_path, provenance, write_table

CHECKPOINT_FORMAT = "dockxai-training-checkpoint"


@dataclass(frozen=True)
class PhasePlan:
    """Budget and promotion rule of one learning phase."""

    name: str
    """Learning phase (a key of `dockxai.simulation.phases.PHASES`)."""
    steps: int
    """Most vessel-steps spent in this phase."""
    episode_seconds: int
    """Episode length while training in this phase (s)."""
    widening: tuple[float, ...] = (1.0,)
    """Fractions of the phase's start region used in turn; the next one once promoted."""
    promote_docked: float = 0.9
    """Least deterministic docking rate on the evaluation starts for promotion."""
    promote_collisions: float = 0.03
    """Greatest deterministic collision rate for promotion."""
    stop_when_promoted: bool = True
    """End the phase once promoted on its full region; else train to the budget (the best
    policy on the full region of the last phase is the one exported)."""
    final_learning_rate: float | None = None
    """Adam step size on the phase's full region; None keeps the run's `learning_rate`."""


DEFAULT_PLAN = (
    PhasePlan("LP1", 1_500_000, 300, widening=(0.5, 1.0), promote_collisions=0.01),
    PhasePlan("LP2", 3_000_000, 400, widening=(0.3, 0.6, 1.0)),
    PhasePlan("LP3", 1_000_000, 700, promote_collisions=0.02),
    PhasePlan("LP4", 6_000_000, 800, widening=(0.5, 0.75, 1.0), promote_docked=0.92, promote_collisions=0.03,
              stop_when_promoted=False, final_learning_rate=1e-4),
)


@dataclass(frozen=True)
class TrainConfig:
    """Everything that shapes a training run; recorded in the checkpoint and the exported agent."""

    plan: tuple[PhasePlan, ...] = DEFAULT_PLAN
    """The learning phases in order, each warm-started from the previous one."""
    n_vessels: int = 64
    """Vessels simulated in parallel."""
    rollout_steps: int = 256
    """Steps per vessel between PPO updates."""
    batch_size: int = 2048
    n_epochs: int = 5
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.97
    clip_range: float = 0.2
    target_kl: float | None = 0.02
    log_std_init: float = -1.0
    """Initial log standard deviation of the Gaussian actions."""
    activation: str = "relu"
    """Hidden activation, "relu" (the thesis) or "tanh" (the original code)."""
    hidden: tuple[int, ...] = (400, 400)
    reward: RewardConfig = field(default_factory=lambda: RewardConfig(
        collision_penalty=300.0, progress_weight=0.2, action_change_weight=0.1, obstacle_weight=8.0))
    """Training reward: the original terms with progress shaping, a lighter collision penalty and
    a stronger shore penalty, which makes the best place to rest some 2 m off the berth on the
    water side (still docked) instead of 1.35 m from the quay."""
    evaluation_episodes: int = 200
    """Fixed starts on which the deterministic policy is tried after each chunk."""
    chunk_steps: int = 200_000
    """Vessel-steps between promotion checks."""
    checkpoint_minutes: float = 3.0
    torch_threads: int = 1
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(asdict(self)))

    @staticmethod
    def from_dict(values: dict[str, Any]) -> TrainConfig:
        values = dict(values)
        values["plan"] = tuple(PhasePlan(**{**p, "widening": tuple(p["widening"])}) for p in values["plan"])
        values["reward"] = RewardConfig(**values["reward"])
        values["hidden"] = tuple(values["hidden"])
        return TrainConfig(**values)


class TanhMeanPolicy(ActorCriticPolicy):
    """SB3's actor-critic with the Gaussian mean bounded by tanh, as the exported policy has it."""

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        self.action_net = nn.Sequential(self.action_net, nn.Tanh())  # same Linear, already in the optimizer


@dataclass
class Progress:
    """Where a run stands; saved in each checkpoint."""

    phase: int = 0
    widening: int = 0
    phase_steps: int = 0
    total_steps: int = 0
    wall_seconds: float = 0.0
    log: list[dict[str, Any]] = field(default_factory=list)
    promoted: list[dict[str, Any]] = field(default_factory=list)
    best: dict[str, Any] | None = None
    """Evaluation of the best policy seen on the final region (exported instead of the last one)."""


def phase_region(plan: PhasePlan, widening: int) -> StartRegion:
    return PHASES[plan.name].scaled(plan.widening[widening])


def build_model(config: TrainConfig, region: StartRegion, episode_seconds: int) -> PPO:
    """The PPO model on a normalized vectorized simulator."""
    venv = DockingSB3VecEnv(config.n_vessels, region, max_steps=episode_seconds, reward=config.reward, seed=config.seed)
    venv = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=10.0, gamma=config.gamma)
    policy_kwargs = dict(
        net_arch=dict(pi=list(config.hidden), vf=list(config.hidden)),
        activation_fn=ACTIVATIONS[config.activation],
        log_std_init=config.log_std_init,
    )
    return PPO(
        TanhMeanPolicy, venv, learning_rate=config.learning_rate, n_steps=config.rollout_steps,
        batch_size=config.batch_size, n_epochs=config.n_epochs, gamma=config.gamma,
        gae_lambda=config.gae_lambda, clip_range=config.clip_range, target_kl=config.target_kl,
        policy_kwargs=policy_kwargs, seed=config.seed, device="cpu", verbose=0,
    )


def exported_policy(model: PPO, config: TrainConfig) -> DockingPolicy:
    """Copy the SB3 mean network and the frozen observation normalization into a DockingPolicy."""
    policy = DockingPolicy(PolicyArchitecture(hidden=config.hidden, activation=config.activation, clip=10.0))
    venv: VecNormalize = model.get_env()
    policy.observation_mean.copy_(torch.as_tensor(venv.obs_rms.mean))
    policy.observation_std.copy_(torch.as_tensor(np.sqrt(venv.obs_rms.var + venv.epsilon)))
    sb3_layers = [m for m in model.policy.mlp_extractor.policy_net if isinstance(m, nn.Linear)]
    sb3_layers.append(model.policy.action_net[0])
    ours = [m for m in policy.mean_network if isinstance(m, nn.Linear)]
    with torch.no_grad():
        for target, source in zip(ours, sb3_layers, strict=True):
            target.weight.copy_(source.weight)
            target.bias.copy_(source.bias)
    return policy.eval()


def evaluate_policy(policy: DockingPolicy, region: StartRegion, episodes: int, seconds: int, seed: int) -> dict[str, float]:
    """Deterministic docking and collision rates from `episodes` fixed starts of a region."""
    eta, nu, target = region.sample(np.random.default_rng(seed), episodes, berth=BERTH)
    result = rollout(policy.act, eta, nu, target, seconds, record=False)
    return {"docked": float(result.docked.mean()), "collided": float(result.collided.mean())}


def save_checkpoint(path: Path, model: PPO, config: TrainConfig, progress: Progress,
                    best_policy: dict[str, torch.Tensor] | None) -> None:
    """Plain tensors and JSON only: loadable with torch.load(weights_only=True)."""
    venv: VecNormalize = model.get_env()
    document = {
        "best_policy": best_policy,
        "format": CHECKPOINT_FORMAT,
        "config": json.dumps(config.to_dict()),
        "progress": json.dumps(asdict(progress)),
        "policy": model.policy.state_dict(),
        "optimizer": model.policy.optimizer.state_dict(),
        "obs_mean": torch.as_tensor(venv.obs_rms.mean), "obs_var": torch.as_tensor(venv.obs_rms.var),
        "obs_count": float(venv.obs_rms.count),
        "num_timesteps": int(model.num_timesteps),
    }
    with atomic_path(path) as temporary:
        torch.save(document, temporary)


def load_checkpoint(path: Path) -> tuple[dict[str, Any], TrainConfig, Progress]:
    try:
        document = torch.load(path, map_location="cpu", weights_only=True)
        if document.get("format") != CHECKPOINT_FORMAT:
            raise ValueError("not a dockxai checkpoint")
        config = TrainConfig.from_dict(json.loads(document["config"]))
        progress = Progress(**json.loads(document["progress"]))
    except Exception as error:
        raise DockxaiError(f"{path}: unreadable training checkpoint ({error}); start afresh without --resume") from None
    return document, config, progress


def restore(model: PPO, document: dict[str, Any]) -> None:
    model.policy.load_state_dict(document["policy"])
    model.policy.optimizer.load_state_dict(document["optimizer"])
    venv: VecNormalize = model.get_env()
    venv.obs_rms.mean = document["obs_mean"].numpy().astype(np.float64)
    venv.obs_rms.var = document["obs_var"].numpy().astype(np.float64)
    venv.obs_rms.count = document["obs_count"]
    model.num_timesteps = document["num_timesteps"]


class _Reporter(BaseCallback):
    """Feeds the rich progress bar after every rollout."""

    def __init__(self, bar, task, progress: Progress, plan: PhasePlan, start_steps: int) -> None:
        super().__init__()
        self.bar, self.task, self.run, self.plan, self.start_steps = bar, task, progress, plan, start_steps

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        episodes = list(self.model.ep_info_buffer)
        done = self.model.num_timesteps - self.start_steps
        status = f"{self.plan.name} x{self.plan.widening[self.run.widening]:.1f}"
        if episodes:
            mean_return = np.mean([e["r"] for e in episodes])
            collided = np.mean([e.get("collided", False) for e in episodes])
            docked = np.mean([e.get("docked", False) for e in episodes])
            status += f" return {mean_return:8.1f} collided {collided:5.1%} docked {docked:5.1%}"
        self.bar.update(self.task, completed=self.run.phase_steps + done, status=status)


def train(
    config: TrainConfig, out_dir: Path, *, resume: bool = False, quiet: bool = False,
    phases: tuple[str, ...] | None = None, warm_start: Path | None = None,
) -> Path:
    """Train (or resume) and export the agent to `out_dir/agent.pt`; returns that path.

    Writes `out_dir/checkpoint.pt` every `checkpoint_minutes` and `out_dir/training_log.parquet`.
    `phases` restricts the plan to some learning phases (in plan order). `warm_start` starts
    from the weights, optimizer and normalization of another run's checkpoint.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    checkpoint = out_dir / "checkpoint.pt"
    document = None
    if resume:
        if not checkpoint.exists():
            raise DockxaiError(f"no checkpoint at {checkpoint} to resume; run without --resume")
        document, config, progress = load_checkpoint(checkpoint)
    else:
        if phases:
            unknown = [p for p in phases if p not in PHASES]
            if unknown:
                raise DockxaiError(f"unknown phase {unknown[0]}; valid phases: {', '.join(PHASES)}")
            config = replace(config, plan=tuple(p for p in config.plan if p.name in phases))
        progress = Progress()
    torch.set_num_threads(config.torch_threads)
    plan = config.plan[min(progress.phase, len(config.plan) - 1)]
    model = build_model(config, phase_region(plan, progress.widening), plan.episode_seconds)
    if document is None and warm_start is not None:
        document = load_checkpoint(warm_start)[0]
    if document is not None:
        restore(model, document)
    best_policy = document.get("best_policy") if resume and document is not None else None
    last_save = time.monotonic()
    started = time.monotonic() - progress.wall_seconds
    with progress_bar(quiet=quiet) as bar:
        while progress.phase < len(config.plan):
            plan = config.plan[progress.phase]
            region = phase_region(plan, progress.widening)
            model.get_env().venv.set_region(region, plan.episode_seconds)
            _configure_region(model, config, plan, progress.widening)
            task = bar.add_task(f"training {plan.name}", total=plan.steps, completed=progress.phase_steps, status="")
            while progress.phase_steps < plan.steps:
                chunk = min(config.chunk_steps, plan.steps - progress.phase_steps)
                start_steps = model.num_timesteps
                model.learn(chunk, reset_num_timesteps=False, callback=_Reporter(bar, task, progress, plan, start_steps))
                done = model.num_timesteps - start_steps
                progress.phase_steps += done
                progress.total_steps += done
                progress.wall_seconds = time.monotonic() - started
                policy = exported_policy(model, config)
                scores = evaluate_policy(policy, region, config.evaluation_episodes, plan.episode_seconds, seed=config.seed + 1000)
                progress.log.append(_log_row(model, plan, progress, scores))
                final_region = progress.phase == len(config.plan) - 1 and progress.widening == len(plan.widening) - 1
                if final_region and (progress.best is None or _score(scores) > _score(progress.best)):
                    progress.best = {"total_steps": progress.total_steps, **scores}
                    best_policy = {k: v.clone() for k, v in policy.state_dict().items()}
                promoted = scores["docked"] >= plan.promote_docked and scores["collided"] <= plan.promote_collisions
                if promoted:
                    progress.promoted.append({"phase": plan.name, "fraction": plan.widening[progress.widening],
                                              "total_steps": progress.total_steps, **scores})
                    if progress.widening + 1 < len(plan.widening):
                        progress.widening += 1
                        region = phase_region(plan, progress.widening)
                        model.get_env().venv.set_region(region, plan.episode_seconds)
                        _configure_region(model, config, plan, progress.widening)
                    elif plan.stop_when_promoted:
                        break
                if time.monotonic() - last_save > 60 * config.checkpoint_minutes:
                    save_checkpoint(checkpoint, model, config, progress, best_policy)
                    last_save = time.monotonic()
            bar.update(task, completed=plan.steps)
            progress.phase += 1
            progress.widening = 0
            progress.phase_steps = 0
            save_checkpoint(checkpoint, model, config, progress, best_policy)
            last_save = time.monotonic()
    progress.wall_seconds = time.monotonic() - started
    save_checkpoint(checkpoint, model, config, progress, best_policy)
    return export(model, config, progress, out_dir, best_policy)


def _configure_region(model: PPO, config: TrainConfig, plan: PhasePlan, widening: int) -> None:
    """The Adam step size for the current region of a phase."""
    full_region = widening == len(plan.widening) - 1
    model.learning_rate = plan.final_learning_rate if full_region and plan.final_learning_rate else config.learning_rate
    model._setup_lr_schedule()  # SB3 reads the step size from this schedule at every update


def _score(scores: dict[str, float]) -> float:
    """Ranks policies: a collision costs three dockings."""
    return scores["docked"] - 3.0 * scores["collided"]


def _log_row(model: PPO, plan: PhasePlan, progress: Progress, scores: dict[str, float]) -> dict[str, Any]:
    episodes = list(model.ep_info_buffer)
    return {
        "phase": plan.name,
        "fraction": plan.widening[progress.widening],
        "total_steps": progress.total_steps,
        "phase_steps": progress.phase_steps,
        "wall_seconds": round(progress.wall_seconds, 1),
        "train_return": float(np.mean([e["r"] for e in episodes])) if episodes else float("nan"),
        "train_collided": float(np.mean([e["collided"] for e in episodes])) if episodes else float("nan"),
        "train_docked": float(np.mean([e["docked"] for e in episodes])) if episodes else float("nan"),
        "eval_docked": scores["docked"],
        "eval_collided": scores["collided"],
    }


def export(model: PPO, config: TrainConfig, progress: Progress, out_dir: Path,
           best_policy: dict[str, torch.Tensor] | None = None) -> Path:
    """Write the agent file (the best policy on the final region, else the last) and the training log."""
    policy = exported_policy(model, config)
    if best_policy is not None:
        policy.load_state_dict(best_policy)
    metadata = {
        "trained_with": "dockxai train-agent (Stable-Baselines3 PPO)",
        "config": config.to_dict(),
        "total_steps": progress.total_steps,
        "wall_seconds": round(progress.wall_seconds, 1),
        "promoted": progress.promoted,
        "exported": progress.best or {"total_steps": progress.total_steps, "note": "last policy"},
        "provenance": provenance("train-agent", parameters=config.to_dict(), seed=config.seed),
    }
    agent_path = save_policy(policy, out_dir / "agent.pt", metadata)
    log = pd.DataFrame(progress.log)
    write_table(log, out_dir / "training_log.parquet", provenance("train-agent", parameters={"rows": len(log)}, seed=config.seed))
    return agent_path
