"""platoon_env.rl.sb3_policy: the shipped agent (its bundle, its score on held-out seeds
against the exact Nash equilibrium), the joint-policy wrapper's conventions, the
benchmark on the shipped agent."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("baselines")

from platoon_env import PlatoonConfig, make_config  # noqa: E402
from platoon_env.analysis.rollout import rollout, rollout_batch  # noqa: E402
from platoon_env.rl import (  # noqa: E402
    LQLawPolicy,
    TrainConfig,
    evaluate_batched,
    load_policy,
    shipped_model_path,
)
from platoon_env.rl.sb3_policy import read_bundle_meta  # noqa: E402

#: 20 of the benchmark's held-out seeds (docs/rl.md reports all 100)
HELD_OUT = list(range(10_000, 10_020))


def test_shipped_agent_bundle() -> None:
    path = shipped_model_path()
    assert path.exists() and path.stat().st_size < 1_000_000
    meta = read_bundle_meta(path)
    assert meta["command"].startswith("platoon-env train")
    tc = TrainConfig.from_dict(meta["train_config"])
    assert tc.scenario == "paper_random" and tc.residual == "lq_hold"
    # the record rebuilds the same config (fields added since keep their defaults)
    assert PlatoonConfig(**meta["scenario_config"]) == make_config("paper_random")
    assert meta["agent"] == tc.agent_spec().to_dict()
    pol = load_policy()
    assert pol.agent == tc.agent_spec()
    assert "held-out seeds 20000-20019" in meta["selection"]


def test_shipped_agent_is_within_5_percent_of_the_exact_nash() -> None:
    cfg = make_config("paper_random")
    agent = evaluate_batched(load_policy(), cfg, HELD_OUT).pi.mean()
    nash = rollout_batch(cfg, LQLawPolicy(cfg, "lq_v2v").inputs_batch, HELD_OUT).pi.mean()
    law = rollout_batch(cfg, LQLawPolicy(cfg, "lq_hold").inputs_batch, HELD_OUT).pi.mean()
    assert agent <= 1.05 * nash, (agent, nash)
    assert agent < law  # the learned correction improves on the law it starts from


def test_the_dict_and_the_batched_path_agree() -> None:
    cfg = make_config("paper_random")
    pol = load_policy(config=cfg)
    r = rollout(cfg, pol, seed=HELD_OUT[0])
    b = rollout_batch(cfg, functools.partial(pol.inputs_batch, config=cfg), HELD_OUT[:1])
    np.testing.assert_allclose(r.pi, b.pi[0], rtol=1e-4)
    # on the paper example (dt = 0.01, normalised actions) the agent sends the same inputs
    ex = make_config("paper_example")
    ra = rollout(ex, load_policy(config=ex), seed=None)
    rn = rollout(ex.replace(action_scale="normalized"), load_policy(), seed=None)
    np.testing.assert_allclose(ra.u, rn.u, atol=1e-6)
    # a residual agent needs the whole platoon: the per-vehicle entry point refuses
    with pytest.raises(ValueError, match="inputs_batch"):
        pol.inputs(np.zeros((4, 12), dtype=np.float32))


def test_bench_runs_on_the_shipped_agent(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from platoon_env.bench.learning import rl_bench_main as bench_main

    rc = bench_main(["--model", str(shipped_model_path()), "--seeds", "10000:10002",
                     "--out", str(tmp_path), "--throughput-seconds", "0.2", "--no-progress"])
    assert rc == 0
    rep = json.loads((tmp_path / "bench_rl.json").read_text())
    assert rep["evaluation"]["seeds"] == 2
    assert rep["evaluation"]["ratio"] > 0
    assert rep["evaluation"]["J_mean_lq_hold"] > 0
    assert rep["env_throughput"]["raw_vec_env"] > 0
