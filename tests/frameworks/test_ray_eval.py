"""Distributed evaluation (platoon_env.frameworks.ray_eval, ``platoon-env evaluate --ray``): the
table is the local one, row for row and episode for episode, error rows included.

Needs ray: runs in the ray step (``bash .ci/ray.sh``), the main suite skips it."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("ray")

from platoon_env.analysis.evaluation import EvaluationTable  # noqa: E402
from platoon_env.cli.evaluate import evaluate_main  # noqa: E402
from platoon_env.frameworks.ray_eval import evaluate_ray  # noqa: E402
from platoon_env.zoo import evaluate  # noqa: E402


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def assert_same_table(local: EvaluationTable, dist: EvaluationTable) -> None:
    assert len(local.rows) == len(dist.rows)
    for r1, r2 in zip(local.rows, dist.rows, strict=True):
        k1 = [k for k in r1 if k != "eval_time_s"]
        assert k1 == [k for k in r2 if k != "eval_time_s"]  # same columns, same order
        bad = {k: (r1[k], r2[k]) for k in k1 if not _same(r1[k], r2[k])}
        assert not bad, (r1["policy"], r1["scenario"], bad)
    assert local.episodes == dist.episodes
    assert local.meta["seeds"] == dist.meta["seeds"]
    assert local.meta["scenarios"] == dist.meta["scenarios"]


def policies() -> list[Any]:
    class Sometimes:
        """Raises on the seeds whose first gap is below 4.85 m (seed 1 of 0-2)."""

        name = "sometimes"

        def reset(self, env: Any) -> None:
            x = env.sim_state.x[0]
            if x[0, 0] - x[1, 0] < 4.85:
                raise ValueError("gap too small for this policy")

        def act(self, obs: Any) -> Any:
            return {a: -0.1 * o[3:4] for a, o in obs.items()}

    def never(config: Any) -> Any:
        raise RuntimeError("cannot be made")

    return ["zero", "linear", "nash_discrete", Sometimes(), ("broken", never)]


def test_same_table_as_local(local_ray: Any) -> None:
    scenarios = ["paper_random", "paper_example"]  # paper_example: one seed (None)
    local = evaluate(policies(), scenarios, [0, 1, 2])
    stats: dict[str, Any] = {}
    dist = evaluate_ray(policies(), scenarios, [0, 1, 2], stats=stats)
    assert_same_table(local, dist)
    errors = {(r["policy"], r["scenario"]): r for r in dist.errors}
    assert errors[("sometimes", "paper_random")]["error_seed"] == 1
    assert errors[("sometimes", "paper_random")]["seeds"] == 1
    assert errors[("broken", "paper_random")]["error_stage"] == "construction"
    # 5 policies x (3 seeds + 1) tasks, on this Ray's 2 CPUs
    assert stats["tasks"] == 20 and stats["cpus"] == 2.0 and stats["task_s_sum"] > 0


def test_rollouts_for_plots_match(local_ray: Any) -> None:
    lr: dict[tuple[str, str], list[Any]] = {}
    dr: dict[tuple[str, str], list[Any]] = {}
    evaluate(["linear"], ["paper_random"], [0, 1], nashconv=False, rollouts=lr)
    evaluate_ray(["linear"], ["paper_random"], [0, 1], nashconv=False, rollouts=dr)
    assert lr.keys() == dr.keys()
    for a, b in zip(lr[("linear", "paper_random")], dr[("linear", "paper_random")],
                    strict=True):
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.pi, b.pi)


def test_cli_ray_flag_writes_the_same_table(local_ray: Any, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--policies", "zero", "nash_discrete", "--seeds", "3"]
    assert evaluate_main([*args, "--out", str(tmp_path / "local")]) == 0
    assert evaluate_main([*args, "--ray", "--out", str(tmp_path / "ray")]) == 0
    capsys.readouterr()
    a = json.loads((tmp_path / "local" / "evaluation.json").read_text())
    b = json.loads((tmp_path / "ray" / "evaluation.json").read_text())
    for r in a["rows"] + b["rows"]:
        r.pop("eval_time_s")
    assert a["rows"] == b["rows"] and a["episodes"] == b["episodes"]
    assert (tmp_path / "local" / "evaluation.md").read_text() == \
        (tmp_path / "ray" / "evaluation.md").read_text()
