"""APG gradient play (platoon_env.jax.apg): the two-pass own gradient against the diagonal
of the full Jacobian over per-vehicle parameter copies, and a short run end to end (the
export run by the numpy agent loader reproduces the JAX episode and beats the law it
starts from)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

jax = pytest.importorskip("jax")
pytest.importorskip("optax")

import jax.numpy as jnp  # noqa: E402

from platoon_env import make_config  # noqa: E402
from platoon_env.jax import apg  # noqa: E402
from platoon_env.jax.env import pi_of  # noqa: E402
from platoon_env.jax.imperfect import key_draws  # noqa: E402
from platoon_env.jax.ppo import ObsNorm, _init_mlp, _mlp  # noqa: E402
from platoon_env.rl.laws import (  # noqa: E402
    hold_effect,
    lq_corrected_inputs,
    lq_hold_inputs,
    lq_v2v_plan,
)


def _games(n: int = 3) -> list[Any]:
    """Three short games of n followers that differ in lags, weights and the leader."""
    base = make_config("leader_braking", n_followers=n, horizon=2.0, u_max=1e6)
    return [base.replace(leader_accel=np.full(20, a), tau=t, omega=o)
            for a, t, o in [(-2.0, 0.5, (6.0, 3.0, 8.0)), (1.0, (0.3, 0.8, 1.2), (2.0, 5.0, 9.0)),
                            (0.0, 0.9, (4.0, 4.0, 4.0))]]


def _reference_jacobian(ac: apg.APGConfig, pool: Any, actor: Any, norm: ObsNorm,
                        params: Any, tables: Any, x0: Any) -> Any:
    """d(mean log J_i)/d theta_j for per-vehicle copies theta_j of the actor, written
    without apg's stop_gradient passes: every vehicle runs its own copy."""
    env, n = pool.env, pool.static.n_followers
    draws = key_draws(pool.static, jax.random.key(0), jnp.float32)

    def J_of(copies: Any, pr: Any, tb: Any, x: Any) -> Any:
        def body(state: Any, _: None) -> Any:
            obs = env.obs_fields_of(state, pr)
            o = obs[..., :12]
            parts = [o, lq_v2v_plan(tb, o)[2]]
            if ac.residual_space == "prediction":
                parts.append(hold_effect(tb, o))
            f = jnp.concatenate(parts, axis=-1)
            a = jnp.clip(jax.vmap(_mlp)(copies, norm(f)), -1, 1)
            if ac.residual_space == "prediction":
                u = lq_corrected_inputs(tb, o, jnp.asarray(ac.prediction_scale) * a)
            else:
                u = lq_hold_inputs(tb, o) + ac.residual_scale * a[..., 0]
            u = jnp.clip(u, -ac.action_bound, ac.action_bound)
            return env.transition(state, u, draws, pr)[0], None

        final = jax.lax.scan(body, env.reset_to(x, None, pr), None,
                             length=pool.static.n_steps)[0]
        return pi_of(final)

    def mean_log_J(copies: Any) -> Any:
        J = jax.vmap(J_of, in_axes=(None, 0, apg._TABLE_AXES, 0))(copies, params, tables, x0)
        return jnp.log(J + apg._LOG_EPS).mean(axis=0) / n  # (N,)

    copies = jax.tree.map(lambda p: jnp.broadcast_to(p, (n, *p.shape)), actor)
    return jax.jacrev(mean_log_J)(copies)  # leaves (N, N, ...): [i, j] = dJ_i/dtheta_j


@pytest.mark.parametrize("space", ["input", "prediction"])
def test_own_gradient_is_the_diagonal_of_the_per_vehicle_jacobian(space: str) -> None:
    ac = apg.APGConfig(scenario="leader_braking", hidden=(8,), residual_scale=2.0,
                       residual_space=space, prediction_scale=(4.0, 1.0, 0.3))
    pool = apg.pool_of(_games(), np.full((3, 3), 0.3))
    # gain 1: a non-trivial residual
    actor = _init_mlp(jax.random.key(3), [ac.obs_dim, 8, ac.action_dim], 1.0)
    norm = ObsNorm(jnp.zeros(ac.obs_dim), jnp.full(ac.obs_dim, 4.0))
    params, tables, x0 = apg._draw(pool, jax.random.key(4), 5)
    value, g = apg.own_gradient(ac, pool, actor, norm, params, tables, x0)
    jac = _reference_jacobian(ac, pool, actor, norm, params, tables, x0)
    diag = jax.tree.map(lambda j: jnp.einsum("ii...->...", j), jac)
    total = jax.tree.map(lambda j: j.sum(axis=(0, 1)), jac)
    for got, want, team in zip(jax.tree.leaves(g), jax.tree.leaves(diag),
                               jax.tree.leaves(total), strict=True):
        scale = float(jnp.max(jnp.abs(want)))
        assert scale > 0
        assert float(jnp.max(jnp.abs(got - want))) <= 2e-4 * scale
        # the followers' terms (d J_i / d theta_j, j < i) are not negligible: the team
        # gradient is another vector, so the check above tells the two apart
        assert float(jnp.max(jnp.abs(team - want))) > 1e-2 * scale
    J = jax.vmap(lambda pr, tb, x: apg._episode(ac, pool, actor, norm, pr, tb, x,
                                                jnp.ones(3, bool))[0],
                 in_axes=(0, apg._TABLE_AXES, 0))(params, tables, x0)
    assert float(value) == pytest.approx(float(jnp.log(J + apg._LOG_EPS).mean()), rel=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("space", ["input", "prediction"])
def test_a_short_run_exports_an_agent_the_numpy_env_runs_and_that_beats_its_law(
        tmp_path: Any, space: str) -> None:
    from platoon_env.analysis.rollout import rollout_batch
    from platoon_env.rl.laws import LQLawPolicy
    from platoon_env.zoo import make_policy

    ac = apg.APGConfig(scenario="paper_random", iterations=60, batch=32, hidden=(32,),
                       learning_rate=3e-3, eval_every=20, residual_scale=1.0,
                       action_bound=3.0, residual_space=space, prediction_scale=(5.0, 1.0, 0.2))
    out = apg.train(ac)
    assert [r["iteration"] for r in out.history] == [1, 20, 40, 60]
    path = apg.export(out, tmp_path / "agent.npz")
    cfg = make_config("paper_random")
    policy = make_policy(str(path), cfg)
    seeds = list(range(10_000, 10_008))
    agent = rollout_batch(cfg, lambda o: policy.inputs_batch(o, config=cfg), seeds)
    law = rollout_batch(cfg, LQLawPolicy(cfg).inputs_batch, seeds)
    # the JAX episode of the same starts gives the same J_i (float32 against float64)
    pool = apg.pool_of([cfg.replace(init_noise=(0.0, 0.0, 0.0))], np.zeros((1, 3)))
    actor = jax.tree.map(jnp.asarray, out.actor)
    norm = ObsNorm(jnp.asarray(out.obs_norm.mean), jnp.asarray(out.obs_norm.var))
    x0 = jnp.asarray(agent.x[:, 0], jnp.float32)
    params = jax.tree.map(lambda a: jnp.broadcast_to(a, (len(seeds), *a.shape[1:])),
                          pool.params)
    tb = apg.JaxLawTables(n_steps=pool.tables.n_steps, **{
        f: jnp.broadcast_to(getattr(pool.tables, f), (len(seeds),
                                                      *getattr(pool.tables, f).shape[1:]))
        for f in apg.JaxLawTables._fields if f != "n_steps"})
    J = jax.vmap(lambda pr, t, x: apg._episode(ac, pool, actor, norm, pr, t, x,
                                               jnp.ones(4, bool))[0],
                 in_axes=(0, apg._TABLE_AXES, 0))(params, tb, x0)
    np.testing.assert_allclose(np.asarray(J), agent.pi, rtol=2e-3)
    assert agent.pi.mean() < law.pi.mean()


def test_the_cli_refuses_what_apg_does_not_take(capsys: Any) -> None:
    from platoon_env.cli import main as cli

    for argv, message in [
        (["--algo", "apg"], "apg needs --backend jax"),
        (["--backend", "jax", "--algo", "apg", "--steps", "100"], "--steps: not available"),
        (["--backend", "jax", "--algo", "apg", "--residual", "none"], "--residual"),
        (["--backend", "jax", "--algo", "apg", "--hp", "batch=0"], "batch must be >= 1"),
        (["--backend", "jax", "--algo", "apg", "--hp", "nope=1"], "nope"),
    ]:
        with pytest.raises(SystemExit) as exc:
            cli.main(["train", *argv, "--out", "/tmp/never-written-apg"])
        assert exc.value.code == 2
        assert message in capsys.readouterr().err
    assert not Path("/tmp/never-written-apg").exists()


@pytest.mark.slow
def test_a_cli_run_writes_an_agent_the_cli_evaluates(tmp_path: Any) -> None:
    from platoon_env.cli import main as cli

    out = tmp_path / "run"
    assert cli.main(["train", "--backend", "jax", "--algo", "apg", "--scenario", "paper_random",
                     "--hp", "iterations=3", "--hp", "batch=4", "--hp", "hidden=[8]",
                     "--hp", "eval_every=1", "--quiet", "--out", str(out)]) == 0
    record = json.loads((out / "run.json").read_text())
    assert record["trainer"] == "platoon_env.jax.apg"
    assert [r["iteration"] for r in record["history"]] == [1, 2, 3]
    ev = record["numpy_evaluation"]["paper_random"]
    assert ev["J_nash"] > 0 and abs(ev["gap"]) < 1.0
    assert cli.main(["evaluate", "--policies", str(out / "agent.npz"), "--seeds", "2",
                     "--no-nashconv", "--quiet", "--out", str(tmp_path / "ev")]) == 0
    rows = json.loads((tmp_path / "ev" / "evaluation.json").read_text())
    assert any(r["policy"] == "agent" for r in (rows["rows"] if isinstance(rows, dict) else rows))


@pytest.mark.slow
def test_a_seed_gives_the_same_weights_and_another_seed_others() -> None:
    ac = apg.APGConfig(sizes=((2, 1.0), (3, 1.0)), iterations=3, batch=8, pool=6,
                       hidden=(8,), eval_every=1)
    a, b = apg.train(ac), apg.train(ac)
    c = apg.train(dataclasses.replace(ac, seed=1))
    for x, y in zip(jax.tree.leaves(a.actor), jax.tree.leaves(b.actor), strict=True):
        np.testing.assert_array_equal(x, y)
    assert [r["loss"] for r in a.history] == [r["loss"] for r in b.history]
    assert any(not np.array_equal(x, z) for x, z in zip(jax.tree.leaves(a.actor),
                                                      jax.tree.leaves(c.actor), strict=True))
