"""Tianshou on the platoon game, at the environment level.

Needs the ``tianshou`` extra (tested in the ``rllib`` extra's virtual environment, see
docs/frameworks.md). The recipe:

* ``tianshou.env.PettingZooEnv`` takes an AEC env: our AEC form
  (:func:`platoon_env.env`) as it is -- Tianshou asserts that every agent has the same
  observation space, which ours do (:mod:`platoon_env.envs.spaces`);
* ``tianshou.env.DummyVectorEnv`` (or ``SubprocVectorEnv``) of such envs, a
  ``MultiAgentPolicy`` (one sub-policy per agent id; the same object may serve them
  all) and ``tianshou.data.Collector`` for vectorised collection.

In the AEC form the followers act in turn; the game's step happens when the last one
has acted, so a cycle's rewards appear on that last agent's transition (``rew`` is the
vector of every agent's reward, zero on the other agents' turns). The sum of agent i's
column over an episode is its return, -J_i in the env's ``terminal`` reward mode; the
episode ends with ``terminated=True`` at T. Training one of Tianshou's algorithms per
agent through ``MultiAgentOnPolicyAlgorithm`` would credit agent i's reward to agent
N's transition, which is why this recipe stops at collection (docs/frameworks.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from tianshou.algorithm.algorithm_base import Policy, RandomActionPolicy
from tianshou.algorithm.multiagent.marl import MultiAgentPolicy
from tianshou.data import Batch, Collector, VectorReplayBuffer
from tianshou.env import DummyVectorEnv, PettingZooEnv

from platoon_env.core.config import PlatoonConfig
from platoon_env.envs.parallel import env

__all__ = [
    "ConstantPolicy",
    "collect",
    "make_env",
    "make_vector_env",
    "random_policy",
]


def make_env(config: PlatoonConfig | None = None, **overrides: Any) -> PettingZooEnv:
    """Tianshou's ``PettingZooEnv`` of the platoon game's AEC form (module docstring);
    ``config`` / ``overrides`` as for :func:`platoon_env.env` (without a config: the
    registered id's defaults, actions in [-1, 1])."""
    return PettingZooEnv(env(config, **overrides))


def make_vector_env(n: int, config: PlatoonConfig | None = None,
                    seeds: Sequence[int] | None = None, **overrides: Any) -> DummyVectorEnv:
    """``n`` such envs in a ``DummyVectorEnv``; ``seeds`` (one per env) seed their
    generators (each env's episodes are then the seeded generator's draws)."""
    venv = DummyVectorEnv([lambda: make_env(config, **overrides) for _ in range(n)])
    if seeds is not None:
        venv.seed(list(seeds))
    return venv


class ConstantPolicy(Policy):  # type: ignore[misc]
    """A Tianshou policy that always returns ``value`` (e.g. zero input)."""

    def __init__(self, action_space: Any, value: float = 0.0) -> None:
        super().__init__(action_space=action_space)
        self.value = float(value)

    def forward(self, batch: Any, state: Any = None, **kwargs: Any) -> Any:
        n = len(batch.obs)
        act = np.full((n, *self.action_space.shape), self.value, dtype=np.float32)
        return Batch(act=act, state=state)


def random_policy(env: PettingZooEnv) -> MultiAgentPolicy:
    """One ``RandomActionPolicy`` (uniform on the action box) for every agent."""
    rnd = RandomActionPolicy(env.action_space)
    return MultiAgentPolicy({a: rnd for a in env.agents})


def collect(policy: Any, venv: Any, n_episode: int,
            buffer_size: int = 100_000) -> tuple[Any, VectorReplayBuffer]:
    """``Collector(policy, venv, VectorReplayBuffer(...)).collect(n_episode=...)``;
    returns the collect stats (``returns`` is (episodes, N): each agent's return) and
    the buffer."""
    buffer = VectorReplayBuffer(buffer_size, venv.env_num)
    collector = Collector(policy, venv, buffer)
    collector.reset()
    stats = collector.collect(n_episode=n_episode)
    return stats, buffer
