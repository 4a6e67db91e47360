"""Plots: the collision-risk curves against eq. (func-f) written out, and every figure is
a PNG."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import scipy.linalg

from platoon_env import paper_example
from platoon_env.analysis.rollout import rollout
from platoon_env.core import game, sim
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.model import model_of
from platoon_env.reports.plots import (
    RISK_PANEL_PREFERENCE,
    collision_risk_curves,
    plot_collision_risk,
    plot_rollout,
    write_plots,
)
from platoon_env.zoo import evaluate

pytest.importorskip("baselines")
from platoon_env.baselines import make_baseline  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"


def _f_paper(x: np.ndarray, config: PlatoonConfig) -> np.ndarray:
    """eq. (func-f) written out: f_i = 1 / (mu_i |y_i + d_hat_i - r_hat_i|^2 + eps)^2 with
    y_i + d_hat_i - r_hat_i = x_{i-1} - x_i - r_hat_i, from states x (..., N+1, 3)."""
    z = x[..., :-1, :] - x[..., 1:, :]
    z[..., 0] -= np.asarray(config.safe_distance)
    return 1.0 / (np.asarray(config.mu) * (z ** 2).sum(axis=-1) + config.epsilon) ** 2


def test_free_response_and_collision_risk() -> None:
    cfg = paper_example()
    t = np.array([0.0, 1.3, 10.0])
    tau = float(np.asarray(cfg.tau)[0])
    A = np.array([[0, 1, 0], [0, 0, 1], [0, 0, -1 / tau]])
    y0 = game.errors(cfg.x0, cfg.spacing)
    ref = np.stack([y0 @ scipy.linalg.expm(A * s).T for s in t])
    # the sim's free response: the state at t = 0 taken as the state at t_k = T - t
    K = cfg.n_steps
    k = K - np.rint(t / cfg.dt).astype(np.int64)
    x = np.broadcast_to(cfg.x0, (len(t), *np.shape(cfg.x0)))
    np.testing.assert_allclose(sim.free_errors(model_of(cfg), x, k), ref, atol=1e-12)
    # f from eq. (func-f) on the expm reference states x_i(t) = e^{tA} x_i(0)
    xs = np.stack([cfg.x0 @ scipy.linalg.expm(A * s).T for s in t])
    tt, f = collision_risk_curves(cfg, cfg.x0, t)
    np.testing.assert_array_equal(tt, t)
    np.testing.assert_allclose(f, _f_paper(xs, cfg), rtol=1e-9)
    t_default, f_default = collision_risk_curves(cfg, cfg.x0)
    assert f_default.shape == (K + 1, 4) and np.all(f_default > 0)
    np.testing.assert_allclose(t_default, cfg.dt * np.arange(K + 1), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="env grid"):
        collision_risk_curves(cfg, cfg.x0, [0.005])


def test_collision_risk_along_a_rollout() -> None:
    cfg = paper_example(dt=0.1)
    r = rollout(cfg, make_baseline("paper_nash", cfg))
    t, f = collision_risk_curves(cfg, None, r.t, r.y)
    np.testing.assert_array_equal(t, r.t)
    np.testing.assert_allclose(f, _f_paper(r.x, cfg), rtol=1e-12)


@pytest.mark.slow
def test_plots_are_pngs(tmp_path) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("matplotlib")
    cfg = paper_example(dt=0.1)
    policy: Any = make_baseline("paper_nash", cfg)
    r = rollout(cfg, policy)
    p1 = plot_rollout(r, tmp_path / "fig2.png", predicted=policy.predicted_trajectory())
    p2 = plot_collision_risk(cfg, cfg.x0, tmp_path / "fig4.png", rollouts={"paper_nash": r})
    rolls: dict = {}
    table = evaluate(["zero", "paper_nash"], [cfg], seeds=[0], nashconv=False, rollouts=rolls)
    figs = write_plots(rolls, tmp_path / "plots", table)
    for p in [p1, p2, *figs]:
        assert p.read_bytes()[:8] == PNG
    assert len(figs) == 2 + 2


def test_risk_panel_preference_names_the_shipped_agent() -> None:
    from platoon_env.zoo.specs import SHIPPED_POLICY

    assert RISK_PANEL_PREFERENCE[0] == SHIPPED_POLICY
