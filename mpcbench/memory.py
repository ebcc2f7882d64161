"""How much memory the machine can still give: refuse an allocation that cannot fit.

A process that asks Linux for more memory than it has left is not always refused:
the allocation may succeed and the kernel's out-of-memory killer end the process
when the pages are touched, with no message. Work whose size is known in advance
checks :func:`available_bytes` first and stops with a one-line reason instead.
"""

from __future__ import annotations

import os
from pathlib import Path

#: where Linux reports the memory available for new allocations without swapping
MEMINFO = Path("/proc/meminfo")


def available_bytes(meminfo: Path = MEMINFO) -> int | None:
    """Memory available to a new allocation, in bytes (``None``: not known here).

    Linux's ``MemAvailable`` (free memory plus the page cache that can be dropped);
    elsewhere the free physical pages, where the platform reports them.
    """
    try:
        for line in meminfo.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None


def gib(n_bytes: float) -> str:
    """``n_bytes`` in GiB for a message, e.g. ``"26.4 GiB"``."""
    return f"{n_bytes / 2**30:.1f} GiB"
