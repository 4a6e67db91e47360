"""The numpy agent (platoon_env.rl.numpy_actor): the MLP actor against formulas written out, the
export file round trip, stale and missing exports, and the shipped agent, ``evaluate``
and ``default_policies`` with torch and stable-baselines3 unimportable. Needs no torch
(this module runs in the floors environment too)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from platoon_env import make_config
from platoon_env.rl.numpy_actor import (
    ACTIVATIONS,
    MLPActor,
    NumpyPolicy,
    StaleExportError,
    export_path,
    export_status,
    file_sha256,
    load_agent,
    read_export,
    usable_export,
    write_export,
)
from platoon_env.rl.sb3_policy import shipped_model_path

ROOT = Path(__file__).resolve().parents[2]

# Imports of torch / stable_baselines3 fail in the child (a meta-path hook, so that
# libraries probing sys.modules for torch, as scipy does, see no torch at all).
NO_TORCH = textwrap.dedent("""
    import sys
    class _Block:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("torch", "stable_baselines3"):
                raise ImportError(name + " blocked by the test")
    sys.meta_path.insert(0, _Block())
""")


def _run_without_torch(code: str, *args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-c", NO_TORCH + textwrap.dedent(code), *args],
                          capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)


def _actor(rng: np.random.Generator, sizes: list[int], acts: list[str], squash: bool = False,
           low: float = -1.0, high: float = 1.0) -> MLPActor:
    ws = [rng.normal(size=(o, i)) for i, o in zip(sizes[:-1], sizes[1:], strict=True)]
    bs = [rng.normal(size=o) for o in sizes[1:]]
    d = sizes[-1]
    return MLPActor(ws, bs, acts, np.full(d, low), np.full(d, high), squash)


def test_actor_is_the_formula() -> None:
    rng = np.random.default_rng(0)
    actor = _actor(rng, [5, 7, 3, 2], ["tanh", "relu", "identity"], low=-0.5, high=0.5)
    x = rng.normal(size=(40, 5)).astype(np.float32)
    w, b = actor.weights, actor.biases
    h = np.tanh(x.astype(np.float64) @ w[0].T + b[0])
    h = np.maximum(h @ w[1].T + b[1], 0.0)
    ref = np.clip(h @ w[2].T + b[2], -0.5, 0.5)
    got, state = actor.predict(x, state="s")
    assert got.dtype == np.float32 and got.shape == (40, 2) and state == "s"
    assert np.allclose(got, ref, atol=1e-6, rtol=0)
    one, _ = actor.predict(x[0])
    assert one.shape == (2,) and np.array_equal(one, got[0])
    # squashed (SAC/TD3): tanh output in [-1, 1] rescaled to [low, high]
    sq = _actor(rng, [5, 4], ["tanh"], squash=True, low=-2.0, high=6.0)
    out, _ = sq.predict(x)
    t = np.tanh(x.astype(np.float64) @ sq.weights[0].T + sq.biases[0])
    assert np.allclose(out, -2.0 + 0.5 * (t + 1.0) * 8.0, atol=1e-5)


def test_activations_against_their_definitions() -> None:
    x = np.linspace(-4, 4, 81)
    p = np.empty(0)
    from scipy.special import erf

    ref = {
        "identity": x, "tanh": np.tanh(x), "relu": np.maximum(x, 0),
        "elu": np.where(x > 0, x, np.exp(x) - 1), "leaky_relu": np.where(x > 0, x, 0.01 * x),
        "sigmoid": 1 / (1 + np.exp(-x)), "silu": x / (1 + np.exp(-x)),
        "gelu": 0.5 * x * (1 + erf(x / np.sqrt(2))),
        "gelu_tanh": 0.5 * x * (1 + np.tanh(np.sqrt(2 / np.pi) * (x + 0.044715 * x**3))),
    }
    assert set(ref) == set(ACTIVATIONS)
    for name, f in ACTIVATIONS.items():
        assert np.allclose(f(x, p), ref[name], atol=1e-12), name
    elu = np.where(x > 0, x, 0.5 * np.expm1(x))
    assert np.allclose(ACTIVATIONS["elu"](x, np.array([0.5])), elu)


def test_actor_refuses_bad_input() -> None:
    rng = np.random.default_rng(1)
    with pytest.raises(ValueError, match="unknown activations"):
        _actor(rng, [3, 2], ["swish"])
    with pytest.raises(ValueError, match="as many"):
        MLPActor([np.ones((2, 3))], [], ["tanh"], np.zeros(2), np.ones(2))
    with pytest.raises(ValueError, match="layer 1"):
        MLPActor([np.ones((2, 3)), np.ones((1, 4))], [np.ones(2), np.ones(1)],
                 ["tanh", "identity"], np.zeros(1), np.ones(1))
    with pytest.raises(ValueError, match="deterministic only"):
        _actor(rng, [3, 1], ["identity"]).predict(np.zeros(3), deterministic=False)


def test_export_file_round_trip_and_staleness(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    actor = _actor(rng, [12, 8, 1], ["tanh", "identity"])
    zp = tmp_path / "agent.zip"
    zp.write_bytes(b"stand-in for an SB3 zip")
    meta = {"action_bound": 3.0, "name": "mine", "obs_norm": None}
    npz = write_export(export_path(zp), actor, meta, file_sha256(zp), info={"k": 1})
    assert npz == tmp_path / "agent.npz" and export_status(zp) == "fresh"
    back, meta_back, header = read_export(npz)
    assert meta_back == meta and header["info"] == {"k": 1}
    x = rng.normal(size=(10, 12)).astype(np.float32)
    assert np.allclose(back.predict(x)[0], actor.predict(x)[0], atol=1e-6)
    pol = load_agent(zp, config=make_config("paper_random"))
    assert isinstance(pol, NumpyPolicy) and pol.name == "mine" and pol.action_bound == 3.0
    with pytest.raises(TypeError, match="export"):
        pol.save(tmp_path / "again")
    zp.write_bytes(b"a retrained zip")  # the zip changed: the export is stale
    assert export_status(zp) == "stale" and usable_export(zp) is None
    with pytest.raises(StaleExportError, match="platoon-env export"):
        load_agent(zp)
    zp.unlink()  # an export alone is usable
    assert export_status(npz) == "fresh" and usable_export(zp) == npz
    with pytest.raises(FileNotFoundError, match="platoon-env export"):
        load_agent(tmp_path / "other.zip")


def test_export_of_an_agent_trained_under_a_topology(tmp_path: Path) -> None:
    """A 16-input actor whose bundle records ``topology``: the numpy agent feeds it the
    env's 16 fields (u = bound * clip(MLP(obs))), refuses a config of another topology
    and an actor of another width."""
    from platoon_env import PlatoonParallelEnv

    rng = np.random.default_rng(3)
    actor = _actor(rng, [16, 8, 1], ["tanh", "identity"])
    agent = {"action_bound": 3.0, "observation": "plain", "residual": None,
             "residual_scale": 0.5, "topology": "predecessor_leader"}
    meta = {"action_bound": 3.0, "obs_norm": None, "agent": agent}
    zp = tmp_path / "plf.zip"
    write_export(export_path(zp), actor, meta, "0" * 64)
    cfg = make_config("leader_braking_plf")
    pol = load_agent(export_path(zp), config=cfg)
    env = PlatoonParallelEnv(cfg)
    obs, _ = env.reset(seed=1)
    pol.reset(env)
    o = np.stack([obs[a] for a in env.possible_agents])
    assert o.shape == (4, 16)
    u_ref = 3.0 * np.clip(_forward(actor, o), -1.0, 1.0)
    acts = pol.act(obs)
    scale = cfg.u_max if cfg.action_scale == "normalized" else 1.0
    np.testing.assert_allclose([acts[a][0] * scale for a in env.possible_agents], u_ref,
                               rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="predecessor_leader"):
        pol.inputs_batch(o[None, :, :12], config=make_config("leader_braking"))
    narrow = tmp_path / "narrow.zip"
    write_export(export_path(narrow), _actor(rng, [12, 1], ["identity"]), meta, "0" * 64)
    with pytest.raises(ValueError, match="takes 12 inputs.*have 16"):
        load_agent(export_path(narrow))


def _forward(actor: MLPActor, x: np.ndarray) -> np.ndarray:
    """The MLP written out: tanh(W0 x + b0), then W1 h + b1 (float64)."""
    h = np.tanh(x.astype(np.float64) @ actor.weights[0].T + actor.biases[0])
    return (h @ actor.weights[1].T + actor.biases[1]).reshape(-1)


def test_shipped_export_is_fresh() -> None:
    """The committed .npz was exported from the committed zip. After retraining, run
    ``platoon-env export platoon_env/assets/ppo_paper_random.zip`` and commit both."""
    assert export_status(shipped_model_path()) == "fresh", (
        "platoon_env/assets/ppo_paper_random.npz is stale or missing: run `platoon-env "
        "export platoon_env/assets/ppo_paper_random.zip`")
    actor, meta, _ = read_export(export_path(shipped_model_path()))
    assert actor.obs_dim == 12 and actor.action_dim == 1 and meta["algo"] == "PPO"


def test_shipped_agent_runs_without_torch() -> None:
    """make_policy('ppo_shipped'), default_policies and a rollout with torch and SB3
    unimportable (as after `make reproduce`, which installs no torch)."""
    r = _run_without_torch("""
        import sys
        from platoon_env import make_config
        from platoon_env.zoo.specs import SHIPPED_POLICY, default_policies, make_policy
        from platoon_env.analysis.rollout import rollout
        cfg = make_config("paper_random")
        p = make_policy(SHIPPED_POLICY, cfg)
        r = rollout(cfg, p, seed=0)
        assert SHIPPED_POLICY in default_policies(include_rl=True)
        assert "torch" not in sys.modules and "stable_baselines3" not in sys.modules
        print(type(p).__name__, p.name, r.complete, (r.pi > 0).all(), (r.min_gap > 1).all())
    """)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["NumpyPolicy", "ppo_shipped", "True", "True", "True"]


@pytest.mark.slow
def test_evaluate_cli_runs_the_shipped_agent_without_torch(tmp_path: Path) -> None:
    r = _run_without_torch("""
        import sys
        from platoon_env.cli.main import main
        rc = main(sys.argv[1:])
        assert "torch" not in sys.modules
        raise SystemExit(rc)
    """, "evaluate", "--policies", "ppo_shipped", "--seeds", "2", "--no-nashconv",
        "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "| ppo_shipped | paper_random | 2 |" in (tmp_path / "evaluation.md").read_text()


def test_stale_model_without_torch_says_how_to_export(tmp_path: Path) -> None:
    src = shipped_model_path()
    for ext in (".zip", ".json", ".npz"):
        shutil.copy(src.with_suffix(ext), tmp_path / ("m" + ext))
    with open(tmp_path / "m.zip", "ab") as f:
        f.write(b"\0")  # another zip than the one exported
    r = _run_without_torch("""
        import sys
        from platoon_env import make_config
        from platoon_env.zoo.specs import make_policy
        make_policy(sys.argv[1], make_config("paper_random"))
    """, str(tmp_path / "m.zip"))
    assert r.returncode != 0
    assert "ImportError" in r.stderr and "platoon-env export" in r.stderr and "stale" in r.stderr
