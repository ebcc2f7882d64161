"""One study at a time per results folder: an advisory lock on ``<folder>/.lock``.

Two studies writing one folder would compute every run twice and race on the
summary. :func:`folder_lock` takes an exclusive ``fcntl.flock`` on the folder's
``.lock`` file for as long as the study runs; a second study either gets a
one-line :class:`FolderBusyError` or, with ``wait``, blocks until the first is done.

``mpcbench report`` takes the lock *shared*: any number of reports may read a
folder at once (each writes its files atomically, and they write the same), but
never while a study holds it, so a report never shows a study's half-finished
state; and a study does not start on a folder while a report reads it. Either
waits with ``wait``. The study writes its own report while it holds the lock.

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
def folder_lock(folder: str | Path, wait: bool = False, shared: bool = False) -> Iterator[Path]:
    """Hold ``folder``'s lock for the block, exclusive (a study) or ``shared`` (a report).

    The folder must exist. The exclusive holder writes its pid into the lock file,
    for the message another process gets.
    """
    path = Path(folder) / LOCK_NAME
    with open(path, "a+") as fh:
        if fcntl is not None:
            try:
                fcntl.flock(fh, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX)
                            | (0 if wait else fcntl.LOCK_NB))
            except BlockingIOError:
                fh.seek(0)
                holder = fh.read().strip()
                holder = (f"another study ({holder})" if holder
                          else "another study or report")
                how = ("--wait to wait for it" if shared else
                       "--wait to wait for it, or choose another folder with -o")
                raise FolderBusyError(f"results folder {folder} is in use by {holder}; "
                                      f"pass {how}") from None
        if shared:
            yield path
            return
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()}\n")
        fh.flush()
        try:
            yield path
        finally:
            fh.seek(0)
            fh.truncate()
