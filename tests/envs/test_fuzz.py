"""Fuzz test of the input boundary (issue 13): configs, reset options and actions.

Every input either works, with finite outputs, or raises a documented exception type
that names what was wrong, and a refused call leaves the env as it was:

* ``PlatoonConfig(**fields)``: ``ValueError`` naming one of the fields drawn invalid;
  a config whose fields are all drawn valid must be accepted.
* ``reset(options={"initial_state": x0})``: ``ValueError`` naming ``initial_state``.
* actions (ParallelEnv dicts, PlatoonVectorEnv (B, N) arrays, SB3 VecEnv (B N, 1)
  arrays): ``ValueError`` naming the agent, or the expected shape; ``KeyError`` naming
  missing/unknown agents; ``TypeError`` for a non-dict. Accepted actions give finite
  observations, rewards and infos; out-of-range ones are clipped and flagged in
  ``info["clipped"]``, the one documented coercion.

Hypothesis runs derandomised (tests/conftest.py), so CI sees the same examples on every
run; ``HYPOTHESIS_PROFILE=explore`` searches afresh.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from platoon_env import PlatoonConfig, PlatoonParallelEnv
from platoon_env.envs.vector import PlatoonVectorEnv


def _fuzz(max_examples: int) -> settings:
    return settings(max_examples=max_examples, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

#: Values no real-number field accepts.
NOT_REAL: list[Any] = [float("nan"), float("inf"), "1.0", True, 1 + 0j, None,
                       [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]]


def _choose(draw: Any, valid: Any, invalid: list[Any], name: str, bad: set[str],
            p_bad: int) -> Any:
    """A draw from the strategy ``valid``, or (about 1 in ``p_bad``; never for 0) one of
    ``invalid``, recording ``name`` in ``bad``."""
    if p_bad and draw(st.integers(0, p_bad - 1)) == 0:
        bad.add(name)
        return draw(st.sampled_from(invalid))
    return draw(valid)


def _per_follower(n: int, lo: float, hi: float) -> st.SearchStrategy[Any]:
    """A scalar (broadcast) or one value per follower."""
    value = st.floats(lo, hi)
    return st.one_of(value, st.lists(value, min_size=n, max_size=n).map(tuple))


@st.composite
def config_fields(draw: Any) -> tuple[dict[str, Any], set[str]]:
    """Keyword arguments of PlatoonConfig, each field valid or (now and then) invalid,
    and the set of fields drawn invalid. Valid draws are consistent with one another
    (r < d, starts outside the safe distance, leader_accel of length K)."""
    bad: set[str] = set()
    rate = draw(st.sampled_from([0, 0, 10]))  # two in three configs are valid throughout
    n = _choose(draw, st.integers(1, 4), [0, -1, 2.5, True, "3", None], "n_followers", bad, rate)
    nn = n if "n_followers" not in bad else 2
    dt = draw(st.sampled_from([0.05, 0.1, 0.25, 0.5]))
    K = draw(st.integers(1, 8))
    f: dict[str, Any] = {"n_followers": n, "dt": dt, "horizon": K * dt}
    if rate and draw(st.integers(0, rate - 1)) == 0:
        bad.add("dt")
        f["dt"] = draw(st.sampled_from([0.0, -0.1, float("nan"), "0.1", True, 0.3 * dt]))
    if rate and draw(st.integers(0, rate - 1)) == 0:
        bad.add("horizon")
        f["horizon"] = draw(st.sampled_from([0.0, -1.0, float("inf"), (K + 0.5) * dt, None]))
    lengths = [[0.5] * (nn + 1)]
    f["tau"] = _choose(draw, _per_follower(nn, 0.01, 50.0),
                       NOT_REAL + [0.0, -0.5, 1e-12] + lengths, "tau", bad, rate)
    f["leader_tau"] = _choose(draw, st.floats(0.01, 50.0), NOT_REAL + [0.0, 1e-12],
                              "leader_tau", bad, rate)
    d = draw(st.lists(st.floats(0.5, 20.0), min_size=nn, max_size=nn))
    frac = draw(st.lists(st.floats(0.0, 0.9), min_size=nn, max_size=nn))
    r = [di * q for di, q in zip(d, frac, strict=True)]
    f["spacing"] = _choose(draw, st.just(tuple(d)), NOT_REAL + [0.0, -2.0], "spacing", bad, rate)
    f["safe_distance"] = _choose(draw, st.just(tuple(r)),
                                 NOT_REAL + [-1.0, 1e9, tuple(x + 1.0 for x in d)],
                                 "safe_distance", bad, rate)
    for name in ("omega", "mu"):
        f[name] = _choose(draw, _per_follower(nn, 1e-3, 1e6), NOT_REAL + [0.0, -1.0], name,
                          bad, rate)
    f["epsilon"] = _choose(draw, st.floats(1e-3, 10.0), NOT_REAL + [0.0], "epsilon", bad, rate)
    f["u_max"] = _choose(draw, st.floats(1e-3, 1e6), NOT_REAL + [0.0, -5.0], "u_max", bad, rate)
    f["collision_penalty"] = _choose(draw, st.floats(0.0, 100.0), NOT_REAL + [-1.0],
                                     "collision_penalty", bad, rate)
    f["init_noise"] = _choose(draw, st.tuples(*[st.floats(0.0, 0.3)] * 3),
                              [(-1.0, 0.0, 0.0), (float("nan"), 0, 0), (0.1, 0.1), "abc",
                               None], "init_noise", bad, rate)
    for name, allowed in (("effort", ["absolute", "relative"]),
                          ("collision_avoidance", ["off", "terminal", "running"]),
                          ("reward_mode", ["terminal", "shaped"]),
                          ("action_scale", ["absolute", "normalized"])):
        f[name] = _choose(draw, st.sampled_from(allowed), ["ABSOLUTE", "", None, 1], name,
                          bad, rate)
    f["terminate_on_collision"] = _choose(draw, st.booleans(), [1, "yes", None],
                                          "terminate_on_collision", bad, rate)
    f["name"] = _choose(draw, st.just("fuzz"), [5, None], "name", bad, rate)
    if draw(st.booleans()):
        la = draw(st.lists(st.floats(-3.0, 3.0), min_size=K, max_size=K))
        f["leader_accel"] = _choose(draw, st.just(la),
                                    [la + [0.0], [float("nan")] * K, ["0"] * K, [True] * K],
                                    "leader_accel", bad, rate)
    if draw(st.booleans()):
        # an explicit start, every gap strictly outside the safe distance
        gaps = [ri + g for ri, g in zip(r, draw(st.lists(st.floats(0.05, 10.0), min_size=nn,
                                                         max_size=nn)), strict=True)]
        x0 = np.zeros((nn + 1, 3))
        x0[:, 0] = -np.concatenate([[0.0], np.cumsum(gaps)])
        x0[:, 1] = draw(st.lists(st.floats(-5.0, 30.0), min_size=nn + 1, max_size=nn + 1))
        x0[1:, 2] = draw(st.lists(st.floats(-3.0, 3.0), min_size=nn, max_size=nn))
        inside = x0.copy()
        inside[1, 0] = inside[0, 0] - r[0] / 2
        f["initial_state"] = _choose(draw, st.just(x0),
                                     [inside, x0[::-1], x0[:-1], x0 + 0j, x0.astype(bool),
                                      np.where(np.eye(nn + 1, 3) > 0, np.nan, x0), "x0"],
                                     "initial_state", bad, rate)
    return f, bad


def _make(fields: dict[str, Any], bad: set[str]) -> PlatoonConfig | None:
    """The config, or None after checking that its refusal is documented."""
    try:
        cfg = PlatoonConfig(**fields)
    except ValueError as exc:
        assert bad, f"a config of valid fields was refused: {exc}"
        assert any(name in str(exc) for name in bad), (str(exc), bad)
        event("config refused")
        return None
    assert not bad, f"invalid fields {sorted(bad)} were accepted"
    event("config accepted")
    return cfg


def _finite(*arrays: Any) -> None:
    for a in arrays:
        assert np.all(np.isfinite(np.asarray(a, dtype=float))), a


def _finite_infos(infos: dict[str, dict[str, Any]]) -> None:
    for info in infos.values():
        _finite([v for v in info.values() if not isinstance(v, (bool, np.bool_))])


def _snapshot(state: Any) -> list[np.ndarray]:
    return [np.array(f, copy=True) for f in state]


def _unchanged(state: Any, snap: list[np.ndarray]) -> None:
    for a, b in zip(state, snap, strict=True):
        np.testing.assert_array_equal(a, b)


#: Agent actions refused naming the agent (the documented form: a real number, or a
#: (1,) array of one, finite).
BAD_ACTIONS: list[Any] = [np.array([np.nan]), np.array([-np.inf]), np.array([0.5 + 1j]),
                          True, np.array([False]), None, "0.1", np.zeros((1, 1)),
                          np.zeros(2), [[0.1]]]


@st.composite
def agent_action(draw: Any, bound: float) -> tuple[Any, bool]:
    """(action, valid): mostly a finite value, inside or up to 3x outside the box."""
    if draw(st.integers(0, 7)) == 0:
        return draw(st.sampled_from(BAD_ACTIONS)), False
    x = draw(st.floats(-3.0, 3.0)) * bound
    form = draw(st.sampled_from(["array32", "array64", "float", "int"]))
    if form == "array32":
        return np.array([x], np.float32), True
    if form == "array64":
        return np.array([x]), True
    if form == "int":
        return int(np.clip(round(x), -2**31, 2**31)), True
    return float(x), True


@pytest.mark.slow
@_fuzz(400)
@given(config_fields(), st.data())
def test_parallel_env_fuzz(fb: tuple[dict[str, Any], set[str]], data: st.DataObject) -> None:
    cfg = _make(*fb)
    if cfg is None:
        return
    env = PlatoonParallelEnv(cfg)
    obs, infos = env.reset(seed=data.draw(st.integers(0, 2**16)))
    _finite(list(obs.values()))
    _finite_infos(infos)
    # a refused explicit start leaves the episode as it was
    if data.draw(st.integers(0, 3)) == 0:
        snap = _snapshot(env.sim_state)
        bad = data.draw(st.sampled_from([np.array(cfg.x0)[::-1], "x0", np.zeros((1, 3)),
                                         np.array(cfg.x0) + 1j]))
        with pytest.raises(ValueError, match="initial_state"):
            env.reset(options={"initial_state": bad})
        _unchanged(env.sim_state, snap)
    bound, scale = env.action_map.bound, env.action_map.scale
    for _ in range(min(cfg.n_steps, 5)):
        drawn = {a: data.draw(agent_action(bound)) for a in env.agents}
        actions = {a: v for a, (v, _) in drawn.items()}
        wrong_keys = data.draw(st.integers(0, 15))
        if wrong_keys == 0:
            actions.pop(env.agents[-1])
        elif wrong_keys == 1:
            actions["vehicle_99"] = 0.0
        bad = [a for a, (_, ok) in drawn.items() if not ok and a in actions]
        snap = _snapshot(env.sim_state)
        if wrong_keys in (0, 1) or bad:
            with pytest.raises((ValueError, KeyError)) as exc:
                env.step(actions)
            names = ["vehicle_99", env.agents[-1]] if wrong_keys in (0, 1) else bad
            assert any(name in str(exc.value) for name in names), (str(exc.value), names)
            _unchanged(env.sim_state, snap)
            event("step refused")
            continue
        obs, rew, term, trunc, infos = env.step(actions)
        _finite(list(obs.values()), list(rew.values()))
        _finite_infos(infos)
        for a, (v, _) in drawn.items():
            x = float(np.asarray(v).reshape(()))
            assert infos[a]["clipped"] == (abs(x) > bound)  # the one documented coercion
            assert infos[a]["u"] == np.clip(x, -bound, bound) * scale
        if not env.agents:
            break


@st.composite
def batch_actions(draw: Any, shape: tuple[int, ...], bound: float) -> tuple[Any, str | None]:
    """(actions, what is wrong or None): a finite array, or one with a flaw."""
    a = np.array(draw(st.lists(st.floats(-3.0, 3.0), min_size=math.prod(shape),
                               max_size=math.prod(shape)))).reshape(shape) * bound
    flaw = draw(st.sampled_from([None] * 6 + ["nan", "complex", "bool", "none", "shape"]))
    m = draw(st.integers(0, a.size - 1))
    if flaw == "nan":
        a.reshape(-1)[m] = np.nan
        return a, f"nan@{m}"
    if flaw == "complex":
        return a + 1j, "complex"
    if flaw == "bool":
        return a > 0, "bool"
    if flaw == "none":
        obj = a.astype(object)
        obj.reshape(-1)[m] = None
        return obj, f"none@{m}"
    if flaw == "shape":
        return draw(st.sampled_from([a[..., None], a.reshape(-1)[:-1], a.reshape(-1)])), "shape"
    return a.astype(draw(st.sampled_from([np.float32, np.float64]))), None


def _named(n: int, m: int) -> str:
    return f"vehicle_{m % n + 1}"


@pytest.mark.slow
@_fuzz(150)
@given(config_fields(), st.integers(1, 3), st.data())
def test_vector_env_fuzz(fb: tuple[dict[str, Any], set[str]], B: int, data: st.DataObject) -> None:
    cfg = _make(*fb)
    if cfg is None:
        return
    env = PlatoonVectorEnv(num_envs=B, config=cfg)
    obs, _ = env.reset(seed=data.draw(st.integers(0, 2**16)))
    _finite(obs)
    n, bound = cfg.n_followers, env.action_map.bound
    for _ in range(min(cfg.n_steps + 2, 10)):  # past T: next-step autoreset
        a, flaw = data.draw(batch_actions((B, n), bound))
        snap = _snapshot(env.sim_state)
        ended = env.batch.ended.copy()
        if flaw is not None and flaw.startswith("nan@") and ended[int(flaw[4:]) // n]:
            flaw = None  # the actions of a platoon about to be reset are ignored
        if flaw is not None:
            with pytest.raises(ValueError) as exc:
                env.step(a)
            msg = str(exc.value)
            if "@" in flaw:
                m = int(flaw.split("@")[1])
                assert _named(n, m) in msg and (B == 1 or f"platoon {m // n}" in msg), msg
            elif flaw == "shape":
                assert f"shape ({B}, {n})" in msg, msg
            else:
                assert "vehicle_1" in msg and "not numeric" in msg, msg
            _unchanged(env.sim_state, snap)
            continue
        obs, rew, term, trunc, infos = env.step(a)
        _finite(obs, rew, infos["pi"], infos["min_gap"])
        live = ~ended
        np.testing.assert_array_equal(infos["clipped"][live], (np.abs(a) > bound)[live])


@pytest.mark.slow
@_fuzz(80)
@given(config_fields(), st.integers(1, 2), st.data())
def test_sb3_vec_env_fuzz(fb: tuple[dict[str, Any], set[str]], B: int, data: st.DataObject) -> None:
    pytest.importorskip("stable_baselines3")  # the rl extra
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv

    cfg = _make(*fb)
    if cfg is None:
        return
    venv = PlatoonSB3VecEnv(num_platoons=B, config=cfg)
    venv.seed(data.draw(st.integers(0, 2**16)))
    if data.draw(st.booleans()):  # a refused set_options keeps the options set before
        with pytest.raises((ValueError, TypeError), match="initial_state|options"):
            venv.set_options(data.draw(st.sampled_from([
                {"initial_state": "x0"}, {"initial_state": np.array(cfg.x0)[::-1]},
                [{}] * (venv.num_envs + 1), 7])))
    _finite(venv.reset())
    n, bound = cfg.n_followers, venv.action_map.bound
    for _ in range(min(cfg.n_steps + 1, 10)):  # past T: same-step autoreset
        a, flaw = data.draw(batch_actions((B * n, 1), bound))
        snap = _snapshot(venv.sim_state)
        if flaw is not None:
            with pytest.raises(ValueError) as exc:
                venv.step_async(a)
            msg = str(exc.value)
            if "@" in flaw:
                m = int(flaw.split("@")[1])
                assert _named(n, m) in msg and (B == 1 or f"platoon {m // n}" in msg), msg
            elif flaw == "shape":
                assert f"shape ({B * n}, 1)" in msg, msg
            else:
                assert "vehicle_1" in msg and "not numeric" in msg, msg
            _unchanged(venv.sim_state, snap)
            with pytest.raises(RuntimeError, match="without step_async"):
                venv.step_wait()  # nothing was queued
            continue
        obs, rew, dones, infos = venv.step(a)
        _finite(obs, rew)
        for info in infos:
            if "terminal_observation" in info:
                _finite(info["terminal_observation"], info["pi"])


def test_config_refuses_a_bool_inside_a_sequence() -> None:
    """Found by the fuzz test: numpy reads (True, 0.0, 0.0) as a float array."""
    with pytest.raises(ValueError, match=r"init_noise must hold real numbers, got True"):
        PlatoonConfig(init_noise=(True, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"initial_state must hold real numbers"):
        PlatoonConfig(n_followers=1, initial_state=[[0.0, 2.0, 0.0], [-3.0, True, 0.0]])
