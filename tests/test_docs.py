"""The committed references are the ones generated from the code: the CLI and the data files."""

from __future__ import annotations

import importlib.util
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _generator(name: str):
    spec = importlib.util.spec_from_file_location(name, DOCS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_cli_reference_is_up_to_date():
    module = _generator("generate_cli_reference")
    assert (DOCS / "cli.md").read_text() == module.reference(), "docs/cli.md is stale: run `make docs`"
    for command in ("collect", "simulate", "train-agent", "fit-lmt", "dagger", "evaluate", "report"):
        assert f"## dockxai {command}" in module.reference()
    assert "`--steps`" not in module.reference()  # a hidden alias of simulate --seconds


def test_schemas_reference_is_up_to_date():
    module = _generator("generate_schemas")
    assert (DOCS / "schemas.md").read_text() == module.reference(), "docs/schemas.md is stale: run `make docs`"
    for path in ("episodes.parquet", "metrics/ort_<action>.parquet", "evaluation/closed_loop.parquet"):
        assert f"## {path} (" in module.reference()
