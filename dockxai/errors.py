"""The one exception type that the CLI turns into a single line on stderr, and the line the CLI
prints for an operating-system failure."""

from __future__ import annotations

import errno


class DockxaiError(Exception):
    """A problem the user can fix: the message names the problem and the fix."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C so that the same cleanup runs."""


_FIXES = {
    errno.ENOSPC: "the disk is full: free space there, or pass --data-dir a folder on another disk, and rerun",
    errno.EDQUOT: "the disk quota is used up: free space, or pass --data-dir a folder elsewhere, and rerun",
    errno.EACCES: "permission denied: make it writable for you, or pass --data-dir a folder you can write to",
    errno.EPERM: "operation not permitted: make it writable for you, or pass --data-dir a folder you can write to",
    errno.EROFS: "the file system is read-only: pass --data-dir a folder you can write to",
    errno.ENOENT: "it does not exist (or vanished while dockxai ran): rerun the stage that makes it",
    errno.ENOTDIR: "a part of the path is a file, not a folder: pass --data-dir a folder",
    errno.EISDIR: "a folder stands where a file belongs: move it away and rerun",
    errno.EEXIST: "a file stands where a folder belongs: move it away, or pass --data-dir another folder",
    errno.EMFILE: "too many open files: close other programs or raise the limit (ulimit -n) and rerun",
    errno.ENFILE: "too many open files on the system: close other programs and rerun",
    errno.EIO: "input/output error: check the disk and rerun",
    errno.ENAMETOOLONG: "the path is too long: pass a shorter --data-dir",
}


def describe_os_error(error: OSError) -> str:
    """One line naming the path, what the system said and what to do; files that dockxai had
    finished before stay as they were (every file is replaced atomically)."""
    path = error.filename if error.filename is not None else "a file"
    what = error.strerror or str(error) or type(error).__name__
    fix = _FIXES.get(error.errno, "check the path and rerun")
    return f"{path}: {what}; {fix} (finished files were kept whole, no partial file was left)"
