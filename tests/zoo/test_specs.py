"""Policy specs: baseline names, model paths, the shipped agent, factories, objects."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import make_config
from platoon_env.analysis.rollout import FunctionPolicy
from platoon_env.zoo.specs import (
    SHIPPED_POLICY,
    default_policies,
    make_policy,
    spec_label,
)

pytest.importorskip("baselines")
from platoon_env.baselines import available_baselines  # noqa: E402


def test_make_policy_errors() -> None:
    cfg = make_config("paper_random")
    with pytest.raises(ValueError, match="unknown baseline"):
        make_policy("no_such_controller", cfg)
    with pytest.raises(TypeError):
        make_policy(42, cfg)
    with pytest.raises(FileNotFoundError):
        make_policy("/nonexistent/model.zip", cfg)


def test_make_policy_from_every_kind_of_spec() -> None:
    cfg = make_config("paper_random")
    assert type(make_policy("zero", cfg)).__name__ == "ZeroInput"
    fp = FunctionPolicy(lambda obs: {a: np.zeros(1) for a in obs}, "still")
    assert make_policy(fp, cfg) is fp
    assert make_policy(lambda c: fp, cfg) is fp


def test_spec_labels() -> None:
    assert spec_label("nash_discrete") == "nash_discrete"
    assert spec_label("runs/ppo/model.zip") == "ppo"
    assert spec_label("runs/ppo/best.zip") == "best"
    assert spec_label(FunctionPolicy(lambda obs: {}, "still")) == "still"

    def my_factory(config):  # type: ignore[no-untyped-def]
        return None

    assert spec_label(my_factory) == "my_factory"


def test_default_policies_are_the_registry() -> None:
    names = default_policies(include_rl=False)
    assert names == available_baselines(closed_loop=False)
    assert set(default_policies(include_closed_loop=True, include_rl=False)) == set(
        available_baselines())
    assert SHIPPED_POLICY not in names


@pytest.mark.parametrize("scenario", ["paper_random", "leader_braking", "stop_and_go"])
def test_the_shipped_generalist_is_near_nash_on_held_out_seeds(scenario: str) -> None:
    """The generalist agent (numpy, V2V observation) against nash_discrete in the numpy
    env: within 5 % of its mean per-vehicle PI (docs/rl.md, "The generalist agent")."""
    from platoon_env.analysis.rollout import rollout, rollout_batch
    from platoon_env.zoo.specs import GENERALIST_POLICY, make_policy, shipped_path

    assert shipped_path(GENERALIST_POLICY).is_file()
    cfg = make_config(scenario)
    agent = make_policy(GENERALIST_POLICY, cfg)
    assert agent.agent.observation == "v2v" and agent.agent.residual == "lq_hold"
    seeds = list(range(10_000, 10_008))  # one start repeated where the start is fixed
    J = rollout_batch(cfg, lambda o: agent.inputs_batch(o, config=cfg), seeds).pi.mean()
    nash = make_policy("nash_discrete", cfg)
    J_nash = np.mean([rollout(cfg, nash, s).pi.mean() for s in seeds])
    assert J <= 1.05 * J_nash
