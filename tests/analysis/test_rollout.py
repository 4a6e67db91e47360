"""rollout_batch (platoon_env.analysis.rollout): the flags it reports -- which vehicles
collided, which inputs were clipped, how many steps each episode ran -- are those of
one :func:`rollout` per seed, on episodes that differ (random initial states, a moving
leader, a tight input bound, some episodes ending on a collision)."""

from __future__ import annotations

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
