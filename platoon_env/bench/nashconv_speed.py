"""``platoon-env bench nashconv``: rollout, closed-form best-response and NashConv
times of the baselines on a long platoon (imports ``baselines``; a top-layer module
like ``cli`` and ``report``)."""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

import numpy as np


# ---------------------------------------------------------------- the NashConv suite
def nashconv_config(n: int, heterogeneous: bool, dt: float, horizon: float) -> Any:
    """The long platoon of the NashConv timing: N followers at random gaps of 2.5-4 m,
    weights omega in [3, 8], mu = 5 (``heterogeneous``: lags tau_i in [0.3, 0.8])."""
    from platoon_env.core.config import PlatoonConfig

    rng = np.random.default_rng(0)
    tau = tuple(rng.uniform(0.3, 0.8, n)) if heterogeneous else 0.5
    x0 = np.zeros((n + 1, 3))
    x0[:, 1] = 2.0
    x0[1:, 0] = -np.cumsum(rng.uniform(2.5, 4.0, n))
    x0[1:, 1] += rng.uniform(-0.5, 0.5, n)
    return PlatoonConfig(
        n_followers=n, tau=tau, leader_tau=0.5, spacing=2.0, safe_distance=1.0,
        omega=tuple(rng.uniform(3.0, 8.0, n)), mu=5.0, horizon=horizon, dt=dt,
        initial_state=x0, name=f"bench_n{n}",
    )


def add_nashconv_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Options of ``platoon-env bench nashconv``."""
    p.add_argument("--n", type=int, default=100, help="followers (default 100)")
    p.add_argument("--dt", type=float, default=0.01, help="step [s] (default 0.01)")
    p.add_argument("--horizon", type=float, default=10.0, help="T [s] (default 10)")
    p.add_argument("--heterogeneous", action="store_true", help="random lags per vehicle")
    p.add_argument("--repeat", type=int, default=3, help="best-response timing repeats")
    p.add_argument("--policies", default="nash_discrete,nash_discrete_relative,linear,zero",
                   help="comma-separated baseline names")
    return p


def run_nashconv(args: argparse.Namespace) -> int:
    """Per policy: the rollout time (env steps + the policy's actions, solve at reset
    included), the closed-form best-response time of all N vehicles (vectorised over
    time) under both efforts, and NashConv; then ``nash_conv`` end to end."""
    from platoon_env.analysis.best_response import best_response
    from platoon_env.analysis.nashconv import nash_conv
    from platoon_env.analysis.rollout import rollout
    from platoon_env.baselines import make_baseline

    cfg = nashconv_config(args.n, args.heterogeneous, args.dt, args.horizon)
    print(f"N = {cfg.n_followers} followers, K = T/dt = {cfg.n_steps} steps, "
          f"{'heterogeneous' if args.heterogeneous else 'homogeneous'} lags")
    print(f"{'policy':26s} {'rollout [s]':>12s} {'BR abs [s]':>11s} {'BR rel [s]':>11s} "
          f"{'NashConv abs':>13s} {'NashConv rel':>13s}")
    for name in [s.strip() for s in args.policies.split(",") if s.strip()]:
        t0 = time.perf_counter()
        r = rollout(cfg, make_baseline(name, cfg), seed=0)
        t_roll = time.perf_counter() - t0
        times, ncs = [], []
        for effort in ("absolute", "relative"):
            best = math.inf
            for _ in range(max(1, args.repeat)):
                t1 = time.perf_counter()
                br = best_response(cfg, r.x[0], r.u, effort=effort)
                best = min(best, time.perf_counter() - t1)
            times.append(best)
            pi = r.pi if effort == cfg.effort else nash_conv(
                cfg, make_baseline(name, cfg), effort=effort).pi_policy[0]
            ncs.append(float((pi - br.pi).sum()))
        print(f"{name:26s} {t_roll:12.3f} {times[0]:11.4f} {times[1]:11.4f} "
              f"{ncs[0]:13.4e} {ncs[1]:13.4e}", flush=True)
    t0 = time.perf_counter()
    res = nash_conv(cfg, make_baseline("nash_discrete", cfg))
    print(f"\nnash_conv(config, nash_discrete) end to end: {time.perf_counter() - t0:.3f} s, "
          f"NashConv = {res.mean:.3e} ({res.method})")
    return 0
