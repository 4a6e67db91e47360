"""platoon_env.core.model: every derived array against an independent computation (scipy
expm, matrix powers, quadrature), caching and read-only flags."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from platoon_env.core import dynamics
from platoon_env.core.model import ModelCache, make_model, model_of
from platoon_env.core.scenarios import make_config, paper_example


def _AB(tau: float) -> tuple[np.ndarray, np.ndarray]:
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / tau]])
    B = np.array([0.0, 0.0, 1.0 / tau])
    return A, B


CONFIGS = [
    paper_example(dt=0.1),
    make_config("heterogeneous_lags", dt=0.25, horizon=5.0),
    make_config("leader_braking", dt=0.2),
]


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: c.name)
def test_free_coeffs_are_expm_entries(cfg) -> None:
    m = model_of(cfg)
    K = cfg.n_steps
    tau = [cfg.leader_tau, *cfg.tau]
    for k in (0, K // 3, K - 1, K):
        s = cfg.horizon - k * cfg.dt if k < K else 0.0
        for v, tv in enumerate(tau):
            E = scipy.linalg.expm(_AB(tv)[0] * s)
            np.testing.assert_allclose(m.free_coeffs[k, :, v], [E[0, 2], E[1, 2], E[2, 2]],
                                       rtol=1e-11, atol=1e-13)


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: c.name)
def test_horizon_tables_against_matrix_powers(cfg) -> None:
    m = model_of(cfg)
    K, dt = cfg.n_steps, cfg.dt
    for g, tg in enumerate(m.group_tau):
        A, B = _AB(float(tg))
        M = np.zeros((4, 4))
        M[:3, :3], M[:3, 3] = A * dt, B * dt
        E = scipy.linalg.expm(M)
        Ad, Bd = E[:3, :3], E[:3, 3]
        G = np.array([np.linalg.matrix_power(Ad, K - 1 - k) @ Bd for k in range(K)])
        np.testing.assert_allclose(m.G[g], G, rtol=1e-9, atol=1e-12)
        for k0 in (0, K // 2, K - 1, K):
            W = sum((np.outer(G[k], G[k]) for k in range(k0, K)), np.zeros((3, 3)))
            np.testing.assert_allclose(m.W_suffix[g, k0], W, rtol=1e-9, atol=1e-12)
            L = sum((G[k] * m.leader_u[k] for k in range(k0, K)), np.zeros(3))
            np.testing.assert_allclose(m.L_suffix[g, k0], L, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(m.u0sq_suffix[k0], dt * np.sum(m.leader_u[k0:] ** 2))
    # every vehicle is in the group of its own lag
    np.testing.assert_array_equal(m.group_tau[m.gidx], m.tau)


def test_leader_trajectory_is_the_exact_integration() -> None:
    cfg = make_config("stop_and_go", dt=0.1)
    m = model_of(cfg)
    A, B = _AB(cfg.leader_tau)
    M = np.zeros((4, 4))
    M[:3, :3], M[:3, 3] = A * cfg.dt, B * cfg.dt
    E = scipy.linalg.expm(M)
    x = np.array(cfg.x0[0])
    for k in range(cfg.n_steps):
        np.testing.assert_allclose(m.leader_traj[k], x, rtol=1e-12, atol=1e-9)
        x = E[:3, :3] @ x + E[:3, 3] * cfg.leader_accel[k]
    np.testing.assert_allclose(m.leader_traj[-1], x, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("tm", ["discrete", "continuous"])
def test_gamma_of_the_remaining_horizon(tm: str) -> None:
    cfg = make_config("heterogeneous_lags", dt=0.25, horizon=5.0)
    m = model_of(cfg)
    K, dt = cfg.n_steps, cfg.dt
    k0 = 7
    a, b = 0, m.n_groups - 1
    ta, tb = float(m.group_tau[a]), float(m.group_tau[b])
    if tm == "discrete":
        ref = sum(np.outer(m.G[a, k], m.G[b, k]) for k in range(k0, K)) / dt
    else:
        (Aa, Ba), (Ab, Bb) = _AB(ta), _AB(tb)
        T = cfg.horizon

        def f(s: float) -> np.ndarray:
            return np.outer(scipy.linalg.expm(Aa * (T - s)) @ Ba,
                            scipy.linalg.expm(Ab * (T - s)) @ Bb)

        ref = scipy.integrate.quad_vec(f, k0 * dt, T, epsabs=1e-14, epsrel=1e-12)[0]
    np.testing.assert_allclose(m.gamma(a, b, k0, tm), ref, rtol=1e-9, atol=1e-13)


def test_gramian_batch_against_quadrature() -> None:
    """dynamics.gramian_batch (batched Van Loan + doubling) = int_0^s e^{rA_a}B_a B_b^T
    e^{rA_b^T} dr by adaptive quadrature, for short and long horizons (s/tau up to 40)."""
    for ta, tb in ((0.5, 0.5), (0.2, 1.5)):
        (Aa, Ba), (Ab, Bb) = _AB(ta), _AB(tb)
        s = np.array([0.01, 0.7, 3.0, 8.0])
        W = dynamics.gramian_batch(ta, tb, s)
        for j, sj in enumerate(s):
            ref = scipy.integrate.quad_vec(
                lambda r, Aa=Aa, Ba=Ba, Ab=Ab, Bb=Bb: np.outer(
                    scipy.linalg.expm(Aa * r) @ Ba, scipy.linalg.expm(Ab * r) @ Bb),
                0.0, sj, epsabs=1e-14, epsrel=1e-12)[0]
            np.testing.assert_allclose(W[j], ref, rtol=1e-8, atol=1e-12)


def test_model_of_is_cached_and_read_only() -> None:
    cfg = paper_example(dt=0.1)
    m = model_of(cfg)
    assert model_of(paper_example(dt=0.1)) is m  # equal configs share one model
    assert make_model(cfg) is not m
    for a in (m.tau, m.spacing, m.free_group, m.G, m.W_suffix, m.leader_traj, m.spacing_hat):
        with pytest.raises(ValueError):
            a[(0,) * a.ndim] = 1.0
    np.testing.assert_array_equal(m.tau, [cfg.leader_tau, *cfg.tau])
    np.testing.assert_array_equal(m.obs_static[:, 0], cfg.omega)


def test_memory_is_proportional_to_steps_and_lags_not_vehicles() -> None:
    """N = 1000, dt = 1e-3, T = 100 used to need a (K+1, N+1, 3, 3) table (6.7 GiB,
    MemoryError); the tables are per lag group now: a few MB."""
    from platoon_env.core.config import PlatoonConfig
    from platoon_env.core.model import MODEL_MEMORY_BUDGET, estimated_model_bytes

    cfg = PlatoonConfig(n_followers=1000, dt=1e-3, horizon=100.0)
    assert estimated_model_bytes(cfg) < 10 * 2**20
    m = make_model(cfg)
    assert m.free_group.shape == (cfg.n_steps + 1, 3, 1)
    # the per-vehicle view is the group table gathered per vehicle
    np.testing.assert_array_equal(m.free_row(17), m.free_group[17][:, np.zeros(1001, int)])
    big = PlatoonConfig(dt=1e-5, horizon=1000.0)  # K = 1e8
    assert estimated_model_bytes(big) > MODEL_MEMORY_BUDGET
    with pytest.raises(MemoryError, match=r"needs about .* GiB \(K = horizon/dt = 100000000 steps"):
        make_model(big)


def test_free_rows_of_mixed_steps_and_lags() -> None:
    cfg = make_config("heterogeneous_lags")
    m = model_of(cfg)
    k = np.array([0, 5, cfg.n_steps])
    rows = m.free_rows(k)
    for b, kb in enumerate(k):
        np.testing.assert_array_equal(rows[b], m.free_row(int(kb)))
        np.testing.assert_array_equal(rows[b], m.free_coeffs[kb])


def test_pickle_and_deepcopy_drop_the_cache() -> None:
    """A model whose cache holds a thread cache (a threading.local, which pickle and
    deepcopy cannot copy) pickles and deep-copies: the copy's cache starts empty, its
    arrays are equal, and it steps to the same bits."""
    import copy
    import pickle

    from platoon_env.core import sim

    model = make_model(paper_example())
    B, n = 4, model.n_followers
    x0 = np.repeat(model.config.x0[None], B, axis=0)
    u = np.random.default_rng(0).uniform(-1, 1, (B, n))

    def step(m):
        res, _ = sim.step_observe(m, sim.init(m, x0), u,
                                  observations=np.empty((B, n, sim.OBS_DIM), np.float32))
        return res.state.x.tobytes(), res.reward.tobytes()

    ref = step(model)
    model.gamma(0, 0, 0, "discrete")  # and an entry of the shared cache
    assert model.thread_cache().coefficients and model.cache.gamma
    for twin in (pickle.loads(pickle.dumps(model)), copy.deepcopy(model)):
        assert vars(twin.cache) == vars(ModelCache()) | {"per_thread": twin.cache.per_thread}
        assert twin.cache.per_thread is not model.cache.per_thread
        np.testing.assert_array_equal(twin.free_group, model.free_group)
        assert step(twin) == ref
        assert twin.thread_cache() is not model.thread_cache()
