#!/usr/bin/env python
"""Evaluate baselines and saved RL agents (see ``platoon_env.cli.evaluate``; ``--help``)."""

from platoon_env.cli.evaluate import evaluate_main

if __name__ == "__main__":
    raise SystemExit(evaluate_main())
