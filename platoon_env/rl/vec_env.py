"""The SB3 ``VecEnv`` of B platoons with one sub-env per follower (parameter sharing):
:class:`PlatoonSB3VecEnv`, an adapter on :class:`platoon_env.envs.batch.PlatoonBatch`.

``num_envs`` = B * N; sub-env j is follower ``j % N + 1`` of platoon ``j // N``, with the
per-follower observation (D,) (D = 12, or 16 under an information topology:
:func:`platoon_env.core.information.obs_fields`) and action (1,) of
:class:`platoon_env.envs.parallel.PlatoonParallelEnv`, so one shared policy drives every vehicle.
Same-step autoreset, as SB3 expects (``AutoresetMode.SAME_STEP`` of
:meth:`platoon_env.envs.batch.PlatoonBatch.autoreset_step`): when a platoon's episode ends,
each of its vehicles reports ``done=True`` with ``info["terminal_observation"]`` (its
last observation) and ``info["TimeLimit.truncated"]``, and the returned observation is
the first one of the next episode.

``TimeLimit.truncated`` is False at t = T: the horizon is part of the game (the terminal
cost is paid at T, time to go is observed), so the state at T is terminal and SB3 must
not bootstrap from V(s_T), which it does exactly for infos with
``TimeLimit.truncated=True`` (``OnPolicyAlgorithm.collect_rollouts``; off-policy
replay buffers likewise).

Examples:
    >>> from platoon_env.rl.vec_env import PlatoonSB3VecEnv
    >>> venv = PlatoonSB3VecEnv(num_platoons=256)   # 1024 SB3 sub-envs
    >>> # PPO("MlpPolicy", VecMonitor(venv), seed=0).learn(100_000)
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Mapping, Sequence
from copy import deepcopy
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvStepReturn

from platoon_env.core import information, sim
from platoon_env.core.config import PlatoonConfig
from platoon_env.envs.batch import PlatoonBatch, check_seed
from platoon_env.envs.spaces import ActionMap, action_space, adapter_config, observation_space
from platoon_env.rl.agent_spec import AgentIO, AgentSpec, feature_space

__all__ = ["Indices", "PlatoonSB3VecEnv", "VecAgent", "sb3_vec_env"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
#: Sub-env indices as SB3 passes them: all (None), one, or several.
Indices = None | int | Iterable[int]


class PlatoonSB3VecEnv(VecEnv):
    """Every follower of B platoons as one SB3 sub-env (parameter sharing).

    ``num_envs`` = B * N; sub-env j is follower ``j % N + 1`` of platoon ``j // N``.
    Observation ``Box((D,), float32)`` (D = :attr:`obs_dim`, 12 or 16 with a topology):
    the smallest Box holding every follower's ParallelEnv observation space
    (``platoon_env.envs.spaces.observation_space(config)``);
    action ``Box((1,), float32)`` (in [-1, 1] by default, as CentralizedPlatoonEnv).
    Rewards (B * N,) float64 are the core's per-vehicle
    rewards, so each vehicle's undiscounted return is -J_i (terminal reward mode).

    Episode ends: all of a platoon's vehicles end together, at T or on a collision with
    ``terminate_on_collision`` (both terminations); their infos carry
    ``terminal_observation``, ``TimeLimit.truncated`` (= truncated and not terminated,
    so False for both: SB3 does not bootstrap), and the episode's PI components ``pi``,
    ``effort``, ``terminal``, ``collision_cost``, ``penalty``, ``shaping_offset``,
    ``min_gap``, ``collided`` (so ``VecMonitor(venv, info_keywords=("pi",))`` logs
    J_i). Other infos are empty dicts. ``reset_infos[j]`` holds ``platoon``,
    ``vehicle`` and ``shaping_offset``.

    Imperfect information (``config.imperfect_information``): every info, per-step,
    end-of-episode and ``reset_infos[j]``, also holds the ParallelEnv's information keys
    (:data:`platoon_env.core.information.INFO_KEYS`: ``sensor_noise``, ``v2v_received``,
    ``v2v_age``, ``v2v_lost``, ``v2v_lost_total``) of its vehicle, with the values of
    the ParallelEnv seeded s + b: at an episode end those of its last step, in
    ``reset_infos`` those of the next episode's start. With perfect information the
    infos are as above (no such keys).

    Seeding: ``seed(s)`` sets ``_seeds[j] = s + j // N``, so platoon b uses
    s + b at the next ``reset()`` (what ``PPO(seed=s)`` calls), as in
    :class:`platoon_env.envs.vector.PlatoonVectorEnv`. ``set_options({"initial_state": x0})``
    sets the next reset's initial state (per platoon, read from its vehicles' entries,
    which must agree), checked when it is set.

    Refused calls leave the env as it was: ``set_options`` with a bad option raises and
    keeps the options set before; ``step_async`` checks the actions (shape
    ``(num_envs, 1)``, real and finite entries; ``ValueError`` naming the agent and
    platoon) and queues nothing when it refuses them.

    ``get_attr`` returns the vector env's attribute once per requested index (the
    sub-envs share one simulator); ``set_attr`` and ``env_method`` act on the vector
    env as a whole and so accept only all indices, except read-only methods, which
    may be called with any; ``env_is_wrapped`` is False for every sub-env.

    Arguments: ``PlatoonSB3VecEnv(num_platoons=1, config=None,
    scenario="paper_random", **overrides)``.
    """

    def __init__(
        self,
        num_platoons: int = 1,
        config: PlatoonConfig | None = None,
        scenario: str = "paper_random",
        **overrides: Any,
    ) -> None:
        config = adapter_config(config, scenario, overrides)
        self.config = config
        self.render_mode: str | None = None
        self.batch = PlatoonBatch(config, num_platoons)
        self.num_platoons = self.batch.num_platoons
        self.n_followers = config.n_followers
        #: D, the width of a follower's observation (information.obs_dim(config))
        self.obs_dim = information.obs_dim(config)
        self.action_map = ActionMap.of(config)
        self._pending: F64 | None = None  # (B, N) inputs queued by step_async
        self._next_x0: F64 | None = None  # (B, N+1, 3) starts queued by set_options
        super().__init__(
            self.num_platoons * self.n_followers,
            observation_space(config),
            action_space(config),
        )

    # -------------------------------------------------------------- seeding
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seeds of the next :meth:`reset`: ``seed`` s gives platoon b s + b; ``None``
        fresh entropy. ``seed`` is checked as ``gymnasium.utils.seeding.np_random`` checks
        one (``None`` or an int >= 0; else ``TypeError``/``ValueError`` naming it), and a
        refused call leaves the seeds set before as they were."""
        seed = check_seed(seed)
        if seed is None:
            # fresh entropy; unlike VecEnv.seed, leave numpy's global RNG alone
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        n = self.n_followers
        self._seeds = [int(seed) + j // n for j in range(self.num_envs)]
        return self._seeds

    # -------------------------------------------------------------- API
    def reset(self) -> F32:
        n, B = self.n_followers, self.num_platoons
        seeds = self._seeds[::n]
        rows = np.arange(B)
        self.batch.seed(None if all(s is None for s in seeds) else seeds, rows)
        unknown = {k for o in self._options for k in o} - {"initial_state"}
        if unknown:
            warnings.warn(
                f"ignoring unknown reset options {sorted(unknown)}; known: "
                "['initial_state']",
                stacklevel=2,
            )
        self.batch.reset(rows, self._next_x0)  # checked by set_options (None: drawn)
        self._reset_seeds()
        self._reset_options()
        self._set_reset_infos(rows)
        return self.batch.observe().reshape(self.num_envs, self.obs_dim)

    def set_options(self, options: list[dict[str, Any]] | dict[str, Any] | None = None) -> None:
        """Options of the next :meth:`reset`: one dict for every sub-env, or a list of one
        per sub-env. ``initial_state`` ((N+1, 3); a platoon reads it from its vehicles'
        entries, which must agree; every platoon or none) is checked here, as
        ``PlatoonConfig.initial_state`` is, so that a refused call (``ValueError`` or
        ``TypeError``) leaves the options set before, and every later ``reset()``, as
        they were. ``None`` values are the same as leaving the key out."""
        if options is None:
            options = {}
        if isinstance(options, Mapping):
            per: list[Any] = [options] * self.num_envs
        elif isinstance(options, Sequence) and not isinstance(options, (str, bytes)):
            per = list(options)
        else:
            raise TypeError(f"options must be a dict or a list of dicts, got {options!r:.80}")
        if len(per) != self.num_envs:
            raise ValueError(
                f"options must be a dict or a list of num_envs={self.num_envs} dicts, got "
                f"{len(per)}"
            )
        for j, o in enumerate(per):
            if not isinstance(o, Mapping):
                raise TypeError(f"options[{j}] must be a dict, got {o!r:.80}")
        x0 = self._platoon_starts(per)
        self._options = deepcopy([dict(o) for o in per])
        self._next_x0 = x0

    def _platoon_starts(self, per: list[Mapping[str, Any]]) -> F64 | None:
        """The checked (B, N+1, 3) starts of ``set_options`` entries, or None."""
        n, B = self.n_followers, self.num_platoons
        firsts: list[Any] = []
        for b in range(B):
            first = per[b * n].get("initial_state")
            for i in range(1, n):
                x = per[b * n + i].get("initial_state")
                if x is not None and x is not first and not _same_start(x, first):
                    raise ValueError(
                        f"options[{b * n + i}]['initial_state'] (platoon {b}, vehicle "
                        f"{i + 1}) differs from options[{b * n}]'s, its platoon's first "
                        "vehicle: a platoon has one initial state"
                    )
            firsts.append(first)
        if all(x is None for x in firsts):
            return None
        if any(x is None for x in firsts):
            raise ValueError("set initial_state for every platoon or for none")
        if all(x is firsts[0] for x in firsts):  # one start for all: checked once
            return self.batch.check_initial_states(firsts[0], B)
        return self.batch.check_initial_states(firsts, B)

    def _reset_options(self) -> None:
        super()._reset_options()
        self._next_x0 = None

    def step_async(self, actions: NDArray[Any]) -> None:
        """Queue actions ``(num_envs, 1)``, checked here (shape, real entries, finite;
        else ``ValueError`` naming the agent and platoon): a refused call queues nothing
        and leaves what was queued before."""
        if self.batch.state is None:
            raise RuntimeError("step_async() called before reset()")
        a = self.action_map.array(actions, (self.num_envs, 1),
                                  f" ({self.num_envs} entries, one per sub-env)")
        u, _ = self.action_map.inputs(a.reshape(self.num_platoons, self.n_followers))
        self._pending = u

    def step_wait(self) -> VecEnvStepReturn:
        u, self._pending = self._pending, None  # consumed, whatever happens next
        if u is None:
            raise RuntimeError("step_wait() called without step_async()")
        if self.batch.state is None:
            raise RuntimeError("step() called before reset()")
        t = self.batch.autoreset_step(u, AutoresetMode.SAME_STEP)
        n = self.n_followers
        reward = t.reward.reshape(-1)  # (B * N,)
        dones = np.repeat(t.terminated | t.truncated, n)  # (B * N,)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if t.reset_rows.size:
            assert t.final_state is not None and t.final_obs is not None
            self._fill_terminal_infos(infos, t.reset_rows, t.final_obs, t.final_state,
                                      t.terminated, t.truncated)
            self._set_reset_infos(t.reset_rows)
        # imperfect information: what each vehicle measured, received and lost (the
        # platoons that ended report their episode's last step)
        columns = self.batch.info_columns()
        if columns:
            for key, v in columns.items():
                if t.final_info is not None:
                    v[t.reset_rows] = t.final_info[key]
                flat = v.reshape(self.num_envs, *v.shape[2:])
                for j, info in enumerate(infos):
                    info[key] = flat[j]
        return t.obs.reshape(self.num_envs, self.obs_dim), reward, dones, infos

    def _fill_terminal_infos(
        self,
        infos: list[dict[str, Any]],
        rows: NDArray[np.intp],
        final_obs: F32,  # (len(rows), N, D)
        s: sim.SimState,  # (B, ...) at the episode end
        terminated: NDArray[np.bool_],  # (B,)
        truncated: NDArray[np.bool_],  # (B,)
    ) -> None:
        n = self.n_followers
        trunc = (truncated & ~terminated)[rows]
        cols = {
            "pi": sim.pi(s)[rows],
            "effort": s.effort[rows],
            "terminal": s.terminal[rows],
            "collision_cost": s.collision_cost[rows],
            "penalty": s.penalty[rows],
            "shaping_offset": s.shaping_offset[rows],
            "min_gap": s.min_gap[rows],
            "collided": s.collided[rows],
        }
        lists = {k: v.reshape(-1).tolist() for k, v in cols.items()}
        flat_obs = final_obs.reshape(-1, self.obs_dim)
        truncs = np.repeat(trunc, n).tolist()
        js = (rows[:, None] * n + np.arange(n)).reshape(-1).tolist()
        for m, j in enumerate(js):
            info = {k: v[m] for k, v in lists.items()}
            info["terminal_observation"] = flat_obs[m]
            info["TimeLimit.truncated"] = truncs[m]
            infos[j] = info

    def _set_reset_infos(self, rows: NDArray[np.intp]) -> None:
        s = self.batch.state
        assert s is not None
        n = self.n_followers
        offsets = s.shaping_offset[rows].reshape(-1).tolist()
        columns = self.batch.info_columns()  # {} with perfect information
        for m, (b, i) in enumerate((b, i) for b in rows.tolist() for i in range(n)):
            self.reset_infos[b * n + i] = {
                "platoon": b, "vehicle": i + 1, "shaping_offset": offsets[m],
                **{key: v[b, i] for key, v in columns.items()},
            }

    def close(self) -> None:
        self.batch.state = None

    # -------------------------------------------------------------- sub-env access
    def _indices(self, indices: Indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return [int(i) for i in indices]

    def _require_all(self, indices: Indices, what: str) -> None:
        if sorted(set(self._indices(indices))) != list(range(self.num_envs)):
            raise ValueError(
                f"{what} acts on the whole vector env (its sub-envs share one "
                "simulator); pass indices=None"
            )

    def get_attr(self, attr_name: str, indices: Indices = None) -> list[Any]:
        value = getattr(self, attr_name)
        return [value] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Indices = None) -> None:
        self._require_all(indices, "set_attr")
        setattr(self, attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: Indices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        idx = self._indices(indices)
        if method_name not in ("render", "get_wrapper_attr"):
            self._require_all(indices, f"env_method({method_name!r})")
        out = getattr(self, method_name)(*method_args, **method_kwargs)
        return [out] * len(idx)

    def env_is_wrapped(self, wrapper_class: type, indices: Indices = None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def get_wrapper_attr(self, name: str) -> Any:
        return getattr(self, name)

    @property
    def sim_state(self) -> sim.SimState:
        if self.batch.state is None:
            raise RuntimeError("the env has not been reset")
        return self.batch.state


def _same_start(x: Any, y: Any) -> bool:
    try:
        return bool(np.array_equal(np.asarray(x), np.asarray(y)))
    except (TypeError, ValueError):
        return False


def sb3_vec_env(num_platoons: int = 1, **kwargs: Any) -> PlatoonSB3VecEnv:
    """``PlatoonSB3VecEnv(num_platoons, **kwargs)`` (see its docstring)."""
    return PlatoonSB3VecEnv(num_platoons=num_platoons, **kwargs)


class VecAgent(VecEnvWrapper):
    """Applies an :class:`AgentSpec` to a :class:`~platoon_env.rl.vec_env.PlatoonSB3VecEnv`
    whose config has ``action_scale="normalized"`` and ``u_max = spec.action_bound``:
    observations become the agent's features, the actor's actions the env's
    normalised actions u / action_bound. ``raw_obs`` holds the env's last (B N, D)
    observations (D = ``information.obs_dim(config)``; the shaping potential reads
    their 12 base fields). An agent of the config's topology gets every field of the
    env's observation, the topology's 4 at their positions 12..15
    (:func:`platoon_env.core.information.obs_fields`), as inputs of its actor."""

    def __init__(self, venv: VecEnv, config: PlatoonConfig, spec: AgentSpec) -> None:
        self.io = AgentIO(spec, config)
        self.n = config.n_followers
        if venv.num_envs % self.n:
            raise ValueError(f"num_envs {venv.num_envs} is not a multiple of N = {self.n}")
        super().__init__(venv, observation_space=feature_space(config, spec))
        d = self.io.env_dim
        self.raw_obs: F32 = np.zeros((venv.num_envs, d), dtype=np.float32)
        #: the features are not the env's observations (V2V plan, or fields dropped)
        self._converts = spec.observation != "plain" or spec.obs_dim != d

    def _features(self, flat: NDArray[Any]) -> F32:
        o = np.asarray(flat).reshape(-1, self.n, self.io.env_dim)
        return self.io.features(o).reshape(len(flat), -1)

    def reset(self) -> F32:
        obs = self.venv.reset()
        self.raw_obs = np.asarray(obs, dtype=np.float32)
        return self._features(self.raw_obs)

    def step_async(self, actions: NDArray[Any]) -> None:
        o = self.raw_obs.reshape(-1, self.n, self.io.env_dim)
        a = np.asarray(actions, dtype=np.float64).reshape(o.shape[0], self.n)
        u = self.io.inputs(o, a)
        self.venv.step_async((u / self.io.spec.action_bound).reshape(-1, 1))

    def step_wait(self) -> Any:
        obs, rew, dones, infos = self.venv.step_wait()
        self.raw_obs = np.asarray(obs, dtype=np.float32)
        if self._converts and dones.any():
            # the terminal observations in the agent's features (a platoon ends as one)
            idx = np.flatnonzero(dones)
            term = np.stack([infos[j]["terminal_observation"] for j in idx])
            feats = self._features(term)
            for m, j in enumerate(idx.tolist()):
                infos[j]["terminal_observation"] = feats[m]
        return self._features(self.raw_obs), rew, dones, infos
