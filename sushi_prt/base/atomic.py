"""Atomic file writes: nothing half-written ever sits under a final name.

:func:`atomic_write` ``(path, write, suffix)`` calls ``write(tmp)`` for a temporary file in the
target's folder, gives it the usual permissions (``0666 & ~umask``; ``mkstemp`` creates 0600) and
renames it onto ``path``; on any failure the temporary file is removed and the target untouched.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["atomic_write"]


def atomic_write(
    path: str | os.PathLike, write: Callable[[str], None], suffix: str = ".tmp"
) -> None:
    """Write ``path`` atomically through ``write(tmp_path)`` (parent folders are created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
