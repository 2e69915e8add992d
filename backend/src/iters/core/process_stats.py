"""What a process spends on a stretch of work beyond its wall and CPU time: system CPU, page faults,
context switches (``getrusage``) and the cyclic garbage collector's passes and seconds (``gc.callbacks``).

The worker records these for each chunk and the turnaround bench for its plain chunk beside it, so a
chunk that costs more CPU in the worker than in a plain process can be traced to where the time goes.
"""
from __future__ import annotations

import gc
import resource
import time
from contextlib import contextmanager
from typing import Iterator

__all__ = ["process_stats"]


@contextmanager
def process_stats() -> Iterator[dict[str, float]]:
    """Yield a dict filled when the block ends: ``sys_s``, ``minor_faults``, ``voluntary_switches``,
    ``involuntary_switches``, ``gc_s`` (seconds in collections), ``gc_passes`` and ``gc_full_passes``
    (generation-2 collections, the ones that traverse every tracked object) and ``gc_objects`` (objects
    the collector tracks when the block starts)."""
    out: dict[str, float] = {}
    acc = {"s": 0.0, "passes": 0, "full": 0, "t0": 0.0}

    def on_gc(phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            acc["t0"] = time.perf_counter()
        else:
            acc["s"] += time.perf_counter() - acc["t0"]
            acc["passes"] += 1
            acc["full"] += info.get("generation") == 2

    objects = len(gc.get_objects())
    before = resource.getrusage(resource.RUSAGE_SELF)
    gc.callbacks.append(on_gc)
    try:
        yield out
    finally:
        gc.callbacks.remove(on_gc)
        after = resource.getrusage(resource.RUSAGE_SELF)
        out.update({"sys_s": after.ru_stime - before.ru_stime, "minor_faults": after.ru_minflt - before.ru_minflt,
                    "voluntary_switches": after.ru_nvcsw - before.ru_nvcsw,
                    "involuntary_switches": after.ru_nivcsw - before.ru_nivcsw,
                    "gc_s": acc["s"], "gc_passes": acc["passes"], "gc_full_passes": acc["full"],
                    "gc_objects": objects})
