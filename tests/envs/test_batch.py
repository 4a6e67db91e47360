"""platoon_env.envs.batch.PlatoonBatch, the engine under the batched adapters: per-platoon
seeding and parity with independent ParallelEnvs (bit for bit), both autoreset modes,
argument checks."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from hypothesis import given, settings
from hypothesis import strategies as st

from platoon_env import PlatoonConfig, PlatoonParallelEnv, paper_random
from platoon_env.core.scenarios import REALISTIC_INFORMATION
from platoon_env.envs.batch import PlatoonBatch, check_count, check_initial_states
from tests.core.test_sim import _cfg

SEED = 7

#: Scenarios covering each reward path; "crashy" collides under random actions so that
#: platoons end at different steps (partial autoresets, terminations, not truncations).
SCENARIOS: dict[str, dict[str, Any]] = {
    "paper_random": {},
    "shaped_running": dict(reward_mode="shaped", collision_avoidance="running",
                           effort="relative", collision_penalty=2.0),
    "crashy": dict(terminate_on_collision=True, collision_avoidance="terminal",
                   reward_mode="shaped", init_noise=(0.8, 1.0, 0.5)),
}


def scenario_config(name: str, **extra: Any) -> PlatoonConfig:
    return paper_random(action_scale="normalized", horizon=2.0, **SCENARIOS[name], **extra)


def random_actions(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    # beyond the [-1, 1] box now and then, to exercise clipping
    return rng.uniform(-1.3, 1.3, shape).astype(np.float32)


def parallel_envs(cfg: PlatoonConfig, B: int, seed: int
                  ) -> tuple[list[PlatoonParallelEnv], list[tuple[dict[str, Any], dict[str, Any]]]]:
    """The independent twins of a batch seeded ``seed``: B ParallelEnvs, env b reset with
    seed + b, and what their resets returned (observations, infos)."""
    envs = [PlatoonParallelEnv(cfg) for _ in range(B)]
    return envs, [e.reset(seed=seed + b) for b, e in enumerate(envs)]


def stacked(per_env: list[dict[str, Any]], agents: list[str]) -> np.ndarray:
    """The per-agent values of several ParallelEnvs stacked env after env, agent after
    agent (the order of an SB3 VecEnv's sub-envs)."""
    return np.stack([values[ag] for values in per_env for ag in agents])


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_batch_equals_independent_parallel_envs(scenario: str) -> None:
    """The core state, rewards and PIs of platoon b equal a ParallelEnv seeded s + b,
    bit for bit, over several episodes (each reset draws from the platoon's own RNG)."""
    cfg = scenario_config(scenario)
    B = 3
    batch = PlatoonBatch(cfg, B)
    batch.seed(SEED, np.arange(B))
    batch.reset()
    refs, _ = parallel_envs(cfg, B, SEED)
    rng = np.random.default_rng(1)
    agents = refs[0].possible_agents
    for _ in range(3 * cfg.n_steps):
        a = random_actions(rng, (B, cfg.n_followers)).astype(np.float64)
        u = np.clip(a, -1.0, 1.0) * cfg.u_max
        result = batch.step(u)
        s = result.state
        ended = result.terminated | result.truncated
        for b, e in enumerate(refs):
            _, rew, term, trunc, info = e.step({ag: a[b, i:i + 1] for i, ag in enumerate(agents)})
            assert np.array_equal(s.x[b], e.sim_state.x[0])
            assert np.array_equal(result.reward[b], [rew[ag] for ag in agents])
            pi = s.effort[b] + s.terminal[b] + s.collision_cost[b] + s.penalty[b]
            assert np.array_equal(pi, [info[ag]["pi"] for ag in agents])
            assert bool(result.terminated[b]) == term[agents[0]]
            assert bool(result.truncated[b]) == trunc[agents[0]]
            if ended[b]:
                e.reset()
        if ended.any():
            batch.reset(np.flatnonzero(ended))
            for b in np.flatnonzero(ended):
                assert np.array_equal(batch.state.x[b], refs[b].sim_state.x[0])


def _two_batches(cfg: PlatoonConfig, B: int) -> tuple[PlatoonBatch, PlatoonBatch]:
    out = []
    for _ in range(2):
        batch = PlatoonBatch(cfg, B)
        batch.seed(SEED, np.arange(B))
        batch.reset()
        out.append(batch)
    return out[0], out[1]


def test_autoreset_next_step_against_manual_protocol() -> None:
    """NEXT_STEP: a platoon that ended is not stepped on the next call; it is reset and
    returns its first observation, reward 0, flags False. Checked against a batch driven
    by hand (step the live platoons, then reset the ended ones)."""
    cfg = scenario_config("crashy")
    B = 4
    auto, ref = _two_batches(cfg, B)
    rng = np.random.default_rng(3)
    pending = np.zeros(B, dtype=bool)
    n_partial = 0
    for _ in range(3 * cfg.n_steps):
        u = np.clip(random_actions(rng, (B, cfg.n_followers)), -1, 1) * cfg.u_max
        np.testing.assert_array_equal(auto.ended, pending)
        t = auto.autoreset_step(u, AutoresetMode.NEXT_STEP)
        assert t.final_state is None and t.final_obs is None and t.final_info is None
        np.testing.assert_array_equal(t.reset_rows, np.flatnonzero(pending))
        if pending.all():
            ref.reset(np.flatnonzero(pending))
            np.testing.assert_array_equal(t.reward, 0.0)
            term = trunc = np.zeros(B, dtype=bool)
        elif pending.any():
            n_partial += 1
            res = ref.step(u, np.flatnonzero(~pending))
            ref.reset(np.flatnonzero(pending))
            term, trunc = res.terminated, res.truncated
            np.testing.assert_array_equal(t.reward, res.reward)
            np.testing.assert_array_equal(t.reward[pending], 0.0)
        else:
            res = ref.step(u)
            term, trunc = res.terminated, res.truncated
            np.testing.assert_array_equal(t.reward, res.reward)
        np.testing.assert_array_equal(t.terminated, term)
        np.testing.assert_array_equal(t.truncated, trunc)
        np.testing.assert_array_equal(t.obs, ref.observe())
        for a, b in zip(auto.state, ref.state, strict=True):
            np.testing.assert_array_equal(a, b)
        assert not (t.terminated | t.truncated)[t.reset_rows].any()
        pending = t.terminated | t.truncated
    assert n_partial > 0


@pytest.mark.parametrize("information", [{}, dict(REALISTIC_INFORMATION,
                                                    topology="predecessor_leader")])
def test_autoreset_same_step_against_manual_protocol(information: dict[str, Any]) -> None:
    """SAME_STEP: every platoon is stepped; those that end are reset in the same call,
    their last observation, state and information infos come back in final_obs /
    final_state / final_info (perfect information: {})."""
    cfg = scenario_config("crashy", **information)
    B = 4
    auto, ref = _two_batches(cfg, B)
    rng = np.random.default_rng(4)
    n_ends = 0
    for _ in range(3 * cfg.n_steps):
        u = np.clip(random_actions(rng, (B, cfg.n_followers)), -1, 1) * cfg.u_max
        t = auto.autoreset_step(u, AutoresetMode.SAME_STEP)
        res = ref.step(u)
        last = ref.observe()
        ended = res.terminated | res.truncated
        np.testing.assert_array_equal(t.reward, res.reward)
        np.testing.assert_array_equal(t.terminated, res.terminated)
        np.testing.assert_array_equal(t.truncated, res.truncated)
        np.testing.assert_array_equal(t.reset_rows, np.flatnonzero(ended))
        if ended.any():
            n_ends += int(ended.sum())
            assert t.final_state is not None and t.final_obs is not None
            np.testing.assert_array_equal(t.final_obs, last[ended])
            np.testing.assert_array_equal(t.final_state.x, res.state.x)
            assert t.final_info is not None
            columns = ref.info_columns()  # the reference's, before its reset
            assert sorted(t.final_info) == sorted(columns)
            assert bool(columns) == bool(information)
            for key, v in columns.items():
                np.testing.assert_array_equal(t.final_info[key], v[ended], err_msg=key)
            ref.reset(np.flatnonzero(ended))
        else:
            assert t.final_state is None and t.final_obs is None and t.final_info is None
        np.testing.assert_array_equal(t.obs, ref.observe())
        assert not auto.ended.any()
    assert n_ends > B


def test_seeding_and_subset_reset() -> None:
    cfg = scenario_config("paper_random")
    a = PlatoonBatch(cfg, 3)
    a.seed([5, 6, 7], np.arange(3))
    a.reset()
    b = PlatoonBatch(cfg, 3)
    b.seed(5, np.arange(3))  # int s -> s + b
    b.reset()
    np.testing.assert_array_equal(a.state.x, b.state.x)
    env = PlatoonParallelEnv(cfg)
    env.reset(seed=6)
    np.testing.assert_array_equal(a.state.x[1], env.sim_state.x[0])
    # a later reset continues each platoon's generator
    a.reset(np.array([1]))
    env.reset()
    np.testing.assert_array_equal(a.state.x[1], env.sim_state.x[0])
    np.testing.assert_array_equal(a.state.x[0], b.state.x[0])
    # unseeded platoons get fresh generators
    c = PlatoonBatch(cfg, 2)
    c.reset()
    assert all(r is not None for r in c.rngs)
    with pytest.raises(RuntimeError, match="before resetting them all"):
        PlatoonBatch(cfg, 2).reset(np.array([0]))
    with pytest.raises(ValueError, match="one entry per platoon"):
        a.seed([1, 2], np.arange(3))
    with pytest.raises(TypeError, match="seed must be"):
        a.seed("1", np.arange(3))  # type: ignore[arg-type]


def test_initial_state_argument() -> None:
    cfg = scenario_config("paper_random")
    batch = PlatoonBatch(cfg, 3)
    x0 = np.array(cfg.x0)
    batch.reset(initial_state=x0)
    np.testing.assert_array_equal(batch.state.x, np.broadcast_to(x0, (3, 5, 3)))
    with pytest.raises(ValueError, match="shape"):
        batch.reset(initial_state=np.zeros((2, 5, 3)))
    bad = np.repeat(x0[None], 3, axis=0)
    bad[2, 0, 1] = np.nan
    with pytest.raises(ValueError, match=r"initial_state\[2\] must be finite"):
        batch.reset(initial_state=bad)
    with pytest.raises(ValueError, match="ordered"):
        batch.reset(initial_state=np.repeat(x0[None, ::-1], 3, axis=0))


def test_argument_checks() -> None:
    cfg = scenario_config("paper_random")
    assert check_count("n", np.int64(3)) == 3
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="num_platoons must be an integer >= 1"):
            PlatoonBatch(cfg, bad)  # type: ignore[arg-type]
    batch = PlatoonBatch(cfg, 1)
    with pytest.raises(RuntimeError, match="before reset"):
        batch.autoreset_step(np.zeros((1, 4)), AutoresetMode.NEXT_STEP)
    with pytest.raises(RuntimeError, match="not been reset"):
        _ = batch.ended
    batch.reset()
    with pytest.raises(ValueError, match="NEXT_STEP or SAME_STEP"):
        batch.autoreset_step(np.zeros((1, 4)), AutoresetMode.DISABLED)


def test_explicit_starts_are_checked_as_the_config_checks_them() -> None:
    """One start per platoon used to be checked by a second, weaker copy of the config's
    check (finite and ordered only): starts inside the safe distance and bools got in."""
    cfg = scenario_config("paper_random")
    batch = PlatoonBatch(cfg, 3)
    x0 = np.array(cfg.x0)
    inside = np.repeat(x0[None], 3, axis=0)
    inside[1, 2, 0] = inside[1, 1, 0] - 0.5 * cfg.safe_distance[1]
    with pytest.raises(ValueError, match=r"initial_state\[1\].*platoon 1.*vehicles 1 and 2 "
                                         "start inside the safe distance"):
        batch.reset(initial_state=inside)
    assert batch.state is None  # refused: nothing changed
    with_bool = np.repeat(x0[None], 3, axis=0).astype(object)
    with_bool[2, 0, 2] = True
    with pytest.raises(ValueError, match=r"initial_state must hold real numbers"):
        batch.reset(initial_state=with_bool)
    with pytest.raises(ValueError, match="shape"):
        batch.reset(initial_state=[x0.tolist(), x0.tolist(), x0.tolist()[:-1]])
    # a start checked once is remembered; a refused one never is
    good = np.repeat(x0[None], 3, axis=0)
    batch.reset(initial_state=good)
    with pytest.raises(ValueError, match="inside the safe distance"):
        batch.reset(initial_state=inside)
    np.testing.assert_array_equal(batch.state.x, good)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.0, 3.0), min_size=4, max_size=4),
       st.lists(st.floats(0.0, 1.5), min_size=4, max_size=4))
def test_explicit_starts_refused_exactly_where_the_config_refuses(
        gaps: list[float], r: list[float]) -> None:
    cfg = paper_random(safe_distance=[min(x, 1.9) for x in r])
    x0 = np.array(cfg.x0)
    x0[1:, 0] = -np.cumsum(gaps)
    try:
        cfg.replace(initial_state=x0, init_noise=(0.0, 0.0, 0.0))
        config_ok = True
    except ValueError:
        config_ok = False
    for n_reset, start in ((2, x0), (2, np.stack([np.array(cfg.x0), x0]))):
        try:
            PlatoonBatch(cfg, 2).reset(initial_state=start)
            batch_ok = True
        except ValueError:
            batch_ok = False
        assert batch_ok == config_ok, (n_reset, gaps, cfg.safe_distance)


@pytest.mark.parametrize("extra", [{}, dict(sensor_noise=(0.1, 0.1, 0.05), v2v_delay=1,
                                            packet_loss=0.2, topology="two_predecessor")])
def test_observe_after_a_step_reuses_its_fields_exactly(extra: dict[str, Any]) -> None:
    """A full step computes the observation fields with the step (sim.step_observe, into
    a buffer reused step after step); observe() then returns the bits of computing them
    afresh (sim.observe), with imperfect information too, and only for that very state:
    after a partial reset or a state set from outside it computes them afresh. Earlier
    observations are never overwritten by later steps."""
    from platoon_env.core import sim

    cfg = scenario_config("shaped_running", **extra)
    B = 4
    batch = PlatoonBatch(cfg, B)
    batch.seed(SEED, np.arange(B))
    batch.reset()
    rng = np.random.default_rng(2)
    kept = []
    for k in range(cfg.n_steps - 1):
        batch.step(random_actions(rng, (B, cfg.n_followers)).astype(np.float64))
        obs = batch.observe()
        ref = sim.observe(batch.model, batch.state, batch.info)
        assert obs.dtype == ref.dtype and obs.tobytes() == ref.tobytes()
        kept.append((obs, obs.copy()))
        if k == 5:
            batch.reset(np.array([1]))  # the cached fields are of the state before
            assert batch.observe().tobytes() == sim.observe(
                batch.model, batch.state, batch.info).tobytes()
        if k == 8:
            batch.step(np.zeros((B, cfg.n_followers)))
            batch.state = sim.init(batch.model, batch.state.x.copy())  # set from outside
            assert batch.observe().tobytes() == sim.observe(
                batch.model, batch.state, batch.info).tobytes()
    for obs, copy in kept:
        np.testing.assert_array_equal(obs, copy)


def test_partial_reset_keeps_the_core_layout_and_no_fields_buffer() -> None:
    """A partial reset copies the state on write in its own memory layout, so the next
    step reads the contiguous component rows the core made (sim._components is not
    None); with perfect information and terminal rewards the batch keeps no float64
    fields buffer (12 x 8 bytes a vehicle: 100 MB at B = 256, N = 4096)."""
    from platoon_env.core import sim

    cfg = scenario_config("paper_random")
    batch = PlatoonBatch(cfg, 3)
    batch.reset()
    batch.step(np.zeros((3, cfg.n_followers)))
    assert sim._components(batch.state.x) is not None
    before = batch.state.x.copy()
    batch.reset(np.array([1]))
    assert sim._components(batch.state.x) is not None
    np.testing.assert_array_equal(batch.state.x[[0, 2]], before[[0, 2]])
    assert batch._buffer is None
    shaped = PlatoonBatch(scenario_config("shaped_running"), 2)
    shaped.reset()
    shaped.step(np.zeros((2, cfg.n_followers)))
    assert shaped._buffer is not None


# ---------------------------------------------------------------- mutation killers
# Each pins a documented behaviour of platoon_env.envs.batch that a mutant
# changed unnoticed by the tests above, against a reference written out here
# (docs/dev/mutation.md).


def test_batch_step_of_some_rows_returns_the_whole_batch() -> None:
    cfg = _cfg()
    batch = PlatoonBatch(cfg, 3)
    batch.reset()
    res = batch.step(np.ones((3, 3)), np.array([0, 2]))
    assert res.state is batch.state
    np.testing.assert_array_equal(res.u, batch.state.u_prev)
    assert res.u[1].tolist() == [0.0, 0.0, 0.0, 0.0] and res.u[0, 1:].tolist() == [1.0] * 3
    assert res.truncated.dtype == np.bool_ and not res.truncated.any()


def test_seed_lists_with_none_entries() -> None:
    """A None entry keeps the platoon's generator, or gives it a fresh one."""
    cfg = _cfg()
    batch = PlatoonBatch(cfg, 3)
    batch.seed([None, 5, None], np.arange(3))
    assert all(isinstance(r, np.random.Generator) for r in batch.rngs)
    assert batch.rngs[0] is not batch.rngs[2]
    kept = batch.rngs[0]
    state = kept.bit_generator.state  # type: ignore[union-attr]
    batch.seed([None, 6, 7], np.arange(3))
    assert batch.rngs[0] is kept and kept.bit_generator.state == state  # type: ignore[union-attr]
    fresh = PlatoonBatch(cfg, 2)
    fresh.seed([4, None], np.arange(2))
    assert isinstance(fresh.rngs[1], np.random.Generator)


def test_checked_starts_are_remembered(monkeypatch: pytest.MonkeyPatch) -> None:
    """The documented memory: a start checked once is not checked by the config again
    (a training pool resets from the same starts every episode); without a memory, the
    function checks every time."""
    cfg = paper_random()
    calls: list[Any] = []
    real = PlatoonConfig.replace

    def spy(self: PlatoonConfig, **changes: Any) -> PlatoonConfig:
        calls.append(changes)
        return real(self, **changes)

    monkeypatch.setattr(PlatoonConfig, "replace", spy)
    batch = PlatoonBatch(cfg, 2)
    x0 = np.stack([np.array(cfg.x0), np.array(cfg.x0) - [0.0, 0.5, 0.0]])
    batch.reset(initial_state=x0)
    assert len(calls) == 2
    batch.reset(initial_state=x0.copy())
    batch.reset(initial_state=x0[0])
    assert len(calls) == 2
    check_initial_states(cfg, x0, 2)
    check_initial_states(cfg, x0, 2)
    assert len(calls) == 6


def test_an_unseeded_batch_with_given_starts_draws_its_information_noise() -> None:
    """reset(initial_state=...) of a batch never seeded, with sensor noise: the starts are
    the ones given and the information state is drawn from fresh generators, one per
    platoon (no sampling seeded them)."""
    cfg = paper_random(sensor_noise=(0.1, 0.0, 0.0))
    batch = PlatoonBatch(cfg, 2)
    batch.reset(initial_state=cfg.x0)
    assert batch.state is not None and batch.info is not None
    np.testing.assert_array_equal(batch.state.x, np.repeat(cfg.x0[None], 2, axis=0))
    assert all(r is not None for r in batch.rngs)
    obs = batch.observe()
    assert np.isfinite(obs).all()
    assert not np.array_equal(obs[0], obs[1])  # two generators, two noise draws


def test_a_refused_dtype_names_no_platoon() -> None:
    cfg = paper_random()
    bad = np.array(cfg.x0, dtype=object)[None]
    bad[0, 1, 1] = None
    with pytest.raises(ValueError, match="initial_state must hold real numbers") as exc:
        PlatoonBatch(cfg, 1).reset(initial_state=bad)
    assert "platoon" not in str(exc.value)


def test_imperfect_information_with_platoons_ending_apart() -> None:
    """Sensor noise, V2V delay and loss in a batch whose platoons end at different steps
    (partial steps and resets of the information state): platoon b is bit for bit the
    ParallelEnv seeded s + b, observations, rewards and the information infos."""
    from platoon_env.envs.vector import PlatoonVectorEnv

    cfg = paper_random(horizon=2.0, action_scale="normalized", terminate_on_collision=True,
                       collision_avoidance="terminal", init_noise=(0.8, 1.0, 0.5),
                       sensor_noise=(0.1, 0.05, 0.02), v2v_delay=2, packet_loss=0.3)
    B, n = 3, cfg.n_followers
    vec = PlatoonVectorEnv(num_envs=B, config=cfg)
    vec.reset(seed=5)
    pars = [PlatoonParallelEnv(vec.config) for _ in range(B)]
    for b, e in enumerate(pars):
        e.reset(seed=5 + b)
    agents = pars[0].possible_agents
    rng = np.random.default_rng(2)
    pending = np.zeros(B, dtype=bool)
    partial = 0
    for _ in range(3 * cfg.n_steps):
        a = rng.uniform(-1.3, 1.3, (B, n))
        obs, rew, term, trunc, infos = vec.step(a)
        partial += bool(pending.any() and not pending.all())
        for b, e in enumerate(pars):
            if pending[b]:
                o, inf = e.reset()
                assert rew[b] == 0.0
            else:
                o, r, _, _, inf = e.step({ag: a[b, i:i + 1] for i, ag in enumerate(agents)})
                assert rew[b] == sum(r[ag] for ag in agents)
            np.testing.assert_array_equal(obs[b], np.concatenate([o[ag] for ag in agents]))
            for key, value in infos.items():
                if not key.startswith("_") and key in inf[agents[0]]:
                    np.testing.assert_array_equal(value[b], [inf[ag][key] for ag in agents],
                                                  err_msg=key)
        pending = term | trunc
    assert partial > 0
