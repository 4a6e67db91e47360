"""``python -m platoon_env.bench``: the same as ``platoon-env bench``."""

from platoon_env.bench import bench_main

raise SystemExit(bench_main(prog="python -m platoon_env.bench"))
