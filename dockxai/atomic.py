"""Atomic file writes with no dependency beyond the standard library.

Lives apart from `dockxai.storage` so that libraries (the tree package) can write files
atomically without importing the pipeline's Parquet and provenance code.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it onto `path` only if the block succeeds.

    Whatever fails, `path` keeps its previous content and the temporary file is removed. An
    OSError that names no file, or the temporary one (a full disk in the middle of a write),
    is raised again naming `path`.
    """
    target = Path(path)
    temporary_path: Path | None = None
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
        os.close(handle)
        temporary_path = Path(temporary)
        os.chmod(temporary_path, 0o666 & ~_umask())  # mkstemp makes 0600; finished files get the usual mode
        yield temporary_path
        os.replace(temporary_path, target)
    except OSError as error:
        temporary_file = str(error.filename).endswith(".part") and Path(error.filename).parent == target.parent
        if error.filename is None or temporary_file:
            raise _naming(error, target) from error
        raise
    finally:
        if temporary_path is not None:
            temporary_path.unlink(missing_ok=True)


def _naming(error: OSError, target: Path) -> OSError:
    """The same failure (errno, message) naming `target`."""
    return OSError(error.errno, error.strerror or str(error), str(target))


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
