"""``platoon-env bench jax``: the jitted, batched JAX rollout against the numpy
``PlatoonVectorEnv``, side by side in one run.

Both sides play the same episodes of ``paper_random`` (N = 4, actions in [-1, 1],
float32 observations) under the same trivial policy that reads the observations, a
shared linear map ``a_i = tanh(obs_i[:3] . w)`` (the gaps' errors y_p, y_v, y_a), so
that the observations are computed and used on both sides:

* numpy: ``PlatoonVectorEnv(B)`` stepped K + 1 times per episode (K steps and the
  next-step autoreset, observations, rewards, terminations and infos included), the
  policy applied to the returned (B, N x D) observations in numpy;
* JAX: :func:`platoon_env.jax.episodes.rollout` of the same policy written in
  ``jax.numpy``, one episode (reset and K steps) per platoon, ``jit(vmap(...))`` over B
  keys; it returns the per-vehicle PI, returns, collisions and minimum gaps (the
  ParallelEnv's per-step infos dicts are not built: inside one program nothing reads
  them).

A timed call is one episode of all B platoons on each side, the two interleaved
round-robin and the best of the repeats kept (:func:`platoon_env.bench.timing.interleaved`);
rates are platoon-steps per second (B K / seconds). The JAX program is compiled once per
batch size: its first call (trace, compile and the episode) is reported separately, as
the first call less a steady call, and in the end-to-end column, which times one episode
from nothing built (the env constructed, reset, K steps; for JAX ``make_env`` and the
first ``rollout``) on each side.

Threads: the timing runs in a child interpreter with one BLAS thread for numpy
(``OPENBLAS_NUM_THREADS=1`` and its siblings) and XLA's CPU client without its
multi-threaded Eigen (``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false
intra_op_parallelism_threads=1``), as the environment variables must be set before
numpy and jax are imported; on Linux the child is also pinned to one CPU
(``os.sched_setaffinity``), so whatever threads either library keeps share one core.

Targets (issue "A JAX backend", Env speed): JAX / numpy >= 1 at every B, >= 3 at
B <= 256 where per-step Python dominates; the aim is 3 at every B.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from platoon_env.bench.machine import blas_build, cpu_model
from platoon_env.bench.speed import Row, header, int_list, load_average, markdown_table
from platoon_env.bench.timing import interleaved

__all__ = ["JAX_BATCHES", "JAX_TARGETS", "add_jax_speed_arguments", "jax_installed",
           "jax_speed_child", "run_jax_speed"]

#: Batch sizes of the comparison (``--quick`` drops the last).
JAX_BATCHES = (1, 64, 4096, 65536)
#: JAX / numpy rate: the floor at every B, the bar at B <= SMALL_BATCH, and the aim.
JAX_TARGETS = {"every_batch": 1.0, "small_batch": 3.0, "aim": 3.0}
SMALL_BATCH = 256
#: Weights of the shared linear policy on (y_p, y_v, y_a) (docs/jax.md's example).
POLICY_WEIGHTS = (0.5, 0.8, 0.1)
#: The child's thread settings, set before numpy and jax are imported.
THREAD_ENV = {
    "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}


def _config(steps: int | None) -> Any:
    """``paper_random`` with normalised actions (the speed bench's VectorEnv config),
    ``steps`` steps per episode when given (a shorter horizon on the same dt)."""
    from platoon_env.core.scenarios import paper_random

    cfg = paper_random(action_scale="normalized")
    return cfg if steps is None else cfg.replace(horizon=steps * cfg.dt)


# ---------------------------------------------------------------- the two sides
def _linear_policy(w: Any, obs: Any) -> Any:
    """The JAX side's policy: (3,) weights, (N, D) observations -> (N,) actions."""
    import jax.numpy as jnp

    return jnp.tanh(obs[:, :3] @ w)


def numpy_episode(batch: int, steps: int | None = None, seed: int = 0
                  ) -> tuple[Callable[[], Any], Any]:
    """A function playing one episode of ``batch`` platoons in the ``PlatoonVectorEnv``
    (K steps and the autoreset step, the linear policy on the returned observations),
    and the env (built and reset here)."""
    from platoon_env.envs.vector import PlatoonVectorEnv

    cfg = _config(steps)
    env = PlatoonVectorEnv(num_envs=batch, config=cfg)
    obs, _ = env.reset(seed=seed)
    n, K = cfg.n_followers, cfg.n_steps
    w = np.asarray(POLICY_WEIGHTS, dtype=np.float32)
    state = {"obs": obs}

    def episode() -> None:
        obs = state["obs"]
        for _ in range(K + 1):  # NEXT_STEP autoreset: the (K+1)-th step is the reset
            a = np.tanh(obs.reshape(batch, n, -1)[:, :, :3] @ w)
            obs, *_ = env.step(a)
        state["obs"] = obs

    return episode, env


def jax_episode(batch: int, steps: int | None = None, seed: int = 0
                ) -> tuple[Callable[[], Any], Any]:
    """A function playing one episode of ``batch`` platoons with the jitted, vmapped
    :func:`platoon_env.jax.episodes.rollout` of the linear policy (waiting for its
    result), and the JAX env (built here; nothing compiled yet)."""
    import jax
    import jax.numpy as jnp

    from platoon_env.jax import make_env
    from platoon_env.jax.episodes import rollout

    env = make_env(_config(steps))
    keys = jax.random.split(jax.random.PRNGKey(seed), batch)
    w = jnp.asarray(POLICY_WEIGHTS, dtype=jnp.float32)

    def episode() -> None:
        res = rollout(env, _linear_policy, keys, policy_params=w)
        jax.block_until_ready(res.pi)

    return episode, env


def _pin_one_cpu() -> str:
    """Pin this process to one CPU of its affinity set; says what was done."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[0]})
    except (AttributeError, OSError) as exc:  # not Linux, or not allowed
        return f"not pinned ({type(exc).__name__})"
    return f"pinned to CPU {cpus[0]} (of {len(cpus)} allowed)"


def jax_speed_child(spec_json: str) -> None:
    """The timed part, run in a child interpreter with :data:`THREAD_ENV` (see
    :func:`run_jax_speed`): prints one JSON line with the figures of every batch.
    ``spec_json``: ``{"batches", "budget", "repeats", "steps", "pin"}``."""
    spec = json.loads(spec_json)
    pinned = _pin_one_cpu() if spec["pin"] else "not pinned (--no-pin)"
    t0 = time.perf_counter()
    import jax
    import jax.numpy as jnp

    jax.block_until_ready(jnp.zeros(1) + 1)  # the backend's start, once, outside the rows
    out: dict[str, Any] = {"jax": jax.__version__, "jax_backend": jax.default_backend(),
                           "jax_start_s": time.perf_counter() - t0, "affinity": pinned,
                           "episode_steps": _config(spec["steps"]).n_steps, "batches": {}}
    K = out["episode_steps"]
    for B in spec["batches"]:
        print(f"  jax suite: B={B} ...", file=sys.stderr, flush=True)
        t = time.perf_counter()
        np_ep, _ = numpy_episode(B, spec["steps"])
        np_ep()
        np_e2e = time.perf_counter() - t
        t = time.perf_counter()
        jx_ep, _ = jax_episode(B, spec["steps"])
        t_call = time.perf_counter()
        jx_ep()  # trace, compile and the first episode
        jx_first = time.perf_counter() - t_call
        jx_e2e = time.perf_counter() - t
        t_first = time.perf_counter()
        jx_ep()
        t_second = time.perf_counter() - t_first
        best = interleaved({"numpy": np_ep, "jax": jx_ep}, spec["budget"], spec["repeats"],
                           warmup=0)
        jx_steady = min(best["jax"], t_second)
        out["batches"][str(B)] = {
            "numpy_platoon_steps_per_s": B * K / best["numpy"],
            "jax_platoon_steps_per_s": B * K / jx_steady,
            "ratio": best["numpy"] / jx_steady,
            "numpy_episode_s": best["numpy"], "jax_episode_s": jx_steady,
            "jax_first_call_s": jx_first,
            "jax_compile_s": max(jx_first - jx_steady, 0.0),
            "numpy_end_to_end_s": np_e2e, "jax_end_to_end_s": jx_e2e,
            "end_to_end_ratio": np_e2e / jx_e2e,
        }
    print(json.dumps(out))


# ---------------------------------------------------------------- the suite
def add_jax_speed_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Options of ``platoon-env bench jax``."""
    p.add_argument("--quick", action="store_true",
                   help="B = 1, 64, 4096 and 0.25 s x 3 repeats instead of 1 s x 5")
    p.add_argument("--batches", type=int_list, default=None, metavar="B,B,...",
                   help="batch sizes (default " + ",".join(map(str, JAX_BATCHES))
                        + "; --quick drops the last)")
    p.add_argument("--steps", type=int, default=None,
                   help="steps per episode (default the scenario's K = 100; a shorter "
                        "horizon on the same dt)")
    p.add_argument("--budget", type=float, default=None, metavar="SECONDS",
                   help="seconds per timing repeat (overrides --quick's and the default)")
    p.add_argument("--repeats", type=int, default=None,
                   help="timing repeats, the best kept (overrides --quick's and the default)")
    p.add_argument("--no-pin", action="store_true",
                   help="do not pin the timing child to one CPU")
    p.add_argument("--json", type=str, default=None, metavar="PATH",
                   help="also write the raw results to this file")
    return p


def _fmt_ratio(r: float) -> str:
    """A ratio with three significant digits (end-to-end ratios reach 1e-3)."""
    return f"{r:.3g}x"


def jax_installed() -> bool:
    """Whether jax can be imported here (looked up, not imported: this process stays
    free of it, the child does the timing)."""
    return importlib.util.find_spec("jax") is not None


def _rows(batches: dict[str, dict[str, float]]) -> list[Row]:
    rows = []
    for b, r in batches.items():
        small = int(b) <= SMALL_BATCH
        bar = JAX_TARGETS["small_batch"] if small else JAX_TARGETS["every_batch"]
        aim = "" if small else ("; aim 3x met" if r["ratio"] >= JAX_TARGETS["aim"]
                                else "; aim 3x missed")
        rows.append(Row(f"JAX rollout / PlatoonVectorEnv, B={b}", r["ratio"],
                        _fmt_ratio(r["ratio"]), f">= {bar:g}x", r["ratio"] >= bar,
                        f"end to end (compile included) {_fmt_ratio(r['end_to_end_ratio'])}"
                        + aim))
    return rows


def run_jax_speed(args: argparse.Namespace) -> int:
    """The JAX env-speed suite (see the module docstring); prints the report and returns
    0 (also when jax is not installed: one line says so)."""
    if not jax_installed():
        print("bench jax: not measured: jax is not installed (pip install "
              "'platoon-env[jax]')")
        return 0
    budget, reps = (0.25, 3) if args.quick else (1.0, 5)
    budget = args.budget if args.budget is not None else budget
    reps = args.repeats if args.repeats is not None else reps
    batches: Sequence[int] = (args.batches if args.batches is not None
                              else JAX_BATCHES[:-1] if args.quick else JAX_BATCHES)
    cpu, blas = cpu_model(), blas_build()
    print(header(budget, reps, args.quick, cpu, blas), flush=True)
    spec = {"batches": list(batches), "budget": budget, "repeats": reps,
            "steps": args.steps, "pin": not args.no_pin}
    code = ("import sys; from platoon_env.bench.jax_speed import jax_speed_child; "
            "jax_speed_child(sys.argv[1])")
    env = {**os.environ, **THREAD_ENV}
    # stderr passes through: the child's progress lines and any traceback
    done = subprocess.run([sys.executable, "-c", code, json.dumps(spec)], env=env,
                          stdout=subprocess.PIPE, text=True)
    if done.returncode != 0:
        print(f"bench jax: the timing child failed (exit {done.returncode})", file=sys.stderr)
        return 1
    child = json.loads(done.stdout.strip().splitlines()[-1])
    res = child["batches"]
    K = child["episode_steps"]
    print(f"jax {child['jax']} ({child['jax_backend']}), float32, paper_random N=4, "
          f"K={K} steps an episode, the linear policy tanh(obs[:3] . w) on both sides; "
          "child process: " + ", ".join(f"{k}={v}" for k, v in THREAD_ENV.items())
          + f"; {child['affinity']}; jax import + backend start {child['jax_start_s']:.1f} s")
    print()
    print("Rates (platoon-steps/s = B K / seconds an episode; repeats interleaved, best kept):")
    print()
    print(markdown_table(("B", "numpy VectorEnv", "JAX rollout", "JAX / numpy", "JAX compile [s]",
                  "one episode end to end: numpy [s]", "JAX [s] (compile incl.)",
                  "end to end JAX / numpy"),
                 [(b, f"{r['numpy_platoon_steps_per_s']:,.0f}",
                   f"{r['jax_platoon_steps_per_s']:,.0f}", _fmt_ratio(r["ratio"]),
                   f"{r['jax_compile_s']:.2f}", f"{r['numpy_end_to_end_s']:.3f}",
                   f"{r['jax_end_to_end_s']:.3f}", _fmt_ratio(r["end_to_end_ratio"]))
                  for b, r in res.items()]))
    print()
    rows = _rows(res)
    print("Targets (JAX / numpy, steady state; >= 3x at B <= 256, >= 1x above, aim 3x):")
    print()
    print(markdown_table(("comparison", "measured", "target", "verdict", "note"),
                 [(r.name, r.shown, r.target, r.verdict, r.note) for r in rows]))
    print()
    print(f"- load average at the end: {load_average()} (1, 5, 15 min)", flush=True)
    raw: dict[str, Any] = {"budget_s": budget, "repeats": reps, "cpu_model": cpu,
                           "cpu_count": os.cpu_count(), "machine": platform.machine(),
                           "numpy": np.__version__, "blas": blas, "thread_env": THREAD_ENV,
                           **child,
                           "rows": [{"name": r.name, "value": r.value, "target": r.target,
                                     "verdict": r.verdict, "note": r.note} for r in rows]}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(raw, f, indent=2, default=str)
    return 0
