"""Scenario library: named :class:`~platoon_env.core.config.PlatoonConfig` factories where
collision avoidance matters.

Every entry of :data:`SCENARIOS` is a callable ``factory(**overrides) -> PlatoonConfig``;
keyword ``overrides`` replace any config field (``collision_avoidance="running"``,
``dt=0.01``, ``n_followers=...`` where the scenario supports it, ...). They are also
reachable by name through :func:`platoon_env.core.scenarios.make_config`.

Scenarios (vehicle 0 is the leader; all followers have d_i = 2 m, r_i = 1 m, and the
paper's weights omega = (6, 3, 8, 5), mu = (12, 10, 1, 5) unless stated otherwise):

``paper_example``
    Section V of the paper exactly (dt = 0.01, K = 1000); see
    :func:`platoon_env.core.scenarios.paper_example`.
``paper_random``
    The paper example on dt = 0.1 with seeded random initial states around it: every
    follower's (p, v, a) gets independent Gaussian noise of standard deviations
    ``init_noise = (0.5 m, 0.5 m/s, 0.3 m/s^2)``, drawn by the env's generator at
    ``reset(seed=...)``; draws that break the strict order or start with a gap <= r_i are
    redrawn (``platoon_env.core.initial_states.sample_initial_states``). See
    :func:`platoon_env.core.scenarios.paper_random`.
``closing_in``
    Followers faster than the leader at small gaps: leader at 10 m/s, followers at
    11.5, 12, 12.5, 13 m/s, every initial gap 1.5 m (between r = 1 m and d = 2 m),
    zero accelerations. Each follower must shed 1.5-3 m/s within a 0.5 m margin.
``leader_braking``
    Highway platoon at 15 m/s with every gap at d = 2 m (the equilibrium of the
    quadratic game, so only the leader makes anything happen); the leader commands
    u_0 = -4 m/s^2 for 1 s <= t < 3 s (its speed falls to about 7 m/s), then 0.
``leader_accelerating``
    The same platoon; the leader commands u_0 = +3 m/s^2 for 1 s <= t < 3 s, then 0.
``stop_and_go``
    The same platoon; the leader brakes (-4 m/s^2 on [1, 3) s) and accelerates again
    (+4 m/s^2 on [5, 7) s).
``heterogeneous_lags``
    The paper example's initial state and weights with engine lags
    tau = (0.2, 0.5, 1.0, 1.5) s (leader 0.5 s) on dt = 0.1.
``long_platoon``
    The paper example tiled to N followers (default 50, ``n_followers=...``): follower i
    has the initial gap, speed, acceleration and weights of the paper's follower
    ((i - 1) mod 4) + 1, behind the paper's leader; dt = 0.1. For run-time benchmarks.
``paper_random_realistic``, ``leader_braking_realistic``
    ``paper_random`` and ``leader_braking`` with imperfect information at realistic
    levels (:data:`REALISTIC_INFORMATION`, docs/information.md): V2V delay 0.1 s (one
    step), 10 % packet loss, radar-level sensor noise (0.1 m, 0.1 m/s, 0.2 m/s^2).
``leader_braking_plf``
    ``leader_braking_realistic`` with the predecessor-leader topology (every follower
    also receives the leader's state and input over the same lossy, delayed link).

The new scenarios use dt = 0.1 (K = 100 steps over T = 10 s), like ``paper_random``;
pass ``dt=...`` to change it: the leader's profile is rebuilt on the new grid.

Leader profiles are piecewise-constant *commands* u_0 integrated by the leader's own
lagged dynamics (``config.leader_accel``, one value per env step), so the leader's
acceleration follows them with lag ``leader_tau``. Controllers that assume the paper's
constant-velocity leader (u_0 = 0) predict x_0(t) wrongly in the three profile scenarios.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from platoon_env.core.config import DEFAULT_EPSILON, RL_U_MAX, PlatoonConfig

#: The paper's follower weights (Section V).
PAPER_OMEGA = (6.0, 3.0, 8.0, 5.0)
PAPER_MU = (12.0, 10.0, 1.0, 5.0)

#: Speed [m/s] of the highway platoon of the leader-profile scenarios.
HIGHWAY_SPEED = 15.0

#: Sensor noise std of an automotive radar: gap [m], relative velocity [m/s], relative
#: acceleration [m/s^2] (docs/information.md, "Realistic figures").
RADAR_NOISE = (0.1, 0.1, 0.2)

#: The realistic imperfect-information fields on a dt = 0.1 grid: 0.1 s V2V delay (one
#: 10 Hz message period), 10 % packet loss, radar-level sensor noise.
REALISTIC_INFORMATION: dict[str, Any] = dict(
    v2v_delay=1, packet_loss=0.1, sensor_noise=RADAR_NOISE
)


#: Per-follower fields that a preset may give as sequences of its own length.
PER_FOLLOWER_FIELDS = ("tau", "spacing", "safe_distance", "omega", "mu")


def tile_followers(base: dict[str, Any], n: int) -> dict[str, Any]:
    """Resize a preset's field dict (given for its own N0 followers) to ``n`` followers.

    The rule (documented in docs/env.md): follower i of the resized platoon takes the
    values of the preset's follower ((i - 1) mod N0) + 1 for every per-follower field
    given as a sequence, and that follower's initial gap to its predecessor, speed and
    acceleration; positions are rebuilt from the gaps behind the preset's leader.
    Fields given as scalars are broadcast by :class:`PlatoonConfig` as usual.
    """
    n0 = int(base["n_followers"])
    out = dict(base, n_followers=n)
    if n == n0:
        return out
    for name in PER_FOLLOWER_FIELDS:
        v = base.get(name)
        if v is not None and np.ndim(v) == 1:
            out[name] = tuple(float(v[(i - 1) % n0]) for i in range(1, n + 1))
    if base.get("initial_state") is not None:
        x = np.asarray(base["initial_state"], dtype=float)
        gaps = x[:-1, 0] - x[1:, 0]
        x0 = np.zeros((n + 1, 3))
        x0[0] = x[0]
        for i in range(1, n + 1):
            j = (i - 1) % n0
            x0[i] = x[1 + j]
            x0[i, 0] = x0[i - 1, 0] - gaps[j]
        out["initial_state"] = x0
    return out


def _build(base: dict[str, Any], overrides: dict[str, Any]) -> PlatoonConfig:
    """``PlatoonConfig`` of a preset's ``base`` fields with ``overrides``; an override of
    ``n_followers`` resizes the preset's own per-follower fields (:func:`tile_followers`)
    before the other overrides apply."""
    n = overrides.get("n_followers", base["n_followers"])
    fields = tile_followers(base, n) if isinstance(n, int) and n >= 1 else dict(base)
    fields.update(overrides)
    return PlatoonConfig(**fields)



#: Section V of the paper: initial states x_0(0), ..., x_4(0) [m, m/s, m/s^2].
PAPER_INITIAL_STATE = (
    (23.0, 2.0, 0.0),
    (18.0, 2.5, 1.0),
    (11.0, 3.0, 1.5),
    (6.0, 1.5, 0.8),
    (1.0, 2.0, 1.2),
)


def paper_example(**overrides: Any) -> PlatoonConfig:
    """The worked example of Section V, with every number the paper gives.

    N = 4, tau = 0.5, d_i = 2, r_i = 1, omega = (6, 3, 8, 5), mu = (12, 10, 1, 5),
    T = 10 and the initial states of :data:`PAPER_INITIAL_STATE`. The paper gives no
    epsilon (we use :data:`DEFAULT_EPSILON`) and no time step: dt = 0.01 keeps the
    piecewise-constant env close to the paper's continuous-time game. Keyword
    ``overrides`` replace any field (e.g. ``collision_avoidance="terminal"``); with
    ``n_followers=n`` the per-follower values are repeated cyclically
    (:func:`tile_followers`).
    """
    base: dict[str, Any] = dict(
        n_followers=4,
        tau=0.5,
        leader_tau=0.5,
        spacing=2.0,
        safe_distance=1.0,
        omega=(6.0, 3.0, 8.0, 5.0),
        mu=(12.0, 10.0, 1.0, 5.0),
        epsilon=DEFAULT_EPSILON,
        horizon=10.0,
        dt=0.01,
        initial_state=PAPER_INITIAL_STATE,
        name="paper_example",
    )
    return _build(base, overrides)


def paper_random(**overrides: Any) -> PlatoonConfig:
    """RL scenario: the paper example on a coarser grid (dt = 0.1, K = 100 steps) with
    random initial states around it: sigma = (0.5 m, 0.5 m/s, 0.3 m/s^2) per follower,
    and a physical input bound u_max = :data:`RL_U_MAX`."""
    base: dict[str, Any] = dict(
        dt=0.1, init_noise=(0.5, 0.5, 0.3), u_max=RL_U_MAX, name="paper_random"
    )
    base.update(overrides)
    return paper_example(**base)


def leader_profile(
    segments: Sequence[tuple[float, float, float]], horizon: float, dt: float
) -> NDArray[np.float64]:
    """Piecewise-constant leader command u_0 (K,) [m/s^2] on the grid t_k = k dt.

    ``segments`` are ``(t_start, t_end, u)`` triples: u_0 = u on the steps whose start
    time lies in [t_start, t_end); 0 elsewhere. Later segments override earlier ones.
    """
    K = int(round(horizon / dt))
    t = dt * np.arange(K)
    u = np.zeros(K)
    for t0, t1, val in segments:
        # a step belongs to [t0, t1) if its start does (1e-9 guards the float grid)
        u[(t >= t0 - 1e-9 * dt) & (t < t1 - 1e-9 * dt)] = val
    return u


def _grid(overrides: dict[str, Any], dt: float = 0.1, horizon: float = 10.0) -> tuple[
    float, float
]:
    return float(overrides.get("horizon", horizon)), float(overrides.get("dt", dt))


def _highway_state(n: int, speed: float = HIGHWAY_SPEED, gap: float = 2.0) -> NDArray[
    np.float64
]:
    x0 = np.zeros((n + 1, 3))
    x0[:, 0] = -gap * np.arange(n + 1)
    x0[:, 1] = speed
    return x0


def closing_in(**overrides: Any) -> PlatoonConfig:
    """Followers faster than the leader with small gaps (see the module docstring)."""
    x0 = np.array(
        [[0.0, 10.0, 0.0], [-1.5, 11.5, 0.0], [-3.0, 12.0, 0.0], [-4.5, 12.5, 0.0],
         [-6.0, 13.0, 0.0]]
    )
    base: dict[str, Any] = dict(
        n_followers=4, tau=0.5, leader_tau=0.5, spacing=2.0, safe_distance=1.0,
        omega=PAPER_OMEGA, mu=PAPER_MU, horizon=10.0, dt=0.1, initial_state=x0,
        name="closing_in",
    )
    return _build(base, overrides)


def _leader_scenario(
    name: str, segments: Sequence[tuple[float, float, float]], overrides: dict[str, Any]
) -> PlatoonConfig:
    horizon, dt = _grid(overrides)
    base: dict[str, Any] = dict(
        n_followers=4, tau=0.5, leader_tau=0.5, spacing=2.0, safe_distance=1.0,
        omega=PAPER_OMEGA, mu=PAPER_MU, horizon=horizon, dt=dt,
        initial_state=_highway_state(4), leader_accel=leader_profile(segments, horizon, dt),
        name=name,
    )
    return _build(base, overrides)


#: (t_start, t_end, u_0) segments of the leader-profile scenarios.
BRAKING = ((1.0, 3.0, -4.0),)
ACCELERATING = ((1.0, 3.0, 3.0),)
STOP_AND_GO = ((1.0, 3.0, -4.0), (5.0, 7.0, 4.0))


def leader_braking(**overrides: Any) -> PlatoonConfig:
    """Highway platoon, leader brakes at -4 m/s^2 on [1, 3) s (see the module docstring)."""
    return _leader_scenario("leader_braking", BRAKING, overrides)


def leader_accelerating(**overrides: Any) -> PlatoonConfig:
    """Highway platoon, leader accelerates at +3 m/s^2 on [1, 3) s."""
    return _leader_scenario("leader_accelerating", ACCELERATING, overrides)


def stop_and_go(**overrides: Any) -> PlatoonConfig:
    """Highway platoon, leader brakes on [1, 3) s and accelerates again on [5, 7) s."""
    return _leader_scenario("stop_and_go", STOP_AND_GO, overrides)


def heterogeneous_lags(**overrides: Any) -> PlatoonConfig:
    """The paper example with engine lags tau = (0.2, 0.5, 1.0, 1.5) s on dt = 0.1."""
    n = overrides.get("n_followers", 4)
    lags = tile_followers({"n_followers": 4, "tau": (0.2, 0.5, 1.0, 1.5)}, n)["tau"]
    base: dict[str, Any] = dict(tau=lags, dt=0.1, name="heterogeneous_lags")
    base.update(overrides)
    return paper_example(**base)


def long_platoon(**overrides: Any) -> PlatoonConfig:
    """The paper example tiled to ``n_followers`` followers (default 50) on dt = 0.1."""
    base: dict[str, Any] = dict(n_followers=50, dt=0.1, name="long_platoon")
    base.update(overrides)
    return paper_example(**base)


def _realistic(factory: Callable[..., PlatoonConfig], name: str,
               overrides: dict[str, Any], **extra: Any) -> PlatoonConfig:
    base: dict[str, Any] = dict(REALISTIC_INFORMATION, name=name, **extra)
    dt = float(overrides.get("dt", 0.1))
    if dt != 0.1 and "v2v_delay" not in overrides:  # keep the delay at 0.1 s
        from platoon_env.core.information import delay_steps

        base["v2v_delay"] = delay_steps(0.1, dt)
    base.update(overrides)
    return factory(**base)


def paper_random_realistic(**overrides: Any) -> PlatoonConfig:
    """``paper_random`` with :data:`REALISTIC_INFORMATION` (the delay stays 0.1 s on
    another ``dt``)."""
    return _realistic(paper_random, "paper_random_realistic", overrides)


def leader_braking_realistic(**overrides: Any) -> PlatoonConfig:
    """``leader_braking`` with :data:`REALISTIC_INFORMATION`."""
    return _realistic(leader_braking, "leader_braking_realistic", overrides)


def leader_braking_plf(**overrides: Any) -> PlatoonConfig:
    """``leader_braking_realistic`` with the predecessor-leader topology."""
    return _realistic(leader_braking, "leader_braking_plf", overrides,
                      topology="predecessor_leader")


SCENARIOS: dict[str, Callable[..., PlatoonConfig]] = {
    "paper_example": paper_example,
    "paper_random": paper_random,
    "closing_in": closing_in,
    "leader_braking": leader_braking,
    "leader_accelerating": leader_accelerating,
    "stop_and_go": stop_and_go,
    "heterogeneous_lags": heterogeneous_lags,
    "long_platoon": long_platoon,
    "paper_random_realistic": paper_random_realistic,
    "leader_braking_realistic": leader_braking_realistic,
    "leader_braking_plf": leader_braking_plf,
}

#: The two presets of the paper (a subset of :data:`SCENARIOS`).
PRESETS: dict[str, Callable[..., PlatoonConfig]] = {
    "paper_example": paper_example,
    "paper_random": paper_random,
}


def all_presets() -> dict[str, Callable[..., PlatoonConfig]]:
    """Every named scenario (name -> factory taking field overrides): :data:`SCENARIOS`."""
    return dict(SCENARIOS)


def make_config(name: str, **overrides: Any) -> PlatoonConfig:
    """A named scenario (see :data:`SCENARIOS`), with field overrides."""
    try:
        factory = SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; known: {sorted(SCENARIOS)}") from None
    return factory(**overrides)
