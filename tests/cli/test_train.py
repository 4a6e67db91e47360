"""The train and best-response command lines (platoon_env.cli.train through the
``platoon-env`` parser): usage errors naming the argument, Ctrl-C, resume, the
best-response command on a tiny budget."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("baselines")

from platoon_env import PlatoonParallelEnv  # noqa: E402
from platoon_env.analysis.rollout import rollout  # noqa: E402
from platoon_env.cli import main as cli
from platoon_env.core.information import obs_dim  # noqa: E402
from platoon_env.rl import load_policy, training  # noqa: E402
from platoon_env.rl.numpy_actor import load_agent  # noqa: E402

TINY = ["--steps", "3200", "--platoons", "8", "--eval-freq", "0", "--checkpoint-freq", "1600",
        "--seeds", "0:2", "--residual", "none", "--hp", "batch_size=800", "--no-progress"]


@pytest.mark.parametrize(("argv", "name"), [
    (["train", "--eval-seeds", "5:1"], "--eval-seeds"),
    (["train", "--platoons", "0"], "--platoons"),
    (["train", "--steps", "-3"], "--steps"),
    (["train", "--residual-scale", "0"], "--residual-scale"),
    (["best-response", "--seeds", "x"], "--seeds"),
])
def test_bad_arguments_are_one_usage_line(argv, name, capsys) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert f"error: argument {name}" in err[-1]


def test_train_ctrl_c_is_one_line_and_exit_130(tmp_path, capsys, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    def interrupted(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise KeyboardInterrupt

    monkeypatch.setattr(training, "train", interrupted)
    with pytest.raises(SystemExit) as info:
        cli.main(["train", "--out", str(tmp_path / "run"), *TINY])
    assert info.value.code == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "interrupted" in err[0] and "--resume" in err[0]


@pytest.mark.slow
def test_train_resume_run_dir_continues_from_the_newest_checkpoint(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    # an interrupted run has checkpoints but no model.zip (the old failure: "no
    # VecNormalize statistics next to RUN_DIR/model.zip")
    run = tmp_path / "run"
    assert cli.main(["train", "--out", str(run), *TINY]) == 0
    (run / "model.zip").unlink()
    (run / "vecnormalize.pkl").unlink()
    assert cli.main(["train", "--resume", str(run), "--steps", "4800", "--no-progress"]) == 0
    meta = json.loads((run / "train_config.json").read_text())
    assert meta["resumed_from"]["path"].endswith("checkpoints/step_3200.zip")
    assert json.loads((run / "result.json").read_text())["timesteps"] >= 4800
    with pytest.raises(SystemExit) as info:
        cli.main(["train", "--resume", str(tmp_path / "missing")])
    assert info.value.code == 2
    assert "argument --resume" in capsys.readouterr().err.strip().splitlines()[-1]


@pytest.mark.slow
def test_best_response_command_prints_both_gains(tmp_path, capsys, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import tempfile

    scratch = tmp_path / "tempdir"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # SB3's default log folders
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    rc = cli.main(["best-response", "--steps", "3200", "--pool", "16", "--seeds", "10000:10003",
                   "--out", str(tmp_path), "--no-progress"])
    assert rc == 0
    assert list(scratch.glob("SB3-*")) == []  # two trainings, no empty SB3-<date> folders
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("best response")]
    assert [ln.split(" to ")[1].split()[0] for ln in lines] == ["paper_nash", "nash_discrete"]
    for ln in lines:
        assert "gain learned" in ln and "vs exact" in ln
    rows = json.loads((tmp_path / "best_response.json").read_text())
    assert rows[0]["exact_gain"] > 0.05 and abs(rows[1]["exact_gain"]) < 1e-9


def test_importing_the_clis_does_not_import_torch() -> None:
    code = ("import sys, platoon_env, platoon_env.cli.main, platoon_env.rl, platoon_env.cli.train, "
            "platoon_env.rl.sb3_policy, platoon_env.rl.laws, platoon_env.rl.agent_spec; "
            "platoon_env.cli.main.build_parser(); "
            "bad = [m for m in ('torch', 'stable_baselines3') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize(("options", "topology", "width"), [
    # a scenario of the library with information options, the recipe's defaults
    # (residual on lq_hold, plain observation): 16 inputs
    (["--scenario", "leader_braking_plf"], "predecessor_leader", 16),
    # a topology set on a scenario, plain PPO with the V2V plan: 16 + 3 inputs
    (["--set", "topology=two_predecessor", "--residual", "none", "--observation", "v2v"],
     "two_predecessor", 19),
])
def test_train_under_a_topology_gives_an_agent_that_loads_and_acts(
        tmp_path, options, topology, width) -> None:  # type: ignore[no-untyped-def]
    """The training command under an information topology: the actor takes the
    topology's fields, the bundle records the topology, and the agent (SB3 and its numpy
    export) plays the scenario; its actions depend on the topology's 4 fields."""
    run = tmp_path / "run"
    tiny = [a for a in TINY if a not in ("--residual", "none")]
    assert cli.main(["train", "--out", str(run), *tiny, *options]) == 0
    meta = json.loads((run / "model.json").read_text())
    assert meta["agent"]["topology"] == topology
    assert meta["scenario_config"]["topology"] == topology
    tc = training.TrainConfig.from_dict(meta["train_config"])
    cfg = tc.scenario_config()
    assert cfg.topology == topology and obs_dim(cfg) == 16
    policy = load_policy(run / "model.zip", config=cfg)
    assert policy.model.observation_space.shape == (width,) == (policy.agent.obs_dim,)
    r = rollout(cfg, policy, seed=3)
    assert r.u.shape == (cfg.n_steps, 5) and np.isfinite(r.pi).all()
    # the numpy export acts as the SB3 agent does
    assert cli.main(["export", str(run / "model.zip"), "--check", "200"]) == 0
    numpy_agent = load_agent(run / "model.zip", config=cfg)
    env = PlatoonParallelEnv(cfg)
    obs, _ = env.reset(seed=3)
    o = np.stack([obs[a] for a in env.possible_agents])[None]
    u = policy.inputs_batch(o)
    np.testing.assert_allclose(numpy_agent.inputs_batch(o), u, atol=1e-5)
    # the topology's fields (12..15) are inputs of the actor
    feats = policy.io(cfg).features(o).reshape(4, -1)
    moved = feats.copy()
    moved[:, 12:16] += 5.0
    assert not np.allclose(policy.actions(moved), policy.actions(feats))
