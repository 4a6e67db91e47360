"""Which controllers avoid collisions in which scenarios, at what cost, and how far each
is from an equilibrium of the collision-avoidance game: prints the tables of
``docs/collision_avoidance.md`` (markdown). The logic is
:mod:`platoon_env.reports.collision`.

    .venv/bin/python scripts/collision_report.py            # everything (a few minutes)
    .venv/bin/python scripts/collision_report.py --scenarios closing_in --forms terminal
"""

from __future__ import annotations

import os

# Single-threaded BLAS unless the caller says otherwise: with OpenBLAS's threads on a
# busy machine, scipy's L-BFGS-B/SLSQP on these small problems run ~50x slower (the
# variable must be set before numpy is imported).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from platoon_env.reports.collision import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
