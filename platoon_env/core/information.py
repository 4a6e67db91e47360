"""Imperfect information: sensor noise, V2V delay and packet loss, information topologies.

What follower i *knows* at step k, as opposed to the true state the game is scored on
(rewards and PIs always use the true state). numpy only; pure functions of an
:class:`InfoState` (the V2V buffers and the current measurement noise of B platoons)
and of random draws made by the adapters' own generators (:func:`draw`,
:func:`draw_per_platoon`), so a seeded env reproduces them. The model and its equations
are in docs/information.md; in short:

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

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from platoon_env.core.config import PlatoonConfig
from platoon_env.core.model import Model

__all__ = [
    "EXTRA_FIELDS",
    "LINKS",
    "Draws",
    "InfoModel",
    "InfoState",
    "delay_steps",
    "draw",
    "draw_per_platoon",
    "info_model",
    "init",
    "obs_dim",
    "obs_fields",
    "topology_fields",
    "remote_sources",
    "step",
]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
Bools = NDArray[np.bool_]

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

    @property
    def noisy(self) -> bool:
        return bool(np.any(self.sigma > 0))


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
    )
    for a in (out.sigma, out.source, out.remote_spacing, out.same_link):
        a.setflags(write=False)
    model.cache.information = out
    return out


class InfoState(NamedTuple):
    """What B platoons' followers know beyond their own state. Every field has a leading
    batch axis (``platoon_env.envs.batch`` replaces rows of it as of a :class:`SimState`)."""

    inflight: F64  # (B, d, N, C) messages sent at steps k-d+1 .. k, oldest first
    received: F64  # (B, N, C) held message: u_{i-1}, then (topologies) p_j, v_j, a_j, u_j
    sent_at: I64  # (B, N, L) step at which the held message of each link was sent
    lost: Bools  # (B, N, L) the message due on this step was lost
    n_lost: I64  # (B, N, L) messages lost so far this episode
    noise: F64  # (B, N, 3) sensor noise of the current measurement [m, m/s, m/s^2]


class Draws(NamedTuple):
    """Random numbers of one step (or reset) of B platoons; ``None`` where not needed."""

    loss: F64 | None  # (B, N, L) uniforms in [0, 1): lost if < p (steps only, p > 0)
    noise: F64 | None  # (B, N, 3) standard normals (sigma > 0)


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


def _messages(im: InfoModel, x: F64, u_prev: F64) -> F64:
    """m (B, N, C): the message each follower listens to, as sent now."""
    B, n1 = x.shape[0], x.shape[1]
    m = np.empty((B, n1 - 1, im.n_channels))
    m[..., 0] = u_prev[:, :-1]
    if im.n_channels > 1:
        m[..., 1:4] = x[:, im.source, :]
        m[..., 4] = u_prev[:, im.source]
    return m


def _noise(im: InfoModel, draws: Draws, B: int, n: int) -> F64:
    if draws.noise is None:
        return np.zeros((B, n, 3))
    return np.asarray(draws.noise, dtype=float) * im.sigma


def init(model: Model, x: F64, draws: Draws) -> InfoState:
    """The information state at a reset from states x (B, N+1, 3): every follower
    holds the time-0 message; ``draws`` (:func:`draw` with ``step=False``) give the
    sensor noise of the first observation."""
    im = info_model(model)
    B, n = x.shape[0], model.n_followers
    m0 = _messages(im, x, np.zeros((B, n + 1)))
    L = im.n_links
    return InfoState(
        inflight=np.repeat(m0[:, None], im.delay, axis=1),  # placeholders, never delivered
        received=m0,
        sent_at=np.zeros((B, n, L), dtype=np.int64),
        lost=np.zeros((B, n, L), dtype=bool),
        n_lost=np.zeros((B, n, L), dtype=np.int64),
        noise=_noise(im, draws, B, n),
    )


def step(model: Model, info: InfoState, x: F64, u_prev: F64, k: I64, draws: Draws) -> InfoState:
    """The information state after a core step to states x (B, N+1, 3) at steps k (B,),
    the inputs of that step being u_prev (B, N+1) (module docstring). Pure."""
    im = info_model(model)
    B, n = x.shape[0], model.n_followers
    d = im.delay
    m = _messages(im, x, u_prev)
    if d == 0:
        arrival, inflight = m, info.inflight
    else:
        arrival = info.inflight[:, 0]
        inflight = np.concatenate([info.inflight[:, 1:], m[:, None]], axis=1)
    sent = k - d  # (B,) when the arriving message was sent
    due = np.broadcast_to((sent >= 1)[:, None, None], (B, n, im.n_links))
    if draws.loss is not None:
        lost = np.asarray(draws.loss) < im.loss  # (B, N, L)
        if im.n_links > 1:
            lost[:, im.same_link, 1] = lost[:, im.same_link, 0]
        lost &= due
    else:
        lost = np.zeros((B, n, im.n_links), dtype=bool)
    got = due & ~lost
    link_of_channel = np.zeros(im.n_channels, dtype=np.intp)
    link_of_channel[1:] = 1
    received = np.where(got[..., link_of_channel], arrival, info.received)
    sent_at = np.where(got, sent[:, None, None], info.sent_at)
    return InfoState(
        inflight=inflight,
        received=received,
        sent_at=sent_at,
        lost=lost,
        n_lost=info.n_lost + lost,
        noise=_noise(im, draws, B, n),
    )


def observe_into(model: Model, x: F64, k: I64, info: InfoState, F: F64) -> F64:
    """The observation fields (D, B (N+1)) on the flat layout of
    :func:`platoon_env.core.sim.observe`, from its perfect-information fields ``F``
    (12, B (N+1)): noise added to the measured fields and those derived from them, the
    received predecessor input in ``predecessor_input``, the topology's fields appended
    (module docstring). ``F`` is modified in place and returned, or extended."""
    im = info_model(model)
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
        nz = info.noise  # (B, N, 3)
        K = model.n_steps
        kk = np.minimum(k, K)
        s = np.where(kk >= K, 0.0, model.config.horizon - model.config.dt * kk)[:, None]
        c = model.free_rows(kk)[:, :, :-1]  # (B, 3, N): e^{sA} entries of vehicles 0..N-1
        n_p, n_v, n_a = nz[..., 0], nz[..., 1], nz[..., 2]
        V[0] += n_p
        V[1] += n_v
        V[2] += n_a
        V[3] += n_p + s * n_v + c[:, 0] * n_a
        V[4] += n_v + c[:, 1] * n_a
        V[5] += c[:, 2] * n_a
        V[6] += n_p
    V[8] = info.received[..., 0]
    if im.n_links > 1:
        r = info.received
        xi = x[:, 1:, :]
        V[12] = r[..., 1] - xi[..., 0] - im.remote_spacing
        V[13] = r[..., 2] - xi[..., 1]
        V[14] = r[..., 3] - xi[..., 2]
        V[15] = r[..., 4]
    return out


def info_columns(model: Model, info: InfoState, k: I64) -> dict[str, Any]:
    """Per-follower info arrays of B platoons (docs/information.md, "What info reports"):
    ``sensor_noise`` (B, N, 3), ``v2v_received`` (B, N, C), ``v2v_age`` (B, N, L) steps
    since the held message of each link was sent, ``v2v_lost`` (B, N, L) the message due
    on this step was lost, ``v2v_lost_total`` (B, N, L). Fresh copies."""
    return {
        "sensor_noise": info.noise.copy(),
        "v2v_received": info.received.copy(),
        "v2v_age": k[:, None, None] - info.sent_at,
        "v2v_lost": info.lost.copy(),
        "v2v_lost_total": info.n_lost.copy(),
    }


#: Keys of :func:`info_columns` (added to the infos when the config's information is
#: imperfect; absent otherwise, so the default infos are unchanged).
INFO_KEYS = ("sensor_noise", "v2v_received", "v2v_age", "v2v_lost", "v2v_lost_total")
