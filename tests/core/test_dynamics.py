"""The exact ZOH discretisation against scipy expm and a high-accuracy solve_ivp."""

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from platoon_env.core import dynamics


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


# ---------------------------------------------------------------- issue 13, item 10
def _aug_expm(tau: float, s: float) -> np.ndarray:
    A, B = dynamics.continuous_matrices(tau)
    M = np.zeros((4, 4))
    M[:3, :3], M[:3, 3] = A * s, B * s
    return scipy.linalg.expm(M)


def test_zoh_batch_and_input_response_against_expm() -> None:
    """zoh_batch and input_response (used by the baselines' plans) had no test of their
    own: every step length against scipy's expm of the augmented matrix / e^{sA} B."""
    tau = 0.7
    sigma = np.array([0.0, 0.05, 0.3, 2.0, 9.0])
    Ad, Bd = dynamics.zoh_batch(tau, sigma)
    assert Ad.shape == (5, 3, 3) and Bd.shape == (5, 3)
    A, B = dynamics.continuous_matrices(tau)
    for m, s in enumerate(sigma):
        E = _aug_expm(tau, s)
        np.testing.assert_allclose(Ad[m], E[:3, :3], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(Bd[m], E[:3, 3], rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(Ad[0], np.eye(3))
    np.testing.assert_array_equal(Bd[0], 0.0)
    Ad1, Bd1 = dynamics.zoh_batch(tau, 0.3)  # a scalar step length is a batch of one
    assert Ad1.shape == (1, 3, 3) and Bd1.shape == (1, 3)
    np.testing.assert_allclose(Ad1[0], Ad[2], rtol=1e-13, atol=1e-15)
    r = dynamics.input_response(tau, sigma)
    assert r.shape == (5, 3)
    for m, s in enumerate(sigma):
        np.testing.assert_allclose(r[m], scipy.linalg.expm(A * s) @ B, rtol=1e-11, atol=1e-14)
    np.testing.assert_array_equal(dynamics.input_response(tau, 2.0)[0], r[3])


def test_gramians_at_zero_and_empty_and_exactly_symmetric() -> None:
    np.testing.assert_array_equal(dynamics.cross_gramian(0.4, 0.9, 0.0), np.zeros((3, 3)))
    np.testing.assert_array_equal(dynamics.psi(0.5, 0.0), np.zeros((3, 3)))
    assert dynamics.gramian_batch(0.4, 0.9, np.array([])).shape == (0, 3, 3)
    W = dynamics.gramian_batch(0.5, 0.5, np.array([0.0, 0.5, 3.0]))
    np.testing.assert_array_equal(W[0], 0.0)
    np.testing.assert_array_equal(W, np.swapaxes(W, -1, -2))  # equal lags: symmetric
    np.testing.assert_allclose(W[2], dynamics.psi(0.5, 3.0), rtol=1e-10, atol=1e-14)


def test_reachability_batched_over_lags() -> None:
    """reachability is batched over leading axes: a stack of lags equals each alone."""
    taus, dt, K = np.array([0.3, 0.8]), 0.2, 7
    Ad, Bd = dynamics.zoh(taus, dt)
    G = dynamics.reachability(Ad, Bd, K)
    assert G.shape == (2, K, 3)
    for g in range(2):
        np.testing.assert_array_equal(G[g], dynamics.reachability(Ad[g], Bd[g], K))
        np.testing.assert_allclose(G[g], dynamics.reachability_closed_form(
            Bd[g:g + 1], taus[g:g + 1], K, dt)[0], rtol=1e-12, atol=1e-15)


def test_expm_batch_shapes() -> None:
    """A stack with two leading axes (of a length other than the matrices' d), one
    matrix alone and an empty stack."""
    rng = np.random.default_rng(5)
    M = rng.normal(size=(2, 5, 4, 4))
    E = dynamics.expm_batch(M)
    assert E.shape == M.shape
    for a in range(2):
        for b in range(5):
            ref = scipy.linalg.expm(M[a, b])
            np.testing.assert_allclose(E[a, b], ref, rtol=0, atol=1e-13 * np.abs(ref).max())
    np.testing.assert_allclose(dynamics.expm_batch(M[0, 0]), E[0, 0], rtol=0,
                               atol=1e-13 * np.abs(E[0, 0]).max())
    assert dynamics.expm_batch(np.zeros((0, 3, 3))).shape == (0, 3, 3)


def test_float64_arithmetic_whatever_the_input_precision() -> None:
    """float32 (and int) inputs are computed in float64: the same bits as their float64
    values (a float32 computation would lose ~7 digits)."""
    tau32, s32 = np.float32(0.3), np.array([0.7, 2.5], np.float32)
    tau, s = float(tau32), s32.astype(float)
    pairs = [
        (dynamics.continuous_matrices(tau32), dynamics.continuous_matrices(tau)),
        (dynamics.expA(tau32, s32), dynamics.expA(tau, s)),
        (dynamics.lag_entries(tau32, s32), dynamics.lag_entries(tau, s)),
        (dynamics.input_response(tau, s32), dynamics.input_response(tau, s)),
        (dynamics.zoh_batch(tau, s32), dynamics.zoh_batch(tau, s)),
        (dynamics.gramian_batch(0.3, 0.6, s32), dynamics.gramian_batch(0.3, 0.6, s)),
        (dynamics.expm_batch(np.full((2, 3, 3), 0.1, np.float32)),
         dynamics.expm_batch(np.full((2, 3, 3), float(np.float32(0.1))))),
    ]
    for got, want in pairs:
        for g, w in zip(got if isinstance(got, tuple) else [got],
                        want if isinstance(want, tuple) else [want], strict=True):
            assert g.dtype == np.float64
            np.testing.assert_array_equal(g, w)
    np.testing.assert_array_equal(dynamics.expA(1, 2), dynamics.expA(1.0, 2.0))


def _gramian_quad(ta: float, tb: float, t: float) -> np.ndarray:
    Aa, Ba = dynamics.continuous_matrices(ta)
    Ab, Bb = dynamics.continuous_matrices(tb)

    def integrand(s: float) -> np.ndarray:
        return scipy.linalg.expm((t - s) * Aa) @ np.outer(Ba, Bb) @ scipy.linalg.expm(
            (t - s) * Ab).T

    return scipy.integrate.quad_vec(integrand, 0, t, epsabs=1e-13, epsrel=1e-12,
                                    limit=2000)[0]


def test_gramians_over_long_horizons_and_at_one() -> None:
    """t / tau = 1000: the doubling keeps the gramians accurate (Van Loan's block
    exponential on the whole interval would overflow); t = 1 exactly is no special
    case."""
    for ta, tb, t in ((0.1, 0.6, 100.0), (0.4, 0.9, 1.0)):
        ref = _gramian_quad(ta, tb, t)
        scale = np.abs(ref).max()
        np.testing.assert_allclose(dynamics.cross_gramian(ta, tb, t), ref, rtol=0,
                                   atol=1e-9 * scale)
        np.testing.assert_allclose(dynamics.gramian_batch(ta, tb, np.array([t]))[0], ref,
                                   rtol=0, atol=1e-9 * scale)


def test_long_double_inputs_computed_in_float64() -> None:
    """Inputs wider than float64 (np.longdouble) are rounded to float64 on entry: the same
    bits as their float64 values, float64 out (a long-double computation rounded at the
    end differs in the last bits)."""
    rng = np.random.default_rng(7)
    M = rng.normal(size=(4, 3, 3))
    s = rng.uniform(0.5, 3.0, size=200)
    s_ld = s.astype(np.longdouble) + np.spacing(s).astype(np.longdouble) / 4  # rounds to s
    assert np.all(s_ld != s) and np.all(s_ld.astype(float) == s)
    pairs = [
        (dynamics.expm_batch(M.astype(np.longdouble)), dynamics.expm_batch(M)),
        (dynamics.lag_entries(0.3, s_ld), dynamics.lag_entries(0.3, s)),
        (dynamics.expA(0.3, s_ld), dynamics.expA(0.3, s)),
        (dynamics.zoh_batch(0.3, s_ld), dynamics.zoh_batch(0.3, s)),
        (dynamics.gramian_batch(0.3, 0.6, s_ld), dynamics.gramian_batch(0.3, 0.6, s)),
    ]
    for got, want in pairs:
        for g, w in zip(got if isinstance(got, tuple) else [got],
                        want if isinstance(want, tuple) else [want], strict=True):
            assert g.dtype == np.float64
            np.testing.assert_array_equal(g, w)


def test_expm_batch_against_the_rotation_closed_form() -> None:
    """e^{[[0, a], [-a, 0]]} = [[cos a, sin a], [-sin a, cos a]] to rounding: the scaling
    keeps |M / 2^s|_1 <= 1/2, where 18 Taylor terms are exact to 1e-22 (at |.|_1 = 1.5
    they are off by ~4e-14, at 2 by ~7e-12), for matrices of 1-norm 3 and 4 and for a
    stack of 1000 angles up to 3, scaled by its largest matrix (not by the stack's total,
    which would square 11 more times and lose ~7e-13)."""

    def rotation(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        M = np.zeros(a.shape + (2, 2))
        M[..., 0, 1], M[..., 1, 0] = a, -a
        E = np.zeros_like(M)
        E[..., 0, 0] = E[..., 1, 1] = np.cos(a)
        E[..., 0, 1], E[..., 1, 0] = np.sin(a), -np.sin(a)
        return M, E

    for a in (np.array(3.0), np.array(4.0), np.linspace(0.1, 3.0, 1000)):
        M, ref = rotation(a)
        np.testing.assert_allclose(dynamics.expm_batch(M), ref, rtol=0, atol=4e-15)


def test_gramians_for_a_short_lag_over_a_long_horizon() -> None:
    """tau = 0.02 over t = 10 (t / tau = 500): the interval is halved until
    h <= min(tau) / 2 (10 doublings); Van Loan on h = t would need e^{500}."""
    for ta, tb in ((0.02, 0.05), (0.05, 0.05)):
        ref = _gramian_quad(ta, tb, 10.0)
        scale = np.abs(ref).max()
        np.testing.assert_allclose(dynamics.cross_gramian(ta, tb, 10.0), ref, rtol=0,
                                   atol=1e-12 * scale)
        np.testing.assert_allclose(dynamics.gramian_batch(ta, tb, np.array([10.0]))[0], ref,
                                   rtol=0, atol=1e-12 * scale)


def test_offsets_of_any_shape_are_read_flat() -> None:
    """gramian_batch, input_response and zoh_batch take an array of offsets of any shape
    and answer for s.ravel(): (s.size, ...)."""
    s = np.array([[0.2, 1.0], [2.5, 0.0]])
    for got, want in (
        (dynamics.gramian_batch(0.3, 0.6, s), dynamics.gramian_batch(0.3, 0.6, s.ravel())),
        (dynamics.input_response(0.3, s), dynamics.input_response(0.3, s.ravel())),
        (dynamics.zoh_batch(0.3, s)[0], dynamics.zoh_batch(0.3, s.ravel())[0]),
    ):
        assert got.shape[0] == 4
        np.testing.assert_array_equal(got, want)
