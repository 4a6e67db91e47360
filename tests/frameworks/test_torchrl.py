"""TorchRL recipe (platoon_env.frameworks.torchrl_ppo): a few PPO iterations improve the
PI, termination at T arrives as termination, a saved policy loads back.

Skipped when torchrl is not installed (the ``torchrl`` extra)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

with warnings.catch_warnings():  # torchrl 0.15 warns about its own deprecated classes
    warnings.simplefilter("ignore", DeprecationWarning)
    pytest.importorskip("torchrl")
    import torch
    from torchrl.collectors import Collector
    from torchrl.envs.utils import check_env_specs

    from platoon_env.frameworks import torchrl_ppo as tp

pytestmark = pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")

# a short game (K = 10 steps) with room to act (u_max = 10 m/s^2), so that 4 small
# collector batches (800 frames, ~3 s) visibly lower the PI
SMALL = dict(overrides={"horizon": 2.0, "dt": 0.2}, u_max=10.0, iterations=4,
             frames_per_batch=200, minibatch_size=100, epochs=10, lr=1e-3, seed=1,
             eval_seeds=tuple(range(20000, 20005)))


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[tp.TrainResult, object]:
    out = tmp_path_factory.mktemp("torchrl")
    return tp.train(tp.TorchRLPPOConfig(**SMALL), out), out


def test_wrapper_specs_and_group() -> None:
    env = tp.make_env(tp.TorchRLPPOConfig(**SMALL).env_config(), seed=0)
    check_env_specs(env)
    assert env.group_map == {tp.GROUP: [f"vehicle_{i}" for i in range(1, 5)]}
    assert env.observation_spec[tp.GROUP, "observation"].shape == (4, 12)
    assert env.full_action_spec[tp.GROUP, "action"].shape == (4, 1)


@pytest.mark.slow
def test_learned_pi_improves_on_untrained(trained: tuple[tp.TrainResult, object]) -> None:
    res, _ = trained
    assert res.frames == 800 and len(res.history) == 4
    assert np.all(np.isfinite(res.pi_trained))
    # mean J_i over vehicles and the 5 held-out seeds, deterministic policy, env's PI
    assert res.pi_trained.mean() < 0.9 * res.pi_untrained.mean(), (
        res.pi_untrained, res.pi_trained)


@pytest.mark.slow
def test_termination_at_T_is_termination(trained: tuple[tp.TrainResult, object]) -> None:
    res, _ = trained
    config = res.config.env_config()
    K = config.n_steps
    env = tp.make_env(config, seed=3)
    collector = Collector(env, res.actor, frames_per_batch=2 * K + 3, total_frames=2 * K + 3,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    nxt = batch["next"]
    term = nxt[tp.GROUP, "terminated"].squeeze(-1)  # (frames, N)
    trunc = nxt[tp.GROUP, "truncated"].squeeze(-1)
    t = nxt[tp.GROUP, "info", "t"]  # (frames, N)
    last = torch.isclose(t[:, 0], torch.tensor(config.horizon, dtype=t.dtype))
    assert last.nonzero().flatten().tolist() == [K - 1, 2 * K - 1]
    assert term[last].all() and not term[~last].any()
    assert not trunc.any() and not nxt["truncated"].any()
    assert nxt["terminated"].squeeze(-1).tolist() == last.tolist()
    # the collector reset after T: the next frame starts a new episode at t = 0
    assert torch.allclose(batch[tp.GROUP, "info", "t"][K], torch.zeros(4))
    # the last reward of an episode is the env's: J_i = info["pi"] at T
    assert (nxt[tp.GROUP, "info", "pi"][K - 1] > 0).all()


@pytest.mark.slow
def test_saved_policy_loads_back(trained: tuple[tp.TrainResult, object]) -> None:
    res, out = trained
    policy, config = tp.load_policy(out / "policy.pt")
    assert config == res.config.env_config()
    pi = tp.evaluate_pi(policy, config, res.config.eval_seeds).mean(axis=0)
    np.testing.assert_allclose(pi, res.pi_trained, rtol=1e-6)
    assert (out / "result.json").exists()
