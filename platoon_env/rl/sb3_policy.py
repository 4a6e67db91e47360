"""A trained SB3 model as a joint policy with the baselines' interface.

One shared actor drives every follower: each vehicle's observation (12 floats,
:data:`platoon_env.core.sim.OBS_FIELDS`; 16 for an agent trained under an information
topology; plus the V2V message for a ``"v2v"`` agent: :mod:`platoon_env.rl.agent_spec`) goes
through the observation normalisation the model was trained with (VecNormalize's
running mean and variance, frozen); the actor's deterministic action a in [-1, 1] is
clipped and becomes the physical input u = action_bound * a (plain agent) or
u = law(obs) + residual_scale * a (residual agent, :mod:`platoon_env.rl.agent_spec`), sent in
whatever action convention the env uses. So the wrapper works in a plain PettingZoo
loop, in :func:`platoon_env.analysis.evaluation.evaluate`, and in
:mod:`platoon_env.analysis.nashconv`.

A saved agent is a *bundle*: ``<stem>.zip`` (the SB3 model) and ``<stem>.json`` beside
it (algorithm, action bound, ``agent``: the :class:`~platoon_env.rl.agent_spec.AgentSpec`,
``obs_norm``: the frozen observation statistics, the scenario's full config, the
training config and the command that produced it). Format 2 added ``agent``; a
format-1 bundle (no ``agent``) is a plain agent.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from platoon_env.core.config import PlatoonConfig
from platoon_env.envs.parallel import PlatoonParallelEnv, agent_name

F64 = NDArray[np.float64]
BUNDLE_VERSION = 2
ASSETS = Path(__file__).resolve().parent.parent / "assets"
SHIPPED_STEM = "ppo_paper_random"


def shipped_model_path() -> Path:
    """Path of the PPO agent shipped with the package (``platoon_env/assets``)."""
    return ASSETS / f"{SHIPPED_STEM}.zip"


def sidecar_path(model_path: str | os.PathLike[str]) -> Path:
    """``<stem>.json`` next to ``<stem>.zip``."""
    p = Path(model_path)
    return p.with_suffix(".json") if p.suffix == ".zip" else p.with_name(p.name + ".json")


class ObsNormalizer:
    """Frozen VecNormalize observation statistics: clip((o - mean) / sqrt(var + eps))."""

    def __init__(self, mean: Any, var: Any, clip: float = 10.0, epsilon: float = 1e-8) -> None:
        self.mean = np.asarray(mean, dtype=np.float64)
        self.var = np.asarray(var, dtype=np.float64)
        self.clip = float(clip)
        self.epsilon = float(epsilon)

    def __call__(self, obs: NDArray[Any]) -> NDArray[np.float32]:
        z = (np.asarray(obs, dtype=np.float64) - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(z, -self.clip, self.clip).astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.tolist(), "var": self.var.tolist(), "clip": self.clip,
                "epsilon": self.epsilon}

    @classmethod
    def from_vec_normalize(cls, vn: Any) -> ObsNormalizer:
        return cls(vn.obs_rms.mean, vn.obs_rms.var, vn.clip_obs, vn.epsilon)


class SB3Policy:
    """A shared SB3 actor for all followers (module docstring).

    Args:
        model: an SB3 model with ``predict`` (PPO, SAC, TD3, ...).
        action_bound: the actuator bound [m/s^2] (``agent.action_bound``).
        obs_norm: the frozen observation normalisation (``None``: raw observations).
        config: the scenario, used when reset from observations instead of an env.
        name: label in tables.
        deterministic: use the actor's mean action (default) or sample.
        meta: the bundle's JSON (kept and saved again).
        agent: observation and action convention (:class:`~platoon_env.rl.agent_spec.AgentSpec`;
            default: a plain agent, u = action_bound * a, 12-float observations).
    """

    def __init__(
        self,
        model: Any,
        action_bound: float,
        obs_norm: ObsNormalizer | None = None,
        config: PlatoonConfig | None = None,
        name: str = "ppo",
        deterministic: bool = True,
        meta: Mapping[str, Any] | None = None,
        agent: Any = None,
    ) -> None:
        from platoon_env.rl.agent_spec import AgentSpec

        self.model = model
        self.agent: AgentSpec = agent if agent is not None else AgentSpec(float(action_bound))
        self.action_bound = float(self.agent.action_bound)
        self.obs_norm = obs_norm
        self.config = config
        self.name = name
        self.deterministic = deterministic
        self.meta = dict(meta or {})
        self._agents: list[str] = []
        self._env_scale = 1.0
        self._io: dict[PlatoonConfig, Any] = {}
        if config is not None:
            self._set_convention(config)

    def _set_convention(self, config: PlatoonConfig) -> None:
        self.config = config
        self._agents = [agent_name(i) for i in range(1, config.n_followers + 1)]
        self._env_scale = config.u_max if config.action_scale == "normalized" else 1.0

    def io(self, config: PlatoonConfig | None = None) -> Any:
        """The :class:`~platoon_env.rl.agent_spec.AgentIO` for ``config`` (default: the
        config the policy was last reset on), cached per config."""
        from platoon_env.rl.agent_spec import AgentIO

        cfg = config if config is not None else self.config
        if cfg is None:
            raise RuntimeError("no config: pass one, or reset the policy on an env first")
        io = self._io.get(cfg)
        if io is None:
            if len(self._io) > 16:
                self._io.clear()
            io = self._io[cfg] = AgentIO(self.agent, cfg)
        return io

    # ------------------------------------------------------------------ interface
    def reset(self, env_or_obs: Any, infos: Any = None) -> None:
        """``reset(env)`` (after ``env.reset()``) or ``reset(obs, infos)``: the policy
        has no memory; this only learns the env's agents and action convention."""
        if isinstance(env_or_obs, PlatoonParallelEnv):
            self._set_convention(env_or_obs.config)
            self._agents = list(env_or_obs.possible_agents)
        elif isinstance(env_or_obs, Mapping):
            if self.config is not None:
                self._set_convention(self.config)
            self._agents = sorted(env_or_obs, key=lambda a: int(str(a).rsplit("_", 1)[-1]))
        else:
            raise TypeError(
                "reset expects a PlatoonParallelEnv or an observations dict, got "
                f"{type(env_or_obs).__name__}"
            )

    def actions(self, features: NDArray[Any]) -> F64:
        """The actor's actions a in [-1, 1], (M,), for agent features (M, obs_dim)."""
        o = np.asarray(features).reshape(-1, self.agent.obs_dim)
        if self.obs_norm is not None:
            o = self.obs_norm(o)
        a, _ = self.model.predict(o.astype(np.float32), deterministic=self.deterministic)
        return np.clip(np.asarray(a, dtype=np.float64).reshape(-1), -1.0, 1.0)

    def inputs_batch(self, obs: NDArray[Any], config: PlatoonConfig | None = None) -> F64:
        """Physical inputs u (B, N) [m/s^2] for env observations (B, N, D) of
        ``config`` (default: the policy's): :func:`platoon_env.analysis.rollout.rollout_batch`
        takes ``functools.partial(policy.inputs_batch, config=cfg)``."""
        io = self.io(config)
        o = np.asarray(obs)
        a = self.actions(io.features(o)).reshape((*o.shape[:-1], io.spec.action_dim))
        return np.asarray(io.inputs(o, a[..., 0] if io.spec.action_dim == 1 else a),
                          dtype=np.float64)

    def inputs(self, obs: NDArray[Any]) -> F64:
        """Physical inputs u (M,) [m/s^2] for raw observations (M, D) of any vehicles
        (plain agents only: a residual or V2V agent needs :meth:`inputs_batch`); the
        fields the agent reads (:meth:`~platoon_env.rl.agent_spec.AgentSpec.read`)."""
        if self.agent.needs_platoon:
            raise ValueError(
                "this agent needs the whole platoon's observations: use inputs_batch "
                "(obs (B, N, D))")
        o = np.asarray(obs)
        o = self.agent.read(o.reshape(-1, o.shape[-1] if o.ndim else 1))
        return self.action_bound * self.actions(o)

    def act(self, obs: Mapping[str, NDArray[np.float32]]) -> dict[str, NDArray[np.float32]]:
        """Observations dict -> actions dict in the env's convention."""
        if not self._agents:
            self.reset(obs)
        u = self.inputs_batch(np.stack([obs[a] for a in self._agents])[None])[0]
        a = u / self._env_scale
        return {agent: np.array([a[i]], dtype=np.float32) for i, agent in enumerate(self._agents)}

    __call__ = act

    # ------------------------------------------------------------------ saving
    def save(self, path: str | os.PathLike[str], extra: Mapping[str, Any] | None = None) -> Path:
        """Write the bundle ``<path>.zip`` + ``<path>.json``; returns the zip's path."""
        p = Path(path)
        if p.suffix != ".zip":
            p = p.with_name(p.name + ".zip")
        p.parent.mkdir(parents=True, exist_ok=True)
        self.model.save(p)
        meta = dict(self.meta)
        meta.update(extra or {})
        meta.update({
            "format_version": BUNDLE_VERSION,
            "algo": type(self.model).__name__,
            "action_bound": self.action_bound,
            "agent": self.agent.to_dict(),
            "obs_norm": None if self.obs_norm is None else self.obs_norm.to_dict(),
            "name": self.name,
        })
        sidecar_path(p).write_text(json.dumps(meta, indent=1, default=_json_default))
        return p


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def algo_class(name: str) -> Any:
    """The SB3 algorithm class for ``"ppo"``, ``"sac"``, ``"td3"`` (any case)."""
    import stable_baselines3 as sb3

    classes = {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}
    try:
        return classes[name.lower()]
    except KeyError:
        raise ValueError(f"unknown algorithm {name!r}; known: {sorted(classes)}") from None


def _zero(_: float) -> float:
    return 0.0


def read_bundle_meta(path: str | os.PathLike[str]) -> dict[str, Any]:
    side = sidecar_path(path)
    if not side.exists():
        raise FileNotFoundError(
            f"{side} not found: a saved agent is <stem>.zip plus <stem>.json (its action "
            "bound and observation statistics)"
        )
    meta: dict[str, Any] = json.loads(side.read_text())
    return meta


def load_policy(
    path: str | os.PathLike[str] | None = None,
    config: PlatoonConfig | None = None,
    name: str | None = None,
    deterministic: bool = True,
) -> SB3Policy:
    """Load a saved agent (``<stem>.zip`` + ``<stem>.json``) as an :class:`SB3Policy`.

    ``path=None`` loads the shipped agent (:func:`shipped_model_path`). ``config`` is
    only used when the policy is reset from observations instead of an env.
    """
    p = shipped_model_path() if path is None else Path(path)
    if p.suffix != ".zip":
        p = p.with_name(p.name + ".zip")
    if not p.exists():
        raise FileNotFoundError(f"no saved model at {p}")
    meta = read_bundle_meta(p)
    cls = algo_class(meta["algo"])
    # inference only: replace the pickled schedules (they may name classes of another
    # version of this package)
    model = cls.load(p, device="cpu", custom_objects={
        "learning_rate": 0.0, "lr_schedule": _zero, "clip_range": _zero,
    })
    norm = meta.get("obs_norm")
    obs_norm = None if norm is None else ObsNormalizer(
        norm["mean"], norm["var"], norm.get("clip", 10.0), norm.get("epsilon", 1e-8)
    )
    label = name or meta.get("name") or p.stem
    from platoon_env.rl.agent_spec import AgentSpec

    spec = meta.get("agent")
    agent = (AgentSpec.from_dict(spec) if spec is not None
             else AgentSpec(float(meta["action_bound"])))
    return SB3Policy(model, agent.action_bound, obs_norm, config=config, name=label,
                     deterministic=deterministic, meta=meta, agent=agent)
