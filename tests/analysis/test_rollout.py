"""rollout_batch (platoon_env.analysis.rollout): the flags it reports -- which vehicles
collided, which inputs were clipped, how many steps each episode ran -- are those of
one :func:`rollout` per seed, on episodes that differ (random initial states, a moving
leader, a tight input bound, some episodes ending on a collision)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from platoon_env import make_config
from platoon_env.analysis.rollout import rollout, rollout_batch
from platoon_env.core.config import PlatoonConfig

SEEDS = [4, 0, 7, 2, 9, 1]
GAINS = (1.5, 2.5)  # on the gap error and the relative velocity: clips at u_max = 2


def _inputs(obs: np.ndarray) -> np.ndarray:
    """(..., N, 12) observations -> (..., N) inputs [m/s^2] of a PD law on y_p, y_v."""
    return GAINS[0] * obs[..., 0].astype(np.float64) + GAINS[1] * obs[..., 1]


class PD:
    """The same law as a Policy of the dict API."""

    name = "pd"

    def reset(self, env: Any) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: np.array([_inputs(o)], dtype=np.float32) for a, o in obs.items()}


def _config(name: str, terminate: bool) -> PlatoonConfig:
    return make_config(name, dt=0.2, init_noise=(1.5, 1.0, 0.5), u_max=2.0,
                       terminate_on_collision=terminate)


@pytest.mark.parametrize("name", ["leader_braking", "stop_and_go"])
@pytest.mark.parametrize("terminate", [False, True])
def test_batch_flags_are_the_per_episode_flags(name: str, terminate: bool) -> None:
    cfg = _config(name, terminate)
    batch = rollout_batch(cfg, _inputs, SEEDS)
    K = cfg.n_steps
    assert batch.seeds.tolist() == SEEDS
    for b, s in enumerate(SEEDS):
        r = rollout(cfg, PD(), seed=s)
        k = r.u.shape[0]  # the steps this episode ran
        assert batch.steps[b] == k, (s, batch.steps[b], k)
        np.testing.assert_array_equal(batch.collided[b], r.collided)
        np.testing.assert_array_equal(batch.clipped[b, :k], r.clipped)
        assert not batch.clipped[b, k:].any()  # no input after the end
        np.testing.assert_allclose(batch.min_gap[b], r.min_gap, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(batch.pi[b], r.pi, rtol=1e-4)
        # the flags from the states and inputs themselves
        gaps = r.x[:, :-1, 0] - r.x[:, 1:, 0]
        np.testing.assert_array_equal(r.collided,
                                      (gaps < np.atleast_1d(cfg.safe_distance)).any(axis=0))
        frozen = np.broadcast_to(batch.x[b, k], batch.x[b, k:].shape)
        np.testing.assert_array_equal(batch.x[b, k:], frozen)  # the state after the end
        assert not batch.u[b, k:].any()
    # the seeds' flags differ: the test would see a flag of the wrong episode
    assert 0 < batch.clipped.sum() < batch.clipped.size
    per_seed = {(tuple(c), int(n)) for c, n in zip(batch.collided.tolist(),
                                                   batch.clipped.sum(axis=(1, 2)), strict=True)}
    assert len(per_seed) > 1
    if terminate:
        assert (batch.steps < K).any() and (batch.steps[batch.collided.any(axis=1)] < K).all()
    else:
        assert (batch.steps == K).all()


# ------------------------------------------------ written against the mutation survivors
def _pd() -> Any:
    """A PD policy, typed for rollout (PD's act takes the dict itself)."""
    return PD()


def test_function_policy_policy_of_and_policy_name() -> None:
    """FunctionPolicy wraps a callable (and refuses anything else, naming its type);
    policy_of passes a policy through, calls a factory with the config and refuses a
    name; policy_name falls back to the default where there is no (or an empty) name."""
    from platoon_env.analysis.rollout import FunctionPolicy, policy_name, policy_of

    seen: list[Any] = []

    def act(obs: Any) -> Any:
        seen.append(obs)
        return {"x": 1}

    fp = FunctionPolicy(act, "still")
    assert fp.name == "still" and FunctionPolicy(act).name == "function"
    obs: Any = {"follower_0": np.zeros(3)}
    assert fp.act(obs) == {"x": 1} and seen == [obs]
    assert fp.reset(None) is None  # type: ignore[func-returns-value,arg-type]
    with pytest.raises(TypeError, match="act must be callable, got int"):
        FunctionPolicy(3)  # type: ignore[arg-type]

    cfg = make_config("paper_example")
    assert policy_of(fp, cfg) is fp
    made: list[Any] = []

    def factory(c: Any) -> Any:
        made.append(c)
        return fp

    assert policy_of(factory, cfg) is fp and made == [cfg]

    class ActOnly:
        def act(self, obs: Any) -> Any:
            return {}

    for bad in ("zero", ActOnly()):
        with pytest.raises(TypeError, match="is neither a policy .* nor a factory"):
            policy_of(bad, cfg, what="spec")
    with pytest.raises(TypeError, match="^spec = 'zero' is neither"):
        policy_of("zero", cfg, what="spec")

    assert policy_name(fp) == "still" and policy_name(object(), "dflt") == "dflt"
    assert policy_name(FunctionPolicy(act, ""), "dflt") == "dflt"


def test_rollout_records_its_episode() -> None:
    """What rollout returns besides the flags: the explicit start it was given, the
    sample times, the seed and label, the wall time it took, bool clip flags and the PI
    components, which sum to J_i and are the env's own."""
    from platoon_env.envs.parallel import PlatoonParallelEnv

    cfg = _config("leader_braking", False)
    x0 = np.array(cfg.initial_state, dtype=float)
    x0[1:, 0] -= np.arange(1, cfg.n_followers + 1)  # each follower 1 m further back per rank
    r = rollout(cfg, _pd(), initial_state=x0)
    np.testing.assert_array_equal(r.x[0], x0)
    assert r.seed is None and r.policy == "pd"

    t_before = time.perf_counter()
    r = rollout(cfg, _pd(), seed=7, name="label")
    elapsed = time.perf_counter() - t_before
    assert r.seed == 7 and r.policy == "label"
    assert 0.0 < r.wall_time <= elapsed
    assert r.t.dtype == np.float64 and r.t.shape == (cfg.n_steps + 1,)
    np.testing.assert_array_equal(r.t, cfg.dt * np.arange(cfg.n_steps + 1))
    assert r.clipped.dtype == np.bool_ and r.collided.dtype == np.bool_
    assert r.clipped.any() and not r.clipped.all()

    env = PlatoonParallelEnv(cfg)  # the same episode, by hand
    obs, _ = env.reset(seed=7)
    while env.agents:
        obs, *_ = env.step(_pd().act(obs))
    assert sorted(r.components) == ["collision_cost", "effort", "penalty", "terminal"]
    for key, c in r.components.items():
        assert c.shape == (cfg.n_followers,) and c.dtype == np.float64, key
        np.testing.assert_array_equal(c, getattr(env.sim_state, key)[0], err_msg=key)
    np.testing.assert_allclose(sum(r.components.values()), r.pi, rtol=1e-12)
    assert (r.components["effort"] > 0).all() and (r.components["terminal"] > 0).all()


@pytest.mark.parametrize("terminate", [False, True])
def test_batch_arrays_are_the_per_episode_arrays(terminate: bool) -> None:
    """The states, inputs and PI components of rollout_batch are one rollout's per seed
    (to the float32 rounding of the dict API's actions), with the array shapes and
    dtypes BatchRollout documents."""
    cfg = _config("stop_and_go", terminate)
    batch = rollout_batch(cfg, _inputs, SEEDS)
    S, K, n = len(SEEDS), cfg.n_steps, cfg.n_followers
    assert batch.config is cfg
    assert batch.x.shape == (S, K + 1, n + 1, 3) and batch.u.shape == (S, K, n + 1)
    assert batch.clipped.shape == (S, K, n) and batch.clipped.dtype == np.bool_
    assert batch.steps.dtype == np.int64 and batch.seeds.dtype == np.int64
    assert sorted(batch.components) == ["collision_cost", "effort", "penalty", "terminal"]
    for b, s in enumerate(SEEDS):
        r = rollout(cfg, _pd(), seed=s)
        k = r.u.shape[0]
        np.testing.assert_array_equal(batch.x[b, 0], r.x[0])  # the same start, bit for bit
        np.testing.assert_allclose(batch.x[b, :k + 1], r.x, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(batch.u[b, :k, 0], r.u[:, 0])  # the given leader
        np.testing.assert_allclose(batch.u[b, :k], r.u, rtol=1e-5, atol=1e-6)
        for key, c in batch.components.items():
            assert c.shape == (S, n), key
            np.testing.assert_allclose(c[b], r.components[key], rtol=1e-4, atol=1e-8,
                                       err_msg=key)
    if terminate:
        assert (batch.steps < K).all()  # every episode ended early: the all-ended exit


def test_batch_clips_to_u_max_exactly() -> None:
    """Inputs are clipped in float64 to u_max whatever dtype the law returns (float32
    here, u_max = 0.3 not a float32), and an input of exactly +-u_max is not clipped."""
    cfg = make_config("leader_braking", dt=0.5, u_max=0.3)

    def too_large(obs: np.ndarray) -> np.ndarray:
        return np.full(obs.shape[:-1], 1.0, dtype=np.float32)

    batch = rollout_batch(cfg, too_large, [0, 1])
    assert batch.clipped.all()
    np.testing.assert_array_equal(batch.u[..., 1:], 0.3)

    def at_the_bound(obs: np.ndarray) -> np.ndarray:
        sign = np.where(np.arange(obs.shape[-2]) % 2 == 0, 1.0, -1.0)
        return np.broadcast_to(0.3 * sign, obs.shape[:-1])

    batch = rollout_batch(cfg, at_the_bound, [0, 1])
    assert not batch.clipped.any()
    np.testing.assert_array_equal(np.abs(batch.u[..., 1:]), 0.3)


def test_batch_steps_of_an_episode_ending_on_the_last_but_one_step() -> None:
    """An episode that collides on step K - 1 ran K - 1 steps, one that collides on the
    last step K (as the time limit ends it); each the same as one rollout."""
    long = _config("leader_braking", True)
    K = 4  # seed 4 collides on step 3 of leader_braking (the flags test's episodes)
    cfg = long.replace(horizon=K * long.dt, leader_accel=np.asarray(long.leader_accel)[:K])
    batch = rollout_batch(cfg, _inputs, SEEDS)
    assert K - 1 in batch.steps.tolist() and cfg.n_steps == K
    for b, s in enumerate(SEEDS):
        assert batch.steps[b] == rollout(cfg, _pd(), seed=s).u.shape[0], s


def test_a_policy_class_is_a_factory_not_a_policy() -> None:
    """A class with ``reset``/``act`` (e.g. ``rl.laws.LQLawPolicy``) passed where a policy
    or a factory goes is called with the config, in rollout, evaluate and the zoo."""
    from platoon_env.analysis.evaluation import evaluate
    from platoon_env.analysis.rollout import is_policy, policy_of
    from platoon_env.rl.laws import LQLawPolicy
    from platoon_env.zoo import as_factory, make_policy

    cfg = make_config("paper_random")
    assert not is_policy(LQLawPolicy) and is_policy(LQLawPolicy(cfg))
    assert isinstance(policy_of(LQLawPolicy, cfg), LQLawPolicy)
    assert isinstance(make_policy(LQLawPolicy, cfg), LQLawPolicy)
    assert as_factory(LQLawPolicy) is LQLawPolicy
    row = evaluate([("lq_hold", LQLawPolicy)], [cfg], [10_000], nashconv=False).rows[0]
    assert "error_type" not in row or not row["error_type"]
    want = rollout(cfg, LQLawPolicy(cfg), 10_000).pi
    assert row["J_sum"] == pytest.approx(float(want.sum()), rel=1e-12)
