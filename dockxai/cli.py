"""The `dockxai` command line: parses options and hands them to the stage modules."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import typer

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


def main(argv: list[str] | None = None) -> None:
    """Console entry point: problems the user can fix print one line on stderr, no traceback."""
    try:
        app(args=argv, prog_name="dockxai")
    except DockxaiError as error:
        print(f"dockxai: error: {error}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print("dockxai: interrupted; no partial output was kept", file=sys.stderr)
        sys.exit(130)
