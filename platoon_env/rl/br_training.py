"""A best-response environment: one chosen follower is learned, every other follower
runs a chosen baseline. A live check of a Nash claim by RL.

If the baseline is an exact Nash equilibrium of the game the env plays
(``nash_discrete``), no policy of the learned vehicle can lower its PI: RL must find no
meaningful improvement (the exact best-response gain is 0). Against a controller that
is *not* an equilibrium of the stated PI (the paper's Theorem 1 controller,
``paper_nash``, under the absolute effort term) the exact gain is positive, and
:mod:`platoon_env.analysis.nashconv` computes it; :func:`train_best_response` reports what PPO finds
next to it.

With predecessor-following, J_i depends only on vehicles 1..i, and vehicles 1..i-1 never
see vehicle i, so the learned vehicle faces exactly the input sequences the baseline's
predecessors realise (a closed-loop baseline behind it may react to it, which does not
enter J_i).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from platoon_env.analysis.nashconv import nash_conv
from platoon_env.analysis.rollout import Rollout, policy_name, policy_of, rollout
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.scenarios import make_config
from platoon_env.envs.parallel import PlatoonParallelEnv, agent_name
from platoon_env.rl.br_vec_env import BRSpec, feature_box, predecessor_effect

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


def _make_others(baseline: Any, config: PlatoonConfig) -> Any:
    return policy_of(baseline, config, "baseline")


class BestResponseEnv(gym.Env[F32, F32]):
    """Follower ``vehicle`` is the agent; every other follower runs ``baseline``.

    ## Action Space
    ``Box(-1, 1, (1,), float32)``: u_i = action_bound * a [m/s^2], or with a residual
    ``spec`` u_i = u_base + residual_scale * a (clipped to +-action_bound), u_base the
    baseline's own input for vehicle i (:class:`~platoon_env.rl.br_vec_env.BRSpec`).

    ## Observation Space
    ``Box((D + extras,), float32)``: vehicle i's observation in the ParallelEnv
    (:data:`platoon_env.core.sim.OBS_FIELDS`; D = 12, or 16 with an information topology,
    :func:`platoon_env.core.information.obs_fields`), plus u_base (``"baseline"``) and the effect of
    the predecessor's remaining baseline inputs P_i(k) (``"strategy"``, from a rollout of
    the baseline from the same initial state at every reset).

    ## Rewards
    Vehicle i's ParallelEnv reward in ``terminal`` mode (return = -J_i), plus, with
    ``shaping="lq"`` (default), the LQ cost-to-go potential difference of
    :mod:`platoon_env.rl.shaping` (return = -J_i - Phi_i(0); with ``"strategy"`` the
    potential uses the known P_i instead of the hold estimate, so it is the learner's
    exact optimal cost-to-go); ``shaping="env"`` uses the env's own ``shaped`` mode
    instead. ``info["pi"]`` is J_i so far.

    ## Starting State / Episode End
    As the ParallelEnv (``reset(seed=s)`` draws the same initial state as
    ``PlatoonParallelEnv.reset(seed=s)``); terminated at t = T.

    ## Arguments
    ``BestResponseEnv(config=None, scenario="paper_random", vehicle=1,
    baseline, spec=None, shaping="lq", **overrides)``; ``baseline`` (required) is a
    policy or a factory ``config -> policy`` (a name becomes one with
    :func:`platoon_env.zoo.as_factory`); ``spec`` defaults to a plain learner
    (``BRSpec(5.0, "plain", None)``), kept as ``learner_spec`` (``spec`` is Gymnasium's).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        config: PlatoonConfig | None = None,
        scenario: str = "paper_random",
        vehicle: int = 1,
        baseline: Any = None,
        spec: BRSpec | None = None,
        shaping: str = "lq",
        **overrides: Any,
    ) -> None:
        if config is None:
            config = make_config(scenario, **overrides)
        elif overrides:
            config = config.replace(**overrides)
        if shaping not in ("lq", "env", "none"):
            raise ValueError(f"shaping must be 'lq', 'env' or 'none', got {shaping!r}")
        if baseline is None:
            raise TypeError("baseline is required: the policy (or factory config -> policy) "
                            "the other followers run, e.g. "
                            "platoon_env.zoo.as_factory('nash_discrete')")
        n = config.n_followers
        if isinstance(vehicle, bool) or int(vehicle) != vehicle or not 1 <= vehicle <= n:
            raise ValueError(f"vehicle must be an integer in 1..{n}, got {vehicle!r}")
        self.vehicle = int(vehicle)
        self.shaping = shaping
        spec = spec if spec is not None else BRSpec(5.0, "plain", None)
        self.learner_spec = dataclasses.replace(
            spec, action_bound=float(min(spec.action_bound, config.u_max)),
            topology=config.topology)
        self.action_bound = self.learner_spec.action_bound
        mode = "shaped" if shaping == "env" else "terminal"
        self.config = config.replace(reward_mode=mode, action_scale="absolute")
        self.par = PlatoonParallelEnv(self.config)
        self.agent = agent_name(self.vehicle)
        self._baseline = baseline
        self.others = _make_others(baseline, self.config)
        self.baseline_name = str(getattr(self.others, "name", baseline))
        self.observation_space = feature_box(self.config, self.learner_spec)  # type: ignore[assignment]
        self.action_space = spaces.Box(  # type: ignore[assignment]
            np.full(1, -1.0, dtype=np.float32), np.full(1, 1.0, dtype=np.float32),
            dtype=np.float32,
        )
        self._potential: Any = None
        if shaping == "lq":
            from platoon_env.rl.shaping import LQPotential

            self._potential = LQPotential(self.config)
        self._idx = np.array([self.vehicle - 1])
        #: the ParallelEnv's latest observations (all agents)
        self.last_obs: dict[str, F32] = {}
        self._acts: dict[str, Any] = {}
        self._effect = np.zeros((self.config.n_steps + 1, 3))
        self._phi = 0.0

    @property
    def baseline_input(self) -> float:
        """u_base: the baseline's input for the learner at the current step [m/s^2]."""
        return float(np.asarray(self._acts[self.agent]).reshape(-1)[0])

    def _features(self) -> F32:
        o = self.last_obs[self.agent]
        k = min(int(self.par.sim_state.k[0]), self.config.n_steps)
        u_base = self.baseline_input if self._acts else 0.0
        return self.learner_spec.features(o[None], np.array([u_base]), self._effect[k][None])[0]

    def _phi_of(self, obs: F32) -> float:
        if self._potential is None:
            return 0.0
        effect = None
        if self.learner_spec.observation == "strategy":
            # the deviator knows the predecessor's strategy: Phi is its exact cost-to-go
            k = min(int(self.par.sim_state.k[0]), self.config.n_steps)
            effect = self._effect[k][None]
        return float(self._potential(obs[None], self._idx, effect)[0])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[F32, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is None and self.par.np_random is None:
            seed = int(self.np_random.integers(2**31))
        self.last_obs, infos = self.par.reset(seed=seed, options=options)
        self.others.reset(self.par)
        if self.learner_spec.observation == "strategy":
            ref = rollout(self.config, _make_others(self._baseline, self.config),
                          initial_state=self.par.sim_state.x[0].copy())
            self._effect = predecessor_effect(self.config, self.vehicle, ref.u[None])[0]
        self._acts = dict(self.others.act(self.last_obs))
        self._phi = self._phi_of(self.last_obs[self.agent])
        return self._features(), dict(infos[self.agent])

    def step(self, action: Any) -> tuple[F32, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (1,) or not np.isfinite(a[0]):
            raise ValueError(f"action must be one finite number, got {action!r}")
        if not self._acts:
            raise RuntimeError("step() called before reset()")
        acts = self._acts
        u_base = self.baseline_input
        u = float(self.learner_spec.inputs(a, np.array([u_base]))[0])
        acts[self.agent] = np.array([u], dtype=np.float64)
        self.last_obs, rew, term, trunc, infos = self.par.step(acts)
        o = self.last_obs[self.agent]
        done = bool(term[self.agent] or trunc[self.agent])
        phi = 0.0 if done else self._phi_of(o)
        reward = float(rew[self.agent]) + phi - self._phi
        self._phi = phi
        info = dict(infos[self.agent])
        info["baseline_u"] = u_base
        if not done:
            self._acts = dict(self.others.act(self.last_obs))
        feats = self._features()
        if done:
            self._acts = {}
        return feats, reward, bool(term[self.agent]), bool(trunc[self.agent]), info


class BRLearner:
    """A trained best-response learner: an SB3 model, its frozen observation
    normalisation and its :class:`~platoon_env.rl.br_vec_env.BRSpec`."""

    def __init__(self, model: Any, spec: BRSpec, obs_norm: Any = None, name: str = "ppo_br"
                 ) -> None:
        self.model = model
        self.spec = spec
        self.obs_norm = obs_norm
        self.name = name

    def inputs(self, features: NDArray[Any], u_base: NDArray[Any]) -> F64:
        """Inputs (M,) [m/s^2] for features (M, obs_dim) and the baseline's inputs (M,)."""
        o = np.asarray(features, dtype=np.float32).reshape(-1, self.spec.obs_dim)
        if self.obs_norm is not None:
            o = self.obs_norm(o)
        a, _ = self.model.predict(o.astype(np.float32), deterministic=True)
        return self.spec.inputs(np.asarray(a).reshape(-1), u_base)

    def save(self, path: str | os.PathLike[str], extra: Mapping[str, Any] | None = None
             ) -> Path:
        """``<stem>.zip`` (SB3) + ``<stem>.json`` (spec, observation statistics, extra)."""
        p = Path(path).with_suffix(".zip")
        p.parent.mkdir(parents=True, exist_ok=True)
        self.model.save(p)
        meta = {**dict(extra or {}), "br_spec": self.spec.to_dict(), "name": self.name,
                "obs_norm": None if self.obs_norm is None else self.obs_norm.to_dict()}
        p.with_suffix(".json").write_text(json.dumps(meta, indent=1, default=float))
        return p


class BRJointPolicy:
    """The baseline for every follower except ``vehicle``, which ``learner`` drives
    (anything with ``inputs(features, u_base)``, e.g. :class:`BRLearner`): a joint
    :class:`~platoon_env.analysis.rollout.Policy` for :func:`platoon_env.analysis.rollout.rollout`.

    ``effect`` (K+1, 3): the predecessor effect P_i(k) of this episode (a
    ``"strategy"`` learner needs it; :func:`evaluate_best_response` takes it from the
    baseline's own rollout of the same seed)."""

    def __init__(self, others: Any, learner: Any, vehicle: int,
                 effect: F64 | None = None) -> None:
        self.others = others
        self.learner = learner
        self.vehicle = int(vehicle)
        self.agent = agent_name(vehicle)
        self.effect = effect
        self.name = f"{getattr(others, 'name', 'baseline')}+rl_vehicle_{vehicle}"
        self._scale = 1.0
        self._k = 0

    def reset(self, env: PlatoonParallelEnv) -> None:
        self.others.reset(env)
        self._scale = env.config.u_max if env.config.action_scale == "normalized" else 1.0
        self._k = 0

    def act(self, obs: Mapping[str, F32]) -> dict[str, Any]:
        acts = dict(self.others.act(obs))
        u_base = float(np.asarray(acts[self.agent]).reshape(-1)[0]) * self._scale
        spec = getattr(self.learner, "spec", None)
        eff = np.zeros(3) if self.effect is None else self.effect[self._k]
        feats = (spec.features(obs[self.agent][None], np.array([u_base]), eff[None])
                 if spec is not None else obs[self.agent][None])
        u = float(self.learner.inputs(feats, np.array([u_base]))[0])
        acts[self.agent] = np.array([u / self._scale], dtype=np.float32)
        self._k += 1
        return acts


# ---------------------------------------------------------------------- training
@dataclass
class BRConfig:
    """Settings of a best-response run (PPO on
    :class:`~platoon_env.rl.br_vec_env.BestResponseVecEnv`).

    The learner (``observation``, ``residual_scale``, ``action_bound``) is a
    :class:`~platoon_env.rl.br_vec_env.BRSpec`: by default it starts at the baseline's own
    action and learns a correction of at most 0.5 m/s^2, seeing its 12 floats, u_base and
    the predecessor effect of the baseline's strategy.
    """

    scenario: str = "paper_random"
    scenario_overrides: dict[str, Any] = field(default_factory=dict)
    vehicle: int = 4
    baseline: str = "paper_nash"
    total_timesteps: int = 1_000_000
    seed: int = 0
    n_envs: int = 64
    action_bound: float = 3.0
    observation: str = "strategy"
    residual_scale: float | None = 0.5
    shaping: str = "lq"
    hyperparams: dict[str, Any] = field(default_factory=lambda: {
        "n_steps": 100, "batch_size": 1600, "n_epochs": 10, "gamma": 0.99,
        "gae_lambda": 0.95, "learning_rate": 3e-4, "clip_range": 0.2, "ent_coef": 0.0,
        "max_grad_norm": 0.5,
    })
    policy_kwargs: dict[str, Any] = field(default_factory=lambda: {
        "net_arch": [64, 64], "log_std_init": -2.0, "activation_fn": "tanh",
    })
    eval_seeds: Sequence[int] = tuple(range(10_000, 10_100))
    torch_threads: int = 1
    #: initial states of the batched training env, seeds 100000 + 10000 seed + j
    pool_size: int = 2048

    def __post_init__(self) -> None:
        self.spec()  # validates the learner's settings
        if int(self.total_timesteps) < 1:
            raise ValueError(f"total_timesteps must be >= 1, got {self.total_timesteps!r}")
        if int(self.n_envs) < 1 or int(self.pool_size) < 1:
            raise ValueError("n_envs and pool_size must be >= 1")
        self.eval_seeds = [int(s) for s in self.eval_seeds]
        if not self.eval_seeds:
            raise ValueError("eval_seeds must not be empty")

    def spec(self) -> BRSpec:
        return BRSpec(float(self.action_bound), self.observation,
                      None if self.residual_scale is None else float(self.residual_scale))

    def pool_seeds(self) -> list[int]:
        return [100_000 + 10_000 * self.seed + j for j in range(self.pool_size)]

    def scenario_config(self) -> PlatoonConfig:
        return make_config(self.scenario, **self.scenario_overrides)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["eval_seeds"] = list(self.eval_seeds)
        return d


def evaluate_best_response(
    config: PlatoonConfig, baseline: Any, learner: Any, vehicle: int, seeds: Sequence[int]
) -> dict[str, Any]:
    """J_i of the baseline, of the learned deviation and of the exact best response,
    per seed and as means over ``seeds``; gains are J_i(baseline) - J_i(...).

    The baseline and its exact best response come from
    :func:`platoon_env.analysis.nashconv.nash_conv` (its rollouts also give the predecessor
    effect a ``"strategy"`` learner sees); the learned deviation is rolled out with
    :func:`platoon_env.analysis.rollout.rollout`. ``noise`` is the standard error of the
    mean learned gain over the seeds."""
    seeds = [int(s) for s in seeds]
    others = _make_others(baseline, config)
    nc = nash_conv(config, others, seeds=seeds, keep_rollouts=True)
    i = vehicle - 1
    j_base = np.asarray(nc.pi_policy)[:, i]
    j_br = np.asarray(nc.pi_br)[:, i]
    j_rl = np.empty(len(seeds))
    for m, (s, ref) in enumerate(zip(seeds, nc.rollouts, strict=True)):
        effect = predecessor_effect(config, vehicle, _inputs_of(ref)[None])[0]
        joint = BRJointPolicy(_make_others(baseline, config), learner, vehicle, effect)
        j_rl[m] = rollout(config, joint, s).pi[i]
    exact_gain = float((j_base - j_br).mean())
    gains = j_base - j_rl
    rl_gain = float(gains.mean())
    return {
        "vehicle": vehicle,
        "baseline": policy_name(baseline, policy_name(others)),
        "seeds": len(seeds),
        "J_baseline": float(j_base.mean()),
        "J_rl": float(j_rl.mean()),
        "J_exact_best_response": float(j_br.mean()),
        "rl_gain": rl_gain,
        "rl_gain_noise": float(gains.std(ddof=1) / np.sqrt(len(seeds))) if len(seeds) > 1
        else float("nan"),
        "exact_gain": exact_gain,
        "rl_gain_fraction": rl_gain / exact_gain if exact_gain > 1e-12 else float("nan"),
        "rl_improved_share": float(np.mean(j_rl < j_base)),
        "method": str(nc.method),
        "per_seed": {"J_baseline": j_base.tolist(), "J_rl": j_rl.tolist(),
                     "J_exact_best_response": j_br.tolist()},
    }


def _inputs_of(r: Rollout) -> F64:
    return np.asarray(r.u, dtype=float)


def train_best_response(
    bc: BRConfig,
    out_dir: str | os.PathLike[str] | None = None,
    *,
    baseline: Any,
    progress_bar: bool = False,
    verbose: bool = True,
) -> dict[str, Any]:
    """Train PPO for vehicle ``bc.vehicle`` against ``baseline``, the policy or factory that
    ``bc.baseline`` names (``platoon_env.zoo.as_factory(bc.baseline)``), and compare its
    gain with the exact best-response gain on ``bc.eval_seeds``. Returns (and writes to
    ``<out_dir>/br_<baseline>_vehicle_<i>.result.json``) the numbers of
    :func:`evaluate_best_response` plus the training time."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.utils import LinearSchedule
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from platoon_env.rl.br_vec_env import BestResponseVecEnv
    from platoon_env.rl.sb3_policy import ObsNormalizer
    from platoon_env.rl.training import activation_class, quiet_logger

    torch.set_num_threads(int(bc.torch_threads))
    cfg = bc.scenario_config()
    t0 = time.perf_counter()
    c0 = time.process_time()
    base = BestResponseVecEnv(cfg, bc.vehicle, baseline, bc.n_envs, bc.pool_seeds(),
                              bc.spec(), shaping="lq" if bc.shaping == "lq" else "none")
    pool_seconds = time.perf_counter() - t0
    gamma = float(bc.hyperparams.get("gamma", 0.99))
    venv = VecNormalize(VecMonitor(base, info_keywords=("pi",)), gamma=gamma)
    hp = dict(bc.hyperparams)
    lr = float(hp.pop("learning_rate", 3e-4))
    pk = dict(bc.policy_kwargs)
    pk["activation_fn"] = activation_class(pk.get("activation_fn", "tanh"))
    model = quiet_logger(PPO("MlpPolicy", venv, learning_rate=LinearSchedule(lr, 0.0, 1.0),
                             policy_kwargs=pk, seed=bc.seed, device="cpu", verbose=0, **hp))
    t1 = time.perf_counter()
    model.learn(bc.total_timesteps, progress_bar=progress_bar)
    seconds = time.perf_counter() - t1
    learner = BRLearner(model, base.learner_spec, ObsNormalizer.from_vec_normalize(venv),
                        name=f"ppo_br_vehicle_{bc.vehicle}")
    t2 = time.perf_counter()
    res = evaluate_best_response(cfg, baseline, learner, bc.vehicle, bc.eval_seeds)
    res.update({"train_seconds": seconds, "pool_seconds": pool_seconds,
                "eval_seconds": time.perf_counter() - t2,
                "wall_seconds": time.perf_counter() - t0,
                "cpu_seconds": time.process_time() - c0,
                "timesteps": bc.total_timesteps,
                "steps_per_second": bc.total_timesteps / seconds, "config": bc.to_dict()})
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        stem = out / f"br_{bc.baseline}_vehicle_{bc.vehicle}"
        learner.save(stem, extra={"br_config": bc.to_dict()})
        stem.with_suffix(".result.json").write_text(json.dumps(res, indent=1))
    if verbose:
        print(format_br_result(res), flush=True)
    return res


def format_br_result(res: Mapping[str, Any]) -> str:
    """One line: the learned gain next to the exact one."""
    frac = res["rl_gain_fraction"]
    share = "" if not np.isfinite(frac) else f" = {100 * frac:.0f} % of the exact gain"
    return (f"best response of vehicle {res['vehicle']} to {res['baseline']} on "
            f"{res['seeds']} seeds: J_i baseline {res['J_baseline']:.4f}, learned "
            f"{res['J_rl']:.4f}, exact BR {res['J_exact_best_response']:.4f}; gain learned "
            f"{res['rl_gain']:+.4f} +- {res['rl_gain_noise']:.4f} (s.e.) vs exact "
            f"{res['exact_gain']:+.4f}{share} ({res['train_seconds']:.0f} s training, "
            f"{res['wall_seconds']:.0f} s wall in all)")
