"""The ids ``import platoon_env`` registers with PettingZoo and Gymnasium."""

from __future__ import annotations

import gymnasium
import pettingzoo

from platoon_env.core.config import RL_U_MAX

PETTINGZOO_ID = "platoon_env/platoon-v0"
GYM_ID = "Platoon-v0"
GYM_PAPER_ID = "PlatoonPaper-v0"


def register() -> None:
    """Register the PettingZoo and Gymnasium ids (idempotent; run on ``import platoon_env``)."""
    for kind, entry in (("parallel", "parallel_env"), ("aec", "env")):
        registry = pettingzoo.parallel_registry if kind == "parallel" else pettingzoo.aec_registry
        if PETTINGZOO_ID not in registry:
            # the entry points apply env.RL_DEFAULTS (normalised actions, u_max =
            # RL_U_MAX) when no config is given; as registry kwargs they would also
            # override an explicit config's fields
            pettingzoo.register(kind, PETTINGZOO_ID,  # type: ignore[arg-type]
                                entry_point=f"platoon_env.envs.parallel:{entry}")
    # The centralised views use normalised actions (CentralizedPlatoonEnv's default);
    # paper_random has u_max = RL_U_MAX already, the paper view gets it here so that
    # action 1 is a physical input (the paper's game has no bound).
    views = (
        (GYM_ID, {"scenario": "paper_random"}),
        (GYM_PAPER_ID, {"scenario": "paper_example", "u_max": RL_U_MAX}),
    )
    for gid, kwargs in views:
        if gid not in gymnasium.registry:
            gymnasium.register(
                id=gid,
                entry_point="platoon_env.envs.centralized:CentralizedPlatoonEnv",
                # gym.make_vec(gid, num_envs=B): B platoons on the batched core
                vector_entry_point="platoon_env.envs.vector:vector_env",
                kwargs=kwargs,
                disable_env_checker=False,
            )

