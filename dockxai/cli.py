"""The `dockxai` command line: parses options and hands them to the stage modules."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import typer
from typer.exceptions import Abort, TyperException

from dockxai import __version__
from dockxai.errors import DockxaiError

app = typer.Typer(
    name="dockxai",
    help="Explain a deep-RL ship-docking agent with interpretable regression trees.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@dataclass(frozen=True)
class Settings:
    """Options shared by every subcommand."""

    data_dir: Path
    seed: int
    quiet: bool


def settings(context: typer.Context) -> Settings:
    """The global options of the current invocation."""
    return context.find_root().obj


def _version(value: bool) -> None:
    if value:
        typer.echo(f"dockxai {__version__}")
        raise typer.Exit()


@app.callback()
def main_options(
    context: typer.Context,
    data_dir: Path = typer.Option(Path("data"), envvar="DOCKXAI_DATA_DIR", help="Where stages read and write their files."),
    seed: int = typer.Option(0, help="Seed of every random draw; the same seed gives the same files."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bars."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """Global options come before the subcommand: dockxai --data-dir D --seed 3 collect ..."""
    context.obj = Settings(data_dir=data_dir, seed=seed, quiet=quiet)


def _parse_numbers(text: str, names: str, option: str) -> tuple[float, ...]:
    count = len(names.split(","))
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != count:
        raise DockxaiError(f"{option} needs {count} comma-separated numbers {names}, got '{text}'")
    return values


def _rate(summary: dict) -> str:
    return f"{summary['rate']:.1%} [{summary['low']:.1%}, {summary['high']:.1%}]"


@app.command("train-agent")
def train_agent(
    context: typer.Context,
    out: Path = typer.Option(None, help="Folder for checkpoint, log and agent.pt [default: DATA_DIR/agent]."),
    phases: str = typer.Option("LP1,LP2,LP3,LP4", help="Learning phases to run, in order."),
    activation: str = typer.Option("relu", help="Hidden activation: relu (thesis) or tanh (original code)."),
    steps_scale: float = typer.Option(1.0, help="Multiply every phase's step budget (tests use tiny values)."),
    vessels: int = typer.Option(64, min=1, help="Vessels simulated in parallel."),
    threads: int = typer.Option(1, min=1, help="torch threads (1 measured faster on 2 cores)."),
    resume: bool = typer.Option(False, help="Continue from the folder's checkpoint."),
) -> None:
    """Train the PPO docking agent through learning phases LP1 -> LP4; export a weights-only file."""
    from dataclasses import replace

    from dockxai.agent.train import DEFAULT_PLAN, TrainConfig, train

    options = settings(context)
    if steps_scale <= 0:
        raise DockxaiError(f"--steps-scale must be positive, got {steps_scale}")
    if activation not in ("relu", "tanh"):
        raise DockxaiError(f"unknown --activation '{activation}'; valid: relu, tanh")
    plan = tuple(replace(p, steps=max(1, int(p.steps * steps_scale))) for p in DEFAULT_PLAN)
    config = TrainConfig(plan=plan, activation=activation, n_vessels=vessels, torch_threads=threads, seed=options.seed,
                         chunk_steps=max(vessels, int(TrainConfig.chunk_steps * min(1.0, steps_scale))))
    selected = tuple(p.strip().upper() for p in phases.split(",") if p.strip())
    path = train(config, out or options.data_dir / "agent", resume=resume, quiet=options.quiet, phases=selected)
    typer.echo(f"agent written to {path}")


@app.command()
def simulate(
    context: typer.Context,
    agent: Path = typer.Option(None, help="Agent file [default: the shipped agent]."),
    pose: str = typer.Option(None, help="Start state x,y,psi,u,v,r [default: thesis Table 4.1]."),
    steps: int = typer.Option(1000, help="Episode length (s)."),
    episodes: int = typer.Option(None, help="Run this many random starts instead of one pose."),
    phase: str = typer.Option("LP4", help="Learning phase whose starts --episodes draws."),
    replace: str = typer.Option("", help="Trees that drive actions instead of the agent: f3=ort:8, all=ort:best, all=lmt, f1=nnrt:2."),
) -> None:
    """Run the agent (or trees in its place) for one episode (trace + plots) or over many random starts."""
    from rich.console import Console
    from rich.table import Table

    from dockxai.agent.policy import load_policy, use_one_thread
    from dockxai.evaluation.simulate import simulate_episodes, simulate_pose
    from dockxai.simulation.phases import TABLE_4_1_POSE

    options = settings(context)
    loaded = load_policy(agent)
    use_one_thread()
    controller, label = loaded.policy.act, "agent"
    if replace:
        from functools import partial

        from dockxai.evaluation.evaluate import best_depth
        from dockxai.evaluation.models import GroupedController, ModelLibrary, parse_replacement

        configuration = parse_replacement(replace, ModelLibrary(options.data_dir), partial(best_depth, options.data_dir))
        vessels = episodes if episodes is not None else 1
        controller, label = GroupedController(loaded.policy.act, [configuration], vessels), configuration.name
    out_dir = options.data_dir / "simulate"
    table = Table(title="simulate")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    if episodes is not None:
        summary = simulate_episodes(loaded, controller, episodes, phase, steps, out_dir, label=label, seed=options.seed, quiet=options.quiet)
        table.add_row("episodes", f"{episodes} ({phase}, {steps} s)")
        table.add_row("collided (95 % Wilson)", _rate(summary["collided"]))
        table.add_row("docked (95 % Wilson)", _rate(summary["docked"]))
        table.add_row("mean time to dock (s)", f"{summary['mean_time_to_dock']:.0f}")
        table.add_row("written", str(summary["path"]))
    else:
        start = _parse_numbers(pose, "x,y,psi,u,v,r", "--pose") if pose else TABLE_4_1_POSE
        result = simulate_pose(loaded, controller, start, steps, out_dir, label=label, seed=options.seed, quiet=options.quiet)
        table.add_row("collided", str(result.collided))
        table.add_row("docked", str(result.docked))
        table.add_row("time to dock (s)", "-" if np.isnan(result.time_to_dock) else f"{result.time_to_dock:.0f}")
        table.add_row("least d_obs (m)", f"{result.least_d_obs:.2f}")
        table.add_row("written", str(result.trace_path.parent))
    Console().print(table)


@app.command()
def collect(
    context: typer.Context,
    episodes: int = typer.Option(500, help="Number of episodes."),
    seconds: int = typer.Option(500, help="Episode length at 1 Hz (s)."),
    phase: str = typer.Option("LP4", help="Learning phase whose start region gives the starts."),
    split: str = typer.Option("80/5/15", help="Percent of whole episodes in train/validation/test."),
    agent: Path = typer.Option(None, help="Agent file [default: the shipped agent]."),
    force: bool = typer.Option(False, help="Overwrite an existing dataset."),
) -> None:
    """Record the agent's actions over random starts into DATA_DIR/episodes.parquet."""
    from rich.console import Console
    from rich.table import Table

    from dockxai.agent.policy import load_policy, use_one_thread
    from dockxai.dataset.collect import CollectConfig, check_config, collect as run_collect, parse_split

    options = settings(context)
    config = CollectConfig(episodes=episodes, seconds=seconds, phase=phase.upper(), split=parse_split(split), seed=options.seed)
    check_config(config)
    use_one_thread()
    path, summary, reused = run_collect(load_policy(agent), config, options.data_dir, force=force, quiet=options.quiet)
    table = Table(title=f"{path} ({'up to date, reused' if reused else 'written'})")
    for column in summary.columns:
        table.add_column(column, justify="left" if column == "split" else "right")
    for row in summary.itertuples(index=False):
        table.add_row(*(f"{v:.2%}" if isinstance(v, float) else str(v) for v in row))
    Console().print(table)


@app.command("fit-lmt")
def fit_lmt_command(
    context: typer.Context,
    max_leaves: int = typer.Option(681, help="Leaves to grow (the thesis' tree has 681)."),
    min_samples_leaf: int = typer.Option(50, help="Fewest training samples in a leaf."),
    n_thresholds: int = typer.Option(32, help="Random candidate thresholds per feature per node; 0 tries every bin edge."),
    max_bins: int = typer.Option(255, help="Quantile bins per state."),
    max_depth: int = typer.Option(0, help="Deepest allowed leaf; 0 for no limit."),
    ridge: float = typer.Option(1e-2, help="Ridge penalty per sample on each slope (z units)."),
) -> None:
    """Grow one Linear Model Tree for all five actions; writes DATA_DIR/models/lmt.json and metrics/lmt.parquet."""
    from rich.console import Console
    from rich.table import Table

    from dockxai.trees.lmt_stage import fit_lmt

    options = settings(context)
    for name, value in (("--n-thresholds", n_thresholds), ("--max-depth", max_depth)):
        if value < 0:
            raise DockxaiError(f"{name} must be 0 or more, got {value}")
    summary = fit_lmt(
        options.data_dir, seed=options.seed, quiet=options.quiet, max_leaves=max_leaves,
        min_samples_leaf=min_samples_leaf, n_thresholds=n_thresholds or None, max_bins=max_bins,
        max_depth=max_depth or None, ridge=ridge,
    )
    table = Table(title=f"{summary.model_path}: {summary.n_leaves} leaves, depth {summary.max_depth}, "
                        f"fitted in {summary.fit_seconds:.1f} s")
    for column in ("split", "action", "mae", "mse", "r2"):
        table.add_column(column, justify="left" if column in ("split", "action") else "right")
    for row in summary.metrics.itertuples(index=False):
        table.add_row(row.split, row.action, f"{row.mae:.4f}", f"{row.mse:.4f}", f"{row.r2:.4f}")
    Console().print(table)


@app.command()
def evaluate(
    context: typer.Context,
    episodes: int = typer.Option(100, help="Random starts shared by every configuration (paired comparison)."),
    seconds: int = typer.Option(1000, help="Episode length (s)."),
    phase: str = typer.Option("LP4", help="Learning phase whose start region gives the starts."),
    only: str = typer.Option("", help="Comma list of configuration names or patterns, e.g. agent,lmt:all,ort:f3:*"),
    agent: Path = typer.Option(None, help="Agent file [default: the shipped agent]."),
) -> None:
    """Judge every fitted model offline (test split) and in closed loop; trace the Table 4.1 scenario."""
    from rich.console import Console
    from rich.table import Table

    from dockxai.agent.policy import load_policy, use_one_thread
    from dockxai.evaluation.evaluate import EvaluateConfig, evaluate as run_evaluate

    options = settings(context)
    config = EvaluateConfig(episodes=episodes, seconds=seconds, phase=phase.upper(), seed=options.seed,
                            only=tuple(p.strip() for p in only.split(",") if p.strip()))
    loaded = load_policy(agent)
    use_one_thread()
    summary = run_evaluate(loaded, options.data_dir, config, quiet=options.quiet)
    table = Table(title=f"closed loop: {episodes} episodes of {seconds} s ({phase})")
    for column in ("configuration", "hits", "collided [95 %]", "docked", "dock (s)", "min d_obs (m)"):
        table.add_column(column, justify="left" if column == "configuration" else "right", no_wrap=True)
    for row in summary.closed_loop.itertuples(index=False):
        table.add_row(row.configuration, str(row.collisions),
                      f"{row.collision_rate:.0%} [{row.collision_low:.0%}, {row.collision_high:.0%}]",
                      f"{row.docked_rate:.0%}", "-" if np.isnan(row.mean_time_to_dock) else f"{row.mean_time_to_dock:.0f}",
                      f"{row.least_d_obs:.2f}")
    Console().print(table)
    typer.echo(f"tables written to {summary.paths[0].parent}")


@app.command()
def report(context: typer.Context) -> None:
    """Write DATA_DIR/report/index.html and report.md from the stage outputs (nothing is refitted)."""
    from dockxai.report.build import build_report

    page, markdown = build_report(settings(context).data_dir)
    typer.echo(f"report written to {page} and {markdown}")


@app.command("fit-ort")
def fit_ort_command(
    context: typer.Context,
    action: str = typer.Option("f3", help="Action to imitate: f1 f2 f3 a1 a2, or all."),
    max_depth: int = typer.Option(10, help="Fit one tree for every depth 1..max-depth (at most 20)."),
    lambdas: str = typer.Option("1e-5,1e-4,5e-3,1e-3", help="Lasso weights tried at every depth (comma list)."),
    restarts: int = typer.Option(4, help="Local-search restarts per fit."),
    jobs: int = typer.Option(-1, help="Fits run in parallel over this many processes; -1: all cores."),
) -> None:
    """Optimal regression trees per depth; writes DATA_DIR/models/ort/ACTION/depth_D.json and metrics/ort_ACTION.parquet."""
    from rich.console import Console
    from rich.table import Table

    from dockxai.trees.ort_stage import LAMBDAS_EXAMPLE, fit_ort
    from dockxai.trees.stages import parse_lambdas

    options = settings(context)
    logs = fit_ort(options.data_dir, action=action, max_depth=max_depth, lambdas=parse_lambdas(lambdas, LAMBDAS_EXAMPLE),
                   restarts=restarts, jobs=jobs, seed=options.seed, quiet=options.quiet)
    for name, log in logs.items():
        table = Table(title=f"ORT {name}: best tree per depth (by validation R^2)")
        for column in ("depth", "lambda", "cp", "leaves", "validation R^2", "test MAE", "test MSE", "test R^2", "fit s"):
            table.add_column(column, justify="right")
        for row in log[log["chosen"]].itertuples(index=False):
            table.add_row(str(row.depth), f"{row.regression_lambda:g}", f"{row.cp:.3g}", str(row.n_leaves),
                          f"{row.validation_r2:.4f}", f"{row.test_mae:.4f}", f"{row.test_mse:.4f}",
                          f"{row.test_r2:.4f}", f"{log.loc[log['depth'] == row.depth, 'fit_seconds'].sum():.1f}")
        Console().print(table)


@app.command("fit-nnrt")
def fit_nnrt_command(
    context: typer.Context,
    action: str = typer.Option("f3", help="Action to imitate: f1 f2 f3 a1 a2, or all."),
    max_depth: int = typer.Option(4, help="Fit one tree for every depth 1..max-depth (at most 8: cost grows as 4^depth)."),
    lambdas: str = typer.Option("1e-6,1e-4,1e-3", help="Ridge weights tried at every depth (comma list)."),
    inits: int = typer.Option(50, help="Random restarts per fit (thesis Table 3.5: 50)."),
    routing_steps: int = typer.Option(200, help="Soft-routing annealing steps per restart; 0 for hard routing only."),
    max_epochs: int = typer.Option(100, help="Most full-batch epochs after the annealing (early stopping on validation)."),
) -> None:
    """Near-optimal nonlinear regression trees per depth; writes DATA_DIR/models/nnrt/ACTION/depth_D.json,
    metrics/nnrt_ACTION.parquet and the loss curves metrics/nnrt_ACTION_loss.parquet."""
    from rich.console import Console
    from rich.table import Table

    from dockxai.trees.nnrt_stage import LAMBDAS_EXAMPLE, fit_nnrt
    from dockxai.trees.stages import parse_lambdas

    options = settings(context)
    tables = fit_nnrt(options.data_dir, action=action, max_depth=max_depth, lambdas=parse_lambdas(lambdas, LAMBDAS_EXAMPLE),
                      n_inits=inits, routing_steps=routing_steps, max_epochs=max_epochs, seed=options.seed,
                      quiet=options.quiet)
    for name, metrics in tables.items():
        table = Table(title=f"NNRT {name}: best tree per depth (by validation R^2)")
        for column in ("depth", "lambda", "epochs", "validation R^2", "test MAE", "test MSE", "test R^2", "fit s"):
            table.add_column(column, justify="right")
        for row in metrics[metrics["chosen"]].itertuples(index=False):
            table.add_row(str(row.depth), f"{row.regression_lambda:g}", str(row.epochs), f"{row.validation_r2:.4f}",
                          f"{row.test_mae:.4f}", f"{row.test_mse:.4f}", f"{row.test_r2:.4f}",
                          f"{metrics.loc[metrics['depth'] == row.depth, 'fit_seconds'].sum():.1f}")
        Console().print(table)


def main(argv: list[str] | None = None) -> None:
    """Console entry point: problems the user can fix print one line on stderr, no traceback."""
    try:
        code = app(args=argv, prog_name="dockxai", standalone_mode=False)
    except TyperException as error:  # bad usage: unknown option, value of the wrong type, ...
        context = getattr(error, "ctx", None)
        where = context.command_path if context else "dockxai"
        _fail(f"{error.format_message().rstrip('.')}; see `{where} --help`", error.exit_code)
    except DockxaiError as error:
        _fail(str(error), 1)
    except (KeyboardInterrupt, Abort):
        code = 130
    if code == 130:
        _fail("interrupted; no partial output was kept", 130)
    sys.exit(code if isinstance(code, int) else 0)


def _fail(message: str, code: int) -> None:
    print(f"dockxai: error: {message}", file=sys.stderr)
    sys.exit(code)
