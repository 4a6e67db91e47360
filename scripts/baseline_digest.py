#!/usr/bin/env python
"""A sha256 per (config, baseline) of the baselines' rollouts (inputs, states, PIs) and of
NashConv values, to check that a change leaves them bit for bit the same; the companion
of scripts/rollout_digest.py, which covers the envs' outputs (docs/dev/testing.md).

    python scripts/baseline_digest.py old.json                      # on the old tree
    python scripts/baseline_digest.py new.json --compare old.json   # on the new one
"""

from __future__ import annotations

import hashlib
import json
import sys

import numpy as np

from platoon_env import make_config, paper_example, paper_random
from platoon_env.analysis.nashconv import nash_conv
from platoon_env.analysis.rollout import rollout
from platoon_env.baselines import make_baseline

CONFIGS = {"ex": lambda: paper_example(dt=0.1), "rand": lambda: paper_random(dt=0.1),
           "brake": lambda: make_config("leader_braking", dt=0.1)}
BASELINES = ("zero", "linear", "cacc", "paper_nash", "paper_estimated_nash",
             "paper_estimated_nash_tv", "nash_continuous", "nash_discrete",
             "nash_discrete_relative", "nash_discrete_terminal_ca", "collision_nash_terminal",
             "nash_discrete_cl", "paper_nash_cl")
NASHCONV = ("paper_nash", "nash_discrete", "linear")


def _hash(*arrays: object) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(np.asarray(a)).tobytes())
    return h.hexdigest()[:16]


def digests() -> dict[str, str]:
    out = {}
    for cname, make in CONFIGS.items():
        cfg = make()
        for name in BASELINES:
            try:
                r = rollout(cfg, make_baseline(name, cfg), seed=3)
                out[f"{cname}.{name}"] = _hash(r.u, r.x, r.pi)
            except Exception as exc:  # a refusal is part of the behaviour too
                out[f"{cname}.{name}"] = "error " + type(exc).__name__
    cfg = CONFIGS["ex"]()
    for name in NASHCONV:
        res = nash_conv(cfg, make_baseline(name, cfg), seeds=(0,))
        out[f"nashconv.{name}"] = _hash(res.pi_br, res.pi_policy)
    return out


def main(argv: list[str]) -> int:
    out = digests()
    with open(argv[0], "w") as f:
        json.dump(out, f, indent=1)
    if len(argv) == 3 and argv[1] == "--compare":
        with open(argv[2]) as f:
            old = json.load(f)
        diff = sorted(k for k in set(old) | set(out) if old.get(k) != out.get(k))
        print(f"{len(out) - len(diff)} of {len(out)} components equal; differ: {diff}")
        return 1 if diff else 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
