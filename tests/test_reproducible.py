"""Same seed, same files: two runs of the pipeline on tiny sizes give byte-identical tables and model
files once the clocks are frozen (the provenance's `created` and the timings are all that differ).

fit-ort runs at depth 1 here: deeper ORTs take minutes on collected data; their determinism (the
seeded restarts) is checked in tests/test_ort_stage.py."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from dockxai.storage import read_provenance

PIPELINE = (
    ("collect", "--episodes", "8", "--seconds", "40", "--split", "50/25/25"),
    ("fit-lmt", "--max-leaves", "4", "--min-samples-leaf", "10"),
    ("fit-ort", "--action", "f3", "--max-depth", "1", "--lambdas", "1e-4,1e-3", "--restarts", "2", "--jobs", "1"),
    ("fit-nnrt", "--action", "f3", "--max-depth", "1", "--lambdas", "1e-3", "--inits", "2", "--routing-steps", "5",
     "--max-epochs", "5"),
    ("evaluate", "--episodes", "4", "--seconds", "30", "--validation-episodes", "3", "--jobs", "1"),
    ("dagger", "--model", "ort", "--depth", "1", "--iterations", "1", "--episodes", "2", "--seconds", "20",
     "--validation-episodes", "2", "--validation-seconds", "20", "--jobs", "1"),
)


@pytest.fixture()
def frozen_clock(monkeypatch):
    """Provenance records a creation time and the stages time their steps: both runs get the same
    clock, so that every byte, and the hash of every file made from files, can agree."""
    real = time.gmtime
    monkeypatch.setattr(time, "gmtime", lambda seconds=None: real(0) if seconds is None else real(seconds))
    monkeypatch.setattr(time, "perf_counter", lambda: 0.0)


def test_two_runs_with_one_seed_give_the_same_files(tmp_path, run_cli, frozen_clock):
    roots = [tmp_path / "first", tmp_path / "second"]
    for root in roots:
        for command in PIPELINE:
            code, _, err = run_cli("--quiet", "--data-dir", str(root), "--seed", "3", *command)
            assert code == 0, (command, err)
    first, second = (sorted(p.relative_to(r) for p in r.rglob("*") if p.is_file() and ".locks" not in p.parts)
                     for r in roots)
    assert first == second
    tables = [p for p in first if p.suffix == ".parquet"]
    models = [p for p in first if p.suffix == ".json"]
    assert {"episodes.parquet", "metrics/lmt.parquet", "metrics/ort_f3.parquet", "metrics/nnrt_f3.parquet",
            "evaluation/closed_loop.parquet", "metrics/dagger_ort_1.parquet"} <= {str(p) for p in tables}
    assert {"models/lmt.json", "models/ort/f3/depth_1.json", "models/nnrt/f3/depth_1.json",
            "models/dagger-ort/a2/depth_1.json"} <= {str(p) for p in models}

    for name in tables:
        frames = [pq.read_table(root / name).to_pandas() for root in roots]
        assert frames[0].equals(frames[1]), name
        assert read_provenance(roots[0] / name) == read_provenance(roots[1] / name), name
        assert (roots[0] / name).read_bytes() == (roots[1] / name).read_bytes(), name
    for name in models:
        assert (roots[0] / name).read_bytes() == (roots[1] / name).read_bytes(), name
    search = json.loads((roots[0] / "models/ort/f3/depth_1.json").read_text())["provenance"]["search"]
    assert [row["regression_lambda"] for row in search] == [1e-4, 1e-3]


def test_a_different_seed_gives_different_episodes(tmp_path, run_cli, frozen_clock):
    tables = []
    for seed in ("3", "4"):
        root = tmp_path / seed
        assert run_cli("--quiet", "--data-dir", str(root), "--seed", seed, *PIPELINE[0])[0] == 0
        tables.append(pq.read_table(root / "episodes.parquet").to_pandas())
    assert not tables[0].equals(tables[1])
    assert Path(tmp_path / "3" / "episodes.parquet").read_bytes() != Path(tmp_path / "4" / "episodes.parquet").read_bytes()
