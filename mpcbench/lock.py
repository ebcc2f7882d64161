"""One study at a time per results folder: an advisory lock on ``<folder>/.lock``.

Two studies writing one folder would compute every run twice and race on the
summary. :func:`folder_lock` takes an exclusive ``fcntl.flock`` on the folder's
``.lock`` file for as long as the study runs; a second study either gets a
one-line :class:`FolderBusyError` or, with ``wait``, blocks until the first is done.
The lock goes with the process, so a killed study never leaves a stale lock.
On systems without ``fcntl`` the lock is a no-op.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from mpcbench.errors import MpcbenchError

try:
    import fcntl
except ImportError:  # pragma: no cover - not on POSIX
    fcntl = None  # type: ignore[assignment]

LOCK_NAME = ".lock"


class FolderBusyError(MpcbenchError):
    """Another study holds the results folder."""


@contextmanager
def folder_lock(folder: str | Path, wait: bool = False) -> Iterator[Path]:
    """Hold ``folder``'s lock for the block; the folder must exist."""
    path = Path(folder) / LOCK_NAME
    with open(path, "a+") as fh:
        if fcntl is not None:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
            except BlockingIOError:
                fh.seek(0)
                holder = fh.read().strip() or "another process"
                raise FolderBusyError(
                    f"results folder {folder} is in use by another study ({holder}); "
                    "pass --wait to wait for it, or choose another folder with -o") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()}\n")
        fh.flush()
        try:
            yield path
        finally:
            fh.seek(0)
            fh.truncate()
