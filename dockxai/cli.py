"""The `dockxai` command line: each command parses its options into its stage's Config, runs the
stage (`dockxai.stages.<command>.run`) under the data directory's locks (`run_stage`) and prints the
result through `show`.

Option defaults and help texts come from the Config fields (`option`), so a default lives in one
place; the checks of the values are the Config's too. Whatever goes wrong ends in one line on
stderr (`main`): a DockxaiError, an operating-system failure (exit status 1), Ctrl-C (130) or
SIGTERM (143).
"""

from __future__ import annotations

import shlex
import signal
import sys
from collections.abc import Callable
from dataclasses import MISSING, dataclass, fields
from pathlib import Path
from typing import Any

import typer
from typer.exceptions import Abort, TyperException

from dockxai import __version__
from dockxai.errors import DockxaiError, Terminated, describe_os_error
from dockxai.layout import DataDir
from dockxai.stages import (
    collect,
    dagger,
    evaluate,
    explain,
    fit_lmt,
    fit_nnrt,
    fit_ort,
    fit_sr,
    report,
    simulate,
    train_agent,
)
from dockxai.stages._config import field_docs, number_list, parse_names, parse_numbers
from dockxai.stages._output import Output

app = typer.Typer(
    name="dockxai",
    help="Explain a deep-RL ship-docking agent with interpretable regression trees.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

PIPE_WIDTH = 1000
"""Console width when stdout is not a terminal: tables in logs keep every digit."""


@dataclass(frozen=True)
class Settings:
    """Options shared by every subcommand."""

    data: DataDir
    seed: int
    quiet: bool
    lock_wait: float = 600.0
    scheduler: str | None = None
    """Address of the Dask scheduler the parallel stages submit their tasks to; None: run them here."""


def settings(context: typer.Context) -> Settings:
    """The global options of the current invocation."""
    return context.find_root().obj


_command_line = "dockxai"
"""The current invocation, as the lock's holder file records it."""


class _Stopped(Exception):
    """Ctrl-C or SIGTERM inside a command (raised past click, which would print a blank line)."""

    def __init__(self, signal_name: str, code: int) -> None:
        super().__init__(signal_name)
        self.signal_name, self.code = signal_name, code


def run_stage(context: typer.Context, command: str, config: Any, run: Callable[[], Any], *,
              lock_root: DataDir | None = None) -> None:
    """Run a stage under the locks of its data directory (`dockxai.locking.stage_resources`) and
    print its result. `lock_root`: the folder locked instead of the data directory."""
    from dockxai.locking import data_lock, stage_resources
    from dockxai.progress import stage_started

    options = settings(context)
    reads, writes = stage_resources(command, config)
    try:
        with data_lock(lock_root or options.data, reads=reads, writes=writes, command=_command_line,
                       wait=options.lock_wait), stage_started(command, quiet=options.quiet or command == "explain"):
            summary = run()
    except Terminated:
        raise _Stopped("terminated", 143) from None
    except KeyboardInterrupt:
        raise _Stopped("interrupted", 130) from None
    show(summary.output())


def option(config: type, name: str, *flags: str, default: Any = MISSING, **kwargs: Any) -> Any:
    """A Typer option whose default (unless given) and help are those of a Config field."""
    field = next(f for f in fields(config) if f.name == name)
    return typer.Option(field.default if default is MISSING else default, *flags, help=field_docs(config)[name], **kwargs)


def show(output: Output) -> None:
    """Print a stage's result: tables with rich (full values when stdout is not a terminal), lines as text."""
    from rich.console import Console
    from rich.table import Table

    console = Console() if sys.stdout.isatty() else Console(width=PIPE_WIDTH)
    for item in output:
        if isinstance(item, str):
            typer.echo(item)
            continue
        table = Table(title=item.title)
        for k, column in enumerate(item.columns):
            table.add_column(column, justify="left" if k < item.labels else "right", overflow="fold")
        for row in item.rows:
            table.add_row(*row)
        console.print(table)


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
    lock_wait: float = typer.Option(600.0, envvar="DOCKXAI_LOCK_WAIT", min=0.0,
                                    help="Seconds to wait for files another dockxai process is using; 0 fails at once."),
    scheduler: str | None = typer.Option(None, envvar="DOCKXAI_SCHEDULER", metavar="ADDRESS",
                                         help="Dask scheduler (tcp://host:8786) that fit-lmt, fit-ort, fit-nnrt, "
                                              "evaluate, simulate --episodes and dagger submit their tasks to, for the "
                                              "same files (needs pip install dockxai[cluster]; docs/cluster.md). "
                                              "Unset: everything runs on this machine."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """Global options come before the subcommand: dockxai --data-dir D --seed 3 collect ..."""
    context.obj = Settings(data=DataDir(data_dir), seed=seed, quiet=quiet, lock_wait=lock_wait,
                           scheduler=(scheduler or "").strip() or None)


@app.command("train-agent")
def train_agent_command(
    context: typer.Context,
    out: Path = option(train_agent.Config, "out"),
    phases: str = option(train_agent.Config, "phases", default=",".join(train_agent.Config.phases)),
    activation: str = option(train_agent.Config, "activation"),
    steps_scale: float = option(train_agent.Config, "steps_scale"),
    vessels: int = option(train_agent.Config, "vessels"),
    threads: int = option(train_agent.Config, "threads"),
    resume: bool = typer.Option(False, help="Continue from the folder's checkpoint."),
) -> None:
    """Train the PPO docking agent through learning phases LP1 -> LP4; export a weights-only file."""
    options = settings(context)
    config = train_agent.Config(out=out, phases=tuple(p.upper() for p in parse_names(phases)), activation=activation,
                                steps_scale=steps_scale, vessels=vessels, threads=threads, seed=options.seed)
    run_stage(context, "train-agent", config,
              lambda: train_agent.run(config, options.data, resume=resume, quiet=options.quiet, command=_command_line),
              lock_root=None if out is None else DataDir(out))


@app.command("simulate")
def simulate_command(
    context: typer.Context,
    agent: Path = option(simulate.Config, "agent"),
    pose: str = option(simulate.Config, "pose"),
    seconds: int = option(simulate.Config, "seconds"),
    steps: int = typer.Option(None, "--steps", hidden=True, help="Old name of --seconds."),
    episodes: int = option(simulate.Config, "episodes"),
    phase: str = option(simulate.Config, "phase"),
    replace: str = option(simulate.Config, "replace"),
    jobs: int = option(simulate.Config, "jobs"),
) -> None:
    """Run the agent (or trees in its place) for one episode (trace + plots) or over many random starts."""
    options = settings(context)
    config = simulate.Config(agent=agent, pose=simulate.parse_pose(pose) if pose else None,
                             seconds=steps if steps is not None else seconds, episodes=episodes, phase=phase.upper(),
                             replace=replace, seed=options.seed, jobs=jobs)
    run_stage(context, "simulate", config,
              lambda: simulate.run(config, options.data, quiet=options.quiet, scheduler=options.scheduler))


@app.command("collect")
def collect_command(
    context: typer.Context,
    episodes: int = option(collect.Config, "episodes"),
    seconds: int = option(collect.Config, "seconds"),
    phase: str = option(collect.Config, "phase"),
    split: str = option(collect.Config, "split", default=collect.split_text(collect.Config.split)),
    until_docked: bool = option(collect.Config, "until_docked", "--until-docked"),
    agent: Path = option(collect.Config, "agent"),
    force: bool = typer.Option(False, help="Overwrite an existing dataset."),
) -> None:
    """Record the agent's actions over random starts into DATA_DIR/episodes.parquet (or episodes_until_docked.parquet)."""
    options = settings(context)
    config = collect.Config(episodes=episodes, seconds=seconds, phase=phase.upper(), split=collect.parse_split(split),
                            seed=options.seed, until_docked=until_docked, agent=agent)
    run_stage(context, "collect", config, lambda: collect.run(config, options.data, force=force, quiet=options.quiet))


@app.command("fit-lmt")
def fit_lmt_command(
    context: typer.Context,
    max_leaves: int = option(fit_lmt.Config, "max_leaves"),
    min_samples_leaf: int = option(fit_lmt.Config, "min_samples_leaf"),
    n_thresholds: int = option(fit_lmt.Config, "n_thresholds"),
    max_bins: int = option(fit_lmt.Config, "max_bins"),
    max_depth: int = option(fit_lmt.Config, "max_depth"),
    ridge: float = option(fit_lmt.Config, "ridge"),
) -> None:
    """Grow one Linear Model Tree for all five actions; writes DATA_DIR/models/lmt.json and metrics/lmt.parquet."""
    options = settings(context)
    config = fit_lmt.Config(max_leaves=max_leaves, min_samples_leaf=min_samples_leaf, n_thresholds=n_thresholds,
                            max_bins=max_bins, max_depth=max_depth, ridge=ridge, seed=options.seed)
    run_stage(context, "fit-lmt", config,
              lambda: fit_lmt.run(config, options.data, quiet=options.quiet, scheduler=options.scheduler))


@app.command("fit-ort")
def fit_ort_command(
    context: typer.Context,
    action: str = option(fit_ort.Config, "action"),
    max_depth: int = option(fit_ort.Config, "max_depth"),
    lambdas: str = option(fit_ort.Config, "lambdas", default=number_list(fit_ort.Config.lambdas)),
    restarts: int = option(fit_ort.Config, "restarts"),
    deep_restarts: int = option(fit_ort.Config, "deep_restarts"),
    jobs: int = option(fit_ort.Config, "jobs"),
    episodes_table: str = option(fit_ort.Config, "episodes_table"),
    refit: bool = typer.Option(False, help="Fit every depth again, even those a previous run finished for the same "
                                           "inputs and settings."),
) -> None:
    """Optimal regression trees per depth; writes DATA_DIR/models/ort/ACTION/depth_D.json and metrics/ort_ACTION.parquet
    (with --episodes-table until-docked: models/ort-untildocked/... and metrics/ort-untildocked_ACTION.parquet).
    A rerun keeps the depths an interrupted run finished for the same inputs and settings."""
    options = settings(context)
    config = fit_ort.Config(action=action, max_depth=max_depth, restarts=restarts, deep_restarts=deep_restarts,
                            jobs=jobs, seed=options.seed,
                            lambdas=parse_numbers("lambdas", lambdas, number_list(fit_ort.Config.lambdas)),
                            episodes_table=episodes_table.lower())
    run_stage(context, "fit-ort", config,
              lambda: fit_ort.run(config, options.data, quiet=options.quiet, refit=refit, scheduler=options.scheduler))


@app.command("fit-nnrt")
def fit_nnrt_command(
    context: typer.Context,
    action: str = option(fit_nnrt.Config, "action"),
    max_depth: int = option(fit_nnrt.Config, "max_depth"),
    lambdas: str = option(fit_nnrt.Config, "lambdas", default=number_list(fit_nnrt.Config.lambdas)),
    inits: int = option(fit_nnrt.Config, "inits"),
    routing_steps: int = option(fit_nnrt.Config, "routing_steps"),
    max_epochs: int = option(fit_nnrt.Config, "max_epochs"),
) -> None:
    """Near-optimal nonlinear regression trees per depth; writes DATA_DIR/models/nnrt/ACTION/depth_D.json,
    metrics/nnrt_ACTION.parquet and the loss curves metrics/nnrt_ACTION_loss.parquet."""
    options = settings(context)
    config = fit_nnrt.Config(action=action, max_depth=max_depth, inits=inits, routing_steps=routing_steps,
                             max_epochs=max_epochs, seed=options.seed,
                             lambdas=parse_numbers("lambdas", lambdas, number_list(fit_nnrt.Config.lambdas)))
    run_stage(context, "fit-nnrt", config,
              lambda: fit_nnrt.run(config, options.data, quiet=options.quiet, scheduler=options.scheduler))


@app.command("fit-sr")
def fit_sr_command(
    context: typer.Context,
    action: str = option(fit_sr.Config, "action"),
    max_length: int = option(fit_sr.Config, "max_length"),
    evaluations: int = option(fit_sr.Config, "evaluations"),
    max_samples: int = option(fit_sr.Config, "max_samples"),
    jobs: int = option(fit_sr.Config, "jobs"),
) -> None:
    """Symbolic regression: a Pareto front of formulas per action; writes DATA_DIR/models/sr/ACTION/length_L.json
    and metrics/sr_ACTION.parquet."""
    options = settings(context)
    config = fit_sr.Config(action=action, max_length=max_length, evaluations=evaluations, max_samples=max_samples,
                           jobs=jobs, seed=options.seed)
    run_stage(context, "fit-sr", config, lambda: fit_sr.run(config, options.data, quiet=options.quiet))


@app.command("dagger")
def dagger_command(
    context: typer.Context,
    model: str = option(dagger.Config, "model"),
    depth: int = option(dagger.Config, "depth"),
    iterations: int = option(dagger.Config, "iterations"),
    episodes: int = option(dagger.Config, "episodes"),
    seconds: int = option(dagger.Config, "seconds"),
    validation_seconds: int = option(dagger.Config, "validation_seconds"),
    beta: float = option(dagger.Config, "beta"),
    weighting: str = option(dagger.Config, "weighting"),
    validation_episodes: int = option(dagger.Config, "validation_episodes"),
    regression_lambda: float = option(dagger.Config, "regression_lambda"),
    restarts: int = option(dagger.Config, "restarts"),
    jobs: int = option(dagger.Config, "jobs"),
    phase: str = option(dagger.Config, "phase"),
    agent: Path = option(dagger.Config, "agent"),
) -> None:
    """Distil the agent into five trees of one depth by dataset aggregation (DAgger); writes
    DATA_DIR/models/dagger-MODEL/ACTION/depth_D.json, metrics/dagger_MODEL_D.parquet and
    dagger/MODEL_D_episodes.parquet."""
    options = settings(context)
    config = dagger.Config(model=model.lower(), depth=depth, iterations=iterations, episodes=episodes, seconds=seconds,
                           validation_seconds=validation_seconds, beta=beta, weighting=weighting.lower(),
                           validation_episodes=validation_episodes, regression_lambda=regression_lambda,
                           restarts=restarts, jobs=jobs, phase=phase.upper(), seed=options.seed, agent=agent)
    run_stage(context, "dagger", config,
              lambda: dagger.run(config, options.data, quiet=options.quiet, scheduler=options.scheduler))


@app.command("evaluate")
def evaluate_command(
    context: typer.Context,
    episodes: int = option(evaluate.Config, "episodes"),
    seconds: int = option(evaluate.Config, "seconds"),
    phase: str = option(evaluate.Config, "phase"),
    validation_episodes: int = option(evaluate.Config, "validation_episodes"),
    confirmation_episodes: int = option(evaluate.Config, "confirmation_episodes"),
    collision_margin: float = option(evaluate.Config, "collision_margin"),
    docked_margin: float = option(evaluate.Config, "docked_margin"),
    search_rounds: int = option(evaluate.Config, "search_rounds"),
    jobs: int = option(evaluate.Config, "jobs"),
    only: str = option(evaluate.Config, "only", default=""),
    agent: Path = option(evaluate.Config, "agent"),
) -> None:
    """Judge every fitted model offline (test split) and in closed loop, paired with the agent; choose the
    five ORTs' depths jointly on validation starts; trace the Table 4.1 scenario."""
    options = settings(context)
    config = evaluate.Config(episodes=episodes, seconds=seconds, phase=phase.upper(),
                             validation_episodes=validation_episodes, confirmation_episodes=confirmation_episodes,
                             collision_margin=collision_margin, docked_margin=docked_margin,
                             search_rounds=search_rounds, jobs=jobs,
                             only=parse_names(only), seed=options.seed, agent=agent)
    run_stage(context, "evaluate", config,
              lambda: evaluate.run(config, options.data, quiet=options.quiet, scheduler=options.scheduler))


@app.command("report")
def report_command(context: typer.Context) -> None:
    """Write DATA_DIR/report/index.html and report.md from the stage outputs (nothing is refitted)."""
    options = settings(context)
    config = report.Config()
    run_stage(context, "report", config, lambda: report.run(config, options.data, quiet=options.quiet))


@app.command("explain")
def explain_command(
    context: typer.Context,
    model: str = typer.Argument(..., metavar="MODEL", help=field_docs(explain.Config)["model"]),
    state: str = option(explain.Config, "state"),
    episode: int = option(explain.Config, "episode"),
    t: int = option(explain.Config, "t", "--t"),
    trace: Path = option(explain.Config, "trace"),
    configuration: str = option(explain.Config, "configuration"),
    background: int = option(explain.Config, "background"),
    as_json: bool = option(explain.Config, "as_json", "--json"),
    agent: Path = option(explain.Config, "agent"),
) -> None:
    """Explain one decision of MODEL (ort:f3:3, ort:all:3, nnrt:f1:2, lmt, lmt:f3, sr:f3:14) at one state: path, leaf
    terms, eq. 2.29 importances, Shapley values, the agent's action. E.g. dockxai explain ort:f3:3 --episode 0 --t 100."""
    options = settings(context)
    config = explain.Config(model=model, state=state, episode=episode, t=t, trace=trace, configuration=configuration,
                            background=background, as_json=as_json, agent=agent, seed=options.seed)
    run_stage(context, "explain", config, lambda: explain.run(config, options.data, quiet=options.quiet))


RESUME_HINTS = {
    "fit-ort": "the finished depths were kept: rerun the same command to fit only the others",
    "dagger": "the finished iterations were kept: rerun the same command to continue after them",
    "train-agent": "rerun with --resume to continue from the last checkpoint",
}
"""What an interrupted command keeps for its rerun, by command."""


def _terminate(signum: int, frame: Any) -> None:
    raise Terminated()


def main(argv: list[str] | None = None) -> None:
    """Console entry point: problems the user can fix print one line on stderr, no traceback."""
    global _command_line
    arguments = sys.argv[1:] if argv is None else list(argv)
    _command_line = shlex.join(["dockxai", *arguments])
    command = next((a for a in arguments if a in app_commands()), "")
    previous = _install(signal.SIGTERM, _terminate)
    try:
        code = _invoke(arguments)
    except _Stopped as stopped:
        hint = RESUME_HINTS.get(command, "")
        _fail(f"{stopped.signal_name}; no partial output was kept" + (f"; {hint}" if hint else ""), stopped.code)
    except TyperException as error:  # bad usage: unknown option, value of the wrong type, ...
        context = getattr(error, "ctx", None)
        where = context.command_path if context else "dockxai"
        _fail(f"{error.format_message().rstrip('.')}; see `{where} --help`", error.exit_code)
    except DockxaiError as error:
        _fail(str(error), 1)
    except OSError as error:
        _fail(describe_os_error(error), 1)
    except MemoryError:
        _fail(f"out of memory while running `{_command_line}`; lower its sizes (--episodes, --seconds, ...) "
              "or free memory, and rerun (finished files were kept whole)", 1)
    finally:
        _install(signal.SIGTERM, previous)
    sys.exit(code if isinstance(code, int) else 0)


def _invoke(arguments: list[str]) -> Any:
    """Run the app; Ctrl-C and SIGTERM become `_Stopped` whether click saw them or not."""
    try:
        return app(args=arguments, prog_name="dockxai", standalone_mode=False)
    except Terminated:
        raise _Stopped("terminated", 143) from None
    except KeyboardInterrupt:
        raise _Stopped("interrupted", 130) from None
    except Abort as abort:  # click turns an interrupt inside a command into Abort
        if isinstance(abort.__cause__, Terminated):
            raise _Stopped("terminated", 143) from None
        raise _Stopped("interrupted", 130) from None


def app_commands() -> set[str]:
    """The subcommand names."""
    return {command.name or command.callback.__name__ for command in app.registered_commands}


def _install(signum: int, handler: Any) -> Any:
    """Set a signal handler where Python allows it (the main thread); returns the previous one."""
    try:
        return signal.signal(signum, handler)
    except (ValueError, TypeError):  # not the main thread, or no previous Python handler to restore
        return handler


def _fail(message: str, code: int) -> None:
    message = " ".join(message.split())  # one line, whatever a message quotes
    print(f"dockxai: error: {message}", file=sys.stderr)
    sys.exit(code)
