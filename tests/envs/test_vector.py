"""The Gymnasium VectorEnv (platoon_env.envs.vector) against independent references; it needs
no SB3, so the floors environment runs these too. The SB3 VecEnv has its tests in
tests/rl/test_vec_env.py, the engine under both (platoon_env.envs.batch) in
tests/envs/test_batch.py.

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
from platoon_env.envs.centralized import INFO_KEYS
from platoon_env.envs.vector import PlatoonVectorEnv
from tests.envs.test_batch import SCENARIOS, SEED, parallel_envs
from tests.envs.test_batch import random_actions as _actions
from tests.envs.test_batch import scenario_config as _config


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
    from platoon_env.envs.centralized import joint_reward

    cfg = PlatoonConfig(n_followers=n, horizon=0.5, dt=0.1, init_noise=(0.1, 0.1, 0.1),
                        action_scale="normalized")
    B = 2
    env = PlatoonVectorEnv(num_envs=B, config=cfg)
    obs, _ = env.reset(seed=3)
    refs, _ = parallel_envs(cfg, B, 3)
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


@pytest.mark.parametrize("n", [1, 2, 4, 5, 9, 10, 16, 129, 300, 4096])
def test_joint_reward_rows_equal_one_platoon(n: int) -> None:
    """The platoon reward of a batch (B, N) is, row by row, the bits of one platoon's
    (N,) (CentralizedPlatoonEnv's), whatever the batch, with a (B, N) view of a larger
    array too; it is r_1 + ... + r_N within round-off (math.fsum, the exact sum)."""
    import math

    from platoon_env.envs.centralized import joint_reward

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
    from platoon_env.core import sim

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


# ---------------------------------------------------------------- mutation killers
# Each pins a documented behaviour of platoon_env.envs.vector that a mutant
# changed unnoticed by the tests above, against a reference written out here
# (docs/dev/mutation.md).


def _warned_at_the_caller(filename: str) -> bool:
    """A warning's stacklevel points at the caller of the API (this file), not at the
    package or pytest; under mutmut every package function is called through its
    trampoline, which then takes the caller's place."""
    return filename == __file__ or filename.endswith("mutmut/mutation/trampoline.py")


def test_vector_env_defaults_and_bad_masks() -> None:
    from platoon_env.envs.vector import PlatoonVectorEnv, vector_env

    assert PlatoonVectorEnv().num_envs == 1 and vector_env().num_envs == 1
    env = PlatoonVectorEnv(num_envs=3)
    env.reset(seed=0)
    for bad in (np.ones(4, dtype=bool), np.ones(3, dtype=int), np.ones((3, 1), dtype=bool)):
        with pytest.raises(ValueError, match="reset_mask"):
            env.reset(options={"reset_mask": bad})


def test_vector_env_seeds_its_np_random_and_warns_at_the_caller() -> None:
    from gymnasium.utils import seeding

    from platoon_env.envs.vector import PlatoonVectorEnv

    env = PlatoonVectorEnv(num_envs=2)
    env.reset(seed=11)
    ref, _ = seeding.np_random(11)
    assert env.np_random.integers(2**31) == ref.integers(2**31)
    with pytest.warns(UserWarning, match="unknown reset options") as rec:
        env.reset(options={"bogus": 1})
    assert _warned_at_the_caller(rec[0].filename), rec[0].filename


def test_vector_env_subset_reset_leaves_the_other_platoons() -> None:
    from platoon_env.envs.vector import PlatoonVectorEnv

    env = PlatoonVectorEnv(num_envs=3)
    env.reset(seed=2)
    env.step(np.full((3, 4), 0.5, np.float32))
    before = [np.array(f, copy=True) for f in env.sim_state]
    env.reset(seed=9, options={"reset_mask": np.array([False, True, False])})
    after = env.sim_state
    for f_before, f_after in zip(before, after, strict=True):
        np.testing.assert_array_equal(f_after[[0, 2]], f_before[[0, 2]])
    assert after.k.tolist() == [1, 0, 1]


def test_vector_env_render() -> None:
    from platoon_env.envs.vector import PlatoonVectorEnv

    cfg = paper_random(horizon=2.0, action_scale="normalized")
    env = PlatoonVectorEnv(num_envs=2, config=cfg, render_mode="rgb_array")
    with pytest.raises(RuntimeError, match=r"render\(\) called before reset\(\)"):
        env.render()
    env.reset(seed=3)
    for _ in range(7):
        env.step(np.zeros((2, 4), np.float32))
    frames = env.render()
    par = PlatoonParallelEnv(cfg, render_mode="rgb_array")
    par.reset(seed=4)  # platoon 1 of the batch is the env seeded 3 + 1
    for _ in range(7):
        par.step({a: np.zeros(1, np.float32) for a in par.agents})
    np.testing.assert_array_equal(frames[1], par.render())


def test_vector_env_subset_reset_clears_only_its_platoons_clipped_flags() -> None:
    """``clipped`` is per platoon the clipped actions of its last step: a reset of some
    platoons clears theirs (none applied since) and keeps the others' (docs: the infos)."""
    from platoon_env.envs.vector import PlatoonVectorEnv

    env = PlatoonVectorEnv(num_envs=3)
    env.reset(seed=2)
    a = np.full((3, 4), 0.5, np.float32)
    a[:, 1] = 50.0  # far outside the action space: clipped for every platoon
    _, _, _, _, infos = env.step(a)
    assert infos["clipped"].tolist() == [[False, True, False, False]] * 3
    _, infos = env.reset(seed=9, options={"reset_mask": np.array([False, True, False])})
    assert infos["clipped"].tolist() == [[False, True, False, False], [False] * 4,
                                         [False, True, False, False]]
    assert infos["_clipped"].tolist() == [False, True, False]


@pytest.mark.parametrize("mask", [None, [True, False, True]])
def test_vector_env_reset_infos_are_read_only_masks_included(mask: list[bool] | None) -> None:
    """Every array of the infos is read-only, the masks of a reset too (writing raises
    ValueError), and a reset's masks are its reset mask."""
    from platoon_env.envs.vector import PlatoonVectorEnv

    env = PlatoonVectorEnv(num_envs=3)
    env.reset(seed=1)
    opts = None if mask is None else {"reset_mask": np.array(mask)}
    _, infos = env.reset(seed=4, options=opts)
    for key, value in infos.items():
        if key.startswith("_"):
            assert value.tolist() == (mask or [True] * 3), key
        with pytest.raises(ValueError, match="read-only"):
            value[0] = value[0]


def test_vector_module_leaves_the_sb3_vec_env_to_rl() -> None:
    """The SB3 VecEnv is ``platoon_env.rl.vec_env``'s (README); a missing name of
    platoon_env.envs.vector is an AttributeError that names the module and the name."""
    import platoon_env.envs.vector as vector

    with pytest.raises(AttributeError, match="platoon_env.envs.vector.*no attribute 'PlatoonSB3"):
        vector.PlatoonSB3VecEnv  # noqa: B018
    with pytest.raises(AttributeError,
                       match="platoon_env.envs.vector.*no attribute 'no_such_name'"):
        vector.no_such_name  # noqa: B018
