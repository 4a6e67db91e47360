"""The initial-state distribution of a config: the starts x0 (B, N+1, 3) of B platoons,
drawn from one generator (:func:`sample_initial_states`: the ParallelEnv's reset is its
batch of one) or from one generator per platoon (:func:`sample_initial_states_per_platoon`:
the batched envs, so that platoon b draws what the env owning its generator draws).
numpy only; starts given by the caller are checked by
:func:`platoon_env.envs.batch.check_initial_states`. Both are re-exported by
:mod:`platoon_env.core.sim`.

The distribution: mean ``config.x0``; each follower's (p, v, a) gets independent
N(0, sigma^2) noise, sigma = ``config.init_noise``; a draw where the order is broken or a
gap is <= r_i (``config.safe_distance``) is redrawn (rejection sampling, per platoon,
vectorised). With ``random_init=False`` every start is ``config.x0``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from platoon_env.core import game
from platoon_env.core.config import PlatoonConfig

__all__ = ["sample_initial_states", "sample_initial_states_per_platoon"]

F64 = NDArray[np.float64]


def _rejection_sample(
    config: PlatoonConfig,
    n_b: int,
    draw: Callable[[NDArray[np.intp]], F64],
    max_tries: int,
) -> F64:
    """Initial states (n_b, N+1, 3): mean ``config.x0`` plus ``draw(todo) * sigma`` on the
    followers, where ``draw`` returns standard normals (todo.size, N, 3) for the platoons
    still to draw; a draw that breaks the order or a gap > r_i is redrawn."""
    x0 = np.broadcast_to(config.x0, (n_b,) + config.x0.shape).copy()  # (n_b, N+1, 3)
    if not config.random_init or n_b == 0:
        return x0
    sigma = np.array(config.init_noise)  # (3,)
    safe = np.array(config.safe_distance)  # (N,)
    todo = np.arange(n_b)
    for _ in range(max_tries):
        cand = config.x0[None].repeat(todo.size, axis=0)
        cand[:, 1:, :] += draw(todo) * sigma
        ok = np.all(game.gaps(cand) > safe, axis=1)
        x0[todo[ok]] = cand[ok]
        todo = todo[~ok]
        if todo.size == 0:
            return x0
    raise RuntimeError(
        f"could not draw an initial state with every gap > safe_distance in {max_tries} "
        f"tries (init_noise={config.init_noise}); reduce init_noise"
    )


def sample_initial_states(
    config: PlatoonConfig, rng: np.random.Generator, batch: int, max_tries: int = 1000
) -> F64:
    """Draw B initial states (B, N+1, 3) from the config's distribution, one generator
    for the whole batch.

    Mean ``config.x0``; each follower's (p, v, a) gets independent N(0, sigma^2) noise
    with sigma = ``config.init_noise``; draws where the order is broken or some gap is
    <= r_i are redrawn (per platoon, vectorised). Deterministic given ``rng``.
    """
    n = config.n_followers
    return _rejection_sample(
        config, batch, lambda todo: rng.standard_normal((todo.size, n, 3)), max_tries
    )


def sample_initial_states_per_platoon(
    config: PlatoonConfig, rngs: Sequence[np.random.Generator], max_tries: int = 1000
) -> F64:
    """Initial states (len(rngs), N+1, 3), platoon b drawn from its own ``rngs[b]``.

    Draw for draw what :func:`sample_initial_states` does with a batch of one (the
    ParallelEnv's reset), so platoon b matches the env owning ``rngs[b]``. The Python loop
    runs over platoons only to call each generator (a reset, once an episode).
    """
    n = config.n_followers

    def draw(todo: NDArray[np.intp]) -> F64:
        out = np.empty((todo.size, n, 3))
        for row, b in enumerate(todo.tolist()):
            rngs[b].standard_normal(out=out[row])
        return out

    return _rejection_sample(config, len(rngs), draw, max_tries)
