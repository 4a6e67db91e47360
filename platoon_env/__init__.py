"""platoon_env: Jond's predecessor-following platoon differential game as a multi-agent
RL environment (PettingZoo ParallelEnv, Gymnasium views), with exact dynamics.

Importing the package registers (:mod:`platoon_env.registration`):

* PettingZoo: ``pettingzoo.make("parallel", "platoon_env/platoon-v1")`` and
  ``pettingzoo.make("aec", "platoon_env/platoon-v1")`` (the paper example, dt = 0.01;
  ``max_cycles=m`` adds a step limit);
* Gymnasium: ``gymnasium.make("platoon_env:Platoon-v1")`` (centralised, random initial
  states around the paper example, dt = 0.1) and ``"platoon_env:PlatoonPaper-v1"``
  (centralised, the paper's exact example, dt = 0.01).

The ``-v1`` ids have the learning recipes' action bound, a in [-1, 1] -> u = u_max * a with
u_max = :data:`platoon_env.core.config.LEARNING_U_MAX` = 3 m/s^2, and a reward unit taken
from a reference return (``reward_scale``; ``info["pi"]`` stays the exact PI). The
``-v0`` ids (u_max = :data:`platoon_env.core.config.RL_U_MAX` = 50 m/s^2, reward scale 1)
stay for one release, deprecated. Every id ends its episodes at T with
``terminated=True`` (T is part of the game); ``PlatoonParallelEnv(paper_example())`` is
the paper's unbounded game for reproduction.
"""

from __future__ import annotations

from platoon_env import _deprecated
from platoon_env._version import __version__
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.scenarios import PRESETS, make_config, paper_example, paper_random
from platoon_env.envs.parallel import PlatoonParallelEnv, agent_name, env, parallel_env
from platoon_env.registration import GYM_ID as GYM_ID
from platoon_env.registration import GYM_PAPER_ID as GYM_PAPER_ID
from platoon_env.registration import PETTINGZOO_ID as PETTINGZOO_ID
from platoon_env.registration import register

__all__ = [
    "__version__",
    "PRESETS",
    "PlatoonConfig",
    "PlatoonParallelEnv",
    "agent_name",
    "env",
    "make_config",
    "paper_example",
    "paper_random",
    "parallel_env",
]

register()
_deprecated.install()
