"""Gymnasium views of the platoon game (genuine ``gymnasium.Env`` subclasses).

``CentralizedPlatoonEnv``: one agent controls every follower (joint action, joint
observation). Its reward is the sum of the followers' rewards, so its return is minus
the sum of the PIs (the social cost), plus the shaping offsets in shaped mode.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from platoon_env.core import information
from platoon_env.core.config import PlatoonConfig
from platoon_env.envs.batch import check_seed
from platoon_env.envs.parallel import PlatoonParallelEnv
from platoon_env.envs.render import declared_modes
from platoon_env.envs.spaces import adapter_config, joint_action_space, joint_observation_space

__all__ = ["INFO_KEYS", "CentralizedPlatoonEnv", "joint_reward"]

#: The per-vehicle info keys of the centralised views (arrays of shape (N,); (B, N) in
#: :class:`platoon_env.envs.vector.PlatoonVectorEnv`).
INFO_KEYS = ("pi", "effort", "terminal", "collision_cost", "min_gap", "collided", "clipped")



def joint_reward(r: NDArray[np.float64]) -> NDArray[np.float64]:
    """The reward of a centralised agent, sum_i r_i, from the followers' rewards
    r (..., N) in vehicle order: numpy's ``np.add.reduce`` over the last axis (its
    pairwise summation; the association of short rows varies between numpy versions).
    A batch (B, N) gives, row by row, exactly the value of one platoon's (N,), so that
    :class:`platoon_env.envs.vector.PlatoonVectorEnv` and this env agree exactly; a
    contiguous reduction costs a fraction of a sum in strict vehicle order at large B N.
    """
    return np.add.reduce(r, axis=-1)


class CentralizedPlatoonEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """All N followers as one Gymnasium agent.

    ## Action Space
    ``Box(-b, b, (N,), float32)``: u_1..u_N (b = 1 with ``action_scale="normalized"``,
    the default here, else u_max). An action of another shape, or with an entry that is
    not a finite real number, raises ``ValueError`` (naming the agent) and leaves the env
    as it was; out-of-range entries are clipped (``info["clipped"]``).

    ## Observation Space
    ``Box((N * D,), float32)``: the N per-follower observations of
    :class:`~platoon_env.envs.parallel.PlatoonParallelEnv` (D = 12, or 16 under an information
    topology: :func:`platoon_env.core.information.obs_fields`), concatenated in vehicle order
    (each slice has the agents' common bounds,
    :func:`platoon_env.envs.spaces.joint_observation_space`).

    ## Rewards
    Sum over followers of the ParallelEnv's rewards (:func:`joint_reward`;
    return = -sum_i J_i).

    ## Starting State / Episode End
    As the ParallelEnv: ``terminated=True`` at t = T (T is part of the game, so the
    state at T is terminal) or on a collision with ``terminate_on_collision``;
    ``truncated`` only from a limit outside the game, e.g.
    ``gym.make(id, max_episode_steps=m)`` with m < K (Gymnasium's ``TimeLimit``).
    ``info`` holds per-vehicle arrays ``pi``, ``effort``, ``terminal``,
    ``collision_cost``, ``min_gap``, ``collided`` and ``clipped`` (:data:`INFO_KEYS`),
    and, with imperfect information (``config.imperfect_information``), the
    ParallelEnv's information keys stacked over the vehicles
    (:data:`platoon_env.core.information.INFO_KEYS`): ``sensor_noise`` (N, 3),
    ``v2v_received`` (N, C), ``v2v_age``, ``v2v_lost``, ``v2v_lost_total`` (N, L)
    (docs/information.md); with perfect information no such keys.

    ## Arguments
    ``CentralizedPlatoonEnv(config=None, scenario="paper_random", render_mode=None,
    **overrides)``: an explicit config, or a preset name from
    :data:`platoon_env.core.scenarios.PRESETS`, with config-field overrides.
    """

    metadata: dict[str, Any] = {
        "render_modes": declared_modes(["human", "rgb_array"]), "render_fps": 20,
    }

    def __init__(
        self,
        config: PlatoonConfig | None = None,
        scenario: str = "paper_random",
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        config = adapter_config(config, scenario, overrides)
        self.par = PlatoonParallelEnv(config, render_mode=render_mode)
        self.config = config
        self.render_mode = render_mode
        self.observation_space = joint_observation_space(config)  # type: ignore[assignment]
        self.action_space = joint_action_space(config)  # type: ignore[assignment]

    def _flat(self, obs: dict[str, NDArray[np.float32]]) -> NDArray[np.float32]:
        return np.concatenate([obs[a] for a in self.par.possible_agents])

    @staticmethod
    def _stack(infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        vals = list(infos.values())
        keys = (*INFO_KEYS, *(k for k in information.INFO_KEYS if k in vals[0]))
        return {k: np.array([v[k] for v in vals]) for k in keys}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        seed = check_seed(seed)  # refused before gymnasium's generator changes
        super().reset(seed=seed)
        if seed is None and self.par.np_random is None:
            # draw the ParallelEnv's seed from gymnasium's RNG so reset() is seedable
            seed = int(self.np_random.integers(2**31))
        obs, infos = self.par.reset(seed=seed, options=options)
        return self._flat(obs), self._stack(infos)

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        # exactly (N,) real numbers: (1, N), (N, 1), bools, complex numbers, None are
        # refused naming the agent (the ParallelEnv then checks finiteness)
        a = self.par.action_map.array(action, (self.config.n_followers,))
        actions = {agent: a[i : i + 1] for i, agent in enumerate(self.par.possible_agents)}
        obs, rew, term, trunc, infos = self.par.step(actions)
        first = self.par.possible_agents[0]
        return (
            self._flat(obs),
            float(joint_reward(np.array(list(rew.values())))),
            bool(term[first]),
            bool(trunc[first]),
            self._stack(infos),
        )

    def render(self) -> NDArray[np.uint8] | None:  # type: ignore[override]
        return self.par.render()

    def close(self) -> None:
        self.par.close()
