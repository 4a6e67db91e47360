"""Run time of the collision-avoidance Nash solver for N = 4 and N = 50 followers at the
paper's horizon T = 10 s.

    .venv/bin/python scripts/bench_collision_solver.py            # dt = 0.1 and 0.01
    .venv/bin/python scripts/bench_collision_solver.py --dt 0.1 --repeats 5

Platoon: ``platoon_env.core.scenarios.long_platoon`` (the paper example tiled; N = 4 is the
paper example itself). For each (N, dt, PI form, effort) it prints the best wall time of
``--repeats`` calls of :func:`platoon_env.baselines.collision.solve_collision_nash` (after one
warm-up call that fills the per-config cache of the ZOH matrices), the best CPU
time of this process (``time.process_time``, less sensitive to a busy machine), the
outer iterations, the largest first-order residual, and, for the running form, the
times without the multi-start global search. BLAS is single-threaded unless
OPENBLAS_NUM_THREADS is set (``scripts/bench_collision_solver.py`` runs :func:`main`
and sets it before numpy is imported).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable, Sequence
from functools import partial

import numpy as np

from platoon_env.baselines.collision.solve import CollisionNashSolution, solve_collision_nash
from platoon_env.core.scenarios import long_platoon

__all__ = ["best_time", "main"]


def best_time(fn: Callable[[], CollisionNashSolution], repeats: int) -> tuple[
    float, float, CollisionNashSolution
]:
    """Best wall time and best CPU time (process_time) over ``repeats`` calls."""
    out = fn()  # warm-up (tables cache)
    best, best_cpu = np.inf, np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best, best_cpu, out


def main(argv: Sequence[str] | None = None) -> int:
    """Print the benchmark table for the command-line arguments ``argv`` (``--help``)."""
    p = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    p.add_argument("--n", type=int, nargs="*", default=[4, 50])
    p.add_argument("--dt", type=float, nargs="*", default=[0.1, 0.01])
    p.add_argument("--efforts", nargs="*", default=["absolute", "relative"])
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    print(f"# collision Nash solver run time (T = 10 s); python {platform.python_version()}, "
          f"numpy {np.__version__}, {platform.processor() or platform.machine()}, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}, "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}")
    print("| N | dt | K | PI form | effort | wall [s] | CPU [s] | outer iterations | "
          "max residual [m/s^2] | wall / CPU without global search [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for n in args.n:
        for dt in args.dt:
            for effort in args.efforts:
                cfg = long_platoon(n_followers=n, dt=dt, effort=effort)
                for mode in ("terminal", "running"):
                    t, c, sol = best_time(partial(solve_collision_nash, cfg, mode=mode),
                                      args.repeats)
                    extra = ""
                    if mode == "running":
                        t2, c2, _ = best_time(partial(solve_collision_nash, cfg, mode="running",
                                                  global_search=False), args.repeats)
                        extra = f"{t2:.3f} / {c2:.3f}"
                    print(f"| {n} | {dt} | {cfg.n_steps} | {mode} | {effort} | {t:.3f} | "
                          f"{c:.3f} | {sol.iterations} | {sol.residual:.1e} | {extra} |",
                          flush=True)
    return 0
