"""The exporter (platoon_env.rl.export): the numpy actor equals SB3's deterministic
``predict`` to 1e-6, for the shipped agent (on random and on visited observations, and
as a whole joint policy in the env) and for PPO/SAC/TD3 actors with other activations
and action bounds; the shipped ``.npz`` is what the exporter writes for the shipped zip."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import gymnasium as gym  # noqa: E402

from platoon_env import PlatoonParallelEnv, make_config  # noqa: E402
from platoon_env.rl.export import actor_from_model, check_actor, export_model  # noqa: E402
from platoon_env.rl.numpy_actor import (  # noqa: E402
    NumpyPolicy,
    export_path,
    export_status,
    load_agent,
    read_export,
)
from platoon_env.rl.sb3_policy import load_policy, shipped_model_path  # noqa: E402

TOL = 1e-6


@pytest.fixture(scope="module")
def shipped_copy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("asset")
    src = shipped_model_path()
    for ext in (".zip", ".json"):
        shutil.copy(src.with_suffix(ext), d / src.with_suffix(ext).name)
    export_model(d / src.name, n_check=100)
    return d / src.name


def test_export_of_the_shipped_agent_matches_sb3(shipped_copy: Path) -> None:
    r = export_model(shipped_copy, n_check=20_000)
    assert r.path == export_path(shipped_copy) and r.path.is_file()
    assert r.max_abs_diff <= TOL and r.n_checked == 20_000
    assert export_status(shipped_copy) == "fresh"
    sb3 = load_policy(shipped_copy)
    actor, meta, header = read_export(r.path)
    assert meta == sb3.meta and header["info"]["check"]["max_abs_diff"] == r.max_abs_diff
    # independently of the exporter's own check: other observations
    assert check_actor(sb3.model, actor, n=20_000, seed=7) <= TOL


def test_shipped_npz_is_the_export_of_the_shipped_zip(shipped_copy: Path) -> None:
    """The committed .npz holds exactly the zip's actor parameters (float32 bit-equal)."""
    shipped = export_path(shipped_model_path())
    assert export_status(shipped_model_path()) == "fresh", (
        "platoon_env/assets: run `platoon-env export platoon_env/assets/ppo_paper_random.zip`")
    fresh = export_model(shipped_copy, n_check=100).path
    a, meta_a, _ = read_export(shipped)
    b, meta_b, _ = read_export(fresh)
    assert meta_a == meta_b and a.activations == b.activations
    for wa, wb in zip(a.weights + a.biases, b.weights + b.biases, strict=True):
        assert np.array_equal(wa, wb)


@pytest.mark.slow
def test_numpy_policy_equals_sb3_policy_in_the_env(shipped_copy: Path) -> None:
    """Both joint policies fed the same observations (the SB3 policy's own episodes, 20
    seeds, 2000 steps x 4 vehicles) give the same env actions."""
    cfg = make_config("paper_random")
    sb3 = load_policy(shipped_copy, config=cfg)
    npy = load_agent(shipped_copy, config=cfg)
    assert isinstance(npy, NumpyPolicy) and npy.action_bound == sb3.action_bound
    env = PlatoonParallelEnv(cfg)
    worst, n = 0.0, 0
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        sb3.reset(env)
        npy.reset(env)
        while env.agents:
            a_ref, a_np = sb3.act(obs), npy.act(obs)
            assert a_ref.keys() == a_np.keys()
            for k in a_ref:
                assert a_np[k].dtype == a_ref[k].dtype and a_np[k].shape == a_ref[k].shape
                worst = max(worst, float(np.max(np.abs(a_np[k] - a_ref[k]))))
                n += 1
            obs, *_ = env.step(a_ref)
    assert n == 20 * cfg.n_steps * cfg.n_followers
    assert worst <= TOL * sb3.action_bound  # env actions are u [m/s^2] = bound * a


@pytest.mark.parametrize("algo,kwargs", [
    ("PPO", {"net_arch": [16, 8], "activation_fn": "relu"}),
    ("PPO", {"net_arch": [8], "activation_fn": "elu"}),
    ("A2C", {"net_arch": [8, 8], "activation_fn": "silu"}),
    ("SAC", {"net_arch": [16, 16]}),
    ("TD3", {"net_arch": [16, 16]}),
])
def test_other_actors_export_exactly(algo: str, kwargs: dict) -> None:  # type: ignore[type-arg]
    """Untrained actors on an env whose actions are not in [-1, 1] (Pendulum: [-2, 2]),
    so clipping (PPO/A2C) and tanh rescaling (SAC/TD3) are both checked."""
    import stable_baselines3 as sb3
    import torch

    acts = {"relu": torch.nn.ReLU, "elu": torch.nn.ELU, "silu": torch.nn.SiLU}
    pk = dict(kwargs)
    if "activation_fn" in pk:
        pk["activation_fn"] = acts[pk["activation_fn"]]
    env = gym.make("Pendulum-v1")
    model = getattr(sb3, algo)("MlpPolicy", env, policy_kwargs=pk, seed=0, device="cpu")
    actor = actor_from_model(model)
    assert actor.squash_output == (algo in ("SAC", "TD3"))
    assert check_actor(model, actor, n=5_000, clip=None) <= TOL * 2.0  # actions in [-2, 2]
    x = np.random.default_rng(1).normal(size=(64, 3)).astype(np.float32) * 100
    got, _ = actor.predict(x)
    assert np.all(got >= -2.0) and np.all(got <= 2.0)


def test_export_cli(shipped_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from platoon_env.cli.main import main

    out = tmp_path / "agent.npz"
    assert main(["export", str(shipped_copy), "--out", str(out), "--check", "500"]) == 0
    text = capsys.readouterr().out
    assert f"wrote {out}" in text and "max |a_numpy - a_sb3|" in text
    assert read_export(out)[0].obs_dim == 12
    with pytest.raises(ValueError, match="nothing written"):
        main(["export", str(shipped_copy), "--out", str(tmp_path / "x.npz"), "--tolerance",
              "-1"])
    assert not (tmp_path / "x.npz").exists()


def test_docs_frameworks_sb3_recipe() -> None:
    """docs/frameworks.md, "SB3 and SuperSuit": the native VecEnv recipe runs, and its
    end-of-episode infos carry the true J_i (the ParallelEnv's), TimeLimit.truncated
    False and terminal_observation."""
    text = (Path(__file__).resolve().parents[2] / "docs" / "frameworks.md").read_text()
    section = text.split("## SB3 and SuperSuit", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    ns: dict = {}  # type: ignore[type-arg]
    exec(compile(code, "docs/frameworks.md", "exec"), ns)
    model, cfg = ns["model"], ns["cfg"]
    assert model.num_timesteps >= 3_200 and model.seed == 0
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv

    env = PlatoonParallelEnv(cfg)
    env.reset(seed=0)
    while env.agents:
        *_, infos = env.step({a: np.zeros(1, np.float32) for a in env.agents})
    truth = [infos[a]["pi"] for a in sorted(infos, key=lambda a: int(a.rsplit("_", 1)[1]))]
    venv = PlatoonSB3VecEnv(num_platoons=1, config=cfg)
    venv.seed(0)
    venv.reset()
    for _ in range(cfg.n_steps):
        _, _, dones, end = venv.step(np.zeros((venv.num_envs, 1), np.float32))
    assert dones.all()
    assert np.allclose([i["pi"] for i in end], truth, rtol=1e-12, atol=0)
    assert all(i["TimeLimit.truncated"] is False and "terminal_observation" in i for i in end)
