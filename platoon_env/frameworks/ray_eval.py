"""Distributed evaluation: every (policy, scenario, seed) rollout and its NashConv as
one Ray task, on a local Ray or a cluster (``platoon-env evaluate --ray [ADDRESS]``).

:func:`evaluate_ray` returns the table :func:`platoon_env.analysis.evaluation.evaluate` would
produce, row for row and episode for episode (only ``eval_time_s`` and the ``meta``
timestamps differ): each task runs that very function on one seed (its one-seed table
holds the episode's metrics and that seed's NashConv), and the driver combines the
seeds the way ``evaluate`` does -- means over seeds, the minimum of ``min_gap``, the
standard deviation of ``J_sum``, NashConv and its per-vehicle gains as means over the
seeds' values, the first failing seed (in seed order) for an error row. The work is
embarrassingly parallel: no task waits for another.

Needs ``ray`` (the ``rllib`` extra's virtual environment has it; ``pip install ray``
is enough for this module). On a cluster, every node needs this package and its
dependencies in the same virtual environment (Ray's own requirement: the same Python
and Ray everywhere); ``OPENBLAS_NUM_THREADS=1`` and ``OMP_NUM_THREADS=1`` are set for
the workers (one BLAS thread per task).

Example::

    from platoon_env.frameworks.ray_eval import evaluate_ray
    table = evaluate_ray(["nash_discrete", "zero"], ["paper_random"], range(100))
    table = evaluate_ray(["nash_discrete"], seeds=range(1000), address="10.0.0.1:6379")
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from platoon_env.analysis.evaluation import METRIC_COLUMNS, EvaluationTable
from platoon_env.analysis.rollout import Rollout
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.scenarios import make_config
from platoon_env.zoo import evaluate

__all__ = ["CONNECT_TIMEOUT_S", "RAY_MISSING", "TASK_TIMEOUT_S", "RayTimeoutError",
           "evaluate_ray", "init_ray", "ray_available", "task_stats"]

#: environment of the Ray workers started by :func:`init_ray`
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}

_ROW_ERROR = ("error_type", "error_message", "error_stage", "error_seed")


#: why :func:`evaluate_ray` cannot run where ray is not installed
RAY_MISSING = ("distributed evaluation needs ray: pip install 'ray>=2.6' (the rllib "
               "extra's virtual environment has it, see docs/frameworks.md)")


def ray_available() -> bool:
    """Whether ``ray`` can be imported here (without importing it)."""
    import importlib.util

    return importlib.util.find_spec("ray") is not None


#: default seconds :func:`init_ray` waits for the cluster at an address to answer
CONNECT_TIMEOUT_S = 60.0
#: default seconds :func:`evaluate_ray` waits for the next of its tasks to finish
TASK_TIMEOUT_S = 600.0


class RayTimeoutError(TimeoutError):
    """A Ray cluster did not answer, or no task of an evaluation finished, in time."""


def _check_timeout(name: str, value: float | None) -> None:
    if value is not None and not (isinstance(value, int | float) and value > 0
                                  and math.isfinite(value)):
        raise ValueError(f"{name} must be a positive number of seconds or None, "
                         f"got {value!r}")


def init_ray(address: str | None = None, num_cpus: int | None = None,
             timeout_s: float | None = CONNECT_TIMEOUT_S) -> Any:
    """Connect to the Ray cluster at ``address`` (``"HOST:PORT"`` or ``"auto"``), or
    start a local Ray with ``num_cpus`` (default: every core); a Ray this process has
    already initialised is used as it is. Returns the ``ray`` module.

    A connection that has not succeeded after ``timeout_s`` seconds (None: wait as long
    as Ray does) raises :class:`RayTimeoutError` naming the address."""
    _check_timeout("timeout_s", timeout_s)
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(RAY_MISSING) from exc
    if not ray.is_initialized():
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # nothing sent anywhere
        env = {"env_vars": dict(WORKER_ENV)}
        if address:
            _connect(ray, address, timeout_s, runtime_env=env, log_to_driver=False)
        else:
            # "local": a new Ray of this process, never a cluster this machine happens to
            # run or once ran (ray.init() would join the address `ray start` recorded)
            ray.init(address="local", num_cpus=num_cpus, runtime_env=env,
                     include_dashboard=False, log_to_driver=False)
    return ray


class _NotMainThread(logging.Filter):
    """Drops ray's note that a driver connected off the main thread sets no SIGTERM
    handler: the deadline below is why it runs there, and the CLI handles signals."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "SIGTERM handler is not set" not in record.getMessage()


def _connect(ray: Any, address: str, timeout_s: float | None, **kwargs: Any) -> None:
    """``ray.init(address=address, **kwargs)`` under a deadline.

    Ray has no single connect timeout: an unreachable GCS is retried for minutes, one
    try already waits on several internal timeouts, and the settings that shorten them
    (``RAY_gcs_server_port_wait_time_s``, ``RAY_gcs_rpc_server_connect_timeout_s``) are
    environment variables, some read once per process. So the
    connect runs in a daemon thread joined with ``timeout_s``; a connect that succeeds
    after the caller gave up shuts its Ray down again, so that nothing is left
    connected behind the error."""
    if timeout_s is None:
        ray.init(address=address, **kwargs)
        return
    done = threading.Event()
    lock = threading.Lock()
    state: dict[str, Any] = {"gave_up": False, "error": None}

    def connect() -> None:
        try:
            ray.init(address=address, **kwargs)
        except BaseException as exc:  # handed to the caller's thread
            state["error"] = exc
        with lock:
            late = state["gave_up"]
            done.set()
        if late and state["error"] is None:
            ray.shutdown()

    quiet = _NotMainThread()
    log = logging.getLogger("ray._private.worker")
    log.addFilter(quiet)
    try:
        threading.Thread(target=connect, name="ray-connect", daemon=True).start()
        done.wait(timeout_s)
        with lock:
            if not done.is_set():
                state["gave_up"] = True
    finally:
        log.removeFilter(quiet)
    if state["gave_up"]:
        raise RayTimeoutError(f"no Ray cluster answered at {address} within {timeout_s:g} s "
                              "(a longer wait: --ray-timeout / timeout_s)")
    if state["error"] is not None:
        raise state["error"]


def _get(ray: Any, refs: list[Any], timeout_s: float | None) -> list[Any]:
    """``ray.get(refs)``, failing with :class:`RayTimeoutError` when none of the tasks
    still running finishes within ``timeout_s`` seconds (a lost cluster or a hung task),
    however long the whole batch takes."""
    pending = list(refs)
    while timeout_s is not None and pending:
        ready, pending = ray.wait(pending, num_returns=len(pending), timeout=timeout_s)
        if not ready:
            raise RayTimeoutError(f"no Ray task finished within {timeout_s:g} s "
                                  f"({len(pending)} of {len(refs)} still waiting; a longer "
                                  "wait: task_timeout_s)")
    return list(ray.get(refs))


#: policies a worker made from a spec, by (spec, config): ``evaluate`` makes a policy
#: once per (policy, scenario) and runs every seed with it, so a worker does the same
#: with the seeds it gets (the exact Nash baselines solve their game when made)
_MADE: dict[tuple[str, PlatoonConfig], Any] = {}


def _made(spec: str) -> Any:
    def make(config: PlatoonConfig) -> Any:
        key = (spec, config)
        if key not in _MADE:
            from platoon_env.zoo.specs import make_policy

            _MADE[key] = make_policy(spec, config)
        return _MADE[key]

    return make


def _one_seed(entry: Any, scenario: str | PlatoonConfig, seed: int | None,
              nashconv: bool, keep: bool) -> dict[str, Any]:
    """One task: ``evaluate`` of one policy on one scenario and one seed."""
    t0 = time.perf_counter()
    from platoon_env.zoo.specs import spec_label  # the label evaluate() gives a spec

    label, spec = entry if isinstance(entry, tuple) else (spec_label(entry), entry)
    if isinstance(spec, str):
        spec = _made(spec)
    rolls: dict[tuple[str, str], list[Rollout]] | None = {} if keep else None
    table = evaluate([(label, spec)], [scenario], [seed], nashconv=nashconv,
                     rollouts=rolls)
    row = table.rows[0]
    return {
        "row": row,
        "episode": table.episodes[0] if table.episodes else None,
        "rollouts": next(iter(rolls.values()), []) if rolls else [],
        "seconds": time.perf_counter() - t0,
        "pid": os.getpid(),
        "node": _node_id(),
    }


def _node_id() -> str | None:
    try:
        import ray

        return str(ray.get_runtime_context().get_node_id())
    except Exception:  # outside a Ray worker
        return None


def _combine(sname: str, n: int, parts: list[dict[str, Any]],
             nashconv: bool) -> dict[str, Any]:
    """The row ``evaluate`` makes of these seeds' one-seed results (module docstring);
    the policy's label is the one ``evaluate`` gave it in the tasks."""
    label = parts[0]["row"]["policy"]
    seconds = float(sum(p["seconds"] for p in parts))
    eps: list[dict[str, Any]] = []
    for p in parts:
        r = p["row"]
        if r.get("error_type") and r.get("error_stage") != "nash_conv":
            # evaluate stops a policy at its first failing seed: the same row
            return {**r, "seeds": len(eps), "eval_time_s": seconds}
        eps.append(p["episode"])
    row: dict[str, Any] = {"policy": label, "scenario": sname, "seeds": len(eps)}
    J = np.array([e["J"] for e in eps], dtype=float)  # (S, N)
    for i in range(n):
        row[f"J_{i + 1}"] = float(J[:, i].mean())
    for c in METRIC_COLUMNS:
        vals = np.array([e[c] for e in eps], dtype=float)
        row[c] = float(vals.min() if c == "min_gap" else vals.mean())
    row["J_sum_std"] = float(J.sum(axis=1).std())
    failed = [p["row"] for p in parts if p["row"].get("error_stage") == "nash_conv"]
    if not nashconv:
        row["nash_conv"] = math.nan
        for i in range(n):
            row[f"nash_conv_{i + 1}"] = math.nan
    elif failed:  # evaluate's NashConv runs the seeds in order and stops at a failure
        row["nash_conv"] = math.nan
        for i in range(n):
            row[f"nash_conv_{i + 1}"] = math.nan
        row.update({k: failed[0][k] for k in _ROW_ERROR})
    else:
        rows = [p["row"] for p in parts]
        row["nash_conv"] = float(np.array([r["nash_conv"] for r in rows]).mean())
        gains = np.array([[r[f"nash_conv_{i + 1}"] for i in range(n)] for r in rows])
        for i, g in enumerate(gains.mean(axis=0).tolist()):
            row[f"nash_conv_{i + 1}"] = g
        row["nash_conv_method"] = rows[-1]["nash_conv_method"]
    row["eval_time_s"] = seconds
    return row


def evaluate_ray(
    policies: Sequence[Any],
    scenarios: Sequence[str | PlatoonConfig] = ("paper_random",),
    seeds: Iterable[int | None] = range(100),
    *,
    nashconv: bool = True,
    progress: bool = False,
    keep_rollouts: bool = False,
    rollouts: dict[tuple[str, str], list[Rollout]] | None = None,
    address: str | None = None,
    num_cpus: int | None = None,
    stats: dict[str, Any] | None = None,
    timeout_s: float | None = CONNECT_TIMEOUT_S,
    task_timeout_s: float | None = TASK_TIMEOUT_S,
) -> EvaluationTable:
    """:func:`platoon_env.analysis.evaluation.evaluate` with one Ray task per (policy, scenario,
    seed) (same arguments, same table); ``address`` / ``num_cpus`` / ``timeout_s`` (the
    connect's) as in :func:`init_ray`. ``task_timeout_s``: the longest wait for the next
    task to finish before :class:`RayTimeoutError` (None: no limit). ``stats`` (a dict)
    receives the per-task timings (:func:`task_stats`). Specs and policy objects travel
    to the workers by pickle."""
    _check_timeout("task_timeout_s", task_timeout_s)
    ray = init_ray(address, num_cpus, timeout_s)
    seed_list = list(seeds)
    keep = keep_rollouts or rollouts is not None
    remote = ray.remote(num_cpus=1)(_one_seed)
    t0 = time.perf_counter()
    table = EvaluationTable(meta={
        "seeds": seed_list, "scenarios": {}, "nashconv": nashconv,
        "created": time.strftime("%Y-%m-%d %H:%M:%S"),
    })
    jobs: list[tuple[str, PlatoonConfig, list[Any]]] = []
    for scen in scenarios:
        if isinstance(scen, PlatoonConfig):
            sname, cfg = scen.name, scen
        else:
            sname, cfg = scen, make_config(scen)
        case_seeds: list[int | None] = seed_list if cfg.random_episodes else [None]
        if not case_seeds:
            raise ValueError(f"seeds is empty, but scenario {sname!r} draws its episodes "
                             "at random (starts, sensor noise or packet loss): give at least "
                             "one seed")
        table.meta["scenarios"][sname] = {"config": cfg.to_dict(), "seeds": case_seeds}
        for entry in policies:  # all tasks are submitted before the first result is read
            jobs.append((sname, cfg, [remote.remote(entry, scen, s, nashconv, keep)
                                      for s in case_seeds]))
    all_parts: list[dict[str, Any]] = []
    for sname, cfg, refs in jobs:
        try:
            parts = _get(ray, refs, task_timeout_s)
        except RayTimeoutError:  # leave no work of ours running on the cluster
            for _, _, rs in jobs:
                for ref in rs:
                    try:
                        ray.cancel(ref)
                    except Exception:  # already finished, or its node is gone
                        pass
            raise
        all_parts.extend(parts)
        row = _combine(sname, cfg.n_followers, parts, nashconv)
        label = row["policy"]
        table.rows.append(row)
        for p in parts[: row["seeds"]]:
            table.episodes.append(p["episode"])
        if rollouts is not None:
            rollouts[(label, sname)] = [r for p in parts[: row["seeds"]]
                                        for r in p["rollouts"]]
        if progress:
            _progress(row)
    wall = time.perf_counter() - t0
    table.meta["ray"] = task_stats(all_parts, wall, ray)
    if stats is not None:
        stats.update(table.meta["ray"])
    return table


def task_stats(parts: Sequence[dict[str, Any]], wall: float, ray: Any = None) -> dict[str, Any]:
    """Timings of a fan-out: ``tasks``, ``wall_s``, ``task_s_mean`` / ``_min`` /
    ``_max`` / ``_sum`` (inside the workers), ``cpus`` (the cluster's), ``nodes`` and
    ``workers`` that ran tasks, and ``overhead_s_per_task`` = (cpus x wall - sum) /
    tasks (scheduling, transfer and idle cores, spread over the tasks)."""
    secs = np.array([p["seconds"] for p in parts], dtype=float)
    cpus = float(ray.cluster_resources().get("CPU", 0.0)) if ray is not None else 0.0
    out = {
        "tasks": len(parts), "wall_s": wall,
        "task_s_mean": float(secs.mean()) if len(secs) else 0.0,
        "task_s_min": float(secs.min()) if len(secs) else 0.0,
        "task_s_max": float(secs.max()) if len(secs) else 0.0,
        "task_s_sum": float(secs.sum()),
        "cpus": cpus,
        "nodes": len({p["node"] for p in parts}),
        "workers": len({(p["node"], p["pid"]) for p in parts}),
    }
    out["overhead_s_per_task"] = ((cpus * wall - out["task_s_sum"]) / len(parts)
                                  if parts and cpus else 0.0)
    return out


def _progress(row: dict[str, Any]) -> None:
    head = f"  {row['scenario']:>16s}  {row['policy']:<28s}"
    if row.get("error_type") and row.get("error_stage") != "nash_conv":
        print(f"{head} ERROR in {row['error_stage']}: {row['error_type']}: "
              f"{row['error_message']}", flush=True)
    else:
        print(f"{head} J_sum = {row['J_sum']:.5g}  NashConv = {row['nash_conv']:.3g}  "
              f"({row['eval_time_s']:.1f} s in tasks)", flush=True)
