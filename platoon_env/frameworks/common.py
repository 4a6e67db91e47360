"""Pieces the framework recipes share (numpy only: no framework is imported here)."""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from platoon_env.core.config import PlatoonConfig
from platoon_env.envs.parallel import PlatoonParallelEnv

__all__ = [
    "evaluate_pi",
    "package_versions",
    "STATS_SEEDS",
    "SharedObservationSpace",
    "StandardizedObservations",
    "observation_stats",
]

#: reset seeds of the zero-input episodes that :func:`observation_stats` averages over
#: (far from the training and evaluation seeds)
STATS_SEEDS = range(10_000_000, 10_000_008)


def observation_stats(
    config: PlatoonConfig, seeds: Sequence[int] = STATS_SEEDS
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Per-field mean and standard deviation of the observations of zero-input
    episodes of ``config`` (every step, every vehicle); std 1 where a field is constant
    (tau on a homogeneous platoon, say). The env's observations are in physical units
    (gaps of tens of metres next to lags of 0.5 s): networks learn better on these
    standardised values."""
    env = PlatoonParallelEnv(config)
    zero = env.inputs_to_actions(np.zeros(config.n_followers))
    rows: list[NDArray[np.float32]] = []
    for s in seeds:
        obs, _ = env.reset(seed=int(s))
        rows.extend(obs.values())
        while env.agents:
            obs, *_ = env.step(zero)
            rows.extend(obs.values())
    x = np.asarray(rows, dtype=np.float64)
    std = x.std(axis=0)
    std[std < 1e-6] = 1.0
    return x.mean(axis=0).astype(np.float32), std.astype(np.float32)


class StandardizedObservations(BaseParallelWrapper):  # type: ignore[misc]
    """A ParallelEnv whose observations are ``(obs - loc) / scale`` (float32, in an
    unbounded Box per agent, cached); everything else, ``info["pi"]`` and the episode
    end included, is the wrapped env's. ``render(mode=None)`` passes the optional mode
    on (RLlib's wrapper calls ``render(mode)``)."""

    def __init__(self, env: ParallelEnv, loc: Any, scale: Any) -> None:
        super().__init__(env)
        self.loc = np.asarray(loc, dtype=np.float32)
        self.scale = np.asarray(scale, dtype=np.float32)
        shape = self.loc.shape
        self._obs_spaces = {
            a: spaces.Box(-np.inf, np.inf, shape, np.float32) for a in env.possible_agents
        }
        self.metadata = env.metadata
        self.possible_agents = env.possible_agents

    @property
    def agents(self) -> list[str]:  # type: ignore[override]
        return self.env.agents

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_spaces[agent]

    def standardize(self, obs: Mapping[str, Any]) -> dict[str, NDArray[np.float32]]:
        return {a: ((np.asarray(o, np.float32) - self.loc) / self.scale).astype(np.float32)
                for a, o in obs.items()}

    def reset(self, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        obs, infos = self.env.reset(seed=seed, options=options)
        return self.standardize(obs), infos

    def step(self, actions: Mapping[str, Any]) -> tuple[Any, ...]:
        obs, rew, term, trunc, infos = self.env.step(actions)
        return self.standardize(obs), rew, term, trunc, infos

    def render(self, mode: str | None = None) -> Any:
        return self.env.render(mode)


def SharedObservationSpace(env: Any) -> Any:  # noqa: N802 - the old class's name
    """Deprecated: returns ``env`` unchanged, with a ``DeprecationWarning``.

    It reported the union Box of the agents' observation spaces when those differed per
    agent; every agent now has the same bounds (:mod:`platoon_env.envs.spaces`), so Tianshou,
    SuperSuit and RLlib's shared policies take the env as it is. Kept for one release.
    """
    warnings.warn(
        "SharedObservationSpace is deprecated and does nothing: every agent of the platoon "
        "env now has the same observation space; pass the env directly",
        DeprecationWarning, stacklevel=2,
    )
    return env


def evaluate_pi(policy: Any, config: PlatoonConfig, seeds: Sequence[int]) -> NDArray[np.float64]:
    """(S, N) J_i of ``policy`` on each seed (:func:`platoon_env.analysis.rollout.rollout`, the
    env's ``info["pi"]``)."""
    from platoon_env.analysis.rollout import rollout

    return np.array([rollout(config, policy, int(s)).pi for s in seeds])


def package_versions(*modules: str) -> dict[str, str]:
    """``{name: version}`` of the imported modules ``modules`` and of platoon_env (for the
    run records of every framework's training)."""
    import importlib

    from platoon_env._version import __version__

    out = {m: str(importlib.import_module(m).__version__) for m in modules}
    out["platoon_env"] = __version__
    return out
