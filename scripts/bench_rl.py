#!/usr/bin/env python
"""The RL targets: PPO training time and throughput, PI vs the exact Nash on 100 held-out
seeds, NashConv, best responses (see ``platoon_env.bench.learning``; ``--help``)."""

from platoon_env.bench.learning import rl_bench_main as bench_main

if __name__ == "__main__":
    raise SystemExit(bench_main())
