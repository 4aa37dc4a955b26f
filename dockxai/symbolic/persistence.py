"""Save and load one expression as a checksummed model file of kind "sr".

The document has the layout of the tree model files (dockxai.trees.export), so one loader can
serve every kind:

    {"format": "dockxai-model", "version": 1, "kind": "sr",
     "payload": {"expression": <Expression.to_dict()>, "infix": <exact infix text>},
     "provenance": <the caller's record; put the regressor's `engine_` under "engine">,
     "checksum": <SHA-256 hex of the canonical JSON of {"kind": "sr", "payload": ...}>}

Canonical JSON is sorted keys, no spaces, no NaN. The format and checksum are mirrored here rather
than imported, so that this package depends on no stage or storage module.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from dockxai.symbolic.expression import Expression

FORMAT = "dockxai-model"
VERSION = 1
KIND = "sr"
_DOCUMENT_KEYS = frozenset({"format", "version", "kind", "payload", "provenance", "checksum"})
MAX_FILE_BYTES = 2**20
"""Largest formula file `read_document` reads (checked before reading)."""


def checksum(kind: str, payload: dict[str, Any]) -> str:
    """SHA-256 hex of the canonical JSON of kind and payload (as dockxai.trees.export.checksum)."""
    canonical = json.dumps({"kind": kind, "payload": payload}, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canonical.encode()).hexdigest()


def save_expression(expression: Expression, path: str | os.PathLike, provenance: Mapping[str, Any]) -> Path:
    """Write `expression` to `path` as an "sr" model file, atomically; returns the path.

    `provenance` must be JSON-able (no NaN); the stage's record with the engine, its version and
    seed (`SymbolicRegressor.engine_`) under the key "engine".
    """
    if not isinstance(expression, Expression):
        raise ValueError(f"save_expression takes an Expression, got {type(expression).__name__}")
    payload = expression.to_payload()
    document = {
        "format": FORMAT,
        "version": VERSION,
        "kind": KIND,
        "payload": payload,
        "provenance": dict(provenance),
        "checksum": checksum(KIND, payload),
    }
    try:
        text = json.dumps(document, indent=1, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as error:
        raise ValueError(f"provenance must be plain JSON without NaN ({error})") from None
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    try:
        with os.fdopen(handle, "w") as stream:
            stream.write(text + "\n")
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(temporary, 0o666 & ~mask)  # mkstemp makes 0600; finished files get the usual mode
        os.replace(temporary, target)
    finally:
        Path(temporary).unlink(missing_ok=True)
    return target


def load_expression(path: str | os.PathLike) -> Expression:
    """Read a model file written by `save_expression`; raise ValueError naming the file if it is not one."""
    document = read_document(path)
    try:
        return Expression.from_payload(document["payload"])
    except ValueError as error:
        raise ValueError(f"{path}: invalid sr model ({error}); refit with `dockxai fit-sr`") from None


def read_document(path: str | os.PathLike) -> dict[str, Any]:
    """The checked document of an "sr" model file (format, version, kind, checksum), with its provenance."""
    path = Path(path)
    if path.is_file() and path.stat().st_size > MAX_FILE_BYTES:  # an expression of MAX_NODES nodes takes a few kB
        raise ValueError(f"{path}: larger than the {MAX_FILE_BYTES // 2**20} MB a formula file may hold; "
                         "refit with `dockxai fit-sr`")
    try:
        document = json.loads(path.read_text(), parse_constant=_refuse_constant, parse_float=_finite_float)
    except FileNotFoundError:
        raise ValueError(f"{path}: model file not found; fit it first with `dockxai fit-sr`") from None
    except (UnicodeDecodeError, json.JSONDecodeError, ValueError, RecursionError) as error:
        raise ValueError(f"{path}: not a JSON model file ({_one_line(error)}); refit with `dockxai fit-sr`") from None
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} file; pass a model written by dockxai")
    if set(document) != _DOCUMENT_KEYS:
        raise ValueError(f"{path}: model document keys {sorted(document)} are not {sorted(_DOCUMENT_KEYS)}; "
                         "refit with `dockxai fit-sr`")
    if type(document["version"]) is not int or document["version"] != VERSION:
        raise ValueError(f"{path}: model file version {document['version']!r} is not {VERSION}; refit with this dockxai")
    if document["kind"] != KIND:
        raise ValueError(f"{path}: a model of kind {document['kind']!r}, not {KIND!r}; "
                         "load tree models with dockxai.trees.load_model")
    payload = document["payload"]
    if not isinstance(payload, dict) or checksum(KIND, payload) != document["checksum"]:
        raise ValueError(f"{path}: checksum mismatch, the file was changed after it was saved; refit with `dockxai fit-sr`")
    if not isinstance(document["provenance"], dict):
        raise ValueError(f"{path}: provenance must be a JSON object; refit with `dockxai fit-sr`")
    return document


def _refuse_constant(name: str) -> None:
    raise ValueError(f"{name} is not a JSON number")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"number {text} is out of the float range")
    return value


def _one_line(error: Exception) -> str:
    return str(error).splitlines()[0] if str(error) else type(error).__name__
