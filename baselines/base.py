"""The policy interface every baseline implements, and the shared plumbing.

A policy is used in a plain PettingZoo loop::

    env = PlatoonParallelEnv(config)
    policy = make_baseline("nash_discrete", config)
    obs, infos = env.reset(seed=0)
    policy.reset(env)                # or policy.reset(obs, infos)
    while env.agents:
        obs, rew, term, trunc, infos = env.step(policy.act(obs))

**Where the state comes from.** ``reset(env)`` keeps a reference to the env and reads
its exact float64 core state (``env.sim_state``) whenever the policy needs the state (at
reset, at every re-solve of a closed-loop variant, at every step of a feedback law).
``reset(obs, infos)`` instead reconstructs the state from the observations: the step
from ``time_to_go``, the leader's state from the config (its trajectory is
deterministic: it is never perturbed at reset), and x_i = x_{i-1} - y_i - d_hat_i from
the observed errors y_i (float32, so relative accuracy ~1e-7). This is exact up to that
rounding except when the env is reset with an explicit ``initial_state`` that moves the
leader, in which case only homogeneous platoons (where only the y_i matter) are
reconstructed correctly.

**Imperfect information** (sensor noise, V2V delay or loss, a topology:
``config.imperfect_information``, :mod:`platoon_env.core.information`). A policy reset from
such an env reads what the vehicles measured and received, never the true state: the
state at reset and at every re-solve (the ``_cl`` variants) and at every step of a
feedback law is :meth:`BaselinePolicy.state_from_obs` of the env's observations
(``env.observe()`` at reset, the ``obs`` passed to ``act`` after), i.e. the platoon
chained from the leader's known trajectory through every follower's *measured* errors
y~_i; the CACC law's feedforward is the *received* predecessor input. The attribute
``information`` chooses: ``"auto"`` (default: measured exactly when the env's
information is imperfect, so perfect-information results read the exact state),
``"measured"`` or ``"true"`` (the exact core state, an oracle for comparisons);
``make_baseline(name, config, information=...)`` sets it.

**Actions.** ``act`` returns the env's action dict, scaled as the env expects
(``env.inputs_to_actions``): float32 arrays of shape (1,), the space's dtype. With
``precise=True`` the arrays are float64 instead (the env accepts them), which removes
the ~6e-8 relative rounding of the float32 cast; the exactness tests use it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from platoon_env.analysis.rollout import Policy
from platoon_env.core import game
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.model import Model, model_of
from platoon_env.envs.parallel import PlatoonParallelEnv, agent_name

F64 = NDArray[np.float64]
Obs = Mapping[str, NDArray[np.float32]]
Actions = dict[str, NDArray[Any]]

#: Values of :attr:`BaselinePolicy.information` (module docstring).
INFORMATION_MODES = ("auto", "measured", "true")

#: Config fields a baseline's plan depends on; a reset with an env whose config differs
#: in one of them is refused (effort, collision mode, rewards, noise, scale may differ).
GAME_FIELDS = (
    "n_followers", "tau", "leader_tau", "spacing", "safe_distance", "omega", "mu",
    "epsilon", "horizon", "dt", "leader_accel",
)


@runtime_checkable
class AnalyticPolicy(Policy, Protocol):
    """A policy that also predicts its own trajectory and performance indices."""

    def predicted_trajectory(self) -> F64:
        """(K+1, N+1, 3) predicted states on the env grid."""
        ...

    def predicted_pi(
        self, effort: str | None = None, collision_avoidance: str | None = None
    ) -> dict[str, F64]:
        """Predicted PI components per follower, as
        :func:`platoon_env.core.game.performance_index`."""
        ...


class Plan(Protocol):
    """What a (re-)solve produces: the inputs it sends and what it predicts."""

    @property
    def k0(self) -> int:
        """The step the plan was made at."""
        ...

    def inputs(self, k: int) -> F64:
        """Followers' inputs (N,) [m/s^2] on step k."""
        ...

    def input_table(self) -> F64:
        """Inputs (steps, N+1) from k0 on, leader first."""
        ...

    def terminal_error(self) -> F64:
        """Predicted y_i(T), (N, 3)."""
        ...

    def trajectory(self) -> F64:
        """Predicted states (K - k0 + 1, N+1, 3) on the env grid."""
        ...

    def effort(self, mode: str) -> F64:
        """Predicted effort integral (N,) of ``mode`` ("absolute" or "relative")."""
        ...


def check_same_game(mine: PlatoonConfig, theirs: PlatoonConfig) -> None:
    """Raise ValueError naming the first of :data:`GAME_FIELDS` that differs."""
    for f in GAME_FIELDS:
        if getattr(mine, f) != getattr(theirs, f):
            raise ValueError(
                f"the env's config differs from the baseline's in {f!r}: "
                f"{getattr(theirs, f)!r} != {getattr(mine, f)!r}"
            )


class BaselinePolicy:
    """Base class: state access, action conversion and the re-solve schedule.

    Subclasses implement :meth:`_solve` (called at reset and, for closed-loop variants,
    every ``resolve_every`` steps, with the current state) and :meth:`_inputs`.

    Args:
        config: the scenario; the policy's matrices are built from it once.
        resolve_every: ``None`` (open loop: solve once at reset) or k >= 1: re-solve
            from the current state at every step that is a multiple of k (shrinking
            horizon [t_k, T]).
        precise: return float64 actions (see the module docstring).
    """

    name = "baseline"
    #: True for feedback laws that need the state at every step.
    feedback = False
    #: Where the state comes from with an env: "auto", "measured" or "true" (module
    #: docstring).
    information = "auto"

    def __init__(
        self, config: PlatoonConfig, *, resolve_every: int | None = None, precise: bool = False
    ) -> None:
        if not isinstance(config, PlatoonConfig):
            raise TypeError(f"config must be a PlatoonConfig, got {type(config).__name__}")
        if resolve_every is not None and (
            isinstance(resolve_every, bool) or int(resolve_every) != resolve_every
            or resolve_every < 1
        ):
            raise ValueError(
                f"resolve_every must be None or an integer >= 1, got {resolve_every!r}"
            )
        self.config = config
        self.model: Model = model_of(config)
        self.resolve_every = None if resolve_every is None else int(resolve_every)
        self.precise = bool(precise)
        self.agents = [agent_name(i) for i in range(1, config.n_followers + 1)]
        self._env: PlatoonParallelEnv | None = None
        self._scale = config.u_max if config.action_scale == "normalized" else 1.0
        self._k_solved = -1
        self._k_reset = 0
        self._measured = False  # this episode reads the observations, not the env's state
        self._obs: Obs | None = None  # the observations of the current step
        if self.resolve_every is not None and not self.name.endswith("_cl"):
            self.name = f"{self.name}_cl"

    # ------------------------------------------------------------------ API
    def reset(self, env_or_obs: Any, infos: Any = None) -> None:
        """Start an episode from an env (exact state) or from its observations."""
        if isinstance(env_or_obs, PlatoonParallelEnv):
            check_same_game(self.config, env_or_obs.config)
            self._measured = self.reads_measurements(env_or_obs.config)
            self._env = env_or_obs
            self._scale = (env_or_obs.config.u_max
                           if env_or_obs.config.action_scale == "normalized" else 1.0)
            if self._measured:
                self._obs = env_or_obs.observe()
                x, k = self.state_from_obs(self._obs)
            else:
                x, k = self._env_state()
        elif isinstance(env_or_obs, Mapping):
            self._env = None
            self._measured = True
            self._obs = env_or_obs
            x, k = self.state_from_obs(env_or_obs)
        else:
            raise TypeError(
                "reset expects a PlatoonParallelEnv or an observations dict, got "
                f"{type(env_or_obs).__name__}"
            )
        self._k_reset = k
        self._solve(x, k, initial=True)
        self._k_solved = k

    def reads_measurements(self, env_config: PlatoonConfig) -> bool:
        """Whether an episode of an env with ``env_config`` reads the observations
        (:attr:`information`, module docstring)."""
        mode = self.information
        if mode not in INFORMATION_MODES:
            raise ValueError(
                f"{self.name}: information must be one of {INFORMATION_MODES}, got {mode!r}"
            )
        return mode == "measured" or (mode == "auto" and env_config.imperfect_information)

    def act(self, obs: Obs) -> Actions:
        x: F64 | None = None
        self._obs = obs
        if self._env is not None:
            k = int(self._env.sim_state.k[0])
        else:
            k = self.step_from_obs(obs)
        if self.resolve_every is not None and k != self._k_solved and (
            k % self.resolve_every == 0
        ):
            x, k = self._state(obs)
            self._solve(x, k, initial=False)
            self._k_solved = k
        if self.feedback and x is None:
            x, k = self._state(obs)
        u = self._inputs(k, x)
        return self.to_actions(u)

    # ------------------------------------------------------------------ hooks
    def _solve(self, x: F64, k: int, *, initial: bool) -> None:
        """(Re-)plan from state x (N+1, 3) at step k."""

    def _inputs(self, k: int, x: F64 | None) -> F64:
        """Followers' inputs (N,) [m/s^2] on step k (x given for feedback laws)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ helpers
    def to_actions(self, u: F64) -> Actions:
        """Physical inputs (N,) -> the env's action dict (scaled; float32 unless precise)."""
        if self._env is not None and not self.precise:
            return self._env.inputs_to_actions(u)
        dtype = np.float64 if self.precise else np.float32
        a = np.asarray(u, dtype=float) / self._scale
        return {name: np.array([a[i]], dtype=dtype) for i, name in enumerate(self.agents)}

    def _env_state(self) -> tuple[F64, int]:
        assert self._env is not None
        s = self._env.sim_state
        return np.array(s.x[0], dtype=float), int(s.k[0])

    def _state(self, obs: Obs) -> tuple[F64, int]:
        if self._env is not None and not self._measured:
            return self._env_state()
        return self.state_from_obs(obs)

    def step_from_obs(self, obs: Obs) -> int:
        first = np.asarray(obs[self.agents[0]], dtype=float)
        return int(round((1.0 - first[7]) * self.model.n_steps))

    def state_from_obs(self, obs: Obs) -> tuple[F64, int]:
        """Reconstruct (x (N+1, 3), k) from an observations dict (module docstring)."""
        missing = [a for a in self.agents if a not in obs]
        if missing:
            raise KeyError(f"observations lack agents {missing}")
        k = self.step_from_obs(obs)
        y = np.stack([np.asarray(obs[a], dtype=float)[:3] for a in self.agents])
        x = np.empty((self.config.n_vehicles, 3))
        x[0] = self.model.leader_traj[k]
        x[1:] = x[0][None, :] - np.cumsum(y + self.model.spacing_hat, axis=0)
        return x, k


class PlanPolicy(BaselinePolicy):
    """A baseline whose inputs come from an :class:`~platoon_env.baselines.plan.ExpPlan`-like plan
    with an ``inputs(k)`` method; keeps the plan made at reset for predictions."""

    def __init__(
        self, config: PlatoonConfig, *, resolve_every: int | None = None, precise: bool = False
    ) -> None:
        super().__init__(config, resolve_every=resolve_every, precise=precise)
        self._plan: Plan | None = None
        self._initial_plan: Plan | None = None

    def _make_plan(self, x: F64, k: int) -> Plan:
        raise NotImplementedError

    def _solve(self, x: F64, k: int, *, initial: bool) -> None:
        plan = self._make_plan(x, k)
        self._plan = plan
        if initial:
            self._initial_plan = plan

    def _inputs(self, k: int, x: F64 | None) -> F64:
        return np.asarray(self.plan.inputs(k), dtype=float)

    @property
    def plan(self) -> Any:
        """The current plan (the latest solve)."""
        if self._plan is None:
            raise RuntimeError(f"{self.name}: call reset() first")
        return self._plan

    @property
    def initial_plan(self) -> Any:
        """The plan made at reset (what the predictions describe)."""
        if self._initial_plan is None:
            raise RuntimeError(f"{self.name}: call reset() first")
        return self._initial_plan

    def predicted_inputs(self) -> F64:
        """Inputs (K - k_reset, N+1) the reset plan sends, leader first."""
        return np.asarray(self.initial_plan.input_table(), dtype=float)

    def predicted_trajectory(self) -> F64:
        """States (K - k_reset + 1, N+1, 3) predicted at reset on the env grid."""
        return np.asarray(self.initial_plan.trajectory(), dtype=float)

    def predicted_state_at(self, times: F64) -> F64:
        """Continuous-time prediction x(t) (len(times), N+1, 3) of the reset plan, for
        continuous-time plans (:meth:`platoon_env.baselines.plan.ExpPlan.state_at`)."""
        plan = self.initial_plan
        if getattr(plan, "time_model", None) != "continuous":
            raise NotImplementedError(
                f"{self.name}: only continuous-time plans have a prediction between grid "
                "points; use predicted_trajectory()"
            )
        return np.asarray(plan.state_at(np.asarray(times, dtype=float)), dtype=float)

    def predicted_pi(
        self, effort: str | None = None, collision_avoidance: str | None = None
    ) -> dict[str, F64]:
        """Predicted PI components (N,) of the reset plan (keys as
        :func:`platoon_env.core.game.performance_index`). Effort and terminal terms are the
        plan's own (exact under its time model); the running collision term is the
        trapezoidal rule on the predicted grid trajectory, as in the env."""
        return predicted_pi_from(self.model, self.initial_plan, effort, collision_avoidance)


def predicted_pi_from(
    model: Model, plan: Plan, effort: str | None, collision_avoidance: str | None
) -> dict[str, F64]:
    """PI components (N,) predicted by ``plan`` (see :meth:`PlanPolicy.predicted_pi`)."""
    cfg = model.config
    effort = cfg.effort if effort is None else effort
    ca_mode = cfg.collision_avoidance if collision_avoidance is None else collision_avoidance
    eff = np.asarray(plan.effort(effort), dtype=float)
    yT = np.asarray(plan.terminal_error(), dtype=float)
    term = game.terminal_error_cost(yT, model.omega)
    args = (cfg.spacing, cfg.safe_distance, cfg.mu, cfg.epsilon)
    if ca_mode == "off":
        ca = np.zeros_like(term)
    elif ca_mode == "terminal":
        ca = game.collision_term(yT, *args)
    else:
        y = game.errors(np.asarray(plan.trajectory(), dtype=float), cfg.spacing)
        ca = game.trapezoid(game.collision_term(y, *args), model.dt)
    return {"effort": eff, "terminal": term, "collision": ca,
            "total": game.pi_total(eff, term, ca)}
