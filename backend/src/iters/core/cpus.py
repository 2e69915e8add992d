"""How many CPUs this process may run on (its affinity mask; the machine's count where there is none)."""
from __future__ import annotations

import os


def usable_cpus() -> int:
    """The CPUs this process may use: ``sched_getaffinity``, else ``os.cpu_count()``, at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)
