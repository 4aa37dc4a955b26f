"""The committed CLI reference is the one the Typer app generates."""

from __future__ import annotations

import importlib.util
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_cli_reference_is_up_to_date():
    spec = importlib.util.spec_from_file_location("generate_cli_reference", DOCS / "generate_cli_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert (DOCS / "cli.md").read_text() == module.reference(), "docs/cli.md is stale: run `make docs`"
    for command in ("collect", "simulate", "train-agent", "fit-lmt", "evaluate", "report"):
        assert f"## dockxai {command}" in module.reference()
