"""A full disk, recognised and told in one line naming the folder and its mount point.

A write that fails for want of space (``ENOSPC``, or ``EDQUOT`` for a spent quota)
becomes a :class:`DiskFullError`: the study stops at once instead of failing every
further run alike, and, since every file is written atomically, nothing finished
is lost; freeing space and running the study again resumes it.
"""

from __future__ import annotations

import errno
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from mpcbench.errors import MpcbenchError

#: the ``errno`` values that mean "no space left"
FULL = frozenset({errno.ENOSPC, errno.EDQUOT})


class DiskFullError(MpcbenchError):
    """No space is left on the disk that holds a results folder."""


def mount_point(path: str | Path) -> Path:
    """The mount point of the file system holding ``path`` (or its nearest parent)."""
    path = Path(os.path.abspath(path))
    while not path.exists() and path != path.parent:
        path = path.parent
    while not os.path.ismount(path) and path != path.parent:
        path = path.parent
    return path


def disk_full(exc: BaseException, folder: str | Path) -> DiskFullError | None:
    """The one-line :class:`DiskFullError` for ``exc`` if it says no space is left, else None."""
    if not isinstance(exc, OSError) or exc.errno not in FULL:
        return None
    return DiskFullError(f"no space left on the disk holding {folder} (mounted at "
                         f"{mount_point(folder)}); free space there and run the study "
                         "again to resume it (finished runs are kept)")


@contextmanager
def on_full_disk(folder: str | Path) -> Iterator[None]:
    """Turn a failed write for want of space inside the block into a :class:`DiskFullError`."""
    try:
        yield
    except OSError as exc:
        full = disk_full(exc, folder)
        if full is None:
            raise
        raise full from None
