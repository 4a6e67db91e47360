"""NashConv on episodes the caller already has (``nash_conv(..., rollouts=)``, which the
evaluation passes on) gives the numbers of rolling the policy out again."""

from __future__ import annotations

import numpy as np
import pytest

from baselines import make_baseline
from platoon_env import paper_random
from platoon_env.analysis import evaluation as ev
from platoon_env.analysis.nashconv import game_config, nash_conv
from platoon_env.analysis.rollout import rollout


@pytest.mark.parametrize("label", ["linear", "nash_discrete"])
def test_reused_rollouts_give_the_same_nash_conv(label: str) -> None:
    cfg = paper_random()
    seeds = [3, 0, 7]
    ref = nash_conv(cfg, make_baseline(label, cfg), seeds=seeds)
    policy = make_baseline(label, cfg)
    rolls = [rollout(cfg, policy, s) for s in seeds]
    got = nash_conv(cfg, policy, seeds=seeds, rollouts=rolls)
    np.testing.assert_array_equal(got.pi_policy, ref.pi_policy)
    np.testing.assert_array_equal(got.pi_br, ref.pi_br)
    np.testing.assert_array_equal(got.br_max_abs_u, ref.br_max_abs_u)
    assert got.method == ref.method and got.seeds == ref.seeds


def test_rollouts_that_are_not_the_games_are_refused() -> None:
    cfg = paper_random()
    policy = make_baseline("linear", cfg)
    rolls = [rollout(cfg, policy, s) for s in (0, 1)]
    with pytest.raises(ValueError, match="2 episodes for 3 seeds"):
        nash_conv(cfg, policy, seeds=[0, 1, 2], rollouts=rolls)
    with pytest.raises(ValueError, match="seed 1 where seed 2"):
        nash_conv(cfg, policy, seeds=[0, 2], rollouts=rolls)
    other = cfg.replace(collision_penalty=5.0)
    assert game_config(other) != other
    pen = [rollout(other, policy, s) for s in (0, 1)]
    with pytest.raises(ValueError, match="not of the game's config"):
        nash_conv(cfg, policy, seeds=[0, 1], rollouts=pen)


def test_evaluation_nash_conv_is_that_of_fresh_rollouts() -> None:
    """The table's NashConv (episodes reused) equals nash_conv's own, also on a config
    that is not its own game config (a collision penalty: episodes rolled out again)."""
    for cfg in (paper_random(), paper_random().replace(collision_penalty=5.0)):
        table = ev.evaluate([lambda c: make_baseline("linear", c)], [cfg], seeds=[0, 1])
        ref = nash_conv(cfg, make_baseline("linear", cfg), seeds=[0, 1])
        assert table.rows[0]["nash_conv"] == ref.mean
        for i in range(cfg.n_followers):
            assert table.rows[0][f"nash_conv_{i + 1}"] == float(ref.gains[:, i].mean())
