"""Writing files so that an interruption never leaves a truncated one: the one definition of atomic writing."""

from __future__ import annotations

import os
from pathlib import Path


def staged_name(path: Path) -> Path:
    """A temporary name next to ``path``, unique per process and call (``.<name>.<pid>.<random>.tmp``), so that
    concurrent writers of the same file never share one."""
    return path.with_name(f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}.tmp")


def write_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to a temporary file next to ``path``, flush it to disk, then rename it onto ``path`` (atomic
    on POSIX): an interruption at any moment leaves either the previous file or the complete new one, and never
    the temporary."""
    path = Path(path)
    staged = staged_name(path)
    try:
        fd = os.open(staged, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the usual mode (umask applies)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(staged, path)
    finally:
        staged.unlink(missing_ok=True)
    return path
