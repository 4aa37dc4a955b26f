"""Progress from a stage's first second: the spinner of `stage_started`, and its hand-over to the bars."""

import io

import pytest
from rich.console import Console

from dockxai import progress


@pytest.fixture()
def terminal(monkeypatch):
    """stderr as a terminal that records what it is shown."""
    console = Console(file=io.StringIO(), force_terminal=True, width=100)
    monkeypatch.setattr(progress, "stderr_console", console)
    return console


def test_the_spinner_shows_at_once_and_hands_over_to_the_first_bar(terminal):
    with progress.stage_started("fit-ort"):
        assert progress._waiting is not None  # shown before any of the stage's work
        with progress.progress_bar() as bar:  # a second live display would raise rich's LiveError
            assert progress._waiting is None
            bar.add_task("fit-ort", total=2, status="")
    shown = terminal.file.getvalue()
    assert "dockxai fit-ort: reading its inputs" in shown
    assert shown.index("reading its inputs") < shown.index("0/2")


def test_the_spinner_stops_when_the_stage_fails(terminal):
    with pytest.raises(RuntimeError), progress.stage_started("evaluate"):
        raise RuntimeError("boom")
    assert progress._waiting is None
    with progress.progress_bar():  # a later bar can open
        pass


@pytest.mark.parametrize("quiet, is_terminal", [(True, True), (False, False)])
def test_nothing_when_quiet_or_not_a_terminal(monkeypatch, quiet, is_terminal):
    console = Console(file=io.StringIO(), force_terminal=is_terminal)
    monkeypatch.setattr(progress, "stderr_console", console)
    with progress.stage_started("collect", quiet=quiet):
        assert progress._waiting is None
    assert console.file.getvalue() == ""


@pytest.mark.parametrize("command, module", [("collect", "collect"), ("fit-lmt", "fit_lmt"), ("fit-ort", "fit_ort"),
                                             ("fit-nnrt", "fit_nnrt"), ("fit-sr", "fit_sr"), ("dagger", "dagger"),
                                             ("evaluate", "evaluate"), ("report", "report"),
                                             ("train-agent", "train_agent"), ("simulate", "simulate")])
def test_every_long_command_runs_its_stage_under_the_spinner(terminal, monkeypatch, run_cli, tmp_path, command,
                                                             module):
    import importlib

    stage = importlib.import_module(f"dockxai.stages.{module}")
    seen = []

    class Done:
        def output(self):
            return []

    def fake_run(*args, **kwargs):
        seen.append(progress._waiting is not None)
        return Done()

    monkeypatch.setattr(stage, "run", fake_run)
    arguments = ["--depth", "3"] if command == "dagger" else []
    code, _, err = run_cli("--data-dir", str(tmp_path), command, *arguments)
    assert (code, seen) == (0, [True]), err
    assert progress._waiting is None


def test_a_bar_written_to_a_log_keeps_its_whole_line():
    import os
    import subprocess
    import sys

    script = ("from dockxai.progress import progress_bar\n"
              "with progress_bar() as bar:\n"
              "    task = bar.add_task('closed loop', total=1000, status='167 configurations x 1000 episodes')\n"
              "    bar.update(task, completed=1000)\n")
    environment = {name: value for name, value in os.environ.items() if name != "COLUMNS"}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True, env=environment)
    assert "1000/1000" in done.stderr and "167 configurations x 1000 episodes" in done.stderr
    assert "…" not in done.stderr
