"""Reinforcement learning on the platoon game with stable-baselines3 (the ``rl`` extra).

``import platoon_env`` never imports this subpackage; importing ``platoon_env.rl`` is
cheap too (its names load on first use), so a command line can build its parser
without torch.

* :func:`train` / :class:`TrainConfig` (:mod:`platoon_env.rl.training`): PPO, SAC or TD3,
  one actor shared by every follower, on :class:`platoon_env.rl.vec_env.PlatoonSB3VecEnv`.
* :func:`latest_checkpoint` (:mod:`platoon_env.rl.checkpoints`): a run directory's newest
  resumable state; the module verifies bundles against their manifests and resumes.
* :func:`load_policy` / :class:`SB3Policy` (:mod:`platoon_env.rl.sb3_policy`): a saved agent
  as a joint policy with the baselines' interface (``reset(env)``, ``act(obs)``).
* :class:`BestResponseEnv` / :func:`train_best_response`
  (:mod:`platoon_env.rl.br_training`): one vehicle learned, the others running a
  baseline.
* :class:`AgentSpec` (:mod:`platoon_env.rl.agent_spec`): an agent's observation (``plain`` or
  ``v2v``) and action (plain, or a residual on a law of :mod:`platoon_env.rl.laws`).
* :class:`LQLawPolicy` (:mod:`platoon_env.rl.laws`): the fixed LQ laws (``lq_hold`` from
  the own observation, ``lq_v2v`` with the predecessor's plan: the exact Nash).
* :func:`shipped_model_path`: the PPO agent shipped in ``platoon_env/assets``.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "TrainConfig": "platoon_env.rl.training",
    "TrainResult": "platoon_env.rl.training",
    "train": "platoon_env.rl.training",
    "evaluate_batched": "platoon_env.rl.training",
    "make_training_env": "platoon_env.rl.training",
    "make_algorithm": "platoon_env.rl.training",
    "latest_checkpoint": "platoon_env.rl.checkpoints",
    "AgentSpec": "platoon_env.rl.agent_spec",
    "AgentIO": "platoon_env.rl.agent_spec",
    "LQLawPolicy": "platoon_env.rl.laws",
    "LQTables": "platoon_env.rl.laws",
    "BRSpec": "platoon_env.rl.br_vec_env",
    "BRLearner": "platoon_env.rl.br_training",
    "evaluate_best_response": "platoon_env.rl.br_training",
    "SB3Policy": "platoon_env.rl.sb3_policy",
    "ObsNormalizer": "platoon_env.rl.sb3_policy",
    "load_policy": "platoon_env.rl.sb3_policy",
    "shipped_model_path": "platoon_env.rl.sb3_policy",
    "BestResponseEnv": "platoon_env.rl.br_training",
    "BRConfig": "platoon_env.rl.br_training",
    "train_best_response": "platoon_env.rl.br_training",
    "LQPotential": "platoon_env.rl.shaping",
    "VecLQShaping": "platoon_env.rl.shaping",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'platoon_env.rl' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
