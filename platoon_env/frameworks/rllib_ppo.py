"""Shared-policy PPO with RLlib on Ray (new API stack): the scale-out path.

Needs the ``rllib`` extra in a virtual environment of its own (``ray[rllib]`` 2.6x pins
gymnasium 1.2.2; ``bash .ci/ray.sh`` builds ``.venv-ray``). The recipe
(docs/frameworks.md, section "RLlib and Ray"):

* the env: RLlib's own ``ParallelPettingZooEnv`` around our ``PlatoonParallelEnv``
  (observations standardised by fixed statistics,
  :class:`platoon_env.frameworks.common.StandardizedObservations`), registered with
  ``ray.tune.registry.register_env`` so that every env runner, on any node, builds it;
* ``PPOConfig().environment(ENV_NAME, env_config=...)``,
  ``.env_runners(num_env_runners=N)``, ``.multi_agent(policies={"shared"},
  policy_mapping_fn=lambda aid, *a, **k: "shared")`` (one policy for every vehicle),
  ``.rl_module(...)`` with one ``RLModuleSpec`` for it; ``algo = config.build_algo()``
  and ``algo.train()`` per iteration;
* Ray: a local Ray by default (``ray.init(num_cpus=...)``), or an existing cluster with
  ``address="HOST:PORT"`` (``ray start --head`` on one machine, ``ray start
  --address=HOST:PORT`` on the others; every node runs the same virtual environment
  with this package installed).

The end at T is a termination (RLlib's ``terminateds["__all__"]`` True), so GAE does
not bootstrap from V(s_T). :class:`RLlibPolicy` turns the trained ``RLModule`` into a
:class:`platoon_env.analysis.rollout.Policy` (deterministic: the Gaussian's mean), so J_i comes
from the env's ``info["pi"]`` on held-out seeds (:func:`evaluate_pi`); during training
the env runners also report the mean J of their finished episodes
(``env_runners/J_mean``, from ``info["pi"]`` at T).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from platoon_env.core.config import PlatoonConfig
from platoon_env.core.scenarios import make_config
from platoon_env.envs.parallel import PlatoonParallelEnv
from platoon_env.frameworks.common import (
    StandardizedObservations,
    evaluate_pi,
    observation_stats,
    package_versions,
)

__all__ = [
    "ENV_NAME",
    "POLICY_ID",
    "RLlibPPOConfig",
    "RLlibPolicy",
    "build_config",
    "env_creator",
    "evaluate_pi",
    "main",
    "train",
]

#: the name under which :func:`env_creator` is registered with Ray Tune's registry
ENV_NAME = "platoon_env_rllib"
#: the one policy (RLModule) every vehicle maps to
POLICY_ID = "shared"


def env_game_config(env_config: Mapping[str, Any]) -> PlatoonConfig:
    """The game of an RLlib ``env_config`` (keys ``scenario``, ``overrides``, ``u_max``,
    ``reward_mode``; normalised actions in [-1, 1])."""
    return make_config(env_config.get("scenario", "paper_random"),
                       **dict(env_config.get("overrides", {}))).replace(
        action_scale="normalized", u_max=float(env_config.get("u_max", 3.0)),
        reward_mode=env_config.get("reward_mode", "shaped"))


def env_creator(env_config: Mapping[str, Any]) -> Any:
    """RLlib's ``ParallelPettingZooEnv`` around the platoon game of ``env_config``
    (standardised with ``obs_loc`` / ``obs_scale`` when given; ``render_mode``
    passed to the env)."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    par: Any = PlatoonParallelEnv(env_game_config(env_config),
                                  render_mode=env_config.get("render_mode"))
    if env_config.get("obs_loc") is not None:
        par = StandardizedObservations(par, env_config["obs_loc"], env_config["obs_scale"])
    return ParallelPettingZooEnv(par)


@dataclass
class RLlibPPOConfig:
    """Settings of :func:`train` (every field is a ``--key`` of the script).

    ``train_batch_size`` counts env steps (one step = every vehicle acts), summed over
    the env runners; ``num_env_runners`` = 0 samples on the driver.
    """

    scenario: str = "paper_random"
    overrides: dict[str, Any] = field(default_factory=dict)
    u_max: float = 3.0
    reward_mode: str = "shaped"
    iterations: int = 20
    num_env_runners: int = 2
    num_envs_per_env_runner: int = 1
    train_batch_size: int = 2000
    minibatch_size: int = 500
    num_epochs: int = 10
    lr: float = 3e-4
    gamma: float = 0.9
    lambda_: float = 0.9
    hidden: Sequence[int] = (64, 64)
    seed: int = 0
    eval_seeds: Sequence[int] = tuple(range(20000, 20010))
    address: str | None = None
    num_cpus: int | None = None

    def env_config(self) -> dict[str, Any]:
        loc, scale = observation_stats(self.game())
        return {"scenario": self.scenario, "overrides": dict(self.overrides),
                "u_max": self.u_max, "reward_mode": self.reward_mode,
                "obs_loc": loc.tolist(), "obs_scale": scale.tolist()}

    def game(self) -> PlatoonConfig:
        """The training and evaluation game."""
        return env_game_config({"scenario": self.scenario, "overrides": self.overrides,
                            "u_max": self.u_max, "reward_mode": self.reward_mode})


def _callbacks() -> Any:
    """An ``RLlibCallback`` logging the mean J_i (``info["pi"]`` at the episode's last
    step) of every finished episode as ``env_runners/J_mean``."""
    from ray.rllib.callbacks.callbacks import RLlibCallback

    class PlatoonPICallback(RLlibCallback):  # type: ignore[misc]
        def on_episode_end(self, *, episode: Any, metrics_logger: Any = None,
                           **kwargs: Any) -> None:
            infos = episode.get_infos(-1)
            pis = [i["pi"] for i in infos.values() if isinstance(i, dict) and "pi" in i]
            if pis and metrics_logger is not None:
                metrics_logger.log_value("J_mean", float(np.mean(pis)), reduce="mean")

    return PlatoonPICallback


def build_config(rc: RLlibPPOConfig) -> Any:
    """The ``PPOConfig`` of the recipe (module docstring); registers the env."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    register_env(ENV_NAME, env_creator)
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=rc.env_config())
        .env_runners(num_env_runners=rc.num_env_runners,
                     num_envs_per_env_runner=rc.num_envs_per_env_runner,
                     num_cpus_per_env_runner=1)
        .multi_agent(policies={POLICY_ID},
                     policy_mapping_fn=lambda aid, *a, **k: POLICY_ID)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={
            POLICY_ID: RLModuleSpec(model_config=DefaultModelConfig(
                fcnet_hiddens=list(rc.hidden), fcnet_activation="tanh",
                vf_share_layers=False))}))
        .training(train_batch_size_per_learner=rc.train_batch_size,
                  minibatch_size=rc.minibatch_size, num_epochs=rc.num_epochs,
                  lr=rc.lr, gamma=rc.gamma, lambda_=rc.lambda_)
        .learners(num_learners=0)
        .callbacks(_callbacks())
        .debugging(seed=rc.seed)
    )


def _node_of_runner(_runner: Any) -> str:
    import ray

    return str(ray.get_runtime_context().get_node_id())


class RLlibPolicy:
    """A trained RLlib ``RLModule`` as a joint :class:`platoon_env.analysis.rollout.Policy`.

    Observations are standardised as in training, the module's
    ``forward_inference`` gives the action distribution's inputs, its deterministic
    action (the mean) is clipped to [-1, 1] as RLlib's own action path does
    (``normalize_actions``). Run it in :meth:`RLlibPPOConfig.game`.
    """

    def __init__(self, module: Any, loc: Any, scale: Any, agents: Sequence[str],
                 name: str = "rllib_ppo") -> None:
        self.module = module
        self.loc = np.asarray(loc, dtype=np.float32)
        self.scale = np.asarray(scale, dtype=np.float32)
        self.agents = list(agents)
        self.name = name

    def reset(self, env: PlatoonParallelEnv) -> None:
        if list(env.possible_agents) != self.agents:
            raise ValueError(f"policy trained for {self.agents}, env has "
                             f"{env.possible_agents}")

    def act(self, obs: Mapping[str, NDArray[np.float32]]) -> dict[str, NDArray[np.float32]]:
        import torch
        from ray.rllib.core.columns import Columns

        x = (np.stack([obs[a] for a in self.agents]) - self.loc) / self.scale
        with torch.no_grad():
            out = self.module.forward_inference(
                {Columns.OBS: torch.as_tensor(x, dtype=torch.float32)})
            dist = self.module.get_inference_action_dist_cls().from_logits(
                out[Columns.ACTION_DIST_INPUTS])
            a = dist.to_deterministic().sample().numpy()
        a = np.clip(a, -1.0, 1.0).astype(np.float32)
        return {ag: a[i].reshape(1) for i, ag in enumerate(self.agents)}


@dataclass
class TrainResult:
    """What :func:`train` returns: mean J_i (N,) on ``eval_seeds`` before / after
    training, one dict per iteration, the wall time (``ray.init`` and building the
    algorithm excluded), the cluster's resources and nodes as Ray saw them, and on how
    many nodes the remote env runners ran."""

    config: RLlibPPOConfig
    pi_untrained: NDArray[np.float64]
    pi_trained: NDArray[np.float64]
    history: list[dict[str, Any]]
    wall_time: float
    build_time: float
    env_steps: int
    resources: dict[str, float]
    nodes: int
    env_runner_nodes: int
    policy: RLlibPolicy

    def to_json(self) -> dict[str, Any]:
        return {
            "config": {k: (list(v) if isinstance(v, (tuple, range)) else v)
                       for k, v in dataclasses.asdict(self.config).items()},
            "pi_untrained": self.pi_untrained.tolist(),
            "pi_trained": self.pi_trained.tolist(),
            "mean_pi_untrained": float(self.pi_untrained.mean()),
            "mean_pi_trained": float(self.pi_trained.mean()),
            "wall_time_s": self.wall_time, "build_time_s": self.build_time,
            "env_steps": self.env_steps, "resources": self.resources, "nodes": self.nodes,
            "env_runner_nodes": self.env_runner_nodes,
            "history": self.history, "versions": versions(),
        }


def versions() -> dict[str, str]:
    return package_versions("ray", "torch", "gymnasium", "pettingzoo")


def _get(d: Mapping[str, Any], *path: str) -> Any:
    """``d[path[0]][path[1]]...`` as a plain float / int (JSON), or None if absent."""
    for p in path:
        if not isinstance(d, Mapping) or p not in d:
            return None
        d = d[p]
    if isinstance(d, (np.integer, int)):
        return int(d)
    try:
        return float(d)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None


def train(rc: RLlibPPOConfig, out_dir: str | Path | None = None, log: Any = None,
          stop_ray: bool = False) -> TrainResult:
    """Train shared-policy PPO for ``rc.iterations`` ``algo.train()`` calls on the Ray
    of ``rc.address`` (or a local one). Writes ``result.json`` and the algorithm's
    checkpoint (``checkpoint/``) to ``out_dir`` if given; ``log`` gets one line per
    iteration. ``stop_ray`` shuts the driver's Ray connection down at the end."""
    import torch

    torch.set_num_threads(1)
    from platoon_env.frameworks.ray_eval import init_ray

    ray = init_ray(rc.address, rc.num_cpus)
    try:
        t0 = time.perf_counter()
        config = build_config(rc)
        algo = config.build_algo()
        build_time = time.perf_counter() - t0
        game = rc.game()
        env_cfg = config.env_config
        agents = [f"vehicle_{i}" for i in range(1, game.n_followers + 1)]
        policy = RLlibPolicy(algo.get_module(POLICY_ID), env_cfg["obs_loc"],
                             env_cfg["obs_scale"], agents)
        seeds = [int(s) for s in rc.eval_seeds]
        pi_untrained = evaluate_pi(policy, game, seeds).mean(axis=0)
        history: list[dict[str, Any]] = []
        t1 = time.perf_counter()
        steps = 0
        for it in range(1, rc.iterations + 1):
            res = algo.train()
            steps = int(_get(res, "num_env_steps_sampled_lifetime") or
                        _get(res, "env_runners", "num_env_steps_sampled_lifetime") or 0)
            row = {
                "iteration": it, "env_steps": steps,
                "seconds": round(time.perf_counter() - t1, 3),
                "episodes": _get(res, "env_runners", "num_episodes"),
                "train_J_mean": _get(res, "env_runners", "J_mean"),
                "episode_return_mean": _get(res, "env_runners", "episode_return_mean"),
            }
            history.append(row)
            if log is not None:
                log(json.dumps(row))
        wall = time.perf_counter() - t1
        policy.module = algo.get_module(POLICY_ID)
        pi_trained = evaluate_pi(policy, game, seeds).mean(axis=0)
        resources = {k: float(v) for k, v in ray.cluster_resources().items()
                     if not k.startswith("node:")}
        nodes = sum(1 for n in ray.nodes() if n.get("Alive"))
        runner_nodes = (len(set(algo.env_runner_group.foreach_env_runner(
            _node_of_runner, local_env_runner=False))) if rc.num_env_runners else 0)
        result = TrainResult(rc, pi_untrained, pi_trained, history, wall, build_time,
                             steps, resources, nodes, runner_nodes, policy)
        if out_dir is not None:
            out = Path(out_dir).absolute()
            out.mkdir(parents=True, exist_ok=True)
            algo.save_to_path(str(out / "checkpoint"))
            (out / "result.json").write_text(json.dumps(result.to_json(), indent=2))
        algo.stop()
        return result
    finally:
        if stop_ray:
            ray.shutdown()


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description="Shared-policy PPO with RLlib (Ray) on the platoon game "
                    "(docs/frameworks.md)")
    d = RLlibPPOConfig()
    p.add_argument("--address", default=None,
                   help="an existing Ray cluster, HOST:PORT (or 'auto'); default: a local Ray")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray")
    p.add_argument("--scenario", default=d.scenario)
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="scenario override, e.g. --set horizon=2.0 (JSON value)")
    for name in ("u_max", "lr", "gamma", "lambda_"):
        p.add_argument(f"--{name.rstrip('_').replace('_', '-')}", dest=name, type=float,
                       default=getattr(d, name))
    for name in ("iterations", "num_env_runners", "num_envs_per_env_runner",
                 "train_batch_size", "minibatch_size", "num_epochs", "seed"):
        p.add_argument(f"--{name.replace('_', '-')}", type=int, default=getattr(d, name))
    p.add_argument("--reward-mode", default=d.reward_mode)
    p.add_argument("--eval-seeds", type=int, default=len(d.eval_seeds),
                   help="number of held-out evaluation seeds, from 20000")
    p.add_argument("--out", default=None, help="directory for result.json and checkpoint/")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``scripts/train_rllib.py``: train, print one JSON line per iteration and the
    learned vs untrained PI."""
    args = _parser().parse_args(argv)
    overrides = {}
    for item in args.set:
        k, _, v = item.partition("=")
        try:
            overrides[k] = json.loads(v)
        except json.JSONDecodeError:
            overrides[k] = v
    fields = {f.name for f in dataclasses.fields(RLlibPPOConfig)}
    kw = {k: v for k, v in vars(args).items() if k in fields and k != "overrides"}
    kw["eval_seeds"] = tuple(range(20000, 20000 + args.eval_seeds))
    rc = RLlibPPOConfig(overrides=overrides, **kw)
    res = train(rc, args.out, log=print, stop_ray=True)
    print(f"{res.nodes} node(s), env runners on {res.env_runner_nodes}, resources "
          f"{res.resources}; {res.env_steps} env steps in "
          f"{res.wall_time:.1f} s (+ {res.build_time:.1f} s to build); mean J over "
          f"{len(rc.eval_seeds)} seeds: untrained {res.pi_untrained.mean():.4g} -> "
          f"trained {res.pi_trained.mean():.4g}")
    return 0
