#!/usr/bin/env python
"""A sha256 per output component of rollouts of the three envs, to check that a change
leaves every output bit for bit the same (docs/dev/testing.md). Run it on two trees and
compare:

    PYTHONPATH=/tmp/old python scripts/rollout_digest.py old.json
    PYTHONPATH=.        python scripts/rollout_digest.py new.json --compare old.json

Each config: the VectorEnv (observations, rewards, flags, every info array and core
state field after every step, through a masked reset and autoresets), the SB3 VecEnv
(observations, rewards, dones, infos, reset infos; skipped without stable-baselines3)
and the ParallelEnv (observations, rewards, PIs), under random actions beyond the bound.
"""

from __future__ import annotations

import hashlib
import json
import sys
from typing import Any

import numpy as np

from platoon_env import PlatoonConfig, PlatoonParallelEnv, paper_random
from platoon_env.core.scenarios import make_config
from platoon_env.envs.vector import PlatoonVectorEnv

N = "normalized"
CASES: dict[str, tuple[Any, int]] = {
    "paper_random_B300": (lambda: paper_random(action_scale=N), 300),
    "running_ca": (lambda: paper_random(action_scale=N, collision_avoidance="running"), 7),
    "terminal_ca_shaped": (lambda: paper_random(action_scale=N, collision_avoidance="terminal",
                                                reward_mode="shaped"), 7),
    "crashy": (lambda: paper_random(action_scale=N, terminate_on_collision=True,
                                    collision_penalty=2.0, init_noise=(0.8, 1.0, 0.5),
                                    horizon=3.0), 9),
    "relative_shaped": (lambda: paper_random(action_scale=N, effort="relative",
                                             reward_mode="shaped"), 5),
    "leader_braking": (lambda: make_config("leader_braking", action_scale=N), 5),
    "hetero_shaped": (lambda: make_config("heterogeneous_lags", action_scale=N,
                                          reward_mode="shaped"), 5),
    "N9": (lambda: PlatoonConfig(n_followers=9, init_noise=(0.1, 0.1, 0.1), action_scale=N), 4),
    "N40": (lambda: PlatoonConfig(n_followers=40, init_noise=(0.05, 0.1, 0.1), action_scale=N,
                                  horizon=2.0), 3),
    "realistic": (lambda: make_config("paper_random_realistic", action_scale=N), 6),
    "braking_realistic": (lambda: make_config("leader_braking_realistic", action_scale=N), 6),
    "plf": (lambda: make_config("leader_braking_plf", action_scale=N), 6),
}


def _digests(cfg: PlatoonConfig, B: int) -> dict[str, str]:
    d: dict[str, Any] = {}

    def h(key: str, arr: Any) -> None:
        d.setdefault(key, hashlib.sha256()).update(np.ascontiguousarray(np.asarray(arr)).tobytes())

    def items(info: dict[str, Any]) -> Any:
        return np.array(sorted((k, repr(np.asarray(v).tolist())) for k, v in info.items()),
                        dtype=object).astype(str)

    n, rng = cfg.n_followers, np.random.default_rng(0)
    env = PlatoonVectorEnv(num_envs=B, config=cfg)
    obs, infos = env.reset(seed=3)
    for t in range(-1, 2 * cfg.n_steps + 5):
        if t == cfg.n_steps // 2:
            obs, infos = env.reset(options={"reset_mask": np.arange(B) % 3 == 0})
        elif t >= 0:
            obs, r, te, tr, infos = env.step(rng.uniform(-1.3, 1.3, (B, n)).astype(np.float32))
            h("vec.rew", r)
            h("vec.flags", np.stack([te, tr]))
        h("vec.obs", obs)
        for k in sorted(infos):
            h("vec.info." + k, infos[k])
        for f, v in zip(env.sim_state._fields, env.sim_state, strict=True):
            h("vec.state." + f, v)
    try:
        from platoon_env.rl.vec_env import PlatoonSB3VecEnv
    except ImportError:
        pass
    else:
        venv = PlatoonSB3VecEnv(num_platoons=min(B, 8), config=cfg)
        venv.seed(5)
        h("sb3.obs", venv.reset())
        for info in venv.reset_infos:
            h("sb3.reset_info", items(info))
        for _ in range(cfg.n_steps + 3):
            o, r, done, step_infos = venv.step(
                rng.uniform(-1.3, 1.3, (venv.num_envs, 1)).astype(np.float32))
            h("sb3.obs", o)
            h("sb3.rew", r)
            h("sb3.done", done)
            for info in step_infos:
                h("sb3.info", items(info))
    par = PlatoonParallelEnv(cfg)
    par.reset(seed=1)
    for _ in range(cfg.n_steps + 2):
        if not par.agents:
            par.reset()
            continue
        ob, rw, _, _, inf = par.step({a: rng.uniform(-1.3, 1.3, 1).astype(np.float32)
                                      for a in par.agents})
        h("par.obs", np.concatenate([ob[a] for a in sorted(ob)]))
        h("par.rew", [rw[a] for a in sorted(rw)])
        h("par.pi", [float(inf[a]["pi"]) for a in sorted(inf)])
    return {k: v.hexdigest()[:16] for k, v in sorted(d.items())}


def main(argv: list[str]) -> int:
    out = {name: _digests(make(), B) for name, (make, B) in CASES.items()}
    with open(argv[0], "w") as f:
        json.dump(out, f, indent=1)
    if len(argv) == 3 and argv[1] == "--compare":
        with open(argv[2]) as f:
            old = json.load(f)
        diff = [(c, k) for c in out for k in sorted(set(out[c]) | set(old.get(c, {})))
                if out[c].get(k) != old.get(c, {}).get(k)]
        total = sum(len(v) for v in out.values())
        print(f"{total - len(diff)} of {total} components equal; differ: {diff}")
        return 1 if diff else 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
