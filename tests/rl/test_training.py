"""platoon_env.rl.training: a short run improves the PI, the run directory, save/load,
checkpoints with their VecNormalize statistics, resuming after an interrupt, the agent in
the evaluator and in NashConv, the residual agent's start at its law."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("baselines")

from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

from platoon_env import make_config  # noqa: E402
from platoon_env.analysis.nashconv import nash_conv  # noqa: E402
from platoon_env.analysis.rollout import rollout, rollout_batch  # noqa: E402
from platoon_env.rl import (  # noqa: E402
    LQLawPolicy,
    TrainConfig,
    evaluate_batched,
    latest_checkpoint,
    load_policy,
    make_algorithm,
    make_training_env,
    train,
)
from platoon_env.rl.training import policy_from_model  # noqa: E402
from platoon_env.zoo import evaluate  # noqa: E402
from platoon_env.zoo.specs import make_policy  # noqa: E402

SEEDS = list(range(30_000, 30_016))


def _small(**kw):  # type: ignore[no-untyped-def]
    # a short run of plain PPO: a larger constant learning rate than the shipped settings
    # (and the exploration and discount of 0.1.0's plain recipe, which learn fastest)
    base = dict(total_timesteps=38_400, n_platoons=8, eval_freq=0, checkpoint_freq=0,
                residual=None, hyperparams={"batch_size": 800, "learning_rate": 1e-3,
                                            "gamma": 0.9, "gae_lambda": 0.9},
                policy_kwargs={"log_std_init": -1.0}, lr_schedule="constant",
                eval_seeds=SEEDS)
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):  # type: ignore[no-untyped-def]
    out = tmp_path_factory.mktemp("run")
    tc = _small(checkpoint_freq=19_200)
    res = train(tc, out, progress_bar=False, verbose=False, command="pytest")
    return tc, out, res


@pytest.mark.slow
def test_short_training_improves_pi(trained) -> None:  # type: ignore[no-untyped-def]
    tc, out, res = trained
    cfg = tc.scenario_config()
    untrained = make_algorithm(tc, make_training_env(tc), None)
    before = evaluate_batched(policy_from_model(untrained, None, tc), cfg, SEEDS).pi
    after = evaluate_batched(load_policy(out / "model.zip"), cfg, SEEDS).pi
    assert after.mean() < 0.2 * before.mean(), (after.mean(), before.mean())
    assert res.timesteps >= tc.total_timesteps
    assert res.steps_per_second > 0
    assert res.final_eval["J_mean"] == pytest.approx(after.mean(axis=0).mean(), rel=1e-9)


@pytest.mark.slow
def test_run_directory(trained) -> None:  # type: ignore[no-untyped-def]
    tc, out, _ = trained
    for name in ("model.zip", "model.json", "vecnormalize.pkl", "train_config.json",
                 "result.json", "evaluations.csv"):
        assert (out / name).exists(), name
    assert list((out / "tb").rglob("events.out.tfevents*"))
    # every checkpoint carries its VecNormalize statistics (what --resume needs)
    assert (out / "checkpoints" / "step_19200.zip").exists()
    assert (out / "checkpoints" / "step_19200.vecnormalize.pkl").exists()
    meta = json.loads((out / "train_config.json").read_text())
    assert meta["command"] == "pytest"
    assert TrainConfig.from_dict(meta["train_config"]) == tc
    assert meta["scenario_config"] == tc.scenario_config().to_dict()
    assert latest_checkpoint(out) == out / "model.zip"  # the final model is the newest


@pytest.mark.slow
def test_save_load_round_trip_identical_actions(trained, tmp_path) -> None:  # type: ignore[no-untyped-def]
    tc, out, _ = trained
    p1 = load_policy(out / "model.zip")
    path = p1.save(tmp_path / "copy")
    p2 = load_policy(path)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(64, 12)).astype(np.float32) * 3
    np.testing.assert_array_equal(p1.inputs(obs), p2.inputs(obs))
    cfg = tc.scenario_config()
    r1, r2 = rollout(cfg, p1, seed=4), rollout(cfg, p2, seed=4)
    np.testing.assert_array_equal(r1.u, r2.u)
    assert p2.action_bound == tc.action_bound
    assert p2.agent == tc.agent_spec()
    np.testing.assert_array_equal(p1.obs_norm.mean, p2.obs_norm.mean)  # type: ignore[union-attr]


class _Interrupt(BaseCallback):
    """Ctrl-C after ``at`` timesteps."""

    def __init__(self, at: int) -> None:
        super().__init__()
        self.at = at

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.at:
            raise KeyboardInterrupt
        return True


@pytest.mark.slow
def test_an_interrupted_run_resumes_from_its_newest_checkpoint(tmp_path) -> None:  # type: ignore[no-untyped-def]
    tc = _small(total_timesteps=25_600, checkpoint_freq=6_400)
    with pytest.raises(KeyboardInterrupt):
        train(tc, tmp_path, progress_bar=False, verbose=False,
              extra_callbacks=[_Interrupt(14_000)])
    assert not (tmp_path / "model.zip").exists()
    newest = latest_checkpoint(tmp_path)
    assert newest is not None
    at = int(newest.stem.split("_")[1])
    assert 14_000 <= at < 14_000 + 32  # saved on the interrupt (32 sub-envs)
    assert newest.with_suffix(".vecnormalize.pkl").exists()
    res = train(tc, tmp_path, resume=tmp_path, progress_bar=False, verbose=False)
    assert 25_600 <= res.timesteps < 25_600 + 3_200
    meta = json.loads((tmp_path / "train_config.json").read_text())
    assert meta["resumed_from"]["timesteps"] == at
    assert (tmp_path / "model.zip").exists()


@pytest.mark.slow
def test_agent_in_evaluator_and_nashconv(trained) -> None:  # type: ignore[no-untyped-def]
    tc, out, _ = trained
    cfg = tc.scenario_config()
    pol = make_policy(str(out / "model.zip"), cfg)
    seeds = SEEDS[:4]
    batched = evaluate_batched(pol, cfg, seeds).pi
    table = evaluate([str(out / "model.zip"), "nash_discrete"], [cfg], seeds)
    looped = np.array([e["J"] for e in table.episodes if e["policy"] != "nash_discrete"])
    # the ParallelEnv's action dict rounds actions to float32; the batched path does not
    np.testing.assert_allclose(looped, batched, rtol=1e-4)
    row = table.rows[0]
    assert row["nash_conv"] > 0 and np.isfinite(row["nash_conv"])
    nc = nash_conv(cfg.replace(action_scale="normalized"), pol, seeds=seeds)
    assert nc.mean == pytest.approx(row["nash_conv"], rel=1e-4)
    assert np.all(nc.gains > -1e-9)


@pytest.mark.slow
def test_a_residual_agent_starts_at_its_law(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # SB3 initialises the actor's mean near 0, so before any update the residual agent
    # plays the law; a V2V agent sees 15 floats
    cfg = make_config("paper_random")
    law = rollout_batch(cfg, LQLawPolicy(cfg, "lq_hold").inputs_batch, SEEDS[:4]).pi
    for obs in ("plain", "v2v"):
        tc = TrainConfig(residual="lq_hold", observation=obs, n_platoons=2, eval_seeds=[0])
        venv = make_training_env(tc)
        assert venv.observation_space.shape == ({"plain": 12, "v2v": 15}[obs],)
        pol = policy_from_model(make_algorithm(tc, venv, None), None, tc)
        start = evaluate_batched(pol, cfg, SEEDS[:4]).pi
        np.testing.assert_allclose(start.mean(), law.mean(), rtol=0.02)
        assert not np.allclose(start, law)  # the correction exists, it is small


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="algorithm"):
        TrainConfig(algo="dqn")
    with pytest.raises(ValueError, match="reward"):
        TrainConfig(reward="dense")
    with pytest.raises(ValueError, match="hyperparameters"):
        TrainConfig(hyperparams={"n_stepz": 3})
    with pytest.raises(ValueError, match="residual"):
        TrainConfig(residual="pid")
    with pytest.raises(ValueError, match="observation"):
        TrainConfig(observation="lidar")
    with pytest.raises(ValueError, match="n_platoons"):
        TrainConfig(n_platoons=0)
    with pytest.raises(ValueError, match="eval_seeds"):
        TrainConfig(eval_seeds=[])


@pytest.mark.slow
def test_other_algorithms_run(tmp_path) -> None:  # type: ignore[no-untyped-def]
    for algo in ("sac", "td3"):
        tc = TrainConfig(algo=algo, total_timesteps=400, n_platoons=1, eval_freq=0,
                         checkpoint_freq=0, eval_seeds=[0], residual=None,
                         hyperparams={"learning_starts": 100, "batch_size": 32,
                                      "buffer_size": 1000, "gradient_steps": 1})
        res = train(tc, tmp_path / algo, progress_bar=False, verbose=False)
        pol = load_policy(res.model_path)
        assert pol.meta["algo"] == algo.upper()
        assert np.isfinite(res.final_eval["J_mean"])


@pytest.mark.slow
def test_learning_leaves_no_sb3_folder_in_the_tempdir(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """An algorithm made without TensorBoard learns with a logger that writes nothing
    (rl.training.quiet_logger): no empty <tempdir>/SB3-<date-time> folder per learn()
    call, which SB3's default logger makes (shown here with a plain PPO), while the
    values it records stay readable."""
    import tempfile

    from stable_baselines3 import PPO

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    tc = _small(total_timesteps=256, n_platoons=1,
                hyperparams={"n_steps": 64, "batch_size": 64, "n_epochs": 1})
    model = make_algorithm(tc, make_training_env(tc), None)
    model.learn(128)
    model.learn(64, reset_num_timesteps=False)
    assert list(tmp_path.glob("SB3-*")) == []
    assert "train/loss" in model.logger.name_to_value
    PPO("MlpPolicy", make_training_env(tc), n_steps=64, batch_size=64, n_epochs=1,
        device="cpu").learn(64)
    assert len(list(tmp_path.glob("SB3-*"))) == 1
