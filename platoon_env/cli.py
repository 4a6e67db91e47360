"""The ``platoon-env`` command line: ``reproduce`` (the main job), ``train``,
``evaluate`` and ``bench``. Library logic lives in the package; this is glue."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import numpy as np


def _rollout_pi(args: argparse.Namespace) -> int:
    from platoon_env import make_config, parallel_env

    cfg = make_config(args.scenario)
    env = parallel_env(cfg)
    obs, infos = env.reset(seed=args.seed)
    while env.agents:
        obs, _, _, _, infos = env.step({a: np.zeros(1, np.float32) for a in env.agents})
    print(f"scenario {cfg.name}: zero-input rollout, T = {cfg.horizon} s, dt = {cfg.dt} s")
    for a, info in infos.items():
        print(f"  {a}: J = {info['pi']:.6g}  min gap = {info['min_gap']:.3f} m  "
              f"collided = {info['collided']}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="platoon-env",
        description="Jond's platoon differential game as a multi-agent RL environment.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("reproduce", help="reproduce the paper's Section V example and "
                       "compare every controller (the main job)")
    r.add_argument("--scenario", default="paper_example",
                   help="config preset (default: paper_example)")
    r.add_argument("--seed", type=int, default=0, help="seed of the env's RNG")
    r.add_argument("--out", default="out", help="output folder (default: out/)")
    r.set_defaults(func=_rollout_pi)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    rc = int(args.func(args))
    print(f"[platoon-env {args.command}] done in {time.perf_counter() - t0:.1f} s",
          file=sys.stderr)
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
