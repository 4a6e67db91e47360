"""The exact ZOH discretisation against scipy expm and a high-accuracy solve_ivp."""

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from platoon_env import dynamics


@given(tau=st.floats(0.05, 5.0), dt=st.floats(1e-3, 1.0))
@settings(max_examples=40, deadline=None)
def test_zoh_equals_expm_blocks(tau: float, dt: float) -> None:
    A, B = dynamics.continuous_matrices(tau)
    Ad, Bd = dynamics.zoh(tau, dt)
    np.testing.assert_allclose(Ad, scipy.linalg.expm(A * dt), rtol=1e-12, atol=1e-14)
    # Bd = int_0^dt e^{sA} ds B, by quadrature (independent of the augmented-matrix trick)
    ref = scipy.integrate.quad_vec(lambda s: scipy.linalg.expm(A * s) @ B, 0, dt,
                                   epsabs=1e-15, epsrel=1e-13)[0]
    np.testing.assert_allclose(Bd, ref, rtol=1e-10, atol=1e-15)


@given(tau=st.floats(0.05, 5.0), s=st.floats(0.0, 20.0))
@settings(max_examples=40, deadline=None)
def test_expA_closed_form(tau: float, s: float) -> None:
    A, _ = dynamics.continuous_matrices(tau)
    np.testing.assert_allclose(dynamics.expA(tau, s), scipy.linalg.expm(A * s),
                               rtol=1e-11, atol=1e-11)


def test_propagate_equals_matrix_form() -> None:
    rng = np.random.default_rng(0)
    tau = rng.uniform(0.1, 2.0, size=6)
    Ad, Bd = dynamics.zoh(tau, 0.07)
    c = dynamics.step_coefficients(tau, 0.07)
    x = rng.normal(size=(11, 6, 3))
    u = rng.normal(size=(11, 6))
    ref = np.einsum("vij,bvj->bvi", Ad, x) + u[..., None] * Bd
    np.testing.assert_allclose(dynamics.propagate(x, u, c), ref, rtol=0, atol=1e-14)


def test_integration_matches_solve_ivp_piecewise_constant() -> None:
    """Exact ZOH over 50 steps vs an RK45/DOP853 integration of eq. (dynamics) to 1e-9."""
    rng = np.random.default_rng(1)
    tau = np.array([0.5, 0.3, 1.2])
    dt, K = 0.1, 50
    x0 = rng.normal(size=(3, 3))
    u = rng.normal(size=(K, 3))
    traj = dynamics.integrate_zoh(x0, u, dynamics.step_coefficients(tau, dt))
    A, B = dynamics.continuous_matrices(tau)
    x = x0.copy()
    for k in range(K):
        def rhs(_t: float, z: np.ndarray, k: int = k) -> np.ndarray:
            zz = z.reshape(3, 3)
            return (np.einsum("vij,vj->vi", A, zz) + B * u[k][:, None]).ravel()

        sol = scipy.integrate.solve_ivp(rhs, (0, dt), x.ravel(), method="DOP853",
                                        rtol=1e-13, atol=1e-13)
        x = sol.y[:, -1].reshape(3, 3)
        np.testing.assert_allclose(traj[k + 1], x, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("t", [0.3, 2.0, 10.0])
def test_psi_van_loan_equals_quadrature(t: float) -> None:
    tau = 0.5
    A, B = dynamics.continuous_matrices(tau)
    BB = np.outer(B, B)

    def integrand(s: float) -> np.ndarray:
        E = scipy.linalg.expm((t - s) * A)
        return E @ BB @ E.T

    ref = scipy.integrate.quad_vec(integrand, 0, t, epsabs=1e-14, epsrel=1e-12)[0]
    P = dynamics.psi(tau, t)
    np.testing.assert_allclose(P, ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(P, P.T)
    assert np.all(np.linalg.eigvalsh(P) > -1e-12)


def test_cross_gramian_heterogeneous_quadrature() -> None:
    ta, tb, t = 0.4, 0.9, 3.0
    Aa, Ba = dynamics.continuous_matrices(ta)
    Ab, Bb = dynamics.continuous_matrices(tb)

    def integrand(s: float) -> np.ndarray:
        Ea, Eb = scipy.linalg.expm((t - s) * Aa), scipy.linalg.expm((t - s) * Ab)
        return Ea @ np.outer(Ba, Bb) @ Eb.T

    ref = scipy.integrate.quad_vec(integrand, 0, t, epsabs=1e-14, epsrel=1e-12)[0]
    np.testing.assert_allclose(dynamics.cross_gramian(ta, tb, t), ref, rtol=1e-9, atol=1e-12)


def test_reachability_matrix() -> None:
    tau, dt, K = 0.5, 0.2, 12
    Ad, Bd = dynamics.zoh(tau, dt)
    G = dynamics.reachability(Ad, Bd, K)
    rng = np.random.default_rng(3)
    u = rng.normal(size=K)
    x0 = rng.normal(size=3)
    traj = dynamics.integrate_zoh(x0[None], u[:, None], dynamics.step_coefficients([tau], dt))
    xK = dynamics.matrix_power(Ad, K) @ x0 + G.T @ u
    np.testing.assert_allclose(traj[-1, 0], xK, rtol=1e-12, atol=1e-12)
