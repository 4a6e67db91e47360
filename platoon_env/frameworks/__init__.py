"""Recipes for other MARL frameworks on the platoon game (docs/frameworks.md).

Each submodule needs its own extra and imports its framework only when imported
itself; importing ``platoon_env.frameworks`` imports none of them.

* :mod:`platoon_env.frameworks.torchrl_ppo` -- TorchRL, extra ``torchrl``: multi-agent
  PPO with ``PettingZooWrapper``, ``MultiAgentMLP``, ``ClipPPOLoss``, GAE and
  ``Collector``;
* :mod:`platoon_env.frameworks.rllib_ppo` -- RLlib on Ray, extra ``rllib`` (a virtual
  environment of its own): shared-policy PPO on the new API stack, on a local Ray or a
  cluster;
* :mod:`platoon_env.frameworks.tianshou_env` -- Tianshou, extra ``tianshou``:
  ``PettingZooEnv`` on the AEC form, vectorised collection;
* :mod:`platoon_env.frameworks.common` -- what they share (numpy only).

Distributed evaluation (Ray tasks) is :mod:`platoon_env.frameworks.ray_eval`.

The training modules share one shape on purpose, as :mod:`platoon_env.rl.training` does
for SB3: a config dataclass, ``train(config) -> TrainResult``, ``load_policy`` returning a
:class:`platoon_env.analysis.rollout.Policy`, ``versions()`` for the run record; the same names in
each module are the same interface over a different framework, not copies.
"""
