"""Run time of the collision-avoidance Nash solver for N = 4 and N = 50 followers at the
paper's horizon T = 10 s (markdown table). The logic is :mod:`platoon_env.bench.collision_solver`.

    .venv/bin/python scripts/bench_collision_solver.py            # dt = 0.1 and 0.01
    .venv/bin/python scripts/bench_collision_solver.py --dt 0.1 --repeats 5
"""

from __future__ import annotations

import os

# Single-threaded BLAS unless the caller says otherwise: with OpenBLAS's threads on a
# busy machine, scipy's L-BFGS-B/SLSQP on these small problems run ~50x slower (the
# variable must be set before numpy is imported).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from platoon_env.bench.collision_solver import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
