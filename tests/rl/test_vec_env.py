"""The SB3 VecEnv (platoon_env.rl.vec_env, one sub-env per follower) against independent
references: B independent ``PlatoonParallelEnv``s seeded s + b (per-vehicle view, same-step
autoreset), SB3's own ``VecMonitor`` and PPO. The Gymnasium VectorEnv has its tests in
tests/envs/test_vector.py (which the floors environment runs: it needs no SB3), the engine
under both in tests/envs/test_batch.py.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest

import platoon_env  # noqa: F401  (registers the ids)
from platoon_env import PlatoonConfig, paper_random
from tests.envs.test_batch import SEED, parallel_envs, stacked
from tests.envs.test_batch import random_actions as _actions
from tests.envs.test_batch import scenario_config as _config

sb3 = pytest.importorskip("stable_baselines3")


def _sb3(cfg: PlatoonConfig, B: int) -> Any:
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv

    return PlatoonSB3VecEnv(num_platoons=B, config=cfg)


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



def test_sb3_vec_env_module_and_legacy_import() -> None:
    """The class lives in platoon_env.rl.vec_env only (the envs layer sits below rl):
    ``platoon_env.envs.vector`` does not offer it, and importing it does not import SB3."""
    import subprocess
    import sys

    from platoon_env.envs import vector
    from platoon_env.rl import vec_env

    assert not hasattr(vector, "PlatoonSB3VecEnv") and not hasattr(vector, "sb3_vec_env")
    assert vec_env.PlatoonSB3VecEnv.__module__ == "platoon_env.rl.vec_env"
    assert isinstance(vec_env.sb3_vec_env(2), vec_env.PlatoonSB3VecEnv)
    with pytest.raises(AttributeError, match="no attribute"):
        _ = vector.NoSuchThing
    code = ("import sys, gymnasium as gym, platoon_env.envs.vector\n"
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
    refs, ref_resets = parallel_envs(cfg, B, SEED)
    ref_obs = [o for o, _ in ref_resets]
    agents = refs[0].possible_agents
    assert np.array_equal(obs, stacked(ref_obs, agents))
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
        assert np.array_equal(obs, stacked(ref_obs, agents))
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


def test_ppo_smoke_is_reproducible() -> None:
    a, b, c = _ppo_params(0), _ppo_params(0), _ppo_params(1)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))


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


# ---------------------------------------------------------------- mutation killers
# Each pins a documented behaviour of platoon_env.rl.vec_env that a mutant
# changed unnoticed by the tests above, against a reference written out here
# (docs/dev/mutation.md).


def _warned_at_the_caller(filename: str) -> bool:
    """A warning's stacklevel points at the caller of the API (this file), not at the
    package or pytest; under mutmut every package function is called through its
    trampoline, which then takes the caller's place."""
    return filename == __file__ or filename.endswith("mutmut/mutation/trampoline.py")


def test_sb3_defaults_seed_and_kwargs() -> None:
    pytest.importorskip("stable_baselines3")
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv, sb3_vec_env

    assert PlatoonSB3VecEnv().num_envs == 4 and sb3_vec_env().num_envs == 4
    venv = sb3_vec_env(2, config=paper_random(n_followers=3))
    assert venv.num_envs == 6 and venv.config.n_followers == 3
    a, b = venv.seed(), venv.seed()
    assert all(isinstance(s, int) for s in a) and a != b
    assert a[:3] == [a[0]] * 3 and a[3] == a[0] + 1


def test_sb3_options_per_vehicle_and_warnings() -> None:
    pytest.importorskip("stable_baselines3")
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv

    cfg = paper_random()
    x0 = np.array(cfg.x0)
    venv = PlatoonSB3VecEnv(num_platoons=2, config=cfg)
    # only each platoon's first vehicle carries the start; equal copies are accepted
    venv.set_options([{"initial_state": x0}, {}, {}, {}, {"initial_state": x0.copy()},
                      {"initial_state": x0.copy()}, {}, {"initial_state": x0.tolist()}])
    venv.reset()
    np.testing.assert_array_equal(venv.sim_state.x, np.broadcast_to(x0, (2, 5, 3)))
    for j, bad in ((1, x0 + 1.0), (5, [[0.0, 1.0], [2.0]])):  # vehicle 2: differs, ragged
        opts: list[dict[str, Any]] = [{"initial_state": x0}] * 8
        opts = [dict(o) for o in opts]
        opts[j] = {"initial_state": bad}
        with pytest.raises(ValueError, match=rf"options\[{j}\].*differs from "
                                             rf"options\[{j // 4 * 4}\]'s"):
            venv.set_options(opts)
    venv.set_options(None)  # clears them
    one = PlatoonSB3VecEnv(num_platoons=1, config=cfg)
    one.set_options({"initial_state": x0})
    one.reset()
    np.testing.assert_array_equal(one.sim_state.x[0], x0)
    one.set_options({"bogus": 1})
    with pytest.warns(UserWarning, match=r"unknown reset options \['bogus'\]") as rec:
        one.reset()
    assert _warned_at_the_caller(rec[0].filename), rec[0].filename


def test_sb3_close_and_whole_env_methods() -> None:
    pytest.importorskip("stable_baselines3")
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv

    venv = PlatoonSB3VecEnv(num_platoons=1)
    venv.reset()
    assert venv.env_method("get_wrapper_attr", name="num_platoons") == [1] * 4
    with pytest.raises(ValueError, match=r"env_method\('reset'\) acts on the whole"):
        venv.env_method("reset", indices=[0])
    with pytest.raises(ValueError, match="set_attr acts on the whole"):
        venv.set_attr("x", 1, indices=[1])
    venv.step_async(np.zeros((4, 1)))
    venv.close()  # with actions queued: step_wait consumes them and refuses
    with pytest.raises(RuntimeError, match=r"step\(\) called before reset\(\)"):
        venv.step_wait()
    with pytest.raises(RuntimeError, match="before reset"):
        venv.step_async(np.zeros((4, 1)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        venv.reset()  # usable again after close


@pytest.mark.parametrize(("seed", "error"), [(-1, ValueError), (1.5, TypeError),
                                             ("abc", TypeError), (True, TypeError)])
def test_seed_is_checked_as_gymnasium_checks_it_and_a_refusal_changes_nothing(seed, error):
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv

    venv = PlatoonSB3VecEnv(num_platoons=2)
    kept = list(venv.seed(4))
    with pytest.raises(error, match=r"seed must be None or an integer >= 0, got "):
        venv.seed(seed)
    assert list(venv._seeds) == kept
    venv.reset()  # the seeds set before still work
    assert [r is not None for r in venv.batch.rngs] == [True, True]


def test_seed_takes_a_numpy_int_as_the_int():
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv

    venv = PlatoonSB3VecEnv(num_platoons=2)
    assert list(venv.seed(np.int64(3))) == list(venv.seed(3))
    assert all(type(s) is int for s in venv.seed(np.int64(3)))


def test_a_topologys_16_field_observation_runs_through_the_vec_env():
    """docs/information.md: the SB3 VecEnv takes a topology's 16 fields, equal to the
    ParallelEnv's observations of the platoon seeded s + b."""
    from platoon_env.core.scenarios import make_config
    from platoon_env.envs.parallel import PlatoonParallelEnv
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv

    cfg = make_config("leader_braking_plf", action_scale="normalized")
    venv = PlatoonSB3VecEnv(num_platoons=2, config=cfg)
    assert venv.obs_dim == 16 and venv.observation_space.shape == (16,)
    venv.seed(5)
    obs = venv.reset()
    n = cfg.n_followers
    for b in range(2):
        par = PlatoonParallelEnv(cfg)
        ref, _ = par.reset(seed=5 + b)
        np.testing.assert_array_equal(obs[b * n:(b + 1) * n], np.stack(list(ref.values())))
    venv.step_async(np.zeros((venv.num_envs, 1), np.float32))
    assert venv.step_wait()[0].shape == (venv.num_envs, 16)
