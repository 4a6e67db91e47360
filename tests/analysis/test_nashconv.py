"""NashConv: closed-form best responses vs brute force, the quadratic-form gain of a
perturbed equilibrium, numerical best responses, and arbitrary policy objects."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import pytest
import scipy.optimize

from platoon_env import paper_example, paper_random
from platoon_env.analysis.best_response import RunningObjective, best_response, best_run
from platoon_env.analysis.nashconv import game_config, nash_conv
from platoon_env.analysis.rollout import FunctionPolicy, rollout
from platoon_env.baselines import DiscreteNash, ReplayInputs, ZeroInput, make_baseline
from platoon_env.core import dynamics, game
from platoon_env.core.model import model_of
from tests.baselines.helpers import random_config

EFFORTS = ("absolute", "relative")


@functools.lru_cache(maxsize=8)
def _coeffs(config: Any) -> dynamics.StepCoefficients:
    return dynamics.step_coefficients(np.array((config.leader_tau, *config.tau)), config.dt)


def _pi_of(config: Any, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Reference PI (N,) of inputs u (K, N+1) from x0, integrated independently."""
    traj = dynamics.integrate_zoh(x0, u, _coeffs(config))
    return game.performance_index(
        traj, u, dt=config.dt, spacing=config.spacing, safe=config.safe_distance,
        omega=config.omega, mu=config.mu, epsilon=config.epsilon, effort=config.effort,
        collision_avoidance=config.collision_avoidance,
    )["total"]


def _brute_force(config: Any, x0: np.ndarray, u: np.ndarray, i: int,
                 starts: tuple[np.ndarray, ...] = ()) -> tuple[float, np.ndarray]:
    """min over u_i (vehicle i, 1-based) of J_i by scipy BFGS (finite-difference
    gradients) on the full input sequence, simulated step by step."""

    def f(v: np.ndarray) -> float:
        uu = u.copy()
        uu[:, i] = v
        return float(_pi_of(config, x0, uu)[i - 1])

    best = None
    for v0 in (u[:, i], *starts):
        res = scipy.optimize.minimize(f, v0, method="BFGS", options={"gtol": 1e-9})
        if best is None or res.fun < best.fun:
            best = res
    assert best is not None
    return float(best.fun), np.asarray(best.x)


@pytest.mark.parametrize("effort", EFFORTS)
def test_closed_form_br_matches_brute_force(effort: str) -> None:
    cfg = random_config(7, n=3, dt=0.2, horizon=3.0, effort=effort)  # K = 15
    rng = np.random.default_rng(1)
    u = rng.uniform(-1, 1, (cfg.n_steps, cfg.n_vehicles))
    u[:, 0] = cfg.leader_accel
    br = best_response(cfg, cfg.x0, u)
    assert not br.numerical
    np.testing.assert_allclose(_pi_of(cfg, cfg.x0, u), _pi_of(cfg, cfg.x0, u))
    for i in range(1, cfg.n_vehicles):
        fmin, vmin = _brute_force(cfg, cfg.x0, u, i)
        assert br.pi[i - 1] == pytest.approx(fmin, rel=1e-8)
        np.testing.assert_allclose(br.u[:, i - 1], vmin, atol=1e-4)
        # replaying the best response reaches exactly the closed-form PI
        uu = u.copy()
        uu[:, i] = br.u[:, i - 1]
        assert _pi_of(cfg, cfg.x0, uu)[i - 1] == pytest.approx(br.pi[i - 1], rel=1e-12)


@pytest.mark.parametrize("effort", EFFORTS)
@pytest.mark.parametrize("vehicle", [2, 4])
def test_perturbed_equilibrium_gain_is_the_quadratic_form(effort: str, vehicle: int) -> None:
    """Perturb vehicle j's equilibrium inputs by delta. Then exactly
    gain_j = omega_j |G_j delta|^2 + dt |delta|^2 (both efforts), and for j + 1:
    absolute: omega Delta^T (I - (I + omega W/dt)^{-1}) Delta with Delta = G_j delta
    (its predecessor's terminal state moved); relative: the same form as j's (its
    xi_{j+1} moved by delta while its best response did not change)."""
    cfg = paper_example(dt=0.1, effort=effort)
    eq = DiscreteNash(cfg, precise=True)
    r0 = rollout(cfg, eq, 0)
    delta = 0.05 * np.sin(np.linspace(0, 7, cfg.n_steps))
    u = r0.u[:, 1:].copy()
    u[:, vehicle - 1] += delta
    res = nash_conv(cfg, ReplayInputs(cfg, u))
    t = model_of(cfg)
    G = t.G[0]  # homogeneous
    om = np.array(cfg.omega)
    q = om[vehicle - 1] * np.sum((delta @ G) ** 2) + cfg.dt * delta @ delta
    expected = np.zeros(cfg.n_followers)
    expected[vehicle - 1] = q
    if vehicle < cfg.n_followers:
        if effort == "absolute":
            Dl = delta @ G
            w = om[vehicle]
            S = np.linalg.inv(np.eye(3) + w * t.W_suffix[0, 0] / cfg.dt)
            expected[vehicle] = w * Dl @ (np.eye(3) - S) @ Dl
        else:
            expected[vehicle] = om[vehicle] * np.sum((delta @ G) ** 2) + cfg.dt * delta @ delta
    np.testing.assert_allclose(res.gains[0], expected, rtol=1e-7, atol=1e-13)
    assert res.mean > 0


def test_nash_conv_of_random_inputs_and_zero() -> None:
    cfg = paper_example(dt=0.1)
    res = nash_conv(cfg, ZeroInput(cfg))
    assert np.all(res.gains > 0)
    assert res.nash_conv[0] == pytest.approx(res.gains.sum())
    assert "NashConv" in res.summary()


def test_env_pi_equals_game_performance_index() -> None:
    """For baselines in every PI mode the env's info["pi"] is the PI of the trajectory."""
    for effort in EFFORTS:
        for ca in ("off", "terminal", "running"):
            cfg = paper_example(dt=0.1, effort=effort, collision_avoidance=ca)
            for name in ("paper_nash", "nash_discrete", "linear"):
                r = rollout(cfg, make_baseline(name, cfg))
                ref = game.performance_index(
                    r.x, r.u, dt=cfg.dt, spacing=cfg.spacing, safe=cfg.safe_distance,
                    omega=cfg.omega, mu=cfg.mu, epsilon=cfg.epsilon, effort=effort,
                    collision_avoidance=ca,
                )["total"]
                np.testing.assert_allclose(r.pi, ref, rtol=1e-12, atol=1e-14)


# ---------------------------------------------------------------- numerical best responses
@pytest.mark.parametrize("effort", EFFORTS)
def test_terminal_ca_br_matches_brute_force(effort: str) -> None:
    cfg = random_config(2, n=2, dt=0.25, horizon=3.0, effort=effort,
                        collision_avoidance="terminal", heterogeneous=False, leader=False)
    rng = np.random.default_rng(3)
    u = rng.uniform(-1, 1, (cfg.n_steps, cfg.n_vehicles))
    u[:, 0] = 0.0
    br = best_response(cfg, cfg.x0, u)
    assert br.numerical and br.converged.all()
    for i in range(1, cfg.n_vehicles):
        fmin, _ = _brute_force(cfg, cfg.x0, u, i)
        assert br.pi[i - 1] <= fmin + 1e-9
        assert br.pi[i - 1] == pytest.approx(fmin, rel=1e-6)
        uu = u.copy()
        uu[:, i] = br.u[:, i - 1]
        assert _pi_of(cfg, cfg.x0, uu)[i - 1] == pytest.approx(br.pi[i - 1], rel=1e-10)


@pytest.mark.parametrize("effort", EFFORTS)
def test_running_ca_objective_and_br(effort: str) -> None:
    cfg = random_config(4, n=2, dt=0.25, horizon=2.5, effort=effort,
                        collision_avoidance="running")
    rng = np.random.default_rng(5)
    u = rng.uniform(-1, 1, (cfg.n_steps, cfg.n_vehicles))
    u[:, 0] = cfg.leader_accel
    c = dynamics.step_coefficients(np.array((cfg.leader_tau, *cfg.tau)), cfg.dt)
    x = dynamics.integrate_zoh(cfg.x0, u, c)
    obj = RunningObjective(model_of(cfg), x, u, effort)
    ref = _pi_of(cfg, cfg.x0, u)
    for i in range(cfg.n_followers):
        v = u[:, i + 1] if effort == "absolute" else u[:, i] - u[:, i + 1]
        val, grad = obj.value_grad(v, i)
        assert val == pytest.approx(ref[i], rel=1e-12)
        fd = scipy.optimize.approx_fprime(v, lambda w, i=i: obj.value_grad(w, i)[0], 1e-7)
        np.testing.assert_allclose(grad, fd, rtol=1e-4, atol=1e-6)
    br = best_response(cfg, cfg.x0, u, x=x)
    assert br.numerical and br.converged.all()
    for i in range(1, cfg.n_vehicles):
        fmin, _ = _brute_force(cfg, cfg.x0, u, i)
        assert br.pi[i - 1] == pytest.approx(fmin, rel=1e-6)


# ---------------------------------------------------------------- any policy object
class _ObsPolicy:
    """An 'RL agent': reset(obs, infos), act(obs) from observations only."""

    name = "obs_agent"

    def __init__(self, gains: np.ndarray) -> None:
        self.k = gains
        self.resets = 0

    def reset(self, env: Any) -> None:
        self.resets += 1

    def act(self, obs: Any) -> dict[str, np.ndarray]:
        return {a: np.array([self.k @ o[:3]], dtype=np.float32) for a, o in obs.items()}


def test_nash_conv_accepts_any_policy_object() -> None:
    cfg = paper_example(dt=0.1)
    ref = nash_conv(cfg, make_baseline("linear", cfg, design="triple_pole"))
    agent = _ObsPolicy(np.array([0.5, 1.5, 0.5]))  # the triple-pole gains at tau = 0.5
    res = nash_conv(cfg, agent, seeds=(0, 1))
    assert agent.resets == 2
    np.testing.assert_allclose(res.gains[0], ref.gains[0], rtol=1e-5)
    res2 = nash_conv(cfg, FunctionPolicy(agent.act))  # a bare function of obs
    np.testing.assert_allclose(res2.gains[0], res.gains[0], rtol=1e-12)
    assert res.policy == "obs_agent"


def test_nash_conv_random_initial_states() -> None:
    """paper_random draws x(0) per seed; the discrete Nash re-solves from each one."""
    cfg = paper_random()
    res = nash_conv(cfg, DiscreteNash(cfg), seeds=(0, 1, 2))
    assert res.pi_policy.shape == (3, 4)
    assert not np.allclose(res.pi_policy[0], res.pi_policy[1])
    assert np.all(np.abs(res.nash_conv) < 1e-9 * res.pi_policy.sum(axis=1))


def test_game_config_drops_penalty_and_termination() -> None:
    cfg = paper_example(dt=0.1, terminate_on_collision=True, collision_penalty=5.0)
    g = game_config(cfg, effort="relative")
    assert not g.terminate_on_collision and g.collision_penalty == 0.0
    assert g.effort == "relative"
    res = nash_conv(cfg, ZeroInput(cfg))  # zero input collides; still a full episode
    assert np.isfinite(res.mean)


def test_relative_nash_conv_is_over_the_policys_total_pi() -> None:
    """NashConvResult.relative = NashConv / sum_i J_i(policy), per seed (dividing by the
    best responses' PI passed every test; issue 13, item 10). Hand numbers, then a run."""
    from platoon_env.analysis.nashconv import NashConvResult

    pi_policy = np.array([[3.0, 5.0], [2.0, 2.0]])
    pi_br = np.array([[1.0, 4.0], [2.0, 1.0]])
    res = NashConvResult(
        policy="hand", effort="absolute", collision_avoidance="off", seeds=(0, 1),
        pi_policy=pi_policy, pi_br=pi_br, numerical=False, method="closed_form",
        converged=np.ones((2, 2), bool), br_max_abs_u=np.zeros((2, 2)),
        policy_clipped=np.zeros((2, 2), bool), seconds=0.0)
    np.testing.assert_array_equal(res.gains, [[2.0, 1.0], [0.0, 1.0]])
    np.testing.assert_array_equal(res.nash_conv, [3.0, 1.0])
    np.testing.assert_array_equal(res.relative, [3.0 / 8.0, 1.0 / 4.0])
    assert res.mean == 2.0
    cfg = paper_example(dt=0.1)
    run = nash_conv(cfg, ZeroInput(cfg), seeds=(0,))
    assert 0.0 < run.relative[0] <= 1.0  # J_i(BR) >= 0, so NashConv <= sum_i J_i(policy)
    assert run.relative[0] == pytest.approx(run.gains.sum() / run.pi_policy.sum(), rel=1e-15)


def test_nash_conv_passes_its_iteration_cap_to_the_best_responses() -> None:
    """maxiter caps the L-BFGS best responses of the running collision term: stopped
    after one iteration none has converged and each finds a higher J_i (a smaller,
    still valid lower bound on the gain) than the converged default."""
    cfg = paper_example(dt=0.5, collision_avoidance="running")
    capped = nash_conv(cfg, ZeroInput(cfg), maxiter=1)
    full = nash_conv(cfg, ZeroInput(cfg))
    assert full.converged.all() and not capped.converged.any()
    np.testing.assert_array_equal(capped.pi_policy, full.pi_policy)
    assert np.all(capped.pi_br > full.pi_br)
    assert np.all(capped.gains >= 0.0)


@pytest.mark.slow
def test_running_ca_best_responses_converge_where_lbfgs_stops_on_its_cost() -> None:
    """omega = 1e4: L-BFGS stops on its cost criterion with gradients of ~1e-6 (above the
    1e-7 that counts as converged without the solver's success) for vehicles 1, 3 and 4;
    those best responses are minima (brute force agrees) and are reported converged."""
    cfg = paper_example(dt=0.5, collision_avoidance="running", omega=1e4)
    u = np.random.default_rng(1).normal(scale=0.1, size=(cfg.n_steps, cfg.n_vehicles))
    x0 = np.array(cfg.x0)
    br = best_response(cfg, x0, u)
    assert br.converged.all()
    for i in (1, 3):
        fmin, _ = _brute_force(cfg, x0, u, i, starts=(br.u[:, i - 1],))
        assert br.pi[i - 1] == pytest.approx(fmin, rel=1e-9)


def test_running_ca_best_response_found_from_both_starts_is_converged() -> None:
    """The linear controller's inputs (dt = 0.5, omega = 100): vehicle 4's L-BFGS from
    the quadratic BR ends in a failed line search at round-off (gradient 1.7e-7, above
    the 1e-7 that counts without the solver's success), the run from the realised
    inputs converges to the same cost within 1.2e-14 relative: the best response is
    reported converged (it was not), and brute force agrees with it."""
    cfg = game_config(paper_example(dt=0.5, collision_avoidance="running", omega=100.0),
                      None, None)
    r = rollout(cfg, make_baseline("linear", cfg), 0)
    br = best_response(cfg, r.x[0], r.u, x=r.x)
    assert br.converged.all()
    fmin, _ = _brute_force(cfg, r.x[0], r.u, 4, starts=(br.u[:, 3],))
    assert br.pi[3] == pytest.approx(fmin, rel=1e-9)
    assert br.pi[3] <= fmin * (1 + 1e-12)


def test_best_run_is_the_lowest_cost_converged_by_agreement() -> None:
    """best_run: the lowest cost (the first of equal ones), converged if it converged or
    if a converged run is within 1e-12 relative of its cost (J_r - J <= 1e-12 |J|,
    equality included), not otherwise."""
    a, b = np.zeros(3), np.ones(3)
    f, v, ok = best_run([(2.0, a, False), (1.0, b, False)])
    assert (f, v, ok) == (1.0, b, False)
    f, v, ok = best_run([(1.0, a, False), (1.0, b, True)])  # equal costs: the first
    assert v is a and ok
    assert best_run([(0.0, a, False), (0.0, b, True)])[2]  # J_r - J = 0 <= 0
    assert best_run([(1e3, a, False), (1e3 + 1e-10, b, True)])[2]  # 1e-13 relative
    assert not best_run([(1e3, a, False), (1e3 + 1e-8, b, True)])[2]  # 1e-11: another
    assert not best_run([(1e3, a, False), (1e3 + 1e-10, b, False)])[2]  # none converged
    # the bound exactly: J = 4503999999999999, J_r - J = 4504 > fl(1e-12 J) = 4503.99...
    f = 4503999999999999.0
    assert not best_run([(f, a, False), (f + 4504.0, b, True)])[2]
    assert best_run([(f, a, False), (f + 4503.0, b, True)])[2]
    with pytest.raises(ValueError, match="runs"):
        best_run([])


def test_best_response_computes_in_float64() -> None:
    """x0 and u wider than float64 (np.longdouble) are rounded on entry: float64 out, the
    bits of the float64 inputs (for every collision term)."""
    rng = np.random.default_rng(3)
    for ca in ("off", "terminal", "running"):
        cfg = paper_example(dt=0.5, collision_avoidance=ca)
        x0 = np.array(cfg.x0)
        u = rng.normal(size=(cfg.n_steps, cfg.n_vehicles))
        x0_ld = x0.astype(np.longdouble) + np.spacing(x0).astype(np.longdouble) / 4
        u_ld = u.astype(np.longdouble) + np.spacing(u).astype(np.longdouble) / 4
        want = best_response(cfg, x0, u)
        for got in (best_response(cfg, x0_ld, u), best_response(cfg, x0, u_ld)):
            for name in ("pi", "u", "y_terminal"):
                assert getattr(got, name).dtype == np.float64
                np.testing.assert_array_equal(getattr(got, name), getattr(want, name))


def test_no_seeds_is_an_error_naming_seeds() -> None:
    """An empty seed list was a bare AssertionError (found by the 2026-12-18 mutation run)."""
    with pytest.raises(ValueError, match="seeds"):
        cfg = paper_example()
        nash_conv(cfg, ZeroInput(cfg), seeds=())


# ---------------------------------------------------------------- mutation killers
# Each pins a documented behaviour of platoon_env.analysis.nashconv that a mutant
# changed unnoticed by the tests above, against a reference written out here
# (docs/dev/mutation.md).


def test_nash_conv_result_fields() -> None:
    """Every field of NashConvResult on random starts, with the PI's terms overridden,
    against rollouts and best responses computed here."""
    from platoon_env.analysis.best_response import best_response
    from platoon_env.analysis.nashconv import nash_conv
    from platoon_env.analysis.rollout import FunctionPolicy, rollout
    from platoon_env.baselines import ZeroInput

    cfg = paper_random(dt=0.5, u_max=0.8, action_scale="absolute", collision_penalty=3.0,
                       terminate_on_collision=True)
    game = cfg.replace(effort="relative", collision_avoidance="terminal",
                       collision_penalty=0.0, terminate_on_collision=False)

    def act(obs: Any) -> Any:  # vehicle 2 saturates (clipped), the others do not
        return {a: np.array([5.0 if a == "vehicle_2" else 0.0], np.float32) for a in obs}

    pol = FunctionPolicy(act, name="saturating")
    seeds = (0, 3)
    res = nash_conv(cfg, pol, seeds, effort="relative", collision_avoidance="terminal",
                    keep_rollouts=True)
    assert (res.policy, res.effort, res.collision_avoidance) == ("saturating", "relative",
                                                                 "terminal")
    assert res.seeds == seeds and res.numerical
    assert res.method == "Newton (exact 3-D reduction)"
    assert len(res.rollouts) == 2
    for s, seed in enumerate(seeds):
        r = rollout(game, pol, seed)
        np.testing.assert_array_equal(res.rollouts[s].x, r.x)
        np.testing.assert_array_equal(res.pi_policy[s], r.pi)
        br = best_response(game, r.x[0], r.u)
        np.testing.assert_array_equal(res.pi_br[s], br.pi)
        np.testing.assert_array_equal(res.converged[s], br.converged)
        np.testing.assert_array_equal(res.br_max_abs_u[s], np.abs(br.u).max(axis=0))
        np.testing.assert_array_equal(res.policy_clipped[s], r.clipped.any(axis=0))
    assert res.policy_clipped.tolist() == [[False, True, False, False]] * 2
    assert not np.array_equal(res.rollouts[0].x[0], res.rollouts[1].x[0])  # own seeds
    assert "(numerical, " in res.summary()
    plain = nash_conv(paper_example(dt=0.5), ZeroInput(paper_example(dt=0.5)))
    assert plain.rollouts == () and not plain.numerical and "(exact, " in plain.summary()
    assert plain.method == "closed-form LQ" and plain.converged.dtype == np.bool_

    class Nameless:
        def reset(self, env: Any) -> None:
            pass

        def act(self, obs: Any) -> Any:
            return {a: np.zeros(1, np.float32) for a in obs}

    import time

    t0 = time.perf_counter()
    nameless = nash_conv(paper_example(dt=0.5), Nameless())
    elapsed = time.perf_counter() - t0
    assert nameless.policy == "Nameless"
    assert 0.0 <= nameless.seconds <= elapsed  # the reported duration is the call's
