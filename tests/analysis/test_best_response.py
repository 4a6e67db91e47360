"""best_response against the env it answers for: every field of the result, replayed.

Each test pins a documented behaviour that a mutant of platoon_env.analysis.best_response
changed unnoticed, against a reference written out here (docs/dev/mutation.md).
"""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import PlatoonConfig, PlatoonParallelEnv, paper_example
from platoon_env.core import sim
from platoon_env.core.model import model_of


def _replay_pi(cfg: PlatoonConfig, x0: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(J (N,), y(T) (N, 3)): the env's PI and terminal errors under inputs u (K, N+1),
    leader first (the leader's column must be the config's own leader input)."""
    env = PlatoonParallelEnv(cfg.replace(u_max=1e9, action_scale="absolute"))
    env.reset(options={"initial_state": x0})
    for k in range(cfg.n_steps):
        _, _, _, _, infos = env.step({a: u[k, i + 1:i + 2] for i, a in enumerate(env.agents)})
    x = env.sim_state.x[0]
    y = x[:-1] - x[1:] - np.stack([np.array(cfg.spacing), np.zeros(cfg.n_followers),
                                   np.zeros(cfg.n_followers)], axis=1)
    return np.array([infos[a]["pi"] for a in env.possible_agents]), y


@pytest.mark.parametrize("effort, ca", [("relative", "off"), ("absolute", "terminal"),
                                        ("relative", "terminal"), ("absolute", "running")])
def test_best_response_fields_against_the_env(effort: str, ca: str) -> None:
    """Every field of best_response, with effort and collision term overriding the
    config's: vehicle i replaying br.u[:, i] against the others' realised inputs gets
    J_i = br.pi[i] and y_i(T) = br.y_terminal[i] in the env of that game."""
    from platoon_env.analysis.best_response import best_response

    base = paper_example(dt=0.5, effort="absolute" if effort == "relative" else "relative",
                         collision_avoidance="off" if ca != "off" else "running")
    game = base.replace(effort=effort, collision_avoidance=ca)
    rng = np.random.default_rng(1)
    u = np.concatenate([np.zeros((game.n_steps, 1)),
                        rng.uniform(-1, 1, (game.n_steps, 4))], axis=1)
    x0 = np.array(game.x0)
    br = best_response(base, x0, u, effort=effort, collision_avoidance=ca)
    assert br.u.shape == (game.n_steps, 4) and br.y_terminal.shape == (4, 3)
    assert br.numerical == (ca != "off") and br.converged.dtype == np.bool_
    assert br.converged.all()
    assert br.method == {"off": "closed-form LQ", "terminal": "Newton (exact 3-D reduction)",
                         "running": "L-BFGS (K-dim, adjoint gradient)"}[ca]
    pi_real, _ = _replay_pi(game, x0, u)
    for i in range(4):
        dev = u.copy()
        dev[:, i + 1] = br.u[:, i]
        pi, y = _replay_pi(game, x0, dev)
        assert pi[i] == pytest.approx(br.pi[i], rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(y[i], br.y_terminal[i], rtol=1e-9, atol=1e-9)
        assert br.pi[i] <= pi_real[i] + 1e-12  # a best response never does worse
    if ca == "running":  # the realised trajectory is an optional shortcut
        traj = np.concatenate([x0[None], np.zeros((game.n_steps, 5, 3))])
        for k in range(game.n_steps):
            traj[k + 1] = _replay_traj_step(game, traj[k], u[k])
        again = best_response(game, x0, u, x=traj)
        np.testing.assert_allclose(again.pi, br.pi, rtol=1e-9)


def _replay_traj_step(cfg: PlatoonConfig, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    model = model_of(cfg)
    return sim.step(model, sim.init(model, x[None]), u[None, 1:]).state.x[0]


def test_best_response_shape_errors_and_an_iteration_cap() -> None:
    from platoon_env.analysis.best_response import best_response

    cfg = paper_example(dt=0.5, collision_avoidance="running")
    x0, u = np.array(cfg.x0), np.zeros((cfg.n_steps, 5))
    msg = r"x0 must be \(5, 3\) and u \(20, 5\); got \(5, 3\), \(20, 4\)"
    with pytest.raises(ValueError, match=msg):
        best_response(cfg, x0, u[:, 1:])
    with pytest.raises(ValueError, match=r"got \(4, 3\), \(20, 5\)"):
        best_response(cfg, x0[1:], u)
    capped = best_response(cfg, x0, u, maxiter=1)  # L-BFGS stopped after one iteration
    assert capped.converged.dtype == np.bool_ and not capped.converged.any()
    assert np.isfinite(capped.pi).all()
