"""An independent best response and NashConv of a realised joint input sequence.

L-BFGS-B on follower i's K inputs, with the convolution form of its PI
(:mod:`platoon_env.baselines.collision.convolution`: no code shared with the Riccati-Newton solver)
and several starts. It measures how far any joint input sequence, an equilibrium of
:func:`platoon_env.baselines.collision.solve.solve_collision_nash` or a controller's rollout, is
from a Nash equilibrium of the collision-avoidance game (``scripts/collision_report.py``
reports it beside ``platoon_env.analysis.nashconv.nash_conv``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from platoon_env.baselines.collision.certificates import collision_free_start
from platoon_env.baselines.collision.convolution import convolution_problem
from platoon_env.baselines.collision.problem import F64
from platoon_env.core.config import PlatoonConfig

__all__ = ["IndependentNashConv", "best_response_lbfgs", "independent_nash_conv"]


def best_response_lbfgs(
    config: PlatoonConfig,
    i: int,
    X: F64,
    u_full: F64,
    *,
    mode: str | None = None,
    effort: str | None = None,
    starts: Sequence[F64] = (),
    n_random: int = 2,
    seed: int = 0,
) -> tuple[float, F64]:
    """Independent best response of follower i by L-BFGS-B on its K inputs.

    Uses a convolution form of the dynamics and an adjoint-by-correlation gradient (no
    code shared with the Riccati-Newton solver), within the action box [-u_max, u_max].
    Starts: the realised inputs, zero, a = u_{i-1}, the minimiser of the quadratic part
    over the collision-free inputs (the other side of the collision bump), ``starts``
    and ``n_random`` random draws. Returns the lowest (J_i, u_i) found.
    """
    mode_ = config.collision_avoidance if mode is None else mode
    effort_ = config.effort if effort is None else effort
    prob = convolution_problem(config, i, X, u_full, mode_, effort_)
    K = u_full.shape[0]
    rng = np.random.default_rng(seed)
    x_starts = [u_full[:, i], np.zeros(K), prob.a,
                collision_free_start(config, i, X, u_full, mode_, effort_),
                *[np.asarray(s) for s in starts]]
    x_starts += [u_full[:, i] + rng.normal(0.0, 1.0, K) for _ in range(n_random)]
    bounds = [(-config.u_max, config.u_max)] * K
    best = (np.inf, x_starts[0])
    for x in x_starts:
        res = scipy.optimize.minimize(
            prob.cost_grad, np.clip(x, -config.u_max, config.u_max), jac=True,
            method="L-BFGS-B", bounds=bounds,
            options={"maxiter": 20000, "maxfun": 40000, "ftol": 1e-16, "gtol": 1e-13,
                     "maxcor": 30},
        )
        if res.fun < best[0]:
            best = (float(res.fun), np.asarray(res.x))
    return best


@dataclass(frozen=True)
class IndependentNashConv:
    """Per-vehicle exploitability of a joint input sequence (numerical, L-BFGS-B).

    gains[i] = J_i(realised) - J_i(best response); ``nash_conv`` sums them clipped
    at 0; ``relative`` = nash_conv / sum_i |J_i|.
    """

    pi: F64  # (N,)
    best_response_pi: F64  # (N,)
    gains: F64  # (N,) unclipped
    nash_conv: float
    relative: float


def independent_nash_conv(
    config: PlatoonConfig,
    X: F64,
    u_full: F64,
    *,
    mode: str | None = None,
    effort: str | None = None,
    starts: Sequence[Sequence[F64]] = (),
    n_random: int = 2,
    seed: int = 0,
) -> IndependentNashConv:
    """NashConv of a realised joint input sequence u_full (K, N+1) with trajectory X.

    For each follower i the others' inputs are held at their realised values and
    :func:`best_response_lbfgs` computes i's best response numerically; J_i depends on
    vehicles 0..i only (predecessor following), so this is exact up to the optimiser.
    ``starts[i-1]`` are extra starts for vehicle i.
    """
    mode_ = config.collision_avoidance if mode is None else mode
    effort_ = config.effort if effort is None else effort
    n = config.n_followers
    pi = np.empty(n)
    br = np.empty(n)
    for i in range(1, n + 1):
        prob = convolution_problem(config, i, X, u_full, mode_, effort_)
        pi[i - 1] = prob.cost_grad(u_full[:, i])[0]
        extra = list(starts[i - 1]) if len(starts) >= i else []
        br[i - 1] = best_response_lbfgs(
            config, i, X, u_full, mode=mode_, effort=effort_, starts=extra,
            n_random=n_random, seed=seed + i,
        )[0]
    gains = pi - br
    nc = float(np.sum(np.maximum(gains, 0.0)))
    return IndependentNashConv(pi, br, gains, nc, nc / float(np.sum(np.abs(pi))))
