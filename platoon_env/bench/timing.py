"""Timing helpers of the benchmarks: the best of interleaved repeats, cProfile tops."""

from __future__ import annotations

import cProfile
import io
import pstats
import time
from collections.abc import Callable
from typing import Any


# ---------------------------------------------------------------- timing helpers
def per_call(fn: Callable[[], Any], budget_s: float, repeats: int, warmup: int = 3) -> float:
    """Best (smallest) over ``repeats`` of the mean seconds per call, each repeat calling
    ``fn`` for about ``budget_s``. The minimum is the least noisy estimate on a shared
    machine (other processes only ever add time)."""
    return interleaved({0: fn}, budget_s, repeats, warmup)[0]


def _mean_call(fn: Callable[[], Any], budget_s: float) -> float:
    n = 0
    t0 = time.perf_counter()
    while True:
        fn()
        n += 1
        dt = time.perf_counter() - t0
        if dt >= budget_s:
            return dt / n


def interleaved(
    fns: dict[Any, Callable[[], Any]], budget_s: float, repeats: int, warmup: int = 3
) -> dict[Any, float]:
    """``per_call`` of each fn with their repeats interleaved round-robin (a, b, ..., a,
    b, ...), so that a slow spell of a shared machine hits every side of a ratio alike."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    best = {k: float("inf") for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            best[k] = min(best[k], _mean_call(fn, budget_s))
    return best


def profile(fn: Callable[[], Any], calls: int, top: int = 12) -> str:
    """cProfile top ``top`` functions (own time) of ``calls`` calls of ``fn``."""
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(calls):
        fn()
    prof.disable()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    return buf.getvalue()
