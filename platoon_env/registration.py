"""The ids ``import platoon_env`` registers with PettingZoo and Gymnasium.

The ``-v1`` ids are the learning forms: actions in [-1, 1] scaled to the recipes' bound
(:data:`platoon_env.core.config.LEARNING_U_MAX` = 3 m/s^2) and rewards in a unit taken
from a reference return (``PlatoonConfig.reward_scale``:
:data:`~platoon_env.core.config.REWARD_SCALE_JOINT_V1` for the centralised Gymnasium
views, :data:`~platoon_env.core.config.REWARD_SCALE_PER_VEHICLE_V1` per vehicle for
PettingZoo), so that a random-action episode returns between 1 and 100 in magnitude;
``info["pi"]`` is the unscaled J_i. The ``-v0`` ids (u_max = 50 m/s^2, rewards in the
PI's unit) are deprecated and stay unchanged for one release; ``gymnasium.make`` of a
``-v0`` id warns so itself (a ``DeprecationWarning``: a newer version exists).
"""

from __future__ import annotations

import gymnasium
import pettingzoo

from platoon_env.core.config import LEARNING_U_MAX, REWARD_SCALE_JOINT_V1, RL_U_MAX

PETTINGZOO_ID = "platoon_env/platoon-v0"
GYM_ID = "Platoon-v0"
GYM_PAPER_ID = "PlatoonPaper-v0"
PETTINGZOO_ID_V1 = "platoon_env/platoon-v1"
GYM_ID_V1 = "Platoon-v1"
GYM_PAPER_ID_V1 = "PlatoonPaper-v1"


def register() -> None:
    """Register the PettingZoo and Gymnasium ids (idempotent; run on ``import platoon_env``)."""
    for pid, suffix in ((PETTINGZOO_ID, ""), (PETTINGZOO_ID_V1, "_v1")):
        for kind, entry in (("parallel", "parallel_env"), ("aec", "env")):
            registry = (pettingzoo.parallel_registry if kind == "parallel"
                        else pettingzoo.aec_registry)
            if pid not in registry:
                # the entry points apply env.RL_DEFAULTS (RL_DEFAULTS_V1 for -v1) when no
                # config is given; as registry kwargs they would also override an explicit
                # config's fields
                pettingzoo.register(kind, pid,  # type: ignore[arg-type]
                                    entry_point=f"platoon_env.envs.parallel:{entry}{suffix}")
    # The centralised views use normalised actions (CentralizedPlatoonEnv's default);
    # paper_random has u_max = RL_U_MAX already, the paper view gets it here so that
    # action 1 is a physical input (the paper's game has no bound).
    learning = {"u_max": LEARNING_U_MAX, "reward_scale": REWARD_SCALE_JOINT_V1}
    views = (
        (GYM_ID, {"scenario": "paper_random"}),
        (GYM_PAPER_ID, {"scenario": "paper_example", "u_max": RL_U_MAX}),
        (GYM_ID_V1, {"scenario": "paper_random", **learning}),
        (GYM_PAPER_ID_V1, {"scenario": "paper_example", **learning}),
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
