"""The generalist agent's training distribution: random platoon games that cover the
named scenario families (numpy; no torch, no JAX).

A draw (:meth:`ConfigDistribution.sample`) picks a base scenario and varies what the
named scenarios vary, so that every named scenario of
:data:`platoon_env.core.scenarios.SCENARIOS` lies inside the distribution or at its edge:

* **base** (the start, spacing and safety distance): ``paper_random``'s (the paper's
  Section V start), ``closing_in``'s (followers faster than the leader, small gaps) or
  the highway start of the leader-profile scenarios (``leader_braking``'s), with
  probabilities :attr:`ConfigDistribution.base_weights`;
* **engine lags**: tau = 0.5 s for every follower, one lag for all drawn from
  :attr:`~ConfigDistribution.tau_range`, or one lag per follower from it
  (``heterogeneous_lags``'s (0.2, 0.5, 1.0, 1.5) s is inside);
* **weights**: the paper's omega_i tiled, or omega_i drawn per follower from
  :attr:`~ConfigDistribution.omega_range`;
* **leader**: on the highway base always, elsewhere with probability
  :attr:`~ConfigDistribution.p_leader_profile`, a piecewise-constant command of 1 to 3
  segments, each starting in [0, 8] s, lasting 0.5 to 3 s, of amplitude
  U(-``leader_amplitude``, ``leader_amplitude``) m/s^2 (the named profiles, -4/+3/-4+4
  m/s^2 for 2 s, are inside); else the constant-velocity leader;
* **start noise**: the start's std ``paper_random``'s (0.5 m, 0.5 m/s, 0.3 m/s^2) per
  follower times a factor drawn from :attr:`~ConfigDistribution.noise_factors`.

The drawn configs keep ``init_noise = 0`` and are returned with their start noise apart,
so that every config of one platoon size shares the compile-time part of the JAX env
(:class:`platoon_env.jax.params.Static`) and a trainer can ``vmap`` over them. They are
the game's PI only: absolute effort, no collision term, an unbounded input
(``u_max`` = :data:`UNBOUNDED`; the agent bounds its own input), the grid of the
RL scenarios (dt = 0.1 s, T = 10 s).

Outside the distribution (what the generalist extrapolates to): other grids
(``paper_example``, dt = 0.01 s), imperfect information (the ``*_realistic`` and
``*_plf`` scenarios), lags or weights outside the ranges, and platoon sizes the trainer
did not draw.

Example:
    >>> import numpy as np
    >>> cfg, noise = ConfigDistribution(n_followers=4).sample(np.random.default_rng(0))
    >>> cfg.n_followers, noise.shape
    (4, (3,))
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from platoon_env.core.config import PlatoonConfig
from platoon_env.core.scenarios import leader_profile, make_config

__all__ = ["BASES", "START_NOISE", "UNBOUNDED", "ConfigDistribution"]

#: The base scenarios whose start, spacing and safety distance a draw takes.
BASES = ("paper_random", "closing_in", "leader_braking")

#: ``paper_random``'s start noise std per follower (m, m/s, m/s^2).
START_NOISE = (0.5, 0.5, 0.3)

#: The drawn configs' input bound [m/s^2]: in effect none (the agent clips its own).
UNBOUNDED = 1e6


@dataclass(frozen=True)
class ConfigDistribution:
    """Random platoon games (module docstring) of ``n_followers`` followers."""

    n_followers: int = 4
    base_weights: tuple[float, float, float] = (0.4, 0.2, 0.4)
    tau_range: tuple[float, float] = (0.2, 1.5)
    omega_range: tuple[float, float] = (1.0, 10.0)
    p_leader_profile: float = 0.2
    leader_amplitude: float = 5.0
    noise_factors: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5)
    dt: float = 0.1
    horizon: float = 10.0

    def __post_init__(self) -> None:
        if int(self.n_followers) < 1:
            raise ValueError(f"n_followers must be >= 1, got {self.n_followers!r}")
        w = np.asarray(self.base_weights, float)
        if w.shape != (len(BASES),) or np.any(w < 0) or not w.sum() > 0:
            raise ValueError(f"base_weights must be {len(BASES)} non-negative weights "
                             f"(for {', '.join(BASES)}) with a positive sum, got "
                             f"{self.base_weights!r}")
        for name in ("tau_range", "omega_range"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"{name} must be (low, high) with 0 < low <= high, got "
                                 f"{getattr(self, name)!r}")
        if not 0.0 <= self.p_leader_profile <= 1.0:
            raise ValueError(f"p_leader_profile must be in [0, 1], got "
                             f"{self.p_leader_profile!r}")
        if not self.noise_factors or min(self.noise_factors) < 0:
            raise ValueError(f"noise_factors must be non-negative factors, got "
                             f"{self.noise_factors!r}")

    def sample(self, rng: np.random.Generator) -> tuple[PlatoonConfig, NDArray[np.float64]]:
        """One game: its config (``init_noise`` 0) and its start noise std (3,)."""
        n = int(self.n_followers)
        w = np.asarray(self.base_weights, float)
        base = BASES[int(rng.choice(len(BASES), p=w / w.sum()))]
        kw: dict[str, object] = dict(n_followers=n, u_max=UNBOUNDED,
                                     init_noise=(0.0, 0.0, 0.0), dt=self.dt,
                                     horizon=self.horizon)
        r = rng.random()
        if r < 0.4:
            kw["tau"] = 0.5
        elif r < 0.7:
            kw["tau"] = float(rng.uniform(*self.tau_range))
        else:
            kw["tau"] = tuple(float(t) for t in rng.uniform(*self.tau_range, n))
        if rng.random() < 0.5:
            kw["omega"] = tuple(float(o) for o in rng.uniform(*self.omega_range, n))
        highway = base == "leader_braking"
        if highway or rng.random() < self.p_leader_profile:
            segments = []
            for _ in range(int(rng.integers(0, 3)) + (1 if highway else 0)):
                t0 = float(rng.uniform(0.0, 8.0))
                segments.append((t0, t0 + float(rng.uniform(0.5, 3.0)),
                                 float(rng.uniform(-self.leader_amplitude,
                                                   self.leader_amplitude))))
            k = int(round(self.horizon / self.dt))
            kw["leader_accel"] = (leader_profile(segments, self.horizon, self.dt)
                                  if segments else np.zeros(k))
        config = make_config(base, **kw)
        noise = np.asarray(START_NOISE, float) * float(rng.choice(self.noise_factors))
        return config, noise
