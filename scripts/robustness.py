#!/usr/bin/env python
"""The robustness study of docs/information.md (``platoon_env.reports.robustness``; ``--help``).

    python scripts/robustness.py --model ppo_info=runs/info_realistic/model.zip
    python scripts/robustness.py --quick --out /tmp/rob --img /tmp/rob   # smoke run
"""

from platoon_env.reports.robustness import main

if __name__ == "__main__":
    raise SystemExit(main(prog="robustness.py"))
