"""Classical references: zero input, linear constant-spacing feedback, CACC, fixed inputs.

**Linear constant-spacing feedback** (predecessor following, no time headway)::

    u_i = k_p,i y_p,i + k_v,i y_v,i + k_a,i y_a,i,    y_i = x_{i-1} - x_i - d_hat_i

With the predecessor's input as a disturbance, vehicle i's error obeys
y_i' = (A_i - B_i k_i^T) y_i + B_i u_{i-1} (equal lags), with characteristic polynomial
tau s^3 + (1 + k_a) s^2 + k_v s + k_p and spacing-error transfer function
Gamma(s) = (k_a s^2 + k_v s + k_p) / (tau s^3 + (1 + k_a) s^2 + k_v s + k_p).

Default design, ``"lag_compensating"``: keep the engine pole -1/tau and put a double
pole at s = -lam, tau (s + 1/tau)(s + lam)^2::

    k_p = lam^2,   k_v = tau lam^2 + 2 lam,   k_a = 2 lam tau,    lam = 1 rad/s

(tau = 0.5: k_p = 1, k_v = 2.5, k_a = 1). The numerator is then (tau s + 1)(2 lam s +
lam^2), so Gamma(s) = lam (2 s + lam) / (s + lam)^2 whatever tau: every gain is positive,
each loop is stable for every lag (tested by eigenvalues, continuous and with the env's
ZOH), and the string gain peaks at 2/sqrt(3) = 1.155 at w = lam/sqrt(2) for every tau
(:func:`string_gain_peak`). Like every constant-spacing predecessor-following law it is
*not* string stable (peak > 1).

The alternative, ``"triple_pole"`` (k_p = tau lam^3, k_v = 3 tau lam^2,
k_a = 3 tau lam - 1: a triple pole at -lam), needs k_a < 0 for tau < 1/(3 lam), and its
string gain grows as tau shrinks (1.206 at tau = 0.5, 1.59 at 0.2, 3.06 at 0.1), so
fast engines amplify disturbances down the platoon: with tau = 0.1 on the paper example
it collides where the default does not (``docs/baselines.md``).

**CACC** (:class:`CACC`, registry name ``cacc``): the same feedback plus the
predecessor's input received over V2V as feedforward, the classical cooperative adaptive
cruise control form (Naus et al. 2010, IEEE TVT 59(9); Ploeg et al. 2011, IEEE ITSC).
With time gap h = 0 (default: the game's constant spacing d_i)::

    u_i(k) = k_p y~_p + k_v y~_v + k_a y~_a + u^r_{i-1}(k)

with y~ the *measured* errors and u^r_{i-1}(k) = u_{i-1}(k - 1 - d) the received input
(the observation's ``predecessor_input``: one step old on the env's simultaneous-move
grid, plus the V2V delay d; held on packet loss). With h > 0 it is Ploeg's law: the
time-gap spacing error e = (y_p - h v_i, y_v - h a_i, y_a - h a'_i) (target gap
d_i + h v_i, not the game's, for the string-stability analysis) and a first-order input
filter h u' + u = xi of time constant h, on the grid
u(k) = alpha u(k-1) + (1 - alpha) xi(k), alpha = e^{-dt/h}, xi = k^T e + u^r_{i-1},
a'_i = (u_i(k-1) - a_i) / tau.

With K(s) = k_a s^2 + k_v s + k_p, Q(s) = s^2 (tau s + 1) (so P_i = U_i / Q) and
H(s) = 1 + h s, the predecessor-to-follower transfer function of every signal (input,
acceleration, spacing error) with a continuous V2V delay theta is Ploeg's::

    Gamma(s) = (K(s) + e^{-theta s} Q(s)) / (H(s) (K(s) + Q(s)))

(:func:`cacc_gamma`), and on the env's grid, with Phi(z) = (z I - Ad)^{-1} Bd the
zero-order-hold response of one vehicle (rows p, v, a), k = (k_p, k_v, k_a) and
1/F(z) = (1 - alpha z^{-1}) / (1 - alpha)::

    Gamma_d(z) = (k^T Phi + z^{-(d+1)})
                 / (1/F + k^T Phi + h (k_p Phi_v + k_v Phi_a + (k_a / tau)(z^{-1} - Phi_a)))

(:func:`cacc_gamma_discrete`; the env's steady-state response to a sinusoidal leader is
its independent check, :func:`platoon_env.reports.robustness.cacc_string_table`).
String stable iff |Gamma| <= 1 at every frequency. h = 0: at theta = 0, Gamma = 1
(disturbances pass on unattenuated); for theta > 0, Gamma = 1 - (1 - e^{-theta s}) Q / (K + Q) and
|Gamma(jw)|^2 = 1 + 2 theta (k_v - tau k_p + theta k_p / 2) w^4 / k_p^2 + O(w^5) > 1 at
low frequency whenever k_v > tau k_p (the lag-compensating gains: k_v - tau k_p =
2 lam): **constant-spacing CACC is string unstable for every delay**. h > 0: Gamma(0) = 1
and Gamma = 1/H at theta = 0 (string stable); the delay it tolerates grows with h
(the classical result that a communication delay needs a time gap h >= h_min(theta):
Naus et al. 2010; Ploeg et al. 2011; Oencue et al. 2014, IEEE TITS 15(4)).
:func:`critical_delay` gives the largest theta with sup_w |Gamma(jw)| <= 1,
:func:`critical_delay_steps` the largest d with sup |Gamma_d| <= 1.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from platoon_env.baselines.base import BaselinePolicy
from platoon_env.core import dynamics, game
from platoon_env.core.config import PlatoonConfig

F64 = NDArray[np.float64]

#: Default closed-loop pole [rad/s] of :class:`LinearFeedback` (triple).
DEFAULT_POLE = 1.0


def pole_placement_gains(tau: ArrayLike, pole: float = DEFAULT_POLE) -> F64:
    """Gains (..., 3) = (k_p, k_v, k_a) placing a triple pole at -pole for lags tau."""
    tau = np.asarray(tau, dtype=float)
    lam = float(pole)
    return np.stack([tau * lam**3, 3.0 * tau * lam**2, 3.0 * tau * lam - 1.0], axis=-1)


def lag_compensating_gains(tau: ArrayLike, pole: float = DEFAULT_POLE) -> F64:
    """Gains (..., 3) = (k_p, k_v, k_a) placing the closed loop at tau (s + 1/tau)(s + pole)^2
    for lags tau (the default design, module docstring)."""
    tau = np.asarray(tau, dtype=float)
    lam = float(pole)
    return np.stack(
        [np.full_like(tau, lam * lam), tau * lam * lam + 2.0 * lam, 2.0 * lam * tau], axis=-1
    )


#: Gain designs of :class:`LinearFeedback` (name -> gains(tau, pole)).
DESIGNS = {"lag_compensating": lag_compensating_gains, "triple_pole": pole_placement_gains}


def string_gain_peak(tau: float, gains: ArrayLike, n: int = 20001) -> tuple[float, float]:
    """max_w |Gamma(jw)| and its w for Gamma(s) = (k_a s^2 + k_v s + k_p) /
    (tau s^3 + (1 + k_a) s^2 + k_v s + k_p), the predecessor-to-follower transfer
    function of the spacing error (string stable iff the peak is <= 1)."""
    kp, kv, ka = (float(g) for g in np.asarray(gains, dtype=float))
    w = np.logspace(-3, 2, n)
    s = 1j * w
    num = ka * s**2 + kv * s + kp
    den = tau * s**3 + (1 + ka) * s**2 + kv * s + kp
    mag = np.abs(num / den)
    j = int(np.argmax(mag))
    return float(mag[j]), float(w[j])


class ZeroInput(BaselinePolicy):
    """u_i = 0 for every follower (the free response)."""

    name = "zero"

    def _inputs(self, k: int, x: F64 | None) -> F64:
        return np.zeros(self.config.n_followers)


class LinearFeedback(BaselinePolicy):
    """u_i = k_p y_p + k_v y_v + k_a y_a (module docstring), from the current state.

    Args:
        config: the scenario.
        gains: (3,) or (N, 3) (k_p [1/s^2], k_v [1/s], k_a [1]); default: ``design``.
        pole: the pole lam [rad/s] of the designed gains.
        design: ``"lag_compensating"`` (default) or ``"triple_pole"`` (module docstring).
        precise: see :class:`~platoon_env.baselines.base.BaselinePolicy`.
    """

    name = "linear"
    feedback = True

    def __init__(
        self,
        config: PlatoonConfig,
        *,
        gains: ArrayLike | None = None,
        pole: float = DEFAULT_POLE,
        design: str = "lag_compensating",
        precise: bool = False,
    ) -> None:
        super().__init__(config, precise=precise)
        n = config.n_followers
        if design not in DESIGNS:
            raise ValueError(f"design must be one of {sorted(DESIGNS)}, got {design!r}")
        self.design = design
        if gains is None:
            k = DESIGNS[design](self.model.tau[1:], pole)
        else:
            k = np.broadcast_to(np.asarray(gains, dtype=float), (n, 3)).copy()
        if not np.all(np.isfinite(k)):
            raise ValueError(f"gains must be finite, got {gains!r}")
        self.gains: F64 = k  # (N, 3)

    def _inputs(self, k: int, x: F64 | None) -> F64:
        assert x is not None
        y = game.errors(x, self.config.spacing)
        return np.asarray(np.einsum("nj,nj->n", self.gains, y), dtype=float)

    def closed_loop_matrix(self, time_model: str = "discrete") -> F64:
        """Followers' closed-loop matrix (3N, 3N) of x = (x_1, ..., x_N) with the leader
        as an exogenous input: x' = M x + ... (continuous) or x_{k+1} = M x_k + ...
        (the env's zero-order hold). Block lower-triangular."""
        t = self.model
        n = self.config.n_followers
        M = np.zeros((3 * n, 3 * n))
        for i in range(n):
            tau = t.tau[i + 1]
            if time_model == "continuous":
                Ai, Bi = dynamics.continuous_matrices(tau)
            else:
                Ai, Bi = dynamics.zoh(tau, t.dt)
            sl = slice(3 * i, 3 * i + 3)
            M[sl, sl] = Ai - np.outer(Bi, self.gains[i])
            if i > 0:
                M[sl, 3 * (i - 1):3 * i] = np.outer(Bi, self.gains[i])
        return M


class CACC(LinearFeedback):
    """Cooperative adaptive cruise control: :class:`LinearFeedback` plus the received
    predecessor input as feedforward (module docstring).

    Args:
        config: the scenario.
        gains, pole, design: the feedback gains, as :class:`LinearFeedback`.
        time_gap: h [s] >= 0. 0 (default): the game's constant spacing, a static law;
            h > 0: Ploeg's time-gap law with its input filter (module docstring), which
            also needs the vehicle's own v_i and a_i (from the reconstructed state) and
            remembers its last input.
        precise: see :class:`~platoon_env.baselines.base.BaselinePolicy`.

    The feedforward is the observation's ``predecessor_input`` when the policy reads
    measurements (imperfect information, or ``information="measured"``), else the
    predecessor's previous input from the env's core state: the same number with
    perfect information.
    """

    name = "cacc"

    def __init__(
        self,
        config: PlatoonConfig,
        *,
        gains: ArrayLike | None = None,
        pole: float = DEFAULT_POLE,
        design: str = "lag_compensating",
        time_gap: float = 0.0,
        precise: bool = False,
    ) -> None:
        super().__init__(config, gains=gains, pole=pole, design=design, precise=precise)
        h = float(time_gap)
        if not (np.isfinite(h) and h >= 0):
            raise ValueError(f"time_gap must be finite and >= 0, got {time_gap!r}")
        self.time_gap = h
        self._alpha = float(np.exp(-config.dt / h)) if h > 0 else 0.0
        self._u_last = np.zeros(config.n_followers)

    def _solve(self, x: F64, k: int, *, initial: bool) -> None:
        if initial:
            self._u_last = np.zeros(self.config.n_followers)  # u_i(-1) = 0, as the env

    def feedforward(self) -> F64:
        """u^r_{i-1} (N,) [m/s^2]: the received (or, reading the true state, the
        previous) input of each follower's predecessor."""
        if self._env is not None and not self._measured:
            return np.array(self._env.sim_state.u_prev[0, :-1], dtype=float)
        if self._obs is None:
            raise RuntimeError(f"{self.name}: call reset() first")
        return np.array([float(self._obs[a][8]) for a in self.agents])

    def _inputs(self, k: int, x: F64 | None) -> F64:
        assert x is not None
        e = game.errors(x, self.config.spacing)
        h = self.time_gap
        if h:
            tau = self.model.tau[1:]
            e = e.copy()
            e[:, 0] -= h * x[1:, 1]
            e[:, 1] -= h * x[1:, 2]
            e[:, 2] -= h * (self._u_last - x[1:, 2]) / tau
        xi = np.einsum("nj,nj->n", self.gains, e) + self.feedforward()
        u = self._alpha * self._u_last + (1.0 - self._alpha) * xi if h else xi
        self._u_last = np.asarray(u, dtype=float)
        return self._u_last.copy()


def cacc_gamma(w: ArrayLike, tau: float, gains: ArrayLike, delay: float = 0.0,
               time_gap: float = 0.0) -> NDArray[np.complex128]:
    """Gamma(jw) of the CACC law with a continuous V2V delay ``delay`` = theta [s] and
    time gap h (module docstring); w [rad/s]."""
    kp, kv, ka = (float(g) for g in np.asarray(gains, dtype=float))
    s = 1j * np.asarray(w, dtype=float)
    K = ka * s**2 + kv * s + kp
    Q = s**2 * (tau * s + 1.0)
    out: NDArray[np.complex128] = (K + np.exp(-delay * s) * Q) / ((1.0 + time_gap * s) * (K + Q))
    return out


def cacc_gamma_discrete(w: ArrayLike, tau: float, dt: float, gains: ArrayLike,
                        delay_steps: int = 0, time_gap: float = 0.0) -> NDArray[np.complex128]:
    """Gamma_d(e^{jw dt}) of the CACC law on the env's grid (module docstring): the
    exact steady-state ratio of successive vehicles' inputs (and accelerations, spacing
    errors) under a sinusoidal leader input of frequency w [rad/s] (w dt <= pi), with a
    V2V delay of ``delay_steps`` steps."""
    kp, kv, ka = (float(g) for g in np.asarray(gains, dtype=float))
    h = float(time_gap)
    Ad, Bd = dynamics.zoh(tau, dt)
    z = np.exp(1j * np.asarray(w, dtype=float) * dt).reshape(-1)
    rhs = np.broadcast_to(Bd.astype(complex), (z.size, 3))[..., None]
    Phi = np.linalg.solve(z[:, None, None] * np.eye(3) - Ad[None], rhs)[..., 0]  # (W, 3)
    kPhi = Phi @ np.array([kp, kv, ka])
    alpha = float(np.exp(-dt / h)) if h > 0 else 0.0
    inv_f = (1.0 - alpha / z) / (1.0 - alpha)
    den = inv_f + kPhi + h * (kp * Phi[:, 1] + kv * Phi[:, 2] + ka * (1.0 / z - Phi[:, 2]) / tau)
    out: NDArray[np.complex128] = (kPhi + z ** (-(int(delay_steps) + 1))) / den
    return out.reshape(np.shape(w))


#: Frequencies [rad/s] over which the CACC string gain is maximised.
FREQUENCY_GRID = np.logspace(-2.5, 2.5, 6001)


def string_gain_sup(gamma: NDArray[np.complex128]) -> float:
    """max |Gamma| over the given frequencies."""
    return float(np.max(np.abs(gamma)))


def critical_delay(tau: float, gains: ArrayLike, time_gap: float = 0.0,
                   theta_max: float = 5.0, tol: float = 1e-6) -> float:
    """The largest continuous V2V delay theta [s] with sup_w |Gamma(jw)| <= 1 for the
    CACC law (module docstring), by bisection on theta (sup over a log grid of w in
    [10^-2.5, 10^2.5] rad/s): 0.0 for h = 0 (string unstable at every theta > 0, by the
    low-frequency expansion of the module docstring; Gamma = 1 at theta = 0), ``nan``
    if unstable already at theta = 0, ``theta_max`` if stable up to it."""
    def stable(th: float) -> bool:
        return string_gain_sup(cacc_gamma(FREQUENCY_GRID, tau, gains, th, time_gap)) <= 1.0 + 1e-12

    if not stable(0.0):
        return float("nan")
    if time_gap == 0.0:
        return 0.0
    if stable(theta_max):
        return theta_max
    lo, hi = 0.0, theta_max
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def critical_delay_steps(tau: float, dt: float, gains: ArrayLike, time_gap: float = 0.0,
                         max_steps: int = 100) -> int:
    """The largest V2V delay d (env steps) with sup |Gamma_d| <= 1 on the env's grid
    (w up to the Nyquist frequency pi / dt); -1 if string unstable already at d = 0
    (h = 0 always: the feedforward is at least one step old), ``max_steps`` if stable
    up to it. The effective delay of the feedforward is then (d + 1) dt, to compare with
    :func:`critical_delay`."""
    w = np.concatenate([FREQUENCY_GRID[FREQUENCY_GRID < np.pi / dt], [np.pi / dt]])
    last = -1
    for d in range(max_steps + 1):
        if string_gain_sup(cacc_gamma_discrete(w, tau, dt, gains, d, time_gap)) > 1.0 + 1e-12:
            return last
        last = d
    return max_steps


class ReplayInputs(BaselinePolicy):
    """Sends a fixed input table u (K, N) [m/s^2] open loop (e.g. a best response)."""

    name = "replay"

    def __init__(self, config: PlatoonConfig, inputs: ArrayLike, *, precise: bool = True) -> None:
        super().__init__(config, precise=precise)
        u = np.asarray(inputs, dtype=float)
        if u.shape != (config.n_steps, config.n_followers):
            raise ValueError(
                f"inputs must have shape (n_steps, n_followers) = "
                f"({config.n_steps}, {config.n_followers}), got {u.shape}"
            )
        self.inputs = u

    def _inputs(self, k: int, x: F64 | None) -> F64:
        return np.asarray(self.inputs[k], dtype=float)
