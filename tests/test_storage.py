"""Parquet I/O between stages: schema checks, provenance, atomic writes."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dockxai.errors import DockxaiError
from dockxai.storage import atomic_path, file_hash, provenance, read_provenance, read_table, write_table

SCHEMA = {"episode": "int", "x": "float", "split": "str", "collided": "bool"}


def frame() -> pd.DataFrame:
    return pd.DataFrame({"episode": np.arange(3, dtype=np.int64), "x": [1.0, 2.0, 3.0],
                         "split": ["train", "test", "test"], "collided": [False, True, False]})


def test_round_trip_with_provenance(tmp_path):
    source = tmp_path / "input.bin"
    source.write_bytes(b"abc")
    record = provenance("collect", parameters={"episodes": 3}, seed=7, inputs=[source])
    path = write_table(frame(), tmp_path / "t.parquet", record)
    pd.testing.assert_frame_equal(read_table(path, SCHEMA), frame())
    stored = read_provenance(path)
    assert stored["stage"] == "collect" and stored["seed"] == 7 and stored["parameters"] == {"episodes": 3}
    assert stored["inputs"] == {"input.bin": file_hash(source)} and stored["dockxai_version"]
    assert file_hash(source) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"  # SHA-256("abc")


def test_missing_column_wrong_kind_missing_and_corrupt_files_are_named(tmp_path):
    path = write_table(frame().drop(columns="x"), tmp_path / "t.parquet", {})
    with pytest.raises(DockxaiError, match=r"t.parquet: missing column 'x'; rerun `dockxai collect`"):
        read_table(path, SCHEMA, made_by="dockxai collect")
    path = write_table(frame().assign(episode=["a", "b", "c"]), tmp_path / "u.parquet", {})
    with pytest.raises(DockxaiError, match="column 'episode' is .*expected int"):
        read_table(path, SCHEMA)
    with pytest.raises(DockxaiError, match="file not found; run `dockxai collect` first"):
        read_table(tmp_path / "none.parquet", SCHEMA, made_by="dockxai collect")
    (tmp_path / "bad.parquet").write_bytes(b"PAR1 not really")
    with pytest.raises(DockxaiError, match="not a readable Parquet file"):
        read_table(tmp_path / "bad.parquet", SCHEMA)
    with pytest.raises(DockxaiError, match="no dockxai provenance"):
        import pyarrow as pa
        import pyarrow.parquet as pq

        pq.write_table(pa.Table.from_pandas(frame()), tmp_path / "foreign.parquet")
        read_provenance(tmp_path / "foreign.parquet")


def test_a_failed_write_leaves_nothing_behind(tmp_path):
    target = tmp_path / "out.json"
    with atomic_path(target) as temporary:
        temporary.write_text('{"a": 1}\n')
    with pytest.raises(RuntimeError):
        with atomic_path(target) as temporary:
            temporary.write_text("half")
            raise RuntimeError("interrupted")
    assert target.read_text().strip().startswith("{") and '"a": 1' in target.read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_written_files_get_the_usual_permissions(tmp_path):
    import os
    import stat

    mask = os.umask(0o022)
    try:
        path = write_table(frame(), tmp_path / "m.parquet", {})
    finally:
        os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
