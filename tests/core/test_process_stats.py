"""process_stats: what a block spent on system CPU, faults, switches and the garbage collector."""
from __future__ import annotations

import gc

from iters.core.process_stats import process_stats


def test_counts_the_collections_of_the_block_only() -> None:
    hooks = list(gc.callbacks)
    gc.collect()
    with process_stats() as quiet:
        pass
    with process_stats() as busy:
        for _ in range(3):
            a: list = []
            a.append(a)  # cyclic garbage, as a training step's temporaries can leave
            gc.collect()
    assert quiet["gc_passes"] == 0 and quiet["gc_s"] == 0.0
    assert busy["gc_passes"] >= 3 and busy["gc_full_passes"] >= 3 and busy["gc_s"] > 0
    assert busy["gc_objects"] > 1000 and busy["sys_s"] >= 0 and busy["minor_faults"] >= 0
    assert gc.callbacks == hooks  # the hook is gone afterwards


def test_fills_the_figures_when_the_block_raises() -> None:
    try:
        with process_stats() as out:
            raise ValueError("boom")
    except ValueError:
        pass
    assert {"sys_s", "gc_s", "gc_passes", "voluntary_switches"} <= set(out)
