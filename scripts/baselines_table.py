#!/usr/bin/env python
"""The tables and measured discrepancies of docs/baselines.md
(``platoon_env.reports.baselines_table``; ``--help``).

    python scripts/baselines_table.py            # paper example, dt = 0.01
    python scripts/baselines_table.py --dt 0.1   # a coarser grid
"""

from platoon_env.reports.baselines_table import main

if __name__ == "__main__":
    raise SystemExit(main(prog="baselines_table.py"))
