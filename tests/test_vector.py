"""The batched adapters against independent references: the Gymnasium VectorEnv
(platoon_env.vector) and the SB3 VecEnv (platoon_env.rl.vec_env). The engine under both,
platoon_env.batch, has its own tests in tests/test_batch.py.

References: B independent ``PlatoonParallelEnv``s (per-vehicle view) and Gymnasium's own
``SyncVectorEnv`` over ``CentralizedPlatoonEnv`` (``gym.make_vec(..., "sync")``), which
defines the next-step autoreset and dict-of-arrays infos that ``PlatoonVectorEnv`` must
reproduce. Equality is exact (``np.array_equal`` / ``data_equivalence(exact=True)``):
every platoon of a batch goes through the same elementwise core operations as a batch of
one, and the centralised reward (``gym_env.joint_reward``) gives a batch's rows the bits
of one platoon's.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.utils.passive_env_checker import check_obs
from gymnasium.vector import AutoresetMode

import platoon_env  # noqa: F401  (registers the ids)
from platoon_env import PlatoonConfig, PlatoonParallelEnv, paper_random
from platoon_env.gym_env import INFO_KEYS
from platoon_env.vector import PlatoonVectorEnv

from .test_batch import SCENARIOS, SEED, parallel_envs
from .test_batch import random_actions as _actions
from .test_batch import scenario_config as _config


# ---------------------------------------------------------------- Gymnasium VectorEnv
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_vector_env_equals_sync_vector_env(scenario: str) -> None:
    """Step for step equal to gym's SyncVectorEnv of CentralizedPlatoonEnvs, across
    several episodes (next-step autoresets, partial ones in "crashy")."""
    cfg = _config(scenario)
    B = 4
    ours = gym.make_vec("platoon_env:Platoon-v0", num_envs=B, config=cfg)
    ref = gym.make_vec("platoon_env:Platoon-v0", num_envs=B, config=cfg,
                       vectorization_mode="sync")
    assert isinstance(ours.unwrapped, PlatoonVectorEnv)
    assert ours.single_observation_space == ref.single_observation_space
    assert ours.single_action_space == ref.single_action_space
    assert ours.observation_space == ref.observation_space
    assert ours.action_space == ref.action_space
    assert data_equivalence(ours.reset(seed=SEED), ref.reset(seed=SEED), exact=True)
    rng = np.random.default_rng(0)
    ended = np.zeros(B, dtype=bool)
    n_ends = 0
    for _ in range(3 * cfg.n_steps + 2):
        a = _actions(rng, (B, cfg.n_followers))
        out, expected = ours.step(a), ref.step(a)
        assert data_equivalence(out, expected, exact=True)
        ended = out[2] | out[3]
        n_ends += int(ended.sum())
    assert n_ends >= 2 * B
    if scenario == "crashy":
        assert n_ends > 3 * B  # collisions end episodes early and at different steps
    del ended


def test_vector_env_spaces_dtypes_and_metadata() -> None:
    env = PlatoonVectorEnv(num_envs=3)
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    n = env.config.n_followers
    assert env.observation_space.shape == (3, n * 12)
    assert env.action_space.shape == (3, n)
    assert env.observation_space.dtype == np.float32
    assert env.action_space.dtype == np.float32
    obs, infos = env.reset(seed=0)
    check_obs(obs, env.observation_space, "reset")
    assert obs.dtype == np.float32 and obs.flags.writeable
    for key in ("pi", "effort", "terminal", "collision_cost", "min_gap", "collided", "clipped"):
        assert infos[key].shape == (3, n)
        assert infos[f"_{key}"].dtype == np.bool_ and infos[f"_{key}"].all()
    env.action_space.seed(0)
    for _ in range(env.config.n_steps + 1):
        obs, rew, term, trunc, infos = env.step(env.action_space.sample())
        check_obs(obs, env.observation_space, "step")
        assert rew.dtype == np.float64 and rew.shape == (3,)
        assert term.dtype == np.bool_ and trunc.dtype == np.bool_
    env.close()


def test_vector_env_next_step_autoreset() -> None:
    """At T every platoon terminates (T is part of the game); the next step ignores the
    actions (even NaN), returns the first observation of a new episode, reward 0,
    flags False."""
    env = PlatoonVectorEnv(num_envs=2, config=_config("paper_random"))
    env.reset(seed=SEED)
    K = env.config.n_steps
    zero = np.zeros((2, env.config.n_followers), dtype=np.float32)
    for _ in range(K - 1):
        _, _, term, trunc, _ = env.step(zero)
        assert not (term.any() or trunc.any())
    obs, rew, term, trunc, infos = env.step(zero)
    assert term.all() and not trunc.any()
    assert np.allclose(obs[:, 7], 0.0)  # time to go
    assert np.all(infos["terminal"] > 0)
    assert all(infos[f"_{k}"].all() for k in INFO_KEYS)  # the final infos, every platoon
    pi_T = infos["pi"].copy()
    obs, rew, term, trunc, infos = env.step(np.full_like(zero, np.nan))
    assert np.array_equal(rew, [0.0, 0.0]) and not (term.any() or trunc.any())
    assert np.allclose(obs[:, 7], 1.0)
    assert np.all(infos["pi"] == 0.0) and np.all(pi_T > 0)
    assert all(infos[f"_{k}"].all() for k in INFO_KEYS)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full_like(zero, np.nan))


def test_vector_env_reset_mask_seeds_and_options() -> None:
    cfg = _config("paper_random")
    env = PlatoonVectorEnv(num_envs=3, config=cfg)
    a, _ = env.reset(seed=[5, 6, 7])
    b, _ = env.reset(seed=5)  # int s -> s + b
    assert np.array_equal(a, b)
    env.step(np.zeros((3, 4), dtype=np.float32))
    mask = np.array([False, True, False])
    obs, infos = env.reset(seed=5, options={"reset_mask": mask})
    assert np.array_equal(infos["_pi"], mask)
    assert np.array_equal(obs[1], a[1]) and not np.array_equal(obs[0], a[0])
    x0 = np.array(cfg.x0)
    obs, _ = env.reset(options={"initial_state": x0})
    assert np.array_equal(obs[0], obs[2])
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.zeros(3, dtype=bool)})
    with pytest.raises(ValueError, match="ordered"):
        env.reset(options={"initial_state": np.repeat(x0[None, ::-1], 3, axis=0)})
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 2), dtype=np.float32))
    c, _ = env.reset()  # no seed: new random episodes, but from the same generators
    d, _ = PlatoonVectorEnv(num_envs=3, config=cfg).reset()
    assert not np.array_equal(c, d)


def test_record_episode_statistics_returns_minus_social_cost() -> None:
    cfg = _config("paper_random")
    env = gym.wrappers.vector.RecordEpisodeStatistics(PlatoonVectorEnv(num_envs=2, config=cfg))
    env.reset(seed=0)
    zero = np.zeros((2, 4), dtype=np.float32)
    for _ in range(cfg.n_steps):
        _, _, term, trunc, infos = env.step(zero)
    assert term.all() and not trunc.any() and infos["_episode"].all()
    assert np.allclose(infos["episode"]["r"], -infos["pi"].sum(axis=1), rtol=1e-12)
    assert np.array_equal(infos["episode"]["l"], [cfg.n_steps] * 2)


def test_vector_env_render_and_bad_arguments() -> None:
    env = gym.make_vec("platoon_env:Platoon-v0", num_envs=2, render_mode="rgb_array")
    env.reset(seed=0)
    frames = env.render()
    assert len(frames) == 2 and all(f.dtype == np.uint8 and f.ndim == 3 for f in frames)
    with pytest.raises(ValueError, match="render_mode"):
        PlatoonVectorEnv(num_envs=2, render_mode="human")
    with pytest.raises(ValueError, match="num_platoons"):
        PlatoonVectorEnv(num_envs=0)
    with pytest.warns(UserWarning, match="unknown reset options"):
        PlatoonVectorEnv(num_envs=1).reset(options={"bogus": 1})
    with pytest.raises(RuntimeError, match="before reset"):
        PlatoonVectorEnv(num_envs=1).step(np.zeros((1, 4), dtype=np.float32))


# ---------------------------------------------------------------- parity with ParallelEnv
@pytest.mark.parametrize("n", [1, 1000])
def test_extreme_platoon_sizes(n: int) -> None:
    """N = 1 and N = 1000 followers: both vector envs run an episode and agree with
    ParallelEnvs: observations, rewards (the centralised reward: the ParallelEnv's
    rewards added by ``gym_env.joint_reward``, pairwise at N = 1000) and every info
    column under its own name."""
    from platoon_env.gym_env import joint_reward

    cfg = PlatoonConfig(n_followers=n, horizon=0.5, dt=0.1, init_noise=(0.1, 0.1, 0.1),
                        action_scale="normalized")
    B = 2
    env = PlatoonVectorEnv(num_envs=B, config=cfg)
    obs, _ = env.reset(seed=3)
    refs = parallel_envs(cfg, B, 3)
    agents = refs[0].possible_agents
    rng = np.random.default_rng(0)
    for _ in range(cfg.n_steps):
        a = _actions(rng, (B, n))
        obs, rew, term, trunc, infos = env.step(a)
        for b, e in enumerate(refs):
            o, r, _, _, inf = e.step({ag: a[b, i:i + 1] for i, ag in enumerate(agents)})
            assert np.array_equal(obs[b], np.concatenate([o[ag] for ag in agents]))
            assert rew[b] == joint_reward(np.array([r[ag] for ag in agents]))
            for key in INFO_KEYS:  # every column under its own name
                assert np.array_equal(infos[key][b], [inf[ag][key] for ag in agents]), key
    assert obs.shape == (B, n * 12) and term.all() and not trunc.any()


# ---------------------------------------------------------------- SB3 VecEnv
sb3 = pytest.importorskip("stable_baselines3")


def _sb3(cfg: PlatoonConfig, B: int) -> Any:
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv

    return PlatoonSB3VecEnv(num_platoons=B, config=cfg)


def test_sb3_vec_env_module_and_legacy_import() -> None:
    """The class lives in platoon_env.rl.vec_env; ``platoon_env.vector`` still serves the
    README's import lazily (importing platoon_env.vector does not import SB3)."""
    import subprocess
    import sys

    from platoon_env import vector
    from platoon_env.rl import vec_env

    assert vector.PlatoonSB3VecEnv is vec_env.PlatoonSB3VecEnv
    assert vector.sb3_vec_env is vec_env.sb3_vec_env
    assert vec_env.PlatoonSB3VecEnv.__module__ == "platoon_env.rl.vec_env"
    assert isinstance(vec_env.sb3_vec_env(2), vec_env.PlatoonSB3VecEnv)
    with pytest.raises(AttributeError, match="no attribute"):
        _ = vector.NoSuchThing
    code = ("import sys, gymnasium as gym, platoon_env.vector\n"
            "gym.make_vec('platoon_env:Platoon-v0', num_envs=2).reset(seed=0)\n"
            "print('stable_baselines3' in sys.modules, 'torch' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split() == ["False", "False"]


@pytest.mark.parametrize("scenario", ["paper_random", "crashy"])
def test_sb3_vec_env_equals_parallel_envs(scenario: str) -> None:
    """Per vehicle: obs, rewards, dones, terminal_observation, TimeLimit.truncated and
    the final PI equal those of ParallelEnvs seeded s + b, with same-step autoreset."""
    cfg = _config(scenario)
    B, n = 3, cfg.n_followers
    venv = _sb3(cfg, B)
    assert venv.num_envs == B * n
    assert venv.seed(SEED)[: n + 1] == [SEED] * n + [SEED + 1]
    obs = venv.reset()
    refs = [PlatoonParallelEnv(cfg) for _ in range(B)]
    ref_resets = [e.reset(seed=SEED + b) for b, e in enumerate(refs)]
    ref_obs = [o for o, _ in ref_resets]
    agents = refs[0].possible_agents
    flat = lambda per: np.stack([o[ag] for o in per for ag in agents])  # noqa: E731
    assert np.array_equal(obs, flat(ref_obs))
    offset = ref_resets[1][1][agents[1]]["shaping_offset"]
    assert venv.reset_infos[n + 1] == {"platoon": 1, "vehicle": 2, "shaping_offset": offset}
    rng = np.random.default_rng(2)
    n_done = 0
    for _ in range(3 * cfg.n_steps):
        a = _actions(rng, (B * n, 1))
        obs, rew, dones, infos = venv.step(a)
        assert obs.dtype == np.float32 and rew.dtype == np.float64 and dones.dtype == np.bool_
        for b, e in enumerate(refs):
            o, r, te, tr, inf = e.step({ag: a[b * n + i] for i, ag in enumerate(agents)})
            js = slice(b * n, (b + 1) * n)
            assert np.array_equal(rew[js], [r[ag] for ag in agents])
            done = te[agents[0]] or tr[agents[0]]
            assert np.all(dones[js] == done)
            if done:
                n_done += 1
                for i, ag in enumerate(agents):
                    info = infos[b * n + i]
                    assert np.array_equal(info["terminal_observation"], o[ag])
                    assert info["TimeLimit.truncated"] == (tr[ag] and not te[ag])
                    assert info["pi"] == inf[ag]["pi"]
                    assert info["collided"] == inf[ag]["collided"]
                o, _ = e.reset()
            else:
                assert all(infos[j] == {} for j in range(b * n, (b + 1) * n))
            ref_obs[b] = o
        assert np.array_equal(obs, flat(ref_obs))
    assert n_done >= 2 * B


def test_sb3_truncation_and_termination_flags() -> None:
    venv = _sb3(_config("crashy"), 8)
    venv.seed(0)
    venv.reset()
    rng = np.random.default_rng(0)
    seen_term = False
    for _ in range(2 * venv.config.n_steps):
        _, _, dones, infos = venv.step(_actions(rng, (venv.num_envs, 1)))
        n = venv.n_followers
        for b in np.flatnonzero(dones[::n]):
            platoon = infos[b * n:(b + 1) * n]
            t = {i["TimeLimit.truncated"] for i in platoon}
            assert len(t) == 1  # a platoon's vehicles end together
            # a collision and T both terminate: never TimeLimit.truncated (no bootstrap)
            assert t.pop() is False
            assert all(i["terminal_observation"].shape == (12,) for i in platoon)
            seen_term |= any(i["collided"] for i in platoon)
    assert seen_term
    venv2 = _sb3(_config("paper_random"), 2)
    venv2.reset()
    for _ in range(venv2.config.n_steps):
        obs, _, dones, infos = venv2.step(np.zeros((8, 1), dtype=np.float32))
    assert dones.all() and not any(i["TimeLimit.truncated"] for i in infos)
    assert np.allclose(obs[:, 7], 1.0)  # already the next episode
    assert all(np.isclose(i["terminal_observation"][7], 0.0) for i in infos)


def test_sb3_vec_monitor_episode_return_is_minus_pi() -> None:
    from stable_baselines3.common.vec_env import VecMonitor

    cfg = _config("paper_random")
    venv = VecMonitor(_sb3(cfg, 2), info_keywords=("pi",))
    venv.seed(1)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(cfg.n_steps):
        _, _, dones, infos = venv.step(rng.uniform(-1, 1, (8, 1)).astype(np.float32))
    assert dones.all()
    for info in infos:
        ep = info["episode"]
        assert ep["l"] == cfg.n_steps
        assert np.isclose(ep["r"], -ep["pi"], rtol=1e-5)


def test_sb3_vec_env_attr_access() -> None:
    from stable_baselines3.common.monitor import Monitor

    venv = _sb3(_config("paper_random"), 2)
    assert venv.get_attr("render_mode") == [None] * 8
    assert venv.get_attr("config", indices=[0, 3]) == [venv.config] * 2
    assert venv.has_attr("config") and not venv.has_attr("no_such_attr")
    assert venv.env_is_wrapped(Monitor) == [False] * 8
    venv.set_attr("foo", 3)
    assert venv.get_attr("foo", 1) == [3]
    with pytest.raises(ValueError, match="whole vector env"):
        venv.set_attr("foo", 4, indices=[0])
    assert venv.env_method("get_wrapper_attr", "foo", indices=[2]) == [3]
    venv.set_options({"initial_state": np.array(venv.config.x0)})
    obs = venv.reset()
    assert np.array_equal(obs[:4], obs[4:])
    with pytest.raises(ValueError, match="entries"):
        venv.step(np.zeros((3, 1), dtype=np.float32))
    venv.close()


def _ppo_params(seed: int) -> list[np.ndarray]:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    torch.set_num_threads(1)
    venv = VecMonitor(_sb3(paper_random(horizon=1.0), 4))
    model = PPO("MlpPolicy", venv, seed=seed, n_steps=16, batch_size=64, n_epochs=2,
                policy_kwargs=dict(net_arch=[16]), device="cpu")
    model.learn(total_timesteps=2 * 16 * venv.num_envs)
    assert len(model.ep_info_buffer) > 0  # VecMonitor episode stats reached SB3
    return [p.detach().numpy().copy() for p in model.policy.parameters()]


def test_ppo_smoke_is_reproducible() -> None:
    a, b, c = _ppo_params(0), _ppo_params(0), _ppo_params(1)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))


class _Recorder:
    """A VecEnvWrapper factory (SB3 imported lazily) that records what the env returns
    to SB3, optionally relabelling every end as a time-limit truncation (to show that
    the checks below do detect bootstrapping)."""

    @staticmethod
    def wrap(venv: Any, relabel: bool = False) -> Any:
        from stable_baselines3.common.vec_env import VecEnvWrapper

        class Recorder(VecEnvWrapper):  # type: ignore[misc]
            def __init__(self, venv: Any) -> None:
                super().__init__(venv)
                self.rewards: list[np.ndarray] = []
                self.dones: list[np.ndarray] = []
                self.infos: list[list[dict[str, Any]]] = []

            def reset(self) -> Any:
                return self.venv.reset()

            def step_wait(self) -> Any:
                obs, rew, dones, infos = self.venv.step_wait()
                if relabel:
                    for i in infos:
                        if "terminal_observation" in i:
                            i["TimeLimit.truncated"] = True
                self.rewards.append(rew.copy())
                self.dones.append(dones.copy())
                self.infos.append(infos)
                return obs, rew, dones, infos

        return Recorder(venv)


@pytest.mark.parametrize("relabel", [False, True])
def test_ppo_does_not_bootstrap_at_the_horizon(relabel: bool) -> None:
    """SB3's own rollout collection on the SB3 VecEnv: at T (step K) every info has
    TimeLimit.truncated False, so the rollout buffer's rewards at T are the env's
    rewards (SB3 adds gamma V(terminal_obs) only for truncations), the next step is an
    episode start, and the GAE target at T is the reward alone. ``relabel=True`` (every
    end reported as a truncation, as before) shows the checks catch bootstrapping."""
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    cfg = paper_random(horizon=1.0)  # K = 10
    K = cfg.n_steps
    rec = _Recorder.wrap(_sb3(cfg, 2), relabel=relabel)
    n_steps = K + 3
    model = PPO("MlpPolicy", rec, seed=0, n_steps=n_steps, batch_size=n_steps * 8,
                n_epochs=1, gamma=0.99, gae_lambda=0.95, policy_kwargs=dict(net_arch=[8]),
                device="cpu")
    model.learn(total_timesteps=n_steps * rec.num_envs)
    buf = model.rollout_buffer
    env_rewards = np.stack(rec.rewards[:n_steps])  # (n_steps, 8)
    dones = np.stack(rec.dones[:n_steps])
    assert dones[K - 1].all() and not dones[: K - 1].any() and not dones[K:].any()
    ends = rec.infos[K - 1]
    assert all("terminal_observation" in i for i in ends)
    at_T = buf.rewards[K - 1]
    if relabel:
        assert all(i["TimeLimit.truncated"] for i in ends)
        assert not np.allclose(at_T, env_rewards[K - 1].astype(np.float32))
        return
    assert not any(i.get("TimeLimit.truncated", False) for i in ends)
    assert all(i == {} for step in rec.infos[:K - 1] for i in step)
    np.testing.assert_array_equal(buf.rewards, env_rewards.astype(np.float32))
    np.testing.assert_array_equal(buf.episode_starts[K], 1.0)
    np.testing.assert_array_equal(buf.episode_starts[1:K], 0.0)
    # next_non_terminal = 0 after T: the GAE target at T is the reward, no V(s_T)
    returns = buf.returns
    if buf.generator_ready:  # train() flattened it env-major: (n_envs * n_steps, 1)
        returns = returns.reshape(rec.num_envs, n_steps).T
    np.testing.assert_allclose(returns[K - 1], at_T, rtol=1e-5, atol=1e-5)
    assert not np.allclose(returns[K - 2], buf.rewards[K - 2], rtol=1e-5, atol=1e-5)


# ---------------------------------------------------------------- issue 13, item 8
def _fields(state: Any) -> list[np.ndarray]:
    return [np.array(f, copy=True) for f in state]


def _same_state(state: Any, snap: list[np.ndarray]) -> None:
    for a, b in zip(state, snap, strict=True):
        np.testing.assert_array_equal(a, b)


def test_vector_env_refuses_non_real_actions_and_bad_starts() -> None:
    """Complex and bool actions were cast to float; None read as nan; a start per
    platoon inside the safe distance got in; a refused reset had reseeded the batch."""
    cfg = _config("paper_random")
    env = PlatoonVectorEnv(num_envs=2, config=cfg)
    env.reset(seed=0)
    env.step(np.zeros((2, 4), np.float32))
    snap = _fields(env.sim_state)
    rngs = [r.bit_generator.state for r in env.batch.rngs]  # type: ignore[union-attr]
    obj = np.zeros((2, 4), dtype=object)
    obj[1, 3] = None
    for bad, message in [
        (np.zeros((2, 4)) + 0j, r"vehicle_1 \(platoon 0\) is not numeric.*complex"),
        (np.zeros((2, 4), bool), r"vehicle_1 \(platoon 0\) is not numeric.*bool"),
        (obj, r"vehicle_4 \(platoon 1\) is not numeric: got None"),
        (np.zeros((2, 4, 1)), r"shape \(2, 4\), got \(2, 4, 1\)"),
        (np.zeros((1, 8)), r"shape \(2, 4\), got \(1, 8\)"),
    ]:
        with pytest.raises(ValueError, match=message):
            env.step(bad)
    _same_state(env.sim_state, snap)
    x0 = np.array(cfg.x0)
    inside = x0.copy()
    inside[1, 0] = inside[0, 0] - 0.5 * cfg.safe_distance[0]
    with pytest.raises(ValueError, match=r"initial_state\[1\].*vehicles 0 and 1 start inside"):
        env.reset(seed=9, options={"initial_state": np.stack([x0, inside])})
    with pytest.raises(ValueError, match="vehicles 0 and 1 start inside"):
        env.reset(seed=9, options={"initial_state": inside})
    _same_state(env.sim_state, snap)
    assert [r.bit_generator.state for r in env.batch.rngs] == rngs  # type: ignore[union-attr]
    # None is the same as leaving the option out
    a, _ = env.reset(seed=4, options={"initial_state": None})
    b, _ = PlatoonVectorEnv(num_envs=2, config=cfg).reset(seed=4)
    assert np.array_equal(a, b)


def test_sb3_refused_step_async_queues_nothing() -> None:
    """step_async accepted anything of num_envs entries ((8,), (8, 1, 1), complex,
    bools) and step_wait checked finiteness after queueing: a refused action stayed
    queued and every later step_wait failed on it."""
    cfg = _config("paper_random")
    venv, twin = _sb3(cfg, 2), _sb3(cfg, 2)
    for v in (venv, twin):
        v.seed(3)
        v.reset()
    with pytest.raises(RuntimeError, match="step_async"):
        venv.step_wait()
    nan = np.zeros((8, 1), np.float32)
    nan[5] = np.nan
    good = np.full((8, 1), 0.3, np.float32)
    venv.step_async(good)
    for bad, message in [
        (nan, r"action of vehicle_2 must be finite.*platoon 1"),
        (np.zeros((8, 1)) + 0j, "vehicle_1 .*is not numeric.*complex"),
        (np.zeros((8, 1), bool), "vehicle_1 .*is not numeric.*bool"),
        (np.zeros(8), r"shape \(8, 1\) \(8 entries, one per sub-env\), got \(8,\)"),
        (np.zeros((8, 1, 1)), r"got \(8, 1, 1\)"),
    ]:
        with pytest.raises(ValueError, match=message):
            venv.step_async(bad)
    obs, rew, _, _ = venv.step_wait()  # the good actions, queued before the refusals
    obs2, rew2, _, _ = twin.step(good)
    assert np.array_equal(obs, obs2) and np.array_equal(rew, rew2)
    with pytest.raises(RuntimeError, match="without step_async"):
        venv.step_wait()
    with pytest.raises(ValueError, match="vehicle_2 must be finite"):
        venv.step(nan)
    obs, *_ = venv.step(good)  # not stuck on the refused actions
    obs2, *_ = twin.step(good)
    assert np.array_equal(obs, obs2)
    with pytest.raises(RuntimeError, match="before reset"):
        _sb3(cfg, 1).step_async(np.zeros((4, 1)))


def test_sb3_bad_set_options_leaves_later_resets_working() -> None:
    """A bad set_options made every later reset() fail (the options were parsed, and
    refused, at reset, and never cleared); now they are checked when set."""
    cfg = _config("paper_random")
    venv = _sb3(cfg, 2)
    x0 = np.array(cfg.x0)
    x0[0, 1] = 3.5
    venv.set_options({"initial_state": x0})  # a good start, queued
    inside = x0.copy()
    inside[2, 0] = inside[1, 0] - 0.5 * cfg.safe_distance[1]
    per = [{"initial_state": x0}] * 4 + [{"initial_state": inside}] * 4
    for bad, error, message in [
        ({"initial_state": "far away"}, ValueError, "initial_state"),
        ({"initial_state": inside}, ValueError, "vehicles 1 and 2 start inside"),
        (per, ValueError, r"initial_state\[1\].*platoon 1.*vehicles 1 and 2"),
        ([{"initial_state": x0}] * 4 + [{}] * 4, ValueError, "every platoon or for none"),
        ([{"initial_state": x0}] * 3 + [{"initial_state": inside}] + [{}] * 4, ValueError,
         r"options\[3\].*platoon 0, vehicle 4.*differs"),
        ([{}] * 3, ValueError, "num_envs=8"),
        ("initial_state", TypeError, "dict or a list of dicts"),
        ([{}] * 7 + [None], TypeError, r"options\[7\] must be a dict"),
    ]:
        with pytest.raises(error, match=message):
            venv.set_options(bad)
    obs = venv.reset()  # the good start queued before the refusals
    np.testing.assert_array_equal(venv.sim_state.x, np.broadcast_to(x0, (2, 5, 3)))
    obs2 = venv.reset()  # options are used once; the next reset draws again
    assert not np.array_equal(obs, obs2)
    venv.set_options({"initial_state": None})  # None: the same as leaving it out
    venv.seed(11)
    a = venv.reset()
    twin = _sb3(cfg, 2)
    twin.seed(11)
    assert np.array_equal(a, twin.reset())


@pytest.mark.parametrize("n", [1, 2, 4, 5, 9, 10, 16, 129, 300, 4096])
def test_joint_reward_rows_equal_one_platoon(n: int) -> None:
    """The platoon reward of a batch (B, N) is, row by row, the bits of one platoon's
    (N,) (CentralizedPlatoonEnv's), whatever the batch, with a (B, N) view of a larger
    array too; it is r_1 + ... + r_N within round-off (math.fsum, the exact sum)."""
    import math

    from platoon_env.gym_env import joint_reward

    rng = np.random.default_rng(n)
    r = rng.standard_normal((33, n)) * 10.0 ** rng.integers(-3, 3, (33, n))
    rows = np.array([float(joint_reward(np.array(row))) for row in r.tolist()])
    assert joint_reward(r).tobytes() == rows.tobytes()
    wide = np.zeros((33, n + 3))
    wide[:, 1:n + 1] = r
    assert joint_reward(wide[:, 1:n + 1]).tobytes() == rows.tobytes()
    exact = np.array([math.fsum(row) for row in r.tolist()])
    scale = np.abs(r).sum(axis=1)
    assert np.all(np.abs(rows - exact) <= 1e-15 * n * scale)


def test_vector_env_observations_are_fresh_contiguous_arrays() -> None:
    """Every step returns a new C-contiguous (B, N * 12) array (the core reuses a
    buffer for the observation fields; what it returns is never that buffer)."""
    envs = PlatoonVectorEnv(num_envs=3, config=paper_random(horizon=1.0))
    obs, _ = envs.reset(seed=0)
    kept = [(obs, obs.copy())]
    for _ in range(2 * envs.config.n_steps + 3):
        obs, *_ = envs.step(np.full((3, 4), 0.3, dtype=np.float32))
        assert obs.flags.c_contiguous and obs.flags.writeable and obs.shape == (3, 48)
        kept.append((obs, obs.copy()))
    for a, b in kept:
        np.testing.assert_array_equal(a, b)



@pytest.mark.parametrize("information", [{}, dict(sensor_noise=(0.1, 0.1, 0.05),
                                                    v2v_delay=1, packet_loss=0.2)])
def test_vector_env_infos_are_read_only_and_keep_their_values(
    information: dict[str, Any],
) -> None:
    """Every info array (the state's own, not a copy) refuses writes, and the infos of
    a step keep their values through later steps, partial and next-step autoresets and
    resets with a mask (copy on write: nothing handed out is written to again)."""
    cfg = _config("crashy", **information)
    B = 4
    env = PlatoonVectorEnv(num_envs=B, config=cfg)
    obs, infos = env.reset(seed=SEED)
    rng = np.random.default_rng(3)
    kept = [(infos, {k: np.array(v, copy=True) for k, v in infos.items()})]
    n_resets = 0
    for k in range(3 * cfg.n_steps):
        if k % 7 == 6:
            _, infos = env.reset(options={"reset_mask": np.arange(B) % 2 == k % 2})
        else:
            _, _, term, trunc, infos = env.step(_actions(rng, (B, cfg.n_followers)))
            n_resets += int((term | trunc).sum())
        kept.append((infos, {key: np.array(v, copy=True) for key, v in infos.items()}))
    assert n_resets > B  # partial autoresets happened
    for held, values in kept:
        assert held.keys() == values.keys()
        for key, v in held.items():
            np.testing.assert_array_equal(v, values[key], err_msg=key)
    last = kept[-1][0]
    assert len(last) == 2 * len(INFO_KEYS) + (10 if information else 0)
    for key, v in last.items():
        with pytest.raises(ValueError, match="read-only"):
            v[...] = v
        assert not v.flags.writeable, key


#: The blocked-step test's configs: SCENARIOS (terminal and shaped rewards, running and
#: terminal collision avoidance, penalties, collisions that end episodes at different
#: steps), plus a leader profile and imperfect information.
BLOCK_CASES: dict[str, tuple[str, dict[str, Any]]] = {
    **{name: (name, {}) for name in SCENARIOS},
    "leader_profile": ("crashy", dict(leader_accel=tuple(np.sin(np.arange(20.0)) - 0.3))),
    "imperfect": ("shaped_running", dict(sensor_noise=(0.1, 0.1, 0.05), v2v_delay=1,
                                         packet_loss=0.2, topology="two_predecessor")),
}


@pytest.mark.parametrize("case", list(BLOCK_CASES))
def test_blocked_core_leaves_every_output_unchanged(
        case: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two PlatoonVectorEnvs seeded alike, one stepping its core in one block, one in
    blocks (sim.STEP_BLOCK_VEHICLES, switched step by step: 5 blocks of one platoon;
    3 and 2 platoons; 2, 2 and 1): observations, rewards, flags, infos and the core
    states equal exactly, over several episodes with their autoresets."""
    from platoon_env import sim

    name, extra = BLOCK_CASES[case]
    cfg = _config(name, **extra)
    B, n1 = 5, cfg.n_vehicles
    one, blocked = (PlatoonVectorEnv(num_envs=B, config=cfg) for _ in range(2))
    assert data_equivalence(one.reset(seed=SEED), blocked.reset(seed=SEED), exact=True)
    rng = np.random.default_rng(3)
    n_ends = 0
    for k in range(3 * cfg.n_steps + 2):
        a = _actions(rng, (B, cfg.n_followers))
        monkeypatch.setattr(sim, "STEP_BLOCK_VEHICLES", B * n1)
        expected = one.step(a)
        monkeypatch.setattr(sim, "STEP_BLOCK_VEHICLES", [1, 2 * n1, n1 + 2][k % 3])
        out = blocked.step(a)
        assert data_equivalence(out, expected, exact=True)
        for x, y in zip(blocked.sim_state, one.sim_state, strict=True):
            assert np.array_equal(x, y)
        n_ends += int((out[2] | out[3]).sum())
    assert n_ends >= 2 * B
