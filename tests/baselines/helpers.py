"""Helpers shared by the baselines tests (random scenarios, a plain PettingZoo loop)."""

from __future__ import annotations

from typing import Any

import numpy as np

from platoon_env import PlatoonConfig, PlatoonParallelEnv


def random_config(
    seed: int,
    *,
    n: int | None = None,
    heterogeneous: bool = True,
    leader: bool = True,
    dt: float = 0.1,
    horizon: float | None = None,
    **overrides: Any,
) -> PlatoonConfig:
    """A random valid scenario: lags, weights, spacings, initial states and (optionally)
    a random leader input profile, from ``np.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 6)) if n is None else n
    T = float(rng.choice([4.0, 6.0, 8.0])) if horizon is None else horizon
    K = int(round(T / dt))
    tau = rng.uniform(0.2, 1.0, n) if heterogeneous else np.full(n, rng.uniform(0.2, 1.0))
    leader_tau = float(rng.uniform(0.2, 1.0)) if heterogeneous else float(tau[0])
    d = rng.uniform(1.0, 4.0, n)
    x0 = np.zeros((n + 1, 3))
    x0[:, 0] = -np.concatenate([[0.0], np.cumsum(d + rng.uniform(-0.5, 2.0, n))])
    x0[:, 1] = rng.uniform(1.0, 3.0, n + 1)
    x0[1:, 2] = rng.uniform(-1.0, 1.0, n)
    omega = rng.uniform(0.5, 10.0, n)
    mu = rng.uniform(0.5, 12.0, n)
    la = rng.uniform(-0.5, 0.5, K) if leader else None  # drawn last: the rest is dt-free
    base: dict[str, Any] = dict(
        n_followers=n, tau=tuple(tau), leader_tau=leader_tau, spacing=tuple(d),
        safe_distance=tuple(0.4 * d), omega=tuple(omega), mu=tuple(mu), horizon=T, dt=dt,
        initial_state=x0, leader_accel=la, name=f"random_{seed}",
    )
    base.update(overrides)
    return PlatoonConfig(**base)


def plain_loop(config: PlatoonConfig, policy: Any, seed: int | None = 0,
               reset_with: str = "env") -> dict[str, Any]:
    """Run one episode in a plain PettingZoo loop; record states, inputs, final infos."""
    env = PlatoonParallelEnv(config)
    obs, infos = env.reset(seed=seed)
    if reset_with == "env":
        policy.reset(env)
    else:
        policy.reset(obs, infos)
    xs = [env.sim_state.x[0].copy()]
    us = []
    actions = []
    while env.agents:
        act = policy.act(obs)
        actions.append(act)
        obs, _, _, _, infos = env.step(act)
        xs.append(env.sim_state.x[0].copy())
        us.append(env.sim_state.u_prev[0].copy())
    pi = np.array([infos[a]["pi"] for a in env.possible_agents])
    return {"x": np.array(xs), "u": np.array(us), "pi": pi, "infos": infos,
            "actions": actions, "env": env}


def test_random_configs_are_valid() -> None:
    for seed in range(20):
        cfg = random_config(seed)
        assert cfg.n_steps == round(cfg.horizon / cfg.dt)
