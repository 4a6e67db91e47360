"""Frozen, validated configuration of the platoon differential game.

Everything that defines a scenario lives in :class:`PlatoonConfig`: the vehicles'
dynamics (engine lags ``tau``), the game (weights ``omega``/``mu``, ``epsilon``, spacings
``d`` and safe distances ``r``, the effort term and the collision-avoidance term), the
time grid (``horizon`` T and step ``dt``), the initial state or how it is sampled, and
how the environment turns the game into rewards.

Vehicles are indexed as in the paper: 0 is the leader, 1..N are the followers. Per-
follower sequences (``tau``, ``spacing``, ``safe_distance``, ``omega``, ``mu``) have
length N; a scalar is broadcast to all followers.

All validation happens once, in ``__post_init__``; an invalid value raises a
``ValueError`` that names the field and the value.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

Effort = Literal["absolute", "relative"]
CollisionAvoidance = Literal["off", "terminal", "running"]
RewardMode = Literal["terminal", "shaped"]
ActionScale = Literal["absolute", "normalized"]
Topology = Literal["predecessor", "predecessor_leader", "two_predecessor"]

_EFFORTS = ("absolute", "relative")
_CA_MODES = ("off", "terminal", "running")
_REWARD_MODES = ("terminal", "shaped")
_ACTION_SCALES = ("absolute", "normalized")
#: Information topologies (docs/information.md): whose V2V messages a follower receives.
TOPOLOGIES = ("predecessor", "predecessor_leader", "two_predecessor")

#: The paper (Section V) gives no value of epsilon in eq. (cost-col). We use 0.1: it
#: bounds the collision term by 1/epsilon = 10, the same order as the paper example's
#: terminal weights omega_i in {3, ..., 8}, and keeps f(y) of eq. (func-f) <= 100.
DEFAULT_EPSILON = 0.1

#: Default control bound [m/s^2 of commanded acceleration]. The paper's game has no
#: input bound, and the default must not clip any shipped baseline on the paper example:
#: the largest input any of them asks for there is 8.8e4 m/s^2 (the closed-loop
#: re-solve of eq. Nash-est-t, see docs/baselines.md; the sane controllers need < 8).
#: RL scenarios set a physical bound instead (``paper_random``: 50 m/s^2).
DEFAULT_U_MAX = 1.0e6

#: The bound of the RL scenarios (with ``action_scale="normalized"``, action 1 = 50 m/s^2).
RL_U_MAX = 50.0

#: The action bound of the ``-v1`` ids [m/s^2]: the framework recipes' (SB3, TorchRL,
#: RLlib train with u_max = 3 m/s^2; the Nash inputs of the named scenarios stay within it).
LEARNING_U_MAX = 3.0

#: The reward unit of the ``-v1`` ids (``PlatoonConfig.reward_scale``), from a reference
#: return: the zero-input social cost of the paper example's start (the nominal start of
#: ``paper_example`` and ``paper_random``), J0 = sum_i J_i = 4041.9, over 10 and rounded.
#: A centralised Gymnasium agent is paid the sum over the followers, so its unit is
#: J0 / 10 -> 400; a PettingZoo agent is paid its own share, so its unit is J0 / (10 N)
#: -> 100 (N = 4): units in which a random-action episode returns between 1 and 100 in
#: magnitude (docs/env.md, Registered ids).
REWARD_SCALE_JOINT_V1 = 400.0
REWARD_SCALE_PER_VEHICLE_V1 = 100.0

#: Smallest engine lag relative to the step, tau_i / dt (and leader_tau / dt). Below it the
#: lag is not resolved by any float64 grid quantity (e^{-dt/tau} underflows long before,
#: and the ZOH matrix exponential overflows near dt/tau = 1e60): the model is then a
#: double integrator, a different game.
MIN_TAU_OVER_DT = 1e-6

#: Largest number of env steps K = T/dt. Beyond it t_k = k dt loses the precision needed
#: to hit T (and every per-step table would hold > 10^8 rows).
MAX_STEPS = 10**8


def _real(name: str, value: Any) -> float:
    """A real number (int or float, numpy included), never a bool, str, complex or None."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(
        value, (int, float, np.integer, np.floating)
    ):
        raise ValueError(
            f"{name} must be a real number, got {value!r} ({type(value).__name__})"
        )
    return float(value)


def _per_follower(name: str, value: Any, n: int) -> tuple[float, ...]:
    """Broadcast a scalar or check a length-``n`` sequence; return a tuple of floats."""
    if isinstance(value, (str, bytes)) or value is None:
        raise ValueError(
            f"{name} must be a real number or a sequence of length n_followers={n}, "
            f"got {value!r} ({type(value).__name__})"
        )
    if np.ndim(value) == 0:
        values = [_real(name, value.item() if isinstance(value, np.ndarray) else value)] * n
    else:
        arr = np.asarray(value, dtype=object)
        if arr.ndim != 1 or arr.shape[0] != n:
            raise ValueError(
                f"{name} must be a scalar or a sequence of length n_followers={n}, "
                f"got shape {np.shape(value)}: {value!r}"
            )
        values = [_real(f"{name}[{i}] (vehicle {i + 1})", v) for i, v in enumerate(arr)]
    out = tuple(values)
    for i, v in enumerate(out):
        if not math.isfinite(v):
            raise ValueError(f"{name}[{i}] (vehicle {i + 1}) must be finite, got {v!r}")
    return out


def _finite(name: str, value: Any) -> float:
    v = _real(name, value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def _real_array(name: str, value: Any, shape: tuple[int, ...] | None = None) -> NDArray[np.float64]:
    """A float64 array of real entries (no bools, strings, complex or None)."""
    if not isinstance(value, np.ndarray):
        # numpy reads (True, 0.0) as floats: look at the elements of a plain sequence
        flat = np.asarray(value, dtype=object).ravel()
        bad = [v for v in flat if isinstance(v, (bool, np.bool_, str, bytes, complex))
               or v is None]
        if bad:
            raise ValueError(
                f"{name} must hold real numbers, got {bad[0]!r} ({type(bad[0]).__name__}) "
                "in it"
            )
    arr = np.asarray(value)
    if arr.dtype.kind not in "iuf":
        raise ValueError(
            f"{name} must hold real numbers, got dtype {arr.dtype} ({value!r:.80})"
        )
    out = arr.astype(float)
    if shape is not None and out.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {out.shape}")
    return out


@dataclass(frozen=True)
class PlatoonConfig:
    """A scenario of the predecessor-following platoon game (paper, Sections II and IV).

    Attributes:
        n_followers: N, the number of controlled followers (agents). >= 1.
        tau: engine lag tau_i [s] of each follower (eq. dynamics), scalar or length N. > 0.
        leader_tau: engine lag of the leader [s]; only matters with ``leader_accel``.
        spacing: desired gap d_i [m] to the predecessor (eq. objective). > 0.
        safe_distance: safe gap r_i [m] (eq. cost-col); a gap below r_i is a collision.
            0 <= r_i < d_i.
        omega: terminal weight omega_i of the spacing error (eq. cost). > 0.
        mu: weight mu_i of the collision-avoidance term (eq. cost-col). > 0.
        epsilon: epsilon of eq. (cost-col). > 0. Default :data:`DEFAULT_EPSILON`.
        horizon: T [s], the game's horizon. > 0.
        dt: env step [s]; actions are held constant over a step (zero-order hold).
            Must divide ``horizon`` (to 1e-9 relative).
        u_max: bound of the action box [m/s^2]; finite out-of-range actions are clipped
            and reported in ``info``.
        initial_state: (N+1, 3) array [m, m/s, m/s^2] of x_0(0), ..., x_N(0) (rows
            (p, v, a)); positions strictly decreasing front to back. The mean of the
            initial-state distribution when ``init_noise`` is non-zero.
        init_noise: standard deviations (sigma_p [m], sigma_v [m/s], sigma_a [m/s^2]) of
            independent Gaussian perturbations added to every follower's initial state
            at each ``reset``; the leader is never perturbed. Draws that break the strict
            front-to-back order or start with a gap <= r_i are rejected and redrawn.
        leader_accel: leader input u_0 per env step (length T/dt) [m/s^2], integrated by
            the same dynamics as the followers; ``None`` (default) is the paper's
            constant-velocity leader (u_0 = 0).
        effort: ``"absolute"``: effort integral of u_i^2 (the paper's eq. cost, default);
            ``"relative"``: of (u_{i-1} - u_i)^2 (the game the proof of Theorem 1 solves).
        collision_avoidance: ``"off"`` (eq. cost), ``"terminal"`` (eq. cost-col) or
            ``"running"`` (the same term integrated over [0, T], trapezoidal rule on the
            env's grid).
        reward_mode: ``"terminal"`` or ``"shaped"`` (potential-based, see the env).
        terminate_on_collision: if True, the episode terminates for every agent at the
            first step at which any gap p_{i-1} - p_i < r_i; otherwise collisions are only
            recorded in ``info``.
        collision_penalty: extra cost added to a vehicle's PI (and subtracted from its
            reward) at each step on which it enters a collision. Default 0, so that the
            return is exactly -J_i.
        action_scale: ``"absolute"``: actions are u in [-u_max, u_max];
            ``"normalized"``: actions in [-1, 1] are scaled by u_max (for SB3).
        sensor_noise: standard deviations (sigma_p [m], sigma_v [m/s], sigma_a [m/s^2])
            of the zero-mean Gaussian noise on each follower's own measurement of its
            gap, relative velocity and relative acceleration, drawn afresh at every
            observation by the env's seeded generator. The observation fields derived
            from them (free-response prediction, safety margin) use the noisy values;
            rewards and PIs use the true state. Default: no noise.
        v2v_delay: delay of every V2V message, in env steps d >= 0 (a message sent at
            step k is received at step k + d; with ``dt``, d dt seconds;
            :func:`platoon_env.core.information.delay_steps` rounds a delay in seconds to the
            grid). Default 0: the perfect link (the predecessor's input of the previous
            step).
        packet_loss: probability p in [0, 1] that a V2V message is lost (independent
            Bernoulli draws per receiving link and step, from the env's generator); a
            follower holds the last message it received. Default 0.
        topology: the information topology, which only changes the observation:
            ``"predecessor"`` (default: the predecessor's input over V2V),
            ``"predecessor_leader"`` (also the leader's state and input over V2V) or
            ``"two_predecessor"`` (also the state and input of vehicle i-2; the
            leader's for vehicles 1 and 2). See docs/information.md.
        reward_scale: the unit of the rewards, > 0: every reward is the PI's step
            increment (negated) divided by it, so the return is -J_i / reward_scale
            (``info["pi"]`` stays J_i, unscaled). Default 1, the PI's own unit; the
            ``-v1`` ids set it from a reference return (docs/env.md, Registered ids).
        name: free-form label of the scenario.
    """

    n_followers: int = 4
    tau: Sequence[float] | float = 0.5
    leader_tau: float = 0.5
    spacing: Sequence[float] | float = 2.0
    safe_distance: Sequence[float] | float = 1.0
    omega: Sequence[float] | float = 5.0
    mu: Sequence[float] | float = 5.0
    epsilon: float = DEFAULT_EPSILON
    horizon: float = 10.0
    dt: float = 0.1
    u_max: float = DEFAULT_U_MAX
    initial_state: Any = None
    init_noise: Sequence[float] = (0.0, 0.0, 0.0)
    leader_accel: Sequence[float] | None = None
    effort: Effort = "absolute"
    collision_avoidance: CollisionAvoidance = "off"
    reward_mode: RewardMode = "terminal"
    terminate_on_collision: bool = False
    collision_penalty: float = 0.0
    action_scale: ActionScale = "absolute"
    sensor_noise: Sequence[float] = (0.0, 0.0, 0.0)
    v2v_delay: int = 0
    packet_loss: float = 0.0
    topology: Topology = "predecessor"
    reward_scale: float = 1.0
    name: str = "custom"
    _x0: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        set_ = object.__setattr__
        n = self.n_followers
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n_followers must be an integer >= 1, got {n!r}")
        n = int(n)
        set_(self, "n_followers", n)

        tau = _per_follower("tau", self.tau, n)
        for i, v in enumerate(tau):
            if v <= 0:
                raise ValueError(f"tau[{i}] (vehicle {i + 1}) must be > 0, got {v!r}")
        set_(self, "tau", tau)
        lt = _finite("leader_tau", self.leader_tau)
        if lt <= 0:
            raise ValueError(f"leader_tau must be > 0, got {self.leader_tau!r}")
        set_(self, "leader_tau", lt)

        d = _per_follower("spacing", self.spacing, n)
        r = _per_follower("safe_distance", self.safe_distance, n)
        for i in range(n):
            if d[i] <= 0:
                raise ValueError(f"spacing[{i}] (vehicle {i + 1}) must be > 0, got {d[i]!r}")
            if r[i] < 0:
                raise ValueError(
                    f"safe_distance[{i}] (vehicle {i + 1}) must be >= 0, got {r[i]!r}"
                )
            if r[i] >= d[i]:
                raise ValueError(
                    f"safe_distance[{i}] (vehicle {i + 1}) must be < spacing[{i}]={d[i]!r}, "
                    f"got {r[i]!r}"
                )
        set_(self, "spacing", d)
        set_(self, "safe_distance", r)

        for fname in ("omega", "mu"):
            vals = _per_follower(fname, getattr(self, fname), n)
            for i, v in enumerate(vals):
                if v <= 0:
                    raise ValueError(f"{fname}[{i}] (vehicle {i + 1}) must be > 0, got {v!r}")
            set_(self, fname, vals)

        for fname in ("epsilon", "horizon", "dt", "u_max", "reward_scale"):
            v = _finite(fname, getattr(self, fname))
            if v <= 0:
                raise ValueError(f"{fname} must be > 0, got {getattr(self, fname)!r}")
            set_(self, fname, v)
        ratio = self.horizon / self.dt
        if not ratio <= MAX_STEPS:
            raise ValueError(
                f"dt is too small for the horizon: horizon/dt = {self.horizon}/{self.dt} = "
                f"{ratio:.3g} steps exceeds MAX_STEPS = {MAX_STEPS:.0e}"
            )
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
            raise ValueError(
                f"dt must divide horizon: horizon/dt = {self.horizon}/{self.dt} = {ratio!r} "
                "is not an integer"
            )
        lim = MIN_TAU_OVER_DT * self.dt
        for i, v in enumerate(tau):
            if v < lim:
                raise ValueError(
                    f"tau[{i}] (vehicle {i + 1}) = {v!r} s is below the limit "
                    f"MIN_TAU_OVER_DT * dt = {lim!r} s: the lag is not resolvable on the grid"
                )
        if lt < lim:
            raise ValueError(
                f"leader_tau = {lt!r} s is below the limit MIN_TAU_OVER_DT * dt = {lim!r} s: "
                "the lag is not resolvable on the grid"
            )

        cp = _finite("collision_penalty", self.collision_penalty)
        if cp < 0:
            raise ValueError(f"collision_penalty must be >= 0, got {self.collision_penalty!r}")
        set_(self, "collision_penalty", cp)

        for fname, allowed in (
            ("effort", _EFFORTS),
            ("collision_avoidance", _CA_MODES),
            ("reward_mode", _REWARD_MODES),
            ("action_scale", _ACTION_SCALES),
            ("topology", TOPOLOGIES),
        ):
            if getattr(self, fname) not in allowed:
                raise ValueError(f"{fname} must be one of {allowed}, got {getattr(self, fname)!r}")
        if not isinstance(self.name, str):
            raise ValueError(f"name must be a str, got {self.name!r}")
        if not isinstance(self.terminate_on_collision, (bool, np.bool_)):
            raise ValueError(
                f"terminate_on_collision must be a bool, got {self.terminate_on_collision!r}"
            )
        set_(self, "terminate_on_collision", bool(self.terminate_on_collision))

        noise = _real_array("init_noise", self.init_noise)
        if noise.shape != (3,) or not np.all(np.isfinite(noise)) or np.any(noise < 0):
            raise ValueError(
                "init_noise must be three finite non-negative standard deviations "
                f"(sigma_p, sigma_v, sigma_a), got {self.init_noise!r}"
            )
        set_(self, "init_noise", tuple(float(s) for s in noise))

        sn = _real_array("sensor_noise", self.sensor_noise)
        if sn.shape != (3,) or not np.all(np.isfinite(sn)) or np.any(sn < 0):
            raise ValueError(
                "sensor_noise must be three finite non-negative standard deviations "
                f"(sigma_p [m], sigma_v [m/s], sigma_a [m/s^2]), got {self.sensor_noise!r}"
            )
        set_(self, "sensor_noise", tuple(float(s) for s in sn))
        delay = self.v2v_delay
        if isinstance(delay, (bool, np.bool_)) or not isinstance(delay, (int, np.integer)):
            raise ValueError(
                f"v2v_delay must be an integer number of env steps >= 0, got {delay!r} "
                f"({type(delay).__name__}); platoon_env.core.information.delay_steps(seconds, "
                "dt) rounds a delay in seconds to the grid"
            )
        if not 0 <= delay <= self.n_steps:
            raise ValueError(
                f"v2v_delay must be in 0..n_steps={self.n_steps} env steps, got {delay!r}"
            )
        set_(self, "v2v_delay", int(delay))
        loss = _finite("packet_loss", self.packet_loss)
        if not 0.0 <= loss <= 1.0:
            raise ValueError(f"packet_loss must be a probability in [0, 1], got {loss!r}")
        set_(self, "packet_loss", loss)

        if self.leader_accel is not None:
            la = _real_array("leader_accel", self.leader_accel)
            if la.shape != (self.n_steps,):
                raise ValueError(
                    f"leader_accel must have one entry per env step (length "
                    f"{self.n_steps}), got shape {la.shape}"
                )
            bad = np.flatnonzero(~np.isfinite(la))
            if bad.size:
                raise ValueError(
                    f"leader_accel[{bad[0]}] must be finite, got {la[bad[0]]!r}"
                )
            set_(self, "leader_accel", tuple(float(v) for v in la))

        if self.initial_state is None:
            x0 = default_initial_state(n, d)
            if not np.all(np.isfinite(x0)):
                raise ValueError(
                    "spacing is too large: the default initial state (each follower 1.5 x "
                    f"its spacing behind its predecessor) overflows; got spacing={d!r}"
                )
        else:
            x0 = _real_array("initial_state", self.initial_state)
            if x0.shape != (n + 1, 3):
                raise ValueError(
                    f"initial_state must have shape (n_followers + 1, 3) = ({n + 1}, 3), "
                    f"got {x0.shape}"
                )
        bad_rows = np.flatnonzero(~np.all(np.isfinite(x0), axis=1))
        if bad_rows.size:
            raise ValueError(
                f"initial_state[{bad_rows[0]}] (vehicle {bad_rows[0]}) must be finite, "
                f"got {x0[bad_rows[0]].tolist()!r}"
            )
        gaps = x0[:-1, 0] - x0[1:, 0]
        bad = np.flatnonzero(gaps <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise ValueError(
                "initial_state: vehicles must be strictly ordered front to back "
                f"(p_{i - 1} > p_{i}), got p_{i - 1}={x0[i - 1, 0]!r}, p_{i}={x0[i, 0]!r}"
            )
        if self.initial_state is not None:
            inside = np.flatnonzero(gaps <= np.asarray(r))
            if inside.size:
                i = int(inside[0]) + 1
                raise ValueError(
                    f"initial_state: vehicles {i - 1} and {i} start inside the safe distance "
                    f"(gap p_{i - 1} - p_{i} = {float(gaps[i - 1])!r} <= safe_distance[{i - 1}] = "
                    f"{r[i - 1]!r}); sampled starts are redrawn there, so explicit ones are "
                    "refused"
                )
        x0.setflags(write=False)
        set_(self, "initial_state", tuple(tuple(float(v) for v in row) for row in x0))
        set_(self, "_x0", x0)

    # ------------------------------------------------------------------ derived
    @property
    def n_steps(self) -> int:
        """K = T / dt, the number of env steps in an episode."""
        return int(round(self.horizon / self.dt))

    @property
    def n_vehicles(self) -> int:
        """N + 1, leader included."""
        return self.n_followers + 1

    @property
    def x0(self) -> NDArray[np.float64]:
        """Read-only (N+1, 3) array of the (mean) initial state [m, m/s, m/s^2]."""
        return self._x0

    @property
    def homogeneous(self) -> bool:
        """True when every vehicle (the leader included) has the same engine lag."""
        return all(t == self.leader_tau for t in self.tau)  # type: ignore[union-attr]

    @property
    def random_init(self) -> bool:
        return any(s > 0 for s in self.init_noise)

    @property
    def random_episodes(self) -> bool:
        """The episodes depend on the reset seed: random starts, sensor noise or packet
        loss (a V2V delay or a topology alone is deterministic)."""
        return (self.random_init or any(s > 0 for s in self.sensor_noise)  # type: ignore[union-attr]
                or self.packet_loss > 0.0)

    @property
    def imperfect_information(self) -> bool:
        """True when some information option (sensor noise, V2V delay or loss, topology)
        differs from its default, i.e. the observation is not the perfect-information one."""
        return (
            any(s > 0 for s in self.sensor_noise)  # type: ignore[union-attr]
            or self.v2v_delay != 0
            or self.packet_loss != 0.0
            or self.topology != "predecessor"
        )

    def replace(self, **changes: Any) -> PlatoonConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict of the init fields; ``PlatoonConfig(**d)`` rebuilds it."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            if not f.init:
                continue
            v = getattr(self, f.name)
            out[f.name] = [list(r) for r in v] if f.name == "initial_state" else (
                list(v) if isinstance(v, tuple) else v
            )
        return out


def default_initial_state(n: int, spacing: Sequence[float]) -> NDArray[np.float64]:
    """Leader at p=0 with 2 m/s; followers at 1.5 x their spacing behind, same speed."""
    x0 = np.zeros((n + 1, 3))
    x0[:, 1] = 2.0
    x0[1:, 0] = -np.cumsum(1.5 * np.asarray(spacing, dtype=float))
    return x0
