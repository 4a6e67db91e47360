"""The one derivation of a config's arrays, shared by the sim, the baselines, NashConv
and the RL shaping (:func:`model_of` caches one :class:`Model` per config).

Vehicles are indexed leader first (0 = leader, 1..N the followers). With K = T/dt steps,
t_k = k dt and the exact zero-order-hold map x_{k+1} = Ad x_k + Bd u_k
(:func:`platoon_env.core.dynamics.zoh`)::

    e^{sA} = [[1, s, c0(s)], [0, 1, c1(s)], [0, 0, c2(s)]]          (dynamics.expA)
    x_i^free(T) = e^{(T - t_k) A_i} x_i(t_k)                          (free response)

The sim needs only the per-vehicle step coefficients and the free-response entries
c0, c1, c2 on the grid; these are built eagerly. The game-theoretic solvers group the
vehicles by engine lag (``group_tau`` the distinct lags, leader included, ``gidx[i]``
the group of vehicle i) and use, built on first access::

    G_g[k]   = Ad_g^{K-1-k} Bd_g = int_{t_k}^{t_{k+1}} e^{(T-s)A_g} B_g ds     (3,)
    x_i(K)   = Ad_i^{K-k0} x_i(k0) + sum_{k>=k0} G_i[k] u_i[k]

so the *step average* of the continuous signal B^T e^{(T-s)A^T} c over step k is
exactly G[k]^T c / dt. The "gramians" of the remaining horizon [t_k0, T] are::

    discrete:    Gamma_ab(k0) = (1/dt) sum_{k>=k0} G_a[k] G_b[k]^T
    continuous:  Gamma_ab(k0) = int_{t_k0}^T e^{(T-s)A_a} B_a B_b^T e^{(T-s)A_b^T} ds
                              = cross_gramian(tau_a, tau_b, T - t_k0)   (Psi(T - t_k0), eq. Psi)

and the leader's forced response L_g(k0) = sum_{k>=k0} G_g[k] u_0[k] (exact for both,
since u_0 is piecewise constant on the grid). Both Gamma's enter every solver in the
same places, which is why the continuous and the discretised games share one solver.
"""

from __future__ import annotations

import functools
import os
import threading
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from platoon_env.core import dynamics
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.dynamics import StepCoefficients, expA, lag_entries, step_coefficients

__all__ = [
    "MODEL_MEMORY_BUDGET",
    "FloatConstants",
    "Model",
    "ModelCache",
    "ThreadScratch",
    "estimated_model_bytes",
    "make_model",
    "model_of",
]

F64 = NDArray[np.float64]


def _read_only(*arrays: NDArray[Any]) -> None:
    for a in arrays:
        a.setflags(write=False)


class FloatConstants(NamedTuple):
    """A model's per-vehicle constants as Python floats (:attr:`Model.floats`), for the
    code that steps one platoon on floats (:mod:`platoon_env.core.sim_scalar`) and the
    leader's input of the batched step, where a numpy scalar operand costs a conversion
    at every use."""

    pa: list[float]  # (N+1,) step coefficients, leader first
    va: list[float]
    aa: list[float]
    pu: list[float]
    vu: list[float]
    au: list[float]
    spacing: list[float]  # (N,) d_i [m]
    safe: list[float]  # (N,) r_i [m]
    shift: list[float]  # (N,) d_i - r_i [m], as game.collision_term forms it
    mu: list[float]  # (N,)
    leader_u: list[float]  # (K,) [m/s^2]
    gidx: list[int]  # (N+1,) lag group of each vehicle
    static: list[list[float]]  # (N, 3) omega, mu, tau


@dataclass(eq=False)
class ThreadScratch:
    """What one thread's steps of a model reuse (:meth:`Model.thread_cache`), by block
    size B (platoons): the step coefficients tiled for B platoons with their scratch
    arrays, and views of a scratch observation-fields buffer of B platoons (both built
    and read by :mod:`platoon_env.core.sim`, whose types they are)."""

    coefficients: dict[int, Any] = field(default_factory=dict)
    fields: dict[int, Any] = field(default_factory=dict)


@dataclass(eq=False)
class ModelCache:
    """What a :class:`Model` derives on first use and may share between threads (the
    read-only tables). Every field is derived from the model: pickling and copying a
    model start an empty one."""

    #: Gamma_ab(k0) of :meth:`Model.gamma`, by (time_model, a, b, k0)
    gamma: dict[tuple[str, int, int, int], F64] = field(default_factory=dict)
    #: :meth:`Model.psi_remaining`, by lag group
    psi_remaining: dict[int, F64] = field(default_factory=dict)
    #: the batched step's free-response table (:mod:`platoon_env.core.sim`)
    free_table: tuple[list[F64], list[F64]] | None = None
    #: the batched step's per-vehicle constants tiled over B platoons, by B
    tiles: dict[int, Any] = field(default_factory=dict)
    #: the information model of the config (:mod:`platoon_env.core.information`)
    information: Any = None
    #: one :class:`ThreadScratch` per thread (:meth:`Model.thread_cache`)
    per_thread: threading.local = field(default_factory=threading.local)

    def __reduce__(self) -> tuple[type[ModelCache], tuple[()]]:
        # pickle and deepcopy: a copy starts empty (it is rebuilt on use, and a
        # threading.local cannot be copied)
        return (ModelCache, ())


@dataclass(frozen=True, eq=False)
class Model:
    """Read-only arrays derived from one :class:`PlatoonConfig` (module docstring).

    Build it with :func:`model_of` (cached per config) or :func:`make_model` (fresh).
    """

    config: PlatoonConfig
    coeffs: StepCoefficients  # per vehicle, (N+1,)
    tau: F64  # (N+1,) [s], leader first
    spacing: F64  # (N,) [m]
    safe: F64  # (N,) [m]
    omega: F64  # (N,)
    mu: F64  # (N,)
    leader_u: F64  # (K,) [m/s^2] the leader's input u_0 on each step
    free_group: F64  # (K+1, 3, n_g): e^{(T-t_k)A_g} entries (0,2), (1,2), (2,2) per lag group
    obs_static: F64  # (N, 3): omega, mu, tau per follower
    n_steps: int  # K = T / dt
    group_tau: F64  # (n_g,) distinct engine lags [s], leader included
    gidx: NDArray[np.int64]  # (N+1,) lag group of each vehicle
    cache: ModelCache = field(default_factory=ModelCache, compare=False, repr=False)

    def thread_cache(self) -> ThreadScratch:
        """The :class:`ThreadScratch` of this model private to the calling thread, for
        what two threads using the same model must not share (the step's scratch
        arrays). It is freed with its thread (a ``threading.local``), where entries keyed
        by thread id would stay, one set per thread that ever used the model."""
        local = self.cache.per_thread
        try:
            out: ThreadScratch = local.scratch
        except AttributeError:
            out = local.scratch = ThreadScratch()
        return out

    @functools.cached_property
    def floats(self) -> FloatConstants:
        """The per-vehicle constants as Python floats (:class:`FloatConstants`)."""
        co = self.coeffs
        return FloatConstants(
            pa=co.pa.tolist(), va=co.va.tolist(), aa=co.aa.tolist(),
            pu=co.pu.tolist(), vu=co.vu.tolist(), au=co.au.tolist(),
            spacing=self.spacing.tolist(),
            safe=self.safe.tolist(),
            shift=(np.asarray(self.spacing, dtype=float)
                   - np.asarray(self.safe, dtype=float)).tolist(),
            mu=self.mu.tolist(),
            leader_u=self.leader_u.tolist(),
            gidx=self.gidx.tolist(),
            static=self.obs_static.tolist(),
        )

    # ------------------------------------------------------------ scalars
    @property
    def dt(self) -> float:
        return self.config.dt

    @property
    def horizon(self) -> float:
        return self.config.horizon

    @property
    def epsilon(self) -> float:
        return self.config.epsilon

    @property
    def n_followers(self) -> int:
        return int(self.tau.size - 1)

    def free_row(self, k: int) -> F64:
        """(3, N+1): the entries c0, c1, c2 of e^{(T-t_k)A_i} per vehicle (k <= K)."""
        return self.free_group[k][:, self.gidx]

    def free_rows(self, k: NDArray[np.int64]) -> F64:
        """(B, 3, N+1): :meth:`free_row` for each of the steps ``k`` (B,)."""
        return self.free_group[k][:, :, self.gidx]

    @property
    def free_coeffs(self) -> F64:
        """(K+1, 3, N+1): :meth:`free_row` for every step (a full table; the model keeps
        only the per-lag-group one, so this allocates (K+1) x 3 x (N+1) floats)."""
        return self.free_group[:, :, self.gidx]

    # ------------------------------------------------------------ lag groups

    @property
    def n_groups(self) -> int:
        return int(self.group_tau.size)

    @property
    def followers_homogeneous(self) -> bool:
        """All followers share one lag."""
        return bool(np.all(self.tau[1:] == self.tau[1]))

    @functools.cached_property
    def spacing_hat(self) -> F64:
        """(N, 3): d_hat_i = [d_i, 0, 0]."""
        out = np.zeros((self.n_followers, 3))
        out[:, 0] = self.config.spacing
        _read_only(out)
        return out

    @functools.cached_property
    def safe_hat(self) -> F64:
        """(N, 3): r_hat_i = [r_i, 0, 0]."""
        out = np.zeros((self.n_followers, 3))
        out[:, 0] = self.config.safe_distance
        _read_only(out)
        return out

    # ------------------------------------------------------------ horizon tables
    @functools.cached_property
    def G(self) -> F64:
        """(n_g, K, 3): G_g[k] = Ad_g^{K-1-k} Bd_g (closed form)."""
        _, Bd = dynamics.zoh(self.group_tau, self.dt)
        out = dynamics.reachability_closed_form(Bd, self.group_tau, self.n_steps, self.dt)
        _read_only(out)
        return out

    @functools.cached_property
    def W_suffix(self) -> F64:
        """(n_g, K+1, 3, 3): sum_{k>=k0} G_g[k] G_g[k]^T."""
        G, K = self.G, self.n_steps
        GG = np.einsum("gkj,gkl->gkjl", G, G)
        out = np.zeros((self.n_groups, K + 1, 3, 3))
        out[:, :K] = np.cumsum(GG[:, ::-1], axis=1)[:, ::-1]
        _read_only(out)
        return out

    @functools.cached_property
    def L_suffix(self) -> F64:
        """(n_g, K+1, 3): sum_{k>=k0} G_g[k] u_0[k]."""
        G, K = self.G, self.n_steps
        out = np.zeros((self.n_groups, K + 1, 3))
        out[:, :K] = np.cumsum((G * self.leader_u[None, :, None])[:, ::-1], axis=1)[:, ::-1]
        _read_only(out)
        return out

    @functools.cached_property
    def u0sq_suffix(self) -> F64:
        """(K+1,): dt sum_{k>=k0} u_0[k]^2."""
        K = self.n_steps
        out = np.zeros(K + 1)
        out[:K] = self.dt * np.cumsum((self.leader_u**2)[::-1])[::-1]
        _read_only(out)
        return out

    @functools.cached_property
    def leader_traj(self) -> F64:
        """(K+1, 3): the leader's state on the grid (the env's arithmetic)."""
        co = self.coeffs
        lead_c = StepCoefficients(co.dt, *(np.asarray(a)[:1] for a in co[1:]))
        out = dynamics.integrate_zoh(
            self.config.x0[:1].copy(), self.leader_u[:, None], lead_c
        )[:, 0, :]
        _read_only(out)
        return out

    # ------------------------------------------------------------- free response
    def free(self, g: int, k0: int) -> F64:
        """e^{(T - t_k0) A_g}, (3, 3)."""
        return expA(self.group_tau[g], (self.n_steps - k0) * self.dt)

    # ------------------------------------------------------------- gramians
    def gamma(self, a: int, b: int, k0: int, time_model: str) -> F64:
        """Gamma_ab(k0) of the module docstring, (3, 3), for ``time_model`` in
        {"discrete", "continuous"}; cached."""
        table = self.cache.gamma
        key = (time_model, a, b, k0)
        out = table.get(key)
        if out is not None:
            return out
        if time_model == "discrete":
            if a == b:
                out = self.W_suffix[a, k0] / self.dt
            else:
                out = np.einsum("kj,kl->jl", self.G[a, k0:], self.G[b, k0:]) / self.dt
        elif a == b:
            out = self.psi_remaining(a)[k0]
        else:
            s = (self.n_steps - k0) * self.dt
            out = dynamics.gramian_batch(self.group_tau[a], self.group_tau[b], np.array([s]))[0]
        out.setflags(write=False)
        if len(table) > 100_000:
            table.clear()
        table[key] = out
        return out

    def psi_remaining(self, g: int) -> F64:
        """Psi_g(T - t_k0) for every k0 = 0..K, (K+1, 3, 3): computed once, on first use
        (so that continuous-time re-solves only look it up)."""
        out = self.cache.psi_remaining.get(g)
        if out is None:
            s = (self.n_steps - np.arange(self.n_steps + 1, dtype=float)) * self.dt
            out = self.psi_table(g, np.asarray(s, dtype=float))
            out.setflags(write=False)
            self.cache.psi_remaining[g] = out
        return out

    def psi_table(self, g: int, s: F64) -> F64:
        """Psi_g(s) (eq. Psi) for an array of s, (len(s), 3, 3)."""
        return dynamics.gramian_batch(self.group_tau[g], self.group_tau[g], s)

    # --- collision solver
    @functools.cached_property
    def zoh_tables(self) -> tuple[F64, F64, F64]:
        """Per vehicle, leader first: Ad (N+1, 3, 3), Bd (N+1, 3) (:func:`dynamics.zoh`,
        once per lag group) and G (N+1, K, 3), G[i, k] = Ad_i^{K-1-k} Bd_i by
        :func:`dynamics.reachability` (Ad multiplied out step by step; :attr:`G` is the
        closed form, per group, and differs in the last bits). The horizon [k0, K) uses
        G[:, k0:]. ``platoon_env.baselines.collision`` solves on these tables, so that its
        results do not depend on which form of G a caller built."""
        Ad, Bd = dynamics.zoh(self.group_tau, self.dt)
        G = dynamics.reachability(Ad, Bd, self.n_steps)
        out = (Ad[self.gidx], Bd[self.gidx], G[self.gidx])
        _read_only(*out)
        return out


#: Memory a model may allocate when it is built [bytes]: its per-step tables hold
#: about 4 (K+1) (n_g + 1) floats (K steps, n_g distinct lags). A config beyond it is
#: refused with the estimate before anything is allocated.
MODEL_MEMORY_BUDGET = 2 * 1024**3


def estimated_model_bytes(config: PlatoonConfig) -> int:
    """Bytes :func:`make_model` allocates for ``config`` (its eager tables)."""
    n_g = len({config.leader_tau, *config.tau})  # type: ignore[misc]
    K = config.n_steps
    return 8 * (K + 1) * (3 * n_g + 3) + 8 * 16 * config.n_vehicles


#: An upper estimate of what one vehicle costs an env [bytes]: the model's per-vehicle
#: arrays (about 16 floats), the config's per-vehicle tuples of Python floats, the step
#: state and a ParallelEnv's per-agent observation and info dicts (Python objects of a
#: few hundred bytes each).
BYTES_PER_VEHICLE = 4096


def machine_memory_bytes() -> int | None:
    """Physical memory of this machine [bytes], ``None`` where the OS does not say."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def check_size(config: PlatoonConfig) -> None:
    """``MemoryError`` naming ``n_followers`` when ``BYTES_PER_VEHICLE`` x (N + 1)
    exceeds the machine's memory (:func:`machine_memory_bytes`): such a platoon would
    swap or be killed after minutes of construction, so it is refused before any
    per-vehicle work."""
    memory = machine_memory_bytes()
    need = BYTES_PER_VEHICLE * config.n_vehicles
    if memory is not None and need > memory:
        raise MemoryError(
            f"n_followers = {config.n_followers} needs about {need / 2**30:.1f} GiB "
            f"({BYTES_PER_VEHICLE} bytes per vehicle), more than this machine's "
            f"{memory / 2**30:.1f} GiB of memory: use fewer followers"
        )


def make_model(config: PlatoonConfig) -> Model:
    """A fresh :class:`Model` of ``config`` (see :func:`model_of` for the cached one).

    Raises:
        MemoryError: the tables would exceed :data:`MODEL_MEMORY_BUDGET` (the message
            gives the estimate and the fields that drive it), or the platoon would not
            fit in the machine's memory (:func:`check_size`, naming ``n_followers``).
    """
    check_size(config)
    need = estimated_model_bytes(config)
    if need > MODEL_MEMORY_BUDGET:
        raise MemoryError(
            f"the model of this config needs about {need / 2**30:.1f} GiB "
            f"(K = horizon/dt = {config.n_steps} steps x distinct lags), over "
            f"MODEL_MEMORY_BUDGET = {MODEL_MEMORY_BUDGET / 2**30:.1f} GiB: increase dt "
            "or shorten the horizon"
        )
    tau = np.concatenate([[config.leader_tau], np.asarray(config.tau, dtype=float)])
    group_tau, gidx = np.unique(tau, return_inverse=True)
    K = config.n_steps
    la = np.zeros(K) if config.leader_accel is None else np.array(config.leader_accel)
    to_go = config.horizon - config.dt * np.arange(K + 1)
    to_go[-1] = 0.0
    free = np.empty((K + 1, 3, group_tau.size))
    for row, c in enumerate(lag_entries(group_tau[None, :], to_go[:, None])):
        free[:, row, :] = c
    # entries (0,1) = s and (0,0) = (1,1) = 1 are applied in sim's free-response code
    omega = np.array(config.omega)
    mu = np.array(config.mu)
    model = Model(
        config=config,
        coeffs=step_coefficients(tau, config.dt),
        tau=tau,
        spacing=np.array(config.spacing),
        safe=np.array(config.safe_distance),
        omega=omega,
        mu=mu,
        leader_u=la,
        free_group=free,
        group_tau=group_tau,
        gidx=gidx.astype(np.int64),
        obs_static=np.stack([omega, mu, tau[1:]], axis=-1),
        n_steps=K,
    )
    _read_only(model.tau, model.spacing, model.safe, model.omega, model.mu, model.leader_u,
               model.free_group, model.group_tau, model.gidx, model.obs_static,
               *model.coeffs[1:])
    return model


@functools.lru_cache(maxsize=32)
def model_of(config: PlatoonConfig) -> Model:
    """The :class:`Model` of ``config``, built once and cached (configs are frozen)."""
    return make_model(config)
