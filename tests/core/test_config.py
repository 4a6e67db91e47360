"""PlatoonConfig validation: every invalid field raises a ValueError naming it."""

import json

import numpy as np
import pytest

from platoon_env.core.config import PlatoonConfig
from platoon_env.core.scenarios import PAPER_INITIAL_STATE, make_config, paper_example, paper_random


def test_paper_example_has_every_number_of_section_v() -> None:
    c = paper_example()
    assert c.n_followers == 4
    assert c.tau == (0.5,) * 4 and c.leader_tau == 0.5
    assert c.spacing == (2.0,) * 4 and c.safe_distance == (1.0,) * 4
    assert c.omega == (6.0, 3.0, 8.0, 5.0)
    assert c.mu == (12.0, 10.0, 1.0, 5.0)
    assert c.horizon == 10.0
    np.testing.assert_array_equal(c.x0, np.array(PAPER_INITIAL_STATE))
    assert c.n_steps == 1000
    assert c.effort == "absolute" and c.collision_avoidance == "off"


def test_broadcast_and_round_trip() -> None:
    c = PlatoonConfig(n_followers=3, tau=0.4, omega=[1, 2, 3])
    assert c.tau == (0.4, 0.4, 0.4) and c.omega == (1.0, 2.0, 3.0)
    d = json.loads(json.dumps(c.to_dict()))
    assert PlatoonConfig(**d) == c
    assert hash(c) == hash(PlatoonConfig(**d))
    with pytest.raises(AttributeError):
        c.n_followers = 2  # type: ignore[misc]


def test_presets() -> None:
    assert make_config("paper_random").random_init
    assert paper_random().dt == 0.1
    with pytest.raises(ValueError, match="unknown scenario"):
        make_config("nope")


BAD = [
    ({"n_followers": 0}, "n_followers"),
    ({"n_followers": 2.5}, "n_followers"),
    ({"tau": 0.0}, r"tau\[0\]"),
    ({"tau": [0.5, 0.5, -1.0, 0.5]}, r"tau\[2\] \(vehicle 3\)"),
    ({"tau": [0.5, 0.5]}, "tau must be a scalar or a sequence of length"),
    ({"leader_tau": 0.0}, "leader_tau"),
    ({"omega": 0.0}, r"omega\[0\]"),
    ({"omega": [1, 2, float("nan"), 4]}, r"omega\[2\].*finite"),
    ({"mu": -1.0}, r"mu\[0\]"),
    ({"epsilon": 0.0}, "epsilon"),
    ({"epsilon": float("nan")}, "epsilon must be finite"),
    ({"horizon": -1.0}, "horizon"),
    ({"dt": 0.3}, "dt must divide horizon"),
    ({"dt": float("inf")}, "dt must be finite"),
    ({"u_max": 0.0}, "u_max"),
    ({"spacing": 0.0}, r"spacing\[0\]"),
    ({"safe_distance": 2.0}, r"safe_distance\[0\].*< spacing"),
    ({"safe_distance": -0.1}, r"safe_distance\[0\]"),
    ({"effort": "quadratic"}, "effort must be one of"),
    ({"collision_avoidance": "on"}, "collision_avoidance must be one of"),
    ({"reward_mode": "dense"}, "reward_mode must be one of"),
    ({"action_scale": "unit"}, "action_scale must be one of"),
    ({"terminate_on_collision": "yes"}, "terminate_on_collision"),
    ({"init_noise": (1.0, -1.0, 0.0)}, "init_noise"),
    ({"init_noise": (1.0, 0.0)}, "init_noise"),
    ({"leader_accel": [0.0] * 10}, "leader_accel must have one entry per env step"),
    ({"collision_penalty": -1.0}, "collision_penalty"),
    ({"initial_state": np.zeros((4, 3))}, r"initial_state must have shape \(n_followers \+ 1, 3\)"),
    (
        {"initial_state": [[0, 2, 0], [-3, 2, 0], [-2, 2, 0], [-9, 2, 0], [-12, 2, 0]]},
        r"strictly ordered.*p_1 > p_2",
    ),
    (
        {"initial_state": [[0, 2, 0], [-3, 2, 0], [-6, np.nan, 0], [-9, 2, 0], [-12, 2, 0]]},
        r"initial_state\[2\].*finite",
    ),
    # no silent coercion (reliability issue, item 8)
    ({"omega": "5"}, r"omega must be a real number.*'5' \(str\)"),
    ({"omega": [6, 3, "8", 5]}, r"omega\[2\] \(vehicle 3\) must be a real number"),
    ({"tau": True}, r"tau must be a real number.*\(bool\)"),
    ({"tau": 0.5 + 0.1j}, r"tau must be a real number.*complex"),
    ({"dt": "0.1"}, r"dt must be a real number"),
    ({"horizon": None}, r"horizon must be a real number, got None"),
    ({"epsilon": np.bool_(True)}, r"epsilon must be a real number"),
    ({"mu": None}, r"mu must be a real number or a sequence"),
    ({"leader_accel": ["0"] * 1000}, r"leader_accel must hold real numbers"),
    ({"init_noise": (1.0, 1j, 0.0)}, r"init_noise must hold real numbers"),
    ({"initial_state": [["a", 2, 0]] * 5}, r"initial_state must hold real numbers"),
    ({"name": 3}, r"name must be a str"),
    # the right field is blamed (item 8): spacing, not initial_state
    ({"spacing": 1e308, "initial_state": None}, r"spacing is too large"),
    # physical limits (item 4): unresolvable lags, too many steps
    ({"tau": 1e-60}, r"tau\[0\] \(vehicle 1\) = 1e-60 s is below the limit"),
    ({"leader_tau": 1e-12}, r"leader_tau = 1e-12 s is below the limit"),
    ({"dt": 1e-9}, r"exceeds MAX_STEPS"),
    # an explicit start inside the safe distance names the pair
    (
        {"initial_state": [[0, 2, 0], [-3, 2, 0], [-3.5, 2, 0], [-9, 2, 0], [-12, 2, 0]]},
        r"vehicles 1 and 2 start inside the safe distance \(gap p_1 - p_2 = 0.5",
    ),
]


@pytest.mark.parametrize(("change", "match"), BAD)
def test_invalid_fields_raise_naming_the_field(change: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        paper_example(**change)


def test_leader_accel_length_and_values() -> None:
    c = paper_example(dt=0.1, leader_accel=[0.0] * 100)
    assert len(c.leader_accel) == 100  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"leader_accel\[3\] must be finite"):
        paper_example(dt=0.1, leader_accel=[0.0] * 3 + [np.inf] + [0.0] * 96)


def test_tiny_lag_was_silent_nan_and_is_now_refused() -> None:
    """paper_random(tau=1e-60) used to give NaN observations from the first step."""
    with pytest.raises(ValueError, match=r"tau\[0\]"):
        paper_random(tau=1e-60)
    # the smallest accepted lag still gives finite observations
    from platoon_env import PlatoonParallelEnv
    from platoon_env.core.config import MIN_TAU_OVER_DT

    env = PlatoonParallelEnv(paper_random(tau=MIN_TAU_OVER_DT * 0.1, leader_tau=1e-6))
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step({a: np.ones(1, dtype=np.float32) for a in env.agents})
    assert all(np.all(np.isfinite(o)) for o in obs.values())


@pytest.mark.parametrize("name", ["paper_example", "paper_random", "closing_in",
                                  "leader_braking", "heterogeneous_lags"])
@pytest.mark.parametrize("n", [1, 2, 6, 9])
def test_presets_resize_with_n_followers(name: str, n: int) -> None:
    """A preset's per-follower fields follow n_followers: follower i takes the values of
    the preset's follower ((i - 1) mod 4) + 1, its initial gap, speed and acceleration."""
    base = make_config(name)
    cfg = make_config(name, n_followers=n)
    assert cfg.n_followers == n
    for f in ("tau", "spacing", "safe_distance", "omega", "mu"):
        want = tuple(getattr(base, f)[(i - 1) % 4] for i in range(1, n + 1))
        assert getattr(cfg, f) == want, f
    gaps0 = base.x0[:-1, 0] - base.x0[1:, 0]
    gaps = cfg.x0[:-1, 0] - cfg.x0[1:, 0]
    np.testing.assert_allclose(gaps, [gaps0[(i - 1) % 4] for i in range(1, n + 1)])
    np.testing.assert_array_equal(cfg.x0[0], base.x0[0])
    want_va = [base.x0[1 + (i - 1) % 4, 1:] for i in range(1, n + 1)]
    np.testing.assert_array_equal(cfg.x0[1:, 1:], want_va)


def test_gym_id_resizes_with_n_followers() -> None:
    """gym.make("platoon_env:Platoon-v0", n_followers=2) used to fail on omega's length."""
    import gymnasium as gym

    e = gym.make("platoon_env:Platoon-v0", n_followers=2)
    obs, _ = e.reset(seed=0)
    assert obs.shape == (2 * 12,)
    e.close()


def test_explicit_per_follower_override_wins_over_resizing() -> None:
    cfg = paper_example(n_followers=2, omega=(1.0, 2.0))
    assert cfg.omega == (1.0, 2.0) and cfg.mu == (12.0, 10.0)
