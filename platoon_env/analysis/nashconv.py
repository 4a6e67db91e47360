"""Exploitability (NashConv) of any joint policy, in the discretised game the env plays.

Roll the policy out (:func:`platoon_env.analysis.rollout.rollout`); for each vehicle i hold every
other vehicle's *realised* inputs fixed and compute i's best response
(:func:`platoon_env.analysis.best_response.best_response`) over its whole input sequence::

    gain_i = J_i(policy) - min_{u_i} J_i(u_i; realised u_{-i}) >= 0,   NashConv = sum_i gain_i

J_i depends only on the inputs of vehicles 0..i (predecessor following), so this is
exact for any joint policy, closed-loop and learned ones included (their reaction to a
deviation of i could only affect vehicles behind i, whose PIs do not enter gain_i).
Closed form for the quadratic PI; numerical (local, so gains are lower bounds) with a
collision term.

Collision penalties (``config.collision_penalty``) are not part of the game and are
excluded; episodes are rolled out with ``terminate_on_collision=False``.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from platoon_env.analysis.best_response import BestResponse, best_response
from platoon_env.analysis.rollout import Policy, Rollout, policy_name, rollout
from platoon_env.core.config import PlatoonConfig

__all__ = ["NashConvResult", "game_config", "nash_conv"]

F64 = NDArray[np.float64]


def game_config(
    config: PlatoonConfig, effort: str | None = None, collision_avoidance: str | None = None
) -> PlatoonConfig:
    """The config NashConv evaluates: the game's PI only (no penalty, no termination)."""
    return config.replace(
        effort=config.effort if effort is None else effort,
        collision_avoidance=(config.collision_avoidance if collision_avoidance is None
                             else collision_avoidance),
        terminate_on_collision=False,
        collision_penalty=0.0,
    )



@dataclass(frozen=True)
class NashConvResult:
    """Per-seed, per-vehicle exploitability of a joint policy.

    ``gains[s, i] = pi_policy[s, i] - pi_br[s, i]``; ``nash_conv[s]`` is their sum.
    Closed-form gains are exact to rounding (so an exact equilibrium gives ~1e-15 J,
    possibly of either sign); numerical ones are lower bounds.
    """

    policy: str
    effort: str
    collision_avoidance: str
    seeds: tuple[int | None, ...]
    pi_policy: F64  # (S, N)
    pi_br: F64  # (S, N)
    numerical: bool
    method: str
    converged: NDArray[np.bool_]  # (S, N)
    br_max_abs_u: F64  # (S, N) max |u| of each best response [m/s^2]
    policy_clipped: NDArray[np.bool_]  # (S, N)
    seconds: float
    rollouts: tuple[Rollout, ...] = field(repr=False, default=())

    @property
    def gains(self) -> F64:
        return np.asarray(self.pi_policy - self.pi_br, dtype=float)

    @property
    def nash_conv(self) -> F64:
        return np.asarray(self.gains.sum(axis=-1), dtype=float)

    @property
    def mean(self) -> float:
        return float(self.nash_conv.mean())

    @property
    def relative(self) -> F64:
        """NashConv / sum_i J_i(policy), per seed."""
        return np.asarray(self.nash_conv / self.pi_policy.sum(axis=-1), dtype=float)

    def summary(self) -> str:
        kind = "numerical" if self.numerical else "exact"
        return (f"{self.policy}: NashConv {self.mean:.6g} ({kind}, {self.method}; effort="
                f"{self.effort}, collision={self.collision_avoidance}; "
                f"{len(self.seeds)} seed(s), {self.seconds:.2f} s)")


def nash_conv(
    config: PlatoonConfig,
    joint_policy: Policy,
    seeds: Iterable[int | None] = (0,),
    *,
    effort: str | None = None,
    collision_avoidance: str | None = None,
    keep_rollouts: bool = False,
    maxiter: int = 3000,
    rollouts: Sequence[Rollout] | None = None,
) -> NashConvResult:
    """Exploitability of ``joint_policy`` (a :class:`~platoon_env.analysis.rollout.Policy`) in the
    discretised game of ``config`` (effort and collision term overridable), averaged over
    ``seeds`` of the env's initial-state draw.

    ``rollouts``: the policy's episodes on the game's config (:func:`game_config`), one
    per seed in order, when the caller has them already (e.g. an evaluation on a config
    that is its own game config); they are used instead of rolling the policy out again,
    which gives the same numbers for a policy whose episodes depend only on the seed."""
    cfg = game_config(config, effort, collision_avoidance)
    start = time.perf_counter()
    seeds = tuple(seeds)
    if not seeds:
        raise ValueError("seeds must hold at least one seed (an int or None), got none")
    if rollouts is not None:
        _check_rollouts(cfg, seeds, rollouts)
    pis, brs, conv, umax, clip, rolls = [], [], [], [], [], []
    br: BestResponse | None = None
    for s, seed in enumerate(seeds):
        r = rollout(cfg, joint_policy, seed) if rollouts is None else rollouts[s]
        if not r.complete:  # cannot happen: game_config never terminates early
            raise RuntimeError(f"episode ended after {r.u.shape[0]} of {cfg.n_steps} steps")
        br = best_response(cfg, r.x[0], r.u, x=r.x, maxiter=maxiter)
        pis.append(r.pi)
        brs.append(br.pi)
        conv.append(br.converged)
        umax.append(np.abs(br.u).max(axis=0))
        clip.append(r.clipped.any(axis=0))
        if keep_rollouts:
            rolls.append(r)
    assert br is not None
    name = policy_name(joint_policy, type(joint_policy).__name__)
    return NashConvResult(
        policy=str(name), effort=cfg.effort, collision_avoidance=cfg.collision_avoidance,
        seeds=seeds, pi_policy=np.array(pis), pi_br=np.array(brs), numerical=br.numerical,
        method=br.method, converged=np.array(conv), br_max_abs_u=np.array(umax),
        policy_clipped=np.array(clip), seconds=time.perf_counter() - start,
        rollouts=tuple(rolls),
    )


def _check_rollouts(cfg: PlatoonConfig, seeds: tuple[int | None, ...],
                    rollouts: Sequence[Rollout]) -> None:
    """Refuse episodes that are not the ones :func:`nash_conv` would roll out."""
    if len(rollouts) != len(seeds):
        raise ValueError(f"rollouts holds {len(rollouts)} episodes for {len(seeds)} seeds")
    for seed, r in zip(seeds, rollouts, strict=True):
        if r.seed != seed:
            raise ValueError(f"rollouts: an episode of seed {r.seed!r} where seed {seed!r} "
                             "goes (one episode per seed, in the order of seeds)")
        if r.config != cfg:
            raise ValueError(f"rollouts: the episode of seed {seed!r} is of config "
                             f"{r.config.name!r}, not of the game's config (game_config: no "
                             "collision penalty, no termination, the effort and collision "
                             "term asked for)")
