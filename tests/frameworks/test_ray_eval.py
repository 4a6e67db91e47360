"""Distributed evaluation (platoon_env.frameworks.ray_eval, ``platoon-env evaluate --ray``): the
table is the local one, row for row and episode for episode, error rows included.

Needs ray: runs in the ray step (``bash .ci/ray.sh``), the main suite skips it."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("ray")

from platoon_env.analysis.evaluation import EvaluationTable  # noqa: E402
from platoon_env.cli.evaluate import evaluate_main  # noqa: E402
from platoon_env.cli.main import main as cli_main  # noqa: E402
from platoon_env.frameworks.ray_eval import RayTimeoutError, evaluate_ray  # noqa: E402
from platoon_env.zoo import evaluate  # noqa: E402
from tests.frameworks.conftest import stop_namespace_processes  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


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


def _netns(name: str) -> bool:
    if shutil.which("ip") is None or os.geteuid() != 0:
        return False
    return subprocess.run(["ip", "netns", "add", name], capture_output=True).returncode == 0


def test_cluster_address_timeout_on_loopback(tmp_path: Path) -> None:
    """``evaluate --ray ADDRESS`` with nothing listening there ends after
    ``--ray-timeout`` with one line naming the address and the timeout, status 1 (Ray
    alone retries the connection for minutes); with a head node there, the same command
    connects (the deadline runs the connect off the main thread) and writes its table.
    In a loopback-only network namespace: Ray rewrites 127.0.0.1 to the host's own
    address, where a port might answer."""
    ns = f"platoon-raytmo-{uuid.uuid4().hex[:8]}"
    if not _netns(ns):
        pytest.skip("needs root and 'ip netns' (a namespace whose only address is "
                    "127.0.0.1, so that nothing listens at 127.0.0.1:1)")
    bindir = Path(sys.executable).parent
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "OPENBLAS_NUM_THREADS": "1"}
    env.pop("PLATOON_ENV_TRACEBACK", None)

    def run(*cmd: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(["ip", "netns", "exec", ns, *cmd], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=120)

    def evaluate_at(address: str, out: Path) -> subprocess.CompletedProcess[str]:
        return run(sys.executable, "-m", "platoon_env.cli.main", "evaluate", "--ray",
                   address, "--ray-timeout", "4", "--policies", "zero", "--seeds", "1",
                   "--no-nashconv", "--out", str(out))

    try:
        up = run("ip", "link", "set", "lo", "up")
        assert up.returncode == 0, up.stderr
        t0 = time.perf_counter()
        lost = evaluate_at("127.0.0.1:1", tmp_path / "lost")
        wall = time.perf_counter() - t0
        lines = [ln for ln in lost.stderr.splitlines() if "platoon-env evaluate: error:" in ln]
        assert lost.returncode == 1, lost.stdout + lost.stderr
        assert lines == ["platoon-env evaluate: error: RayTimeoutError: no Ray cluster "
                         "answered at 127.0.0.1:1 within 4 s (a longer wait: --ray-timeout "
                         "/ timeout_s)"], lost.stderr
        assert "Traceback" not in lost.stderr
        # the interpreter's start and ray's import come on top of the 4 s wait
        assert 4.0 <= wall < 4.0 + 30, wall
        assert not (tmp_path / "lost").exists()

        port = "6392"
        head = run(str(bindir / "ray"), "start", "--head", "--node-ip-address=127.0.0.1",
                   f"--port={port}", "--num-cpus=1", "--include-dashboard=false",
                   "--disable-usage-stats")
        assert head.returncode == 0, head.stdout + head.stderr
        ok = evaluate_at(f"127.0.0.1:{port}", tmp_path / "ok")
        assert ok.returncode == 0, ok.stdout[-2000:] + ok.stderr[-2000:]
        assert (tmp_path / "ok" / "evaluation.json").is_file()
        assert "SIGTERM handler" not in ok.stderr
    finally:
        stop_namespace_processes(ns)


def test_timeouts_are_checked() -> None:
    with pytest.raises(ValueError, match="task_timeout_s"):
        evaluate_ray(["zero"], seeds=[0], task_timeout_s=0)
    with pytest.raises(ValueError, match="timeout_s"):
        evaluate_ray(["zero"], seeds=[0], timeout_s=-1.0)
    for bad in ("abc", "0", "-3", "inf", "nan"):
        with pytest.raises(SystemExit) as exc:
            cli_main(["evaluate", "--ray", "127.0.0.1:1", "--ray-timeout", bad])
        assert exc.value.code == 2


def test_task_wait_is_bounded(local_ray: Any) -> None:
    """A task that does not finish within ``task_timeout_s`` ends the wait with
    :class:`RayTimeoutError` (a lost node or a hung worker), not a hang."""

    class Slow:
        name = "slow"

        def reset(self, env: Any) -> None:
            time.sleep(10)

        def act(self, obs: Any) -> Any:
            return {a: 0.0 * o[3:4] for a, o in obs.items()}

    t0 = time.perf_counter()
    with pytest.raises(RayTimeoutError, match=r"no Ray task finished within 1 s \(1 of 1"):
        evaluate_ray([Slow()], ["paper_random"], [0], nashconv=False, task_timeout_s=1.0)
    assert time.perf_counter() - t0 < 20
