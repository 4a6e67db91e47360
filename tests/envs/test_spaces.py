"""platoon_env.envs.spaces: the spaces and the action map every adapter shares."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import make_config, paper_example, paper_random
from platoon_env.core import sim
from platoon_env.envs.spaces import (
    ActionMap,
    action_space,
    adapter_config,
    agent_name,
    input_bounds,
    joint_action_space,
    joint_observation_space,
    observation_space,
    state_space,
)


def _float32_box(box) -> None:  # type: ignore[no-untyped-def]
    assert box.dtype == np.float32
    assert box.low.dtype == np.float32 and box.high.dtype == np.float32


def test_agent_names() -> None:
    assert [agent_name(i) for i in (1, 2, 10)] == ["vehicle_1", "vehicle_2", "vehicle_10"]


@pytest.mark.parametrize("scale", ["absolute", "normalized"])
def test_spaces_are_float32_with_documented_bounds(scale: str) -> None:
    cfg = paper_example(action_scale=scale, u_max=4.0)
    bound = 1.0 if scale == "normalized" else 4.0
    for box in (observation_space(cfg), action_space(cfg), state_space(cfg),
                joint_observation_space(cfg), joint_action_space(cfg)):
        _float32_box(box)
    obs = observation_space(cfg)
    assert obs.shape == (sim.OBS_DIM,)
    assert (obs.low[7], obs.high[7]) == (0.0, 1.0)
    assert action_space(cfg).shape == (1,)
    np.testing.assert_array_equal(action_space(cfg).high, [bound])
    np.testing.assert_array_equal(action_space(cfg).low, [-bound])
    assert state_space(cfg).shape == (1 + 4 * cfg.n_vehicles,)
    joint = joint_observation_space(cfg)
    per = [observation_space(cfg, i) for i in range(1, cfg.n_followers + 1)]
    np.testing.assert_array_equal(joint.low, np.concatenate([p.low for p in per]))
    np.testing.assert_array_equal(joint.high, np.concatenate([p.high for p in per]))
    np.testing.assert_array_equal(joint_action_space(cfg).high, np.full(4, bound))


def test_observation_bounds_are_common_to_every_vehicle() -> None:
    """Finite where the game bounds a field, the same bounds for every vehicle (and
    vehicle=None): time to go in [0, 1], the predecessor's input within the largest
    input bound of any vehicle, the vehicle's constants in [0, inf); no field with
    low == high."""
    cfg = make_config("leader_braking", u_max=7.0, omega=(3.0, 5.0, 8.0, 4.0),
                      tau=(0.5, 0.4, 0.6, 0.7))
    u0 = float(np.max(np.abs(cfg.leader_accel)))
    assert u0 > 0
    np.testing.assert_array_equal(input_bounds(cfg), [u0, 7.0, 7.0, 7.0, 7.0])
    unbounded = [0, 1, 2, 3, 4, 5, 6]
    shared = observation_space(cfg)
    for i in range(1, 5):
        box = observation_space(cfg, i)
        _float32_box(box)
        assert box == shared and box is not shared
        assert np.isinf(box.low[unbounded]).all() and np.isinf(box.high[unbounded]).all()
        assert (box.low[7], box.high[7]) == (0.0, 1.0)
        assert (box.low[8], box.high[8]) == (np.float32(-7.0), np.float32(7.0))
        np.testing.assert_array_equal(box.low[9:], np.zeros(3, np.float32))
        assert np.isposinf(box.high[9:]).all()
        assert (box.low < box.high).all()
    # a leader input bound above u_max bounds every vehicle's predecessor input
    big = make_config("leader_braking", u_max=0.5 * u0)
    assert observation_space(big, 2).high[8] == np.float32(u0)
    for bad in (0, 5, 1.0, True):
        with pytest.raises(ValueError, match=r"vehicle must be in 1..4"):
            observation_space(cfg, bad)  # type: ignore[arg-type]
    # constant-velocity leader: vehicle 1's bound is u_max too, not a degenerate [0, 0]
    assert observation_space(paper_example(), 1).high[8] == np.float32(paper_example().u_max)
    st = state_space(cfg)
    assert (st.low[0], st.high[0]) == (0.0, 1.0)
    assert st.low[1] == st.high[1] == 0.0  # p_0 - p_0
    np.testing.assert_array_equal(st.high[4::4], np.float32(input_bounds(cfg)))
    np.testing.assert_array_equal(st.low[4::4], -np.float32(input_bounds(cfg)))


def test_every_call_builds_a_new_box() -> None:
    cfg = paper_random()
    assert observation_space(cfg, 1) is not observation_space(cfg, 1)
    assert action_space(cfg) is not action_space(cfg)
    assert observation_space(cfg, 1) == observation_space(cfg, 1)


def test_action_map_of_config() -> None:
    m = ActionMap.of(paper_example(action_scale="normalized", u_max=4.0))
    assert (m.bound, m.scale) == (1.0, 4.0)
    assert m.agents == tuple(agent_name(i) for i in range(1, 5))
    m = ActionMap.of(paper_example(u_max=4.0))
    assert (m.bound, m.scale) == (4.0, 1.0)
    with pytest.raises(ValueError, match="bound and scale"):
        ActionMap(0.0)


def test_action_map_clips_scales_and_flags() -> None:
    m = ActionMap(1.0, 4.0)
    a = np.array([[0.5, -3.0, 1.0], [-1.0, 2.0, 0.0]])
    u, clipped = m.inputs(a)
    np.testing.assert_array_equal(u, [[2.0, -4.0, 4.0], [-4.0, 4.0, 0.0]])
    np.testing.assert_array_equal(clipped, [[False, True, False], [False, True, False]])
    np.testing.assert_array_equal(m.actions(u), np.clip(a, -1, 1))



@pytest.mark.parametrize("bound, scale", [(1.0, 4.0), (1.0, 0.3), (2.5, 1.0), (0.1, 1.0),
                                          (1.0, 1.0), (1e-3, 1.0)])
def test_action_map_float32_actions_give_their_float64_casts_inputs(
    bound: float, scale: float
) -> None:
    """Float32 actions (clipped in float32 when the bound is a float32 number, 0.1 and
    1e-3 are not) give, bit for bit, the inputs and flags of their exact float64 casts,
    against the formula u = scale * min(max(a, -bound), bound) in float64; the values
    straddle the bounds by one float32 ulp, and a row to skip may hold NaN."""
    m = ActionMap(bound, scale)
    b32 = np.float32(bound)
    near = [b32, np.nextafter(b32, np.float32(0)), np.nextafter(b32, np.float32(np.inf))]
    rng = np.random.default_rng(0)
    a = np.concatenate([np.array(near + [-x for x in near] + [0.0, -0.0, 3e38, -3e38],
                                 dtype=np.float32),
                        rng.uniform(-2 * bound, 2 * bound, 39).astype(np.float32)])
    a = a.reshape(7, 7)
    a64 = a.astype(np.float64)
    ref = np.minimum(np.maximum(a64, -bound), bound) * scale
    for got, flags in (m.inputs(a), m.inputs(a64)):
        assert got.dtype == np.float64 and got.tobytes() == ref.tobytes()
        np.testing.assert_array_equal(flags, np.abs(a64) > bound)
    a[3, 1] = np.nan
    skip = np.arange(7) == 3
    u32, c32 = m.inputs(a, skip)
    u64, c64 = m.inputs(a.astype(np.float64), skip)
    assert u32.tobytes() == u64.tobytes() and np.array_equal(c32, c64)
    assert np.all(u32[3] == np.where(np.isnan(a[3]), 0.0, ref[3]))

def test_action_map_non_finite() -> None:
    m = ActionMap.of(paper_random())  # normalised, 4 followers
    a = np.zeros((3, 4))
    a[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"vehicle_3 must be finite.*platoon 1"):
        m.inputs(a)
    with pytest.raises(ValueError, match="vehicle_2 must be finite"):
        m.inputs(np.array([[0.0, np.inf, 0.0, 0.0]]))
    # rows about to be reset may hold anything; they come back as 0
    u, clipped = m.inputs(a, skip=np.array([False, True, False]))
    np.testing.assert_array_equal(u, 0.0)
    assert not clipped.any()
    with pytest.raises(ValueError, match="column 0 must be finite"):
        ActionMap(1.0).inputs(np.array([[np.nan]]))


def test_action_map_from_dict() -> None:
    m = ActionMap.of(paper_example())
    acts = {agent_name(i): np.array([float(i)], np.float32) for i in range(1, 5)}
    np.testing.assert_array_equal(m.from_dict(acts), [1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(m.from_dict({**acts, "vehicle_2": 7}), [1, 7, 3, 4])
    with pytest.raises(TypeError, match="dict keyed by agent"):
        m.from_dict([1, 2, 3, 4])  # type: ignore[arg-type]
    missing = dict(acts)
    del missing["vehicle_2"]
    with pytest.raises(KeyError, match=r"missing \['vehicle_2'\], unknown \[\]"):
        m.from_dict(missing)
    with pytest.raises(KeyError, match=r"unknown \['vehicle_9'\]"):
        m.from_dict({**acts, "vehicle_9": 0.0})
    with pytest.raises(ValueError, match=r"vehicle_1 must have shape \(1,\)"):
        m.from_dict({**acts, "vehicle_1": np.zeros(2)})
    with pytest.raises(ValueError, match="vehicle_4 is not numeric"):
        m.from_dict({**acts, "vehicle_4": "fast"})


def test_adapter_config() -> None:
    cfg = adapter_config(None, "paper_random", {})
    assert cfg.action_scale == "normalized" and cfg == paper_random(action_scale="normalized")
    assert adapter_config(None, "paper_random", {"action_scale": "absolute"}).action_scale == (
        "absolute")
    assert adapter_config(paper_example(), "ignored", {"dt": 0.1}) == paper_example(
        dt=0.1, action_scale="normalized")
    with pytest.raises(TypeError, match="PlatoonConfig"):
        adapter_config("paper_example", "x", {})  # type: ignore[arg-type]


# ---------------------------------------------------------------- issue 13, item 8
#: Actions that are not real numbers: refused, never coerced (the imaginary part used to
#: be dropped, True read as 1, None as nan, "0.5" parsed).
NOT_REAL = [
    (np.array([0.5 + 1j]), r"got .*0\.5\+1j\) \(complex128\)"),
    (0.5 + 0j, r"got \(0\.5\+0j\) \(complex\)"),
    (True, r"got True \(bool\)"),
    (np.bool_(False), r"got (np\.)?False_? \(bool_?\)"),  # numpy 1.x: False (bool_)
    (np.array([True]), r"got (np\.)?True_? \(bool_?\)"),
    (None, r"got None \(NoneType\)"),
    ("0.5", r"got '0.5' \(str\)"),
    ([True], r"got (np\.)?True_? \(bool_?\)"),
    (np.array([None], dtype=object), "got None"),
]


@pytest.mark.parametrize("action, message", NOT_REAL)
def test_scalar_refuses_non_real_actions_naming_the_agent(action, message) -> None:  # type: ignore[no-untyped-def]
    m = ActionMap.of(paper_random())
    with pytest.raises(ValueError, match=rf"action of vehicle_3 is not numeric: {message}"):
        m.scalar("vehicle_3", action)
    with pytest.raises(ValueError, match=rf"action of vehicle_3 is not numeric: {message}"):
        m.from_dict({**{agent_name(i): 0.0 for i in range(1, 5)}, "vehicle_3": action})


def test_scalar_shapes_and_accepted_forms() -> None:
    m = ActionMap.of(paper_random())
    for bad in (np.zeros((1, 1)), [[0.5]], np.zeros(0), np.zeros(2), [0.1, 0.2]):
        with pytest.raises(ValueError, match=r"vehicle_1 must have shape \(1,\) or be a scalar"):
            m.scalar("vehicle_1", bad)
    # the documented forms: a real number or a (1,) array of one, any int/float dtype
    for ok, want in ((0.5, 0.5), (3, 3.0), (np.float32(0.25), 0.25), (np.int64(-2), -2.0),
                     (np.array([0.75], np.float16), 0.75), (np.array([2], np.uint8), 2.0),
                     ([0.5], 0.5), (np.array(1.5), 1.5)):
        assert m.scalar("vehicle_1", ok) == want
    # finiteness is the caller's unless asked for
    assert np.isnan(m.scalar("vehicle_1", np.array([np.nan])))
    with pytest.raises(ValueError, match="vehicle_2 must be finite"):
        m.scalar("vehicle_2", np.array([np.inf]), finite=True)


def test_array_refuses_wrong_shapes_and_non_real_entries() -> None:
    m = ActionMap.of(paper_random())  # 4 followers
    zero = np.zeros((2, 4))
    np.testing.assert_array_equal(m.array(zero.astype(np.float32), (2, 4)), zero)
    np.testing.assert_array_equal(m.array(np.zeros((2, 4), int), (2, 4)), zero)
    np.testing.assert_array_equal(m.array([[0.0] * 4] * 2, (2, 4)), zero)
    for bad in (np.zeros((1, 4)), np.zeros((2, 4, 1)), np.zeros(8), [[0.0] * 4, [0.0] * 3]):
        with pytest.raises(ValueError, match=r"actions must (have|be an array of) shape \(2, 4\)"):
            m.array(bad, (2, 4))
    with pytest.raises(ValueError, match=r"shape \(8, 1\) \(one per sub-env\), got \(8,\)"):
        m.array(np.zeros(8), (8, 1), " (one per sub-env)")
    with pytest.raises(ValueError, match=r"vehicle_1 \(platoon 0\) is not numeric.*complex"):
        m.array(zero + 0j, (2, 4))
    with pytest.raises(ValueError, match=r"vehicle_1 \(platoon 0\) is not numeric.*bool"):
        m.array(zero.astype(bool), (2, 4))
    obj = zero.astype(object)
    obj[1, 2] = None
    with pytest.raises(ValueError, match=r"vehicle_3 \(platoon 1\) is not numeric: got None"):
        m.array(obj, (2, 4))
    # a list that numpy would turn into floats is checked entry by entry
    with pytest.raises(ValueError, match=r"vehicle_2 \(platoon 1\) is not numeric: got True"):
        m.array([[0.0] * 4, [0.0, True, 0.0, 0.0]], (2, 4))
    # one platoon: no platoon in the message; (B N, 1) entries run agent by agent
    with pytest.raises(ValueError, match=r"action of vehicle_4 is not numeric: got None"):
        m.array([0.0, 0.0, 0.0, None], (4,))
    flat = np.zeros((8, 1), dtype=object)
    flat[6, 0] = "x"
    with pytest.raises(ValueError, match=r"vehicle_3 \(platoon 1\) is not numeric"):
        m.array(flat, (8, 1))
