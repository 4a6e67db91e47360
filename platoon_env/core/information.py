"""Imperfect information: sensor noise, V2V delay and packet loss, information topologies.

What follower i *knows* at step k, as opposed to the true state the game is scored on
(rewards and PIs always use the true state). Pure functions of an :class:`InfoState` (the
V2V buffers and the current measurement noise of a platoon, or of a batch of them) and of
random draws, written against the Array-API namespace of their inputs
(:func:`platoon_env.core.game.namespace`): the numpy env runs them on B platoons with draws
from its own generators (:func:`draw`, :func:`draw_per_platoon`), so a seeded env
reproduces them, and :mod:`platoon_env.jax` runs the same functions on one platoon's
``jax.numpy`` arrays, with draws from its keys and its config's constants as traced
arrays (any object with :class:`InfoParams`' attributes stands for the model). The model
and its equations are in docs/information.md; in short:

**Sensor noise** (``config.sensor_noise`` = (sigma_p, sigma_v, sigma_a)): follower i
measures its gap error, relative velocity and relative acceleration as::

    y~_i(k) = y_i(k) + n_i(k),   n_i(k) ~ N(0, diag(sigma_p^2, sigma_v^2, sigma_a^2)),

independent over vehicles and steps, and computes every derived observation field from
the measurement, knowing its own state exactly: the safety margin gets n_p, and the
free-response prediction (``pred_*``), which needs the predecessor's acceleration
a_{i-1} = a_i + y_a, gets::

    yhat~_i = yhat_i + [n_p + s n_v + c0_{i-1}(s) n_a,  n_v + c1_{i-1}(s) n_a,  c2_{i-1}(s) n_a]

with s = T - t_k and c0, c1, c2 the entries of e^{s A_{i-1}} (:mod:`platoon_env.core.model`).

**V2V messages.** At step k every vehicle j broadcasts m_j(k) = (x_j(k), u_j(k-1)): its
state and the input it applied on the previous step (u_j(-1) = 0). Follower i listens on
one link (``predecessor``: j = i-1; it uses the input, the observation's
``predecessor_input``) or two (topologies ``predecessor_leader``: also j = 0;
``two_predecessor``: also j = max(i-2, 0)). A message sent at step k arrives at step
k + d (``config.v2v_delay`` = d) unless it is lost (probability ``config.packet_loss``
= p, an independent Bernoulli draw per receiving link and step; the two links of
vehicle 1, both from the leader, are one reception); the follower holds the last
message it received::

    r_i(k) = m_j(k - d)   if k - d >= 1 and the message was not lost,   else r_i(k-1),
    r_i(0) = m_j(0)       (the platoon exchanges its state before the start)

With d = 0 and p = 0 this is the perfect link: ``predecessor_input`` = u_{i-1}(k-1).

**Topologies** append four fields to the 12 of :data:`platoon_env.core.sim.OBS_FIELDS`, from
the received message of vehicle j and the follower's own (exact) current state::

    <j>_gap_error = p_j^r - p_i - D_i,  <j>_rel_velocity = v_j^r - v_i,
    <j>_rel_acceleration = a_j^r - a_i, <j>_input = u_j^r,   D_i = d_{j+1} + ... + d_i

(the received state is the sender's at send time, so a delay makes it stale by d dt).
:func:`obs_fields` names the layout of a config. With every option at its default
the env uses none of this: its observations are exactly those of perfect information.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from platoon_env.core.config import PlatoonConfig
from platoon_env.core.game import NUMPY_NAMESPACE, namespace
from platoon_env.core.model import Model

__all__ = [
    "EXTRA_FIELDS",
    "LINKS",
    "Draws",
    "InfoModel",
    "InfoParams",
    "InfoState",
    "delay_steps",
    "draw",
    "draw_per_platoon",
    "info_model",
    "info_columns",
    "init",
    "obs_dim",
    "obs_fields",
    "observe_fields",
    "observe_into",
    "topology_fields",
    "remote_sources",
    "step",
]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
Bools = NDArray[np.bool_]
Array = Any  # an Array-API array (numpy, jax.numpy, ...)

#: The 12 base fields (as :data:`platoon_env.core.sim.OBS_FIELDS`; repeated here so that this
#: module does not import the sim, which imports it).
BASE_FIELDS = (
    "gap_error", "rel_velocity", "rel_acceleration", "pred_gap_error",
    "pred_rel_velocity", "pred_rel_acceleration", "safety_margin", "time_to_go",
    "predecessor_input", "omega", "mu", "tau",
)

#: Fields a topology appends to the 12 base ones (module docstring).
EXTRA_FIELDS: dict[str, tuple[str, ...]] = {
    "predecessor": (),
    "predecessor_leader": (
        "leader_gap_error",  # p_0^r - p_i - (d_1 + ... + d_i) [m]
        "leader_rel_velocity",  # v_0^r - v_i [m/s]
        "leader_rel_acceleration",  # a_0^r - a_i [m/s^2]
        "leader_input",  # u_0^r, the leader's input on the step before it sent [m/s^2]
    ),
    "two_predecessor": (
        "pred2_gap_error",  # p_j^r - p_i - (d_{j+1} + ... + d_i), j = max(i-2, 0) [m]
        "pred2_rel_velocity",  # v_j^r - v_i [m/s]
        "pred2_rel_acceleration",  # a_j^r - a_i [m/s^2]
        "pred2_input",  # u_j^r [m/s^2]
    ),
}

#: The links of a follower, in the order of the per-link arrays: the predecessor's, then
#: (topologies only) the remote vehicle's (the leader or vehicle i-2).
LINKS = ("predecessor", "remote")


def topology_fields(topology: str) -> tuple[str, ...]:
    """The observation layout under ``topology``: the 12 base fields, then the
    topology's (:data:`EXTRA_FIELDS`)."""
    return BASE_FIELDS + EXTRA_FIELDS[topology]


def obs_fields(config: PlatoonConfig) -> tuple[str, ...]:
    """The observation layout of ``config``: :func:`topology_fields` of its topology."""
    return topology_fields(config.topology)


def obs_dim(config: PlatoonConfig) -> int:
    """Length of a follower's observation under ``config`` (12, or 16 with a topology)."""
    return len(obs_fields(config))


def delay_steps(seconds: float, dt: float) -> int:
    """A V2V delay in seconds as a whole number of env steps: round(seconds / dt), halves
    rounded up (0.05 s on dt = 0.1 is 1 step), to 1e-9 relative so that 0.3 / 0.1 is 3.
    The env's delay is a whole number of steps because messages are exchanged once a
    step; a delay between grid points is received at the next step."""
    s, h = float(seconds), float(dt)
    if not (math.isfinite(s) and s >= 0):
        raise ValueError(f"seconds must be finite and >= 0, got {seconds!r}")
    if not (math.isfinite(h) and h > 0):
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    return int(math.floor(s / h * (1 + 1e-9) + 0.5))


def remote_sources(config: PlatoonConfig) -> I64:
    """(N,) the vehicle j whose V2V state follower i receives on its second link: 0 (the
    leader) for ``predecessor_leader``, max(i-2, 0) for ``two_predecessor``; i-1 (the
    predecessor, no second link) for ``predecessor``."""
    i = np.arange(1, config.n_followers + 1)
    if config.topology == "predecessor_leader":
        return np.zeros(i.size, dtype=np.int64)
    if config.topology == "two_predecessor":
        return np.maximum(i - 2, 0).astype(np.int64)
    return (i - 1).astype(np.int64)


class InfoParams(Protocol):
    """What the information model's functions read from their ``model`` argument: an
    :class:`InfoModel` (which :func:`info_model` derives from a
    :class:`~platoon_env.core.model.Model`; pass the Model itself), or any object with
    these attributes (the JAX backend passes its traced arrays this way). The sizes,
    flags and index arrays select branches and shapes; ``loss``, ``sigma``,
    ``remote_spacing`` and the free-response rows may be traced."""

    @property
    def delay(self) -> int: ...  # d [steps]
    @property
    def loss(self) -> Any: ...  # () p
    @property
    def sigma(self) -> Any: ...  # (3,) sensor noise std [m, m/s, m/s^2]
    @property
    def source(self) -> Any: ...  # (N,) int, the remote vehicle j of follower i
    @property
    def remote_spacing(self) -> Any: ...  # (N,) D_i [m]
    @property
    def same_link(self) -> Any: ...  # (N,) bool, the remote vehicle is the predecessor
    @property
    def n_links(self) -> int: ...  # L: 1 or 2
    @property
    def n_channels(self) -> int: ...  # C: 1 or 5
    @property
    def noisy(self) -> bool: ...  # sigma > 0 somewhere
    @property
    def lossy(self) -> bool: ...  # p > 0
    @property
    def n_followers(self) -> int: ...  # N
    @property
    def n_steps(self) -> int: ...  # K
    @property
    def horizon(self) -> float: ...  # T [s]
    @property
    def dt(self) -> float: ...  # [s]
    def free_rows(self, k: Any) -> Any: ...  # (..., 3, N+1) c0, c1, c2 of e^{(T-t_k)A_i}


@dataclass(frozen=True, eq=False)
class InfoModel:
    """The per-config constants of the information model (:func:`info_model`)."""

    delay: int  # d [steps]
    loss: float  # p
    sigma: F64  # (3,) sensor noise std [m, m/s, m/s^2]
    topology: str
    source: I64  # (N,) the remote vehicle j of follower i (topologies; else the predecessor)
    remote_spacing: F64  # (N,) D_i = d_{j+1} + ... + d_i [m]
    same_link: Bools  # (N,) the remote vehicle is the predecessor (one reception)
    n_links: int  # 1 (predecessor) or 2
    n_channels: int  # 1 (u_{i-1}) or 5 (u_{i-1}, then p_j, v_j, a_j, u_j)
    n_followers: int  # N
    n_steps: int  # K
    horizon: float  # T [s]
    dt: float  # [s]
    free_group: F64  # (K+1, 3, n_g) the model's free-response table per lag group
    gidx: I64  # (N+1,) lag group of each vehicle

    @functools.cached_property
    def noisy(self) -> bool:  # cached: read on every step
        return bool(np.any(self.sigma > 0))

    @property
    def lossy(self) -> bool:
        return self.loss > 0

    def free_rows(self, k: I64) -> F64:
        """(..., 3, N+1) c0, c1, c2 of e^{(T-t_k)A_i} at the steps k (...,)
        (:meth:`platoon_env.core.model.Model.free_rows`)."""
        return self.free_group[k][..., self.gidx]


def info_model(model: Model) -> InfoModel:
    """The :class:`InfoModel` of a model's config (cached on the model)."""
    out: InfoModel | None = model.cache.information
    if out is not None:
        return out
    cfg = model.config
    i = np.arange(1, cfg.n_followers + 1)
    source = remote_sources(cfg)
    cum = np.concatenate([[0.0], np.cumsum(np.asarray(cfg.spacing, dtype=float))])
    remote_spacing = cum[i] - cum[source]  # d_{j+1} + ... + d_i
    topo = cfg.topology != "predecessor"
    out = InfoModel(
        delay=int(cfg.v2v_delay),
        loss=float(cfg.packet_loss),
        sigma=np.array(cfg.sensor_noise, dtype=float),
        topology=cfg.topology,
        source=source,
        remote_spacing=remote_spacing,
        same_link=source == i - 1,
        n_links=2 if topo else 1,
        n_channels=5 if topo else 1,
        n_followers=cfg.n_followers,
        n_steps=model.n_steps,
        horizon=float(cfg.horizon),
        dt=float(cfg.dt),
        free_group=model.free_group,
        gidx=model.gidx,
    )
    for a in (out.sigma, out.source, out.remote_spacing, out.same_link):
        a.setflags(write=False)
    model.cache.information = out
    return out


class InfoState(NamedTuple):
    """What a platoon's followers know beyond their own state. Every field has the same
    leading axes ``...``: (B,) in the numpy env (``platoon_env.envs.batch`` replaces rows
    of them as of a :class:`SimState`), none for one JAX platoon (``vmap`` adds them)."""

    inflight: Array  # (..., d, N, C) messages sent at steps k-d+1 .. k, oldest first
    received: Array  # (..., N, C) held message: u_{i-1}, then (topologies) p_j, v_j, a_j, u_j
    sent_at: Array  # (..., N, L) int, step at which the held message of each link was sent
    lost: Array  # (..., N, L) bool, the message due on this step was lost
    n_lost: Array  # (..., N, L) int, messages lost so far this episode
    noise: Array  # (..., N, 3) sensor noise of the current measurement [m, m/s, m/s^2]


class Draws(NamedTuple):
    """Random numbers of one step (or reset); ``None`` where not needed (the JAX env
    passes zeros instead, which the functions ignore as they ignore None)."""

    loss: Array | None  # (..., N, L) uniforms in [0, 1): lost if < p (steps only, p > 0)
    noise: Array | None  # (..., N, 3) standard normals (sigma > 0)


def _draw_one(im: InfoModel, n: int, rng: np.random.Generator, batch: int,
              with_loss: bool) -> Draws:
    # the order of the draws is part of the env's seeding contract: loss, then noise
    loss = rng.random((batch, n, im.n_links)) if with_loss and im.loss > 0 else None
    noise = rng.standard_normal((batch, n, 3)) if im.noisy else None
    return Draws(loss, noise)


def draw(model: Model, rng: np.random.Generator, batch: int = 1, *,
         step: bool = True) -> Draws:
    """The draws of a step (``step=True``) or a reset (no loss draws: the time-0
    message is always held) of ``batch`` platoons from one generator."""
    im = info_model(model)
    return _draw_one(im, model.n_followers, rng, batch, step)


def draw_per_platoon(model: Model, rngs: list[np.random.Generator], *,
                     step: bool = True) -> Draws:
    """The draws of ``len(rngs)`` platoons, platoon b from ``rngs[b]``: draw for draw
    what :func:`draw` gives a ParallelEnv owning ``rngs[b]`` (a batch of one)."""
    im = info_model(model)
    n = model.n_followers
    parts = [_draw_one(im, n, r, 1, step) for r in rngs]

    def cat(xs: list[F64 | None]) -> F64 | None:
        return None if not xs or xs[0] is None else np.concatenate(xs)  # type: ignore[arg-type]

    return Draws(cat([p.loss for p in parts]), cat([p.noise for p in parts]))


def _params(model: Model | InfoParams) -> InfoParams:
    """The constants the functions read: a Model's :func:`info_model`, else ``model``."""
    return info_model(model) if isinstance(model, Model) else model


def _int_dtype(xp: Any) -> Any:
    """The counters' integer type: int64 on numpy (as the env's step counters), else the
    namespace's default integer (JAX's int32 unless x64 is enabled)."""
    if xp is NUMPY_NAMESPACE:
        return np.int64
    return xp.__array_namespace_info__().default_dtypes()["integral"]


@functools.cache
def _link_of_channel(n_channels: int) -> NDArray[np.intp]:
    """(C,) the link each channel of a message arrives on (cached: read on every step)."""
    out = np.array([0] + [1] * (n_channels - 1), dtype=np.intp)
    out.setflags(write=False)
    return out


def _messages(im: InfoParams, x: Array, u_prev: Array) -> Array:
    """m (..., N, C): the message each follower listens to, as sent now (a new array)."""
    xp = namespace(x, u_prev)
    parts = [u_prev[..., :-1, None]]
    if im.n_channels > 1:
        parts += [xp.take(x, xp.asarray(im.source), axis=-2),
                  xp.take(u_prev, xp.asarray(im.source), axis=-1)[..., None]]
    return xp.concat(parts, axis=-1)


def _noise(im: InfoParams, draws: Draws, x: Array) -> Array:
    """(..., N, 3) the sensor noise of the measurement at the states x (..., N+1, 3)."""
    xp = namespace(x, draws.noise)
    if draws.noise is None or not im.noisy:
        return xp.zeros((*x.shape[:-2], im.n_followers, 3), dtype=x.dtype)
    return xp.asarray(draws.noise, dtype=x.dtype) * im.sigma


def init(model: Model | InfoParams, x: Array, draws: Draws) -> InfoState:
    """The information state at a reset from states x (..., N+1, 3): every follower
    holds the time-0 message; ``draws`` (:func:`draw` with ``step=False``) give the
    sensor noise of the first observation."""
    im = _params(model)
    xp = namespace(x)
    shape = (*x.shape[:-2], im.n_followers, im.n_links)
    m0 = _messages(im, x, xp.zeros(x.shape[:-1], dtype=x.dtype))
    ints = _int_dtype(xp)
    return InfoState(
        # placeholders, never delivered
        inflight=xp.repeat(m0[..., None, :, :], im.delay, axis=-3),
        received=m0,
        sent_at=xp.zeros(shape, dtype=ints),
        lost=xp.zeros(shape, dtype=xp.bool),
        n_lost=xp.zeros(shape, dtype=ints),
        noise=_noise(im, draws, x),
    )


def step(model: Model | InfoParams, info: InfoState, x: Array, u_prev: Array, k: Array,
         draws: Draws) -> InfoState:
    """The information state after a core step to states x (..., N+1, 3) at steps k
    (...,), the inputs of that step being u_prev (..., N+1) (module docstring). Pure."""
    im = _params(model)
    xp = namespace(x, u_prev, k)
    d, L = im.delay, im.n_links
    shape = (*x.shape[:-2], im.n_followers, L)
    m = _messages(im, x, u_prev)
    if d == 0:
        arrival, inflight = m, info.inflight
    else:
        arrival = info.inflight[..., 0, :, :]
        inflight = xp.concat([info.inflight[..., 1:, :, :], m[..., None, :, :]], axis=-3)
    sent = k - d  # (...,) when the arriving message was sent
    due = xp.broadcast_to((sent >= 1)[..., None, None], shape)
    if draws.loss is not None and im.lossy:
        lost = draws.loss < im.loss  # (..., N, L)
        if L > 1:  # vehicle 1's two links, both from the leader, are one reception
            remote = xp.where(xp.asarray(im.same_link), lost[..., 0], lost[..., 1])
            lost = xp.stack([lost[..., 0], remote], axis=-1)
        lost = lost & due
    else:
        lost = xp.zeros(shape, dtype=xp.bool)
    got = due & ~lost
    channels = xp.asarray(_link_of_channel(im.n_channels))
    received = xp.where(xp.take(got, channels, axis=-1), arrival, info.received)
    sent_at = xp.where(got, xp.astype(sent, info.sent_at.dtype)[..., None, None],
                       info.sent_at)
    return InfoState(
        inflight=inflight,
        received=received,
        sent_at=sent_at,
        lost=lost,
        n_lost=info.n_lost + xp.astype(lost, info.n_lost.dtype),
        noise=_noise(im, draws, x),
    )


#: The perfect-information fields the sensor noise enters (module docstring), in order.
NOISY_FIELDS = (0, 1, 2, 3, 4, 5, 6)


def _noise_terms(im: InfoParams, k: Array, noise: Array) -> tuple[Array, ...]:
    """What the sensor noise (..., N, 3) adds to each of :data:`NOISY_FIELDS` at steps
    k (...,), each (..., N): n_p, n_v, n_a to the measured errors, to ``pred_*``
    n_p + s n_v + c0 n_a, n_v + c1 n_a, c2 n_a (c of the predecessor, s = T - t_k), n_p
    to the safety margin."""
    xp = namespace(k, noise)
    K = im.n_steps
    kk = xp.minimum(k, K)
    to_go = im.horizon - im.dt * xp.astype(kk, noise.dtype)
    s = xp.where(kk >= K, xp.zeros_like(to_go), to_go)[..., None]
    c = im.free_rows(kk)[..., :-1]  # (..., 3, N): e^{sA} entries of vehicles 0..N-1
    n_p, n_v, n_a = noise[..., 0], noise[..., 1], noise[..., 2]
    return (n_p, n_v, n_a, n_p + s * n_v + c[..., 0, :] * n_a, n_v + c[..., 1, :] * n_a,
            c[..., 2, :] * n_a, n_p)


def _topology_terms(im: InfoParams, x: Array, received: Array) -> tuple[Array, ...]:
    """The topology's four fields (module docstring), each (..., N), from the states x
    (..., N+1, 3) and the held messages (..., N, 5)."""
    xi = x[..., 1:, :]
    return (received[..., 1] - xi[..., 0] - im.remote_spacing,
            received[..., 2] - xi[..., 1], received[..., 3] - xi[..., 2], received[..., 4])


def observe_fields(model: Model | InfoParams, x: Array, k: Array, info: InfoState,
                   F: Array) -> Array:
    """The observation fields (..., N, D) from the perfect-information fields F
    (..., N, 12) (:data:`BASE_FIELDS`) of the states x (..., N+1, 3) at steps k (...,):
    noise added to the measured fields and those derived from them, the received
    predecessor input in ``predecessor_input``, the topology's fields appended (module
    docstring). A new array; :func:`observe_into` is its in-place form on the sim's
    flat layout."""
    im = _params(model)
    xp = namespace(x, k, F)
    cols = [F[..., j] for j in range(F.shape[-1])]
    if im.noisy:
        for j, term in zip(NOISY_FIELDS, _noise_terms(im, k, info.noise), strict=True):
            cols[j] = cols[j] + term
    cols[8] = info.received[..., 0]
    if im.n_links > 1:
        cols += _topology_terms(im, x, info.received)
    return xp.stack(cols, axis=-1)


def observe_into(model: Model | InfoParams, x: F64, k: I64, info: InfoState, F: F64) -> F64:
    """:func:`observe_fields` on the flat layout of :func:`platoon_env.core.sim.observe`
    (numpy, B platoons): the fields (D, B (N+1)) from the perfect-information ones
    ``F`` (12, B (N+1)), which are modified in place and returned, or extended. It
    trades the new arrays for in-place rows on the sim's layout; the sums are the same."""
    im = _params(model)
    B, n1 = x.shape[0], x.shape[1]
    n = n1 - 1
    D = F.shape[0] + 4 * (im.n_links - 1)
    if D != F.shape[0]:
        out = np.zeros((D, F.shape[1]))
        out[: F.shape[0]] = F
    else:
        out = F
    V = out.reshape(D, B, n1)[:, :, :n]  # (D, B, N) view of the followers' slots
    if im.noisy:
        for j, term in zip(NOISY_FIELDS, _noise_terms(im, k, info.noise), strict=True):
            V[j] += term
    V[8] = info.received[..., 0]
    if im.n_links > 1:
        V[12:16] = _topology_terms(im, x, info.received)
    return out


def info_columns(model: Model | InfoParams, info: InfoState, k: Array) -> dict[str, Any]:
    """Per-follower info arrays of a platoon or a batch (docs/information.md, "What info
    reports"): ``sensor_noise`` (..., N, 3), ``v2v_received`` (..., N, C), ``v2v_age``
    (..., N, L) steps since the held message of each link was sent, ``v2v_lost``
    (..., N, L) the message due on this step was lost, ``v2v_lost_total`` (..., N, L).
    Fresh copies (``model`` is not read; it keeps the signature of the other
    functions)."""
    xp = namespace(k, info.noise)
    return {
        "sensor_noise": xp.asarray(info.noise, copy=True),
        "v2v_received": xp.asarray(info.received, copy=True),
        "v2v_age": k[..., None, None] - info.sent_at,
        "v2v_lost": xp.asarray(info.lost, copy=True),
        "v2v_lost_total": xp.asarray(info.n_lost, copy=True),
    }


#: Keys of :func:`info_columns` (added to the infos when the config's information is
#: imperfect; absent otherwise, so the default infos are unchanged).
INFO_KEYS = ("sensor_noise", "v2v_received", "v2v_age", "v2v_lost", "v2v_lost_total")
