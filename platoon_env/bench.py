"""The benchmarks behind ``platoon-env bench``: the envs' speed next to reference envs,
measured side by side in one run, and the NashConv evaluator's cost.

Suites (``platoon-env bench [SUITE] ...``; ``scripts/benchmark.py`` and
``scripts/bench_nashconv.py`` are wrappers of the first two):

* (default) the speed benchmark, :func:`run_speed`. Prints, for this run on this machine,
  a table of the references it could import (or the ImportError that kept each one
  out), the ratios with their targets and "target met" / "missed" / "not measured", the
  scaling in N and the raw rates behind the ratios:

  1. ``PlatoonParallelEnv`` (N = 4, ``paper_random``, batch of one, zero actions,
     resets included) env-steps/s against ``mpe2``'s ``simple_spread_v4`` parallel env
     (``simple_spread_v3`` before mpe2 1.2; N = 4, continuous). Target >= 10x.
  2. ``PlatoonVectorEnv`` at B = 16384, N = 4 (observations, rewards, infos and
     autoresets included) against the bare ZOH floor ``X @ Ad.T + U * Bd`` on arrays of
     the same sizes (the faster of two layouts). Target >= 25 % of the floor's rate.
  3. The same VectorEnv against VMAS ``simple_spread`` on the CPU (4 agents, same batch,
     one torch thread). Target >= 20x.
  4. The cost per vehicle-step of the VectorEnv at a fixed batch (256 platoons,
     :data:`SCALING_BATCHES`), N from 16 to 4096: max / min within 1.5x.
     ``--scaling-batch`` takes several batches: the first carries the target, the
     others (by default 64, the batch of the runs before 2026-12-18) are shown beside it
     as (info) rows.
  5. Peak RSS of the B = 16384 run in a subprocess of its own. Target < 300 MB.
  6. (info) the SB3 VecEnv (one follower per sub-env) against the VectorEnv.

* ``nashconv``: rollout, closed-form best-response and NashConv times of the baselines on
  a long platoon, :func:`run_nashconv` (this suite imports ``baselines``; this module is
  a top-layer module like ``cli`` and ``report``, and imports it only there).
* ``rl``: the RL targets, :func:`platoon_env.rl.bench.run_rl_bench` (needs the ``rl`` extra).

The references are the ``bench`` extra (``pip install 'platoon-env[bench]'``). A missing
one turns its rows into "not measured" with the reason; ``--require mpe2,vmas`` or
``--strict`` (all of them) makes the command exit 1 when a named one cannot be imported.
"""

from __future__ import annotations

import argparse
import cProfile
import importlib
import io
import json
import math
import os
import platform
import pstats
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "REFERENCES",
    "SCALING_BATCHES",
    "SCALING_N",
    "TARGETS",
    "Reference",
    "Row",
    "add_bench_arguments",
    "add_nashconv_arguments",
    "add_speed_arguments",
    "bench_main",
    "interleaved",
    "load_reference",
    "numpy_floor_steps",
    "per_call",
    "rss_child",
    "run_bench",
    "run_nashconv",
    "run_speed",
]

#: Targets of the speed benchmark (issue "Performance II").
TARGETS = {"mpe": 10.0, "floor": 0.25, "vmas": 20.0, "scaling": 1.5, "rss_mb": 300.0}
#: Follower counts of the N sweep; the spread target covers N >= SCALING_FROM.
SCALING_N = (1, 4, 16, 64, 256, 1024, 4096)
SCALING_FROM = 16
#: Fixed batches of the N sweep: the first carries the spread target (docs/benchmark.md,
#: "The batch of the N sweep"), the others are shown beside it.
SCALING_BATCHES = (256, 64)
#: The references ``--require`` and ``--strict`` know; ``--strict`` requires the first
#: three (the ``bench`` extra), ``sb3`` comes with the ``rl`` extra.
REFERENCES = ("mpe2", "vmas", "psutil", "sb3")
BENCH_EXTRA = ("mpe2", "vmas", "psutil")
MPE_ENV_NAMES = ("simple_spread_v4", "simple_spread_v3")  # newest first (mpe2 1.2: v4)


# ---------------------------------------------------------------- timing helpers
def per_call(fn: Callable[[], Any], budget_s: float, repeats: int, warmup: int = 3) -> float:
    """Best (smallest) over ``repeats`` of the mean seconds per call, each repeat calling
    ``fn`` for about ``budget_s``. The minimum is the least noisy estimate on a shared
    machine (other processes only ever add time)."""
    return interleaved({0: fn}, budget_s, repeats, warmup)[0]


def _mean_call(fn: Callable[[], Any], budget_s: float) -> float:
    n = 0
    t0 = time.perf_counter()
    while True:
        fn()
        n += 1
        dt = time.perf_counter() - t0
        if dt >= budget_s:
            return dt / n


def interleaved(
    fns: dict[Any, Callable[[], Any]], budget_s: float, repeats: int, warmup: int = 3
) -> dict[Any, float]:
    """``per_call`` of each fn with their repeats interleaved round-robin (a, b, ..., a,
    b, ...), so that a slow spell of a shared machine hits every side of a ratio alike."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    best = {k: float("inf") for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            best[k] = min(best[k], _mean_call(fn, budget_s))
    return best


def profile(fn: Callable[[], Any], calls: int, top: int = 12) -> str:
    """cProfile top ``top`` functions (own time) of ``calls`` calls of ``fn``."""
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(calls):
        fn()
    prof.disable()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    return buf.getvalue()


# ---------------------------------------------------------------- references
@dataclass
class Reference:
    """One reference package as found in this run: ``version`` and ``detail`` when it was
    imported, ``error`` (the ImportError's text) when not."""

    name: str
    used_for: str
    version: str = ""
    detail: str = ""
    error: str = ""
    module: Any = field(default=None, repr=False)

    @property
    def available(self) -> bool:
        return not self.error

    @property
    def status(self) -> str:
        if self.error:
            return f"not measured: {self.error}"
        return ", ".join(s for s in (self.version, self.detail) if s)


def _import_error(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _load_mpe2() -> Reference:
    ref = Reference("mpe2", "ParallelEnv vs MPE simple_spread")
    # pygame (imported by mpe2) prints a banner to stdout unless told not to
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        import mpe2
    except ImportError as exc:
        ref.error = _import_error(exc) + " (pip install 'platoon-env[bench]')"
        return ref
    ref.version = str(getattr(mpe2, "__version__", "?"))
    errors = []
    for env_name in MPE_ENV_NAMES:
        try:
            ref.module = importlib.import_module(f"mpe2.{env_name}")
        except ImportError as exc:
            errors.append(_import_error(exc))
            continue
        ref.detail = env_name
        return ref
    ref.error = f"mpe2 {ref.version} has none of {', '.join(MPE_ENV_NAMES)}: " + "; ".join(
        errors)
    return ref


def _load_vmas() -> Reference:
    ref = Reference("vmas", "VectorEnv vs VMAS simple_spread")
    try:
        import torch
        import vmas
    except ImportError as exc:
        ref.error = _import_error(exc) + " (pip install 'platoon-env[bench]')"
        return ref
    ref.version = str(getattr(vmas, "__version__", "?"))
    ref.detail = f"torch {torch.__version__}, 1 torch thread"
    ref.module = vmas
    return ref


def _load_psutil() -> Reference:
    ref = Reference("psutil", "RSS cross-check (peak from /proc/self/status on Linux)")
    try:
        import psutil
    except ImportError as exc:
        ref.error = _import_error(exc) + " (pip install 'platoon-env[bench]')"
        return ref
    ref.version = str(psutil.__version__)
    ref.module = psutil
    return ref


def _load_sb3() -> Reference:
    ref = Reference("sb3", "SB3 VecEnv vs VectorEnv (info)")
    try:
        import stable_baselines3
    except ImportError as exc:
        ref.error = _import_error(exc) + " (pip install 'platoon-env[rl]')"
        return ref
    ref.version = f"stable-baselines3 {stable_baselines3.__version__}"
    ref.module = stable_baselines3
    return ref


_LOADERS: dict[str, Callable[[], Reference]] = {
    "mpe2": _load_mpe2, "vmas": _load_vmas, "psutil": _load_psutil, "sb3": _load_sb3,
}


def load_reference(name: str) -> Reference:
    """Import the reference ``name`` (one of :data:`REFERENCES`); never raises
    ImportError: a missing package comes back with ``error`` set."""
    return _LOADERS[name]()


def _reference_list(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in names if s not in REFERENCES]
    if unknown:
        raise argparse.ArgumentTypeError(
            f"unknown reference(s) {', '.join(unknown)}; choose from {', '.join(REFERENCES)}")
    return names


def _int_list(text: str) -> list[int]:
    try:
        values = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}"
                                         ) from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected integers >= 1, got {text!r}")
    return values


# ---------------------------------------------------------------- the timed steps
def parallel_env_step() -> Callable[[], Any]:
    """One ``PlatoonParallelEnv(paper_random())`` step with zero actions, resets included."""
    from platoon_env.env import PlatoonParallelEnv
    from platoon_env.scenarios import paper_random

    env = PlatoonParallelEnv(paper_random())
    env.reset(seed=0)
    actions = {a: np.zeros(1, dtype=np.float32) for a in env.possible_agents}

    def step() -> None:
        _, _, term, trunc, _ = env.step(actions)
        if term["vehicle_1"] or trunc["vehicle_1"]:
            env.reset()

    return step


def mpe_step(ref: Reference) -> Callable[[], Any]:
    """One step of the imported mpe2 simple_spread (N = 4, continuous, zero actions,
    which its [0, 1] boxes accept), resets included."""
    env = ref.module.parallel_env(N=4, continuous_actions=True)
    env.reset(seed=0)
    actions = {
        a: np.zeros(env.action_space(a).shape, dtype=np.float32) for a in env.possible_agents
    }

    def step() -> None:
        env.step(actions)
        if not env.agents:
            env.reset()

    return step


def vector_env_step(batch: int, n: int, seed: int = 0) -> tuple[Callable[[], Any], Any]:
    """One ``PlatoonVectorEnv`` step (B platoons of N followers, zero actions) and the env.
    N = 4: ``paper_random``; otherwise the default platoon with random initial states
    (sigma_p = 0.2 m: with 0.5 m no state of N = 4096 with every gap above the safe
    distance is found; the step's cost does not depend on the draw)."""
    from platoon_env.config import PlatoonConfig
    from platoon_env.scenarios import paper_random
    from platoon_env.vector import PlatoonVectorEnv

    cfg = (
        paper_random(action_scale="normalized")
        if n == 4
        else PlatoonConfig(n_followers=n, init_noise=(0.2, 0.5, 0.3), action_scale="normalized")
    )
    env = PlatoonVectorEnv(num_envs=batch, config=cfg)
    env.reset(seed=seed)
    actions = np.zeros((batch, n), dtype=np.float32)

    def step() -> None:
        env.step(actions)

    return step, env


def numpy_floor_steps(batch: int, n: int) -> dict[str, Callable[[], Any]]:
    """The bare ZOH update ``X = X @ Ad.T + U * Bd`` on (B, N+1, 3) states and
    (B, N+1) inputs, in two layouts; the faster one is the floor."""
    from platoon_env.dynamics import zoh

    Ad, Bd = zoh(0.5, 0.1)
    AdT = np.ascontiguousarray(Ad.T)
    rng = np.random.default_rng(0)
    X3 = rng.standard_normal((batch, n + 1, 3))
    U3 = np.zeros((batch, n + 1, 1))
    X2 = X3.reshape(-1, 3).copy()
    U2 = U3.reshape(-1, 1)
    state = {"x3": X3, "x2": X2}

    def floor3() -> None:
        state["x3"] = state["x3"] @ AdT + U3 * Bd

    def floor2() -> None:
        state["x2"] = state["x2"] @ AdT + U2 * Bd

    return {"(B, N+1, 3)": floor3, "(B (N+1), 3)": floor2}


def breakdown(env: Any, step: Callable[[], Any], budget: float, reps: int) -> dict[str, float]:
    """Seconds per call of the env's step and of the core it runs on its batch,
    ``sim.step_observe`` with the observations (the step, the observation fields and
    the float32 observations in one pass, block by block), and of that core split into
    the step alone (``sim.step``) and the observation's cast-transposition
    (``sim.observation`` of ready fields, on its own), interleaved: env.step - core is
    the adapter. Reads the env's engine (``env.batch.model``, ``env.batch.state``);
    raises AttributeError where an env has none."""
    from platoon_env import sim

    model, state = env.batch.model, env.batch.state
    u0 = np.zeros(state.u_prev[:, 1:].shape)
    B, n = u0.shape
    buffer = sim.fields_buffer(model, B)
    _, fields = sim.step_observe(model, state, u0, out=buffer)
    ready = fields.copy()

    def core() -> None:
        obs = np.empty((B, n, sim.OBS_DIM), dtype=np.float32)
        sim.step_observe(model, state, u0, out=buffer, observations=obs)

    return interleaved({"env.step": step,
                        "core (sim.step_observe with the observations)": core,
                        "of which sim.step alone": lambda: sim.step(model, state, u0),
                        "of which the float32 (B, N, 12) cast": lambda: sim.observation(
                            model, state, ready)}, budget, reps)


def vmas_step(ref: Reference, batch: int) -> Callable[[], Any]:
    """One step of VMAS simple_spread (4 agents, CPU, zero actions, no resets)."""
    import torch

    # One torch thread, as numpy runs here: apples to apples, and with two threads on two
    # cores VMAS was no faster on an idle machine and several times slower on a busy one.
    torch.set_num_threads(1)
    env = ref.module.make_env(
        scenario="simple_spread", num_envs=batch, device="cpu", continuous_actions=True,
        n_agents=4, seed=0,
    )
    env.reset()
    actions = [torch.zeros((batch, 2)) for _ in env.agents]

    def step() -> None:
        env.step(actions)

    return step


def _sb3_vec_env_class() -> Any:
    """The SB3 VecEnv class, wherever the package keeps it now."""
    errors = []
    for module in ("platoon_env.rl.vec_env", "platoon_env.vector"):
        try:
            return importlib.import_module(module).PlatoonSB3VecEnv
        except (ImportError, AttributeError) as exc:
            errors.append(f"{module}: {_import_error(exc)}")
    raise ImportError("PlatoonSB3VecEnv not found (" + "; ".join(errors) + ")")


def sb3_vec_env_step(batch: int) -> Callable[[], Any]:
    """One step of the SB3 VecEnv on B platoons (B N sub-envs), zero actions."""
    venv = _sb3_vec_env_class()(num_platoons=batch)
    venv.seed(0)
    venv.reset()
    actions = np.zeros((venv.num_envs, 1), dtype=np.float32)

    def step() -> None:
        venv.step(actions)

    return step


# ---------------------------------------------------------------- RSS child
def _rss_mb() -> tuple[float, float, str]:
    """(current, peak) RSS of this process [MB] and how they were read. On Linux from
    /proc/self/status (VmRSS, VmHWM): unlike ``getrusage``'s ru_maxrss, VmHWM starts
    afresh at exec, so the parent's footprint at fork does not leak into the child's
    peak. Elsewhere psutil for the current RSS, ru_maxrss for the peak."""
    try:
        with open("/proc/self/status") as f:
            fields = dict(line.split(":", 1) for line in f if ":" in line)
        return (int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024,
                "VmHWM of /proc/self/status")
    except (OSError, KeyError):
        import resource

        import psutil  # the bench extra; raises ImportError where missing

        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        peak_mb = peak / 2**20 if sys.platform == "darwin" else peak / 1024
        return psutil.Process().memory_info().rss / 2**20, peak_mb, "psutil + ru_maxrss"


def rss_child(batch: int) -> None:
    """Build the B-platoon VectorEnv, run two full episodes (autoresets included) and
    print JSON with the RSS after imports and the peak RSS of this process [MB] (and
    psutil's current RSS at the end, where psutil is installed)."""
    import platoon_env  # noqa: F401  (everything the env needs, imported first)
    from platoon_env.vector import PlatoonVectorEnv

    base, _, _ = _rss_mb()
    env = PlatoonVectorEnv(num_envs=batch)
    env.reset(seed=0)
    actions = np.zeros((batch, env.config.n_followers), dtype=np.float32)
    for _ in range(2 * env.config.n_steps + 2):
        env.step(actions)
    current, peak, how = _rss_mb()
    out: dict[str, Any] = {"after_imports_mb": base, "peak_mb": peak, "end_mb": current,
                           "method": how}
    try:
        import psutil

        out["psutil_end_mb"] = psutil.Process().memory_info().rss / 2**20
    except ImportError:
        pass
    print(json.dumps(out))


def measure_rss(batch: int, psutil_missing: bool = False) -> dict[str, Any]:
    """:func:`rss_child` in a fresh interpreter (the installed package, any directory).
    ``psutil_missing``: hide psutil from the child too (as this process has)."""
    code = f"from platoon_env.bench import rss_child; rss_child({int(batch)})"
    if psutil_missing:
        code = "import sys; sys.modules['psutil'] = None; " + code
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True)
    result: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


# ---------------------------------------------------------------- rows and report
@dataclass
class Row:
    """One comparison: ``value`` (a ratio, a fraction or MB; None when not measured)
    against ``target``; ``met`` None for information rows and rows not measured."""

    name: str
    value: float | None
    shown: str
    target: str
    met: bool | None
    note: str = ""

    @property
    def verdict(self) -> str:
        if self.value is None:
            return "not measured"
        if self.met is None:
            return "(info)"
        return "target met" if self.met else "missed"


def _not_measured(name: str, target: str, why: str) -> Row:
    return Row(name, None, "not measured", target, None, why)


def _load_average() -> str:
    try:
        return "{:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except (AttributeError, OSError):  # not on every platform
        return "n/a"


def _fmt_ratio(r: float) -> str:
    return f"{r:.2f}x" if r < 10 else f"{r:.1f}x"


def _table(header: Sequence[str], lines: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(cells) + " |" for cells in lines]
    return "\n".join(out)


def core_blocks(batch: int, n: int, budget: float, reps: int) -> dict[str, float]:
    """Milliseconds per call of the core of a VectorEnv step (``sim.step_observe`` with
    the float32 observations) of B platoons of N followers, in blocks of
    ``sim.STEP_BLOCK_VEHICLES`` vehicles (the default) and in one block, interleaved."""
    from platoon_env import sim

    _, env = vector_env_step(batch, n)
    model, state = env.batch.model, env.batch.state
    u0 = np.zeros(state.u_prev[:, 1:].shape)
    buffer = sim.fields_buffer(model, batch)

    def run(block: int | None) -> Callable[[], Any]:
        def core() -> None:
            obs = np.empty((batch, n, sim.OBS_DIM), dtype=np.float32)
            sim.step_observe(model, state, u0, out=buffer, observations=obs,
                             block_vehicles=block)
        return core

    t = interleaved({f"blocks of {sim.STEP_BLOCK_VEHICLES} vehicles": run(None),
                     "one block": run(batch * (n + 1))}, budget, reps)
    return {k: 1e3 * v for k, v in t.items()}


def _scaling_row(batch: int, scaling_n: Sequence[int], sweep: dict[int, float],
                 info: bool) -> tuple[Row, dict[int, float], list[str]]:
    """The spread row of one sweep (seconds per step by N), its seconds per
    vehicle-step, and its note on the fixed cost; ``info``: an (info) row."""
    per_vehicle = {n: sweep[n] / (batch * n) for n in scaling_n}
    covered = [n for n in scaling_n if n >= SCALING_FROM]
    lo, hi = (covered[0], covered[-1]) if covered else (SCALING_FROM, max(SCALING_N))
    name = f"cost per vehicle-step, N={lo}..{hi}, batch {batch}: max / min"
    if len(covered) < 2:
        return (_not_measured(name, "<= 1.5x", f"needs two N >= {SCALING_FROM} in "
                              f"--scaling-n (got {','.join(map(str, scaling_n))})"),
                per_vehicle, [])
    cost = [per_vehicle[n] for n in covered]
    spread = max(cost) / min(cost)
    worst = max(covered, key=per_vehicle.__getitem__)
    best = min(covered, key=per_vehicle.__getitem__)
    row = Row(name, spread, _fmt_ratio(spread), "(info)" if info else "<= 1.5x",
              None if info else spread <= TARGETS["scaling"],
              f"costliest at N={worst}, cheapest at N={best}")
    notes = []
    n0 = scaling_n[0]
    if n0 < lo:  # the step of the fewest followers is almost all fixed cost
        fixed = sweep[n0]
        notes.append(
            f"fixed cost of a VectorEnv step at batch {batch} (the N={n0} step): "
            f"{1e6 * fixed:.0f} us, {1e9 * fixed / (batch * lo):.0f} of the "
            f"{1e9 * per_vehicle[lo]:.0f} ns per vehicle-step at N={lo}; at N={best} "
            f"{1e9 * per_vehicle[best]:.0f} ns")
    return row, per_vehicle, notes


def _scaling_table(scaling_n: Sequence[int], sweep: dict[int, float], batch: int) -> str:
    per_vehicle = {n: sweep[n] / (batch * n) for n in scaling_n}
    n0, n_last = scaling_n[0], scaling_n[-1]
    lines = []
    for n in scaling_n:
        prev = f"{sweep[n] / sweep[n // 4]:.1f}" if n // 4 in sweep else "-"
        lines.append((str(n), f"{1e3 * sweep[n]:.3f}", f"{sweep[n] / sweep[n0]:.1f}", prev,
                      f"{1e9 * per_vehicle[n]:.1f}",
                      f"{per_vehicle[n_last] / per_vehicle[n]:.2f}"))
    return _table(("N", "ms per step", f"step time / that at N={n0}",
                   "step time / that at N/4 (linear: 4)", "ns per vehicle-step",
                   f"vehicle-steps/s / that at N={n_last}"), lines)


# ---------------------------------------------------------------- the speed suite
def add_speed_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The speed benchmark's options (the default suite of ``platoon-env bench``)."""
    g = p.add_argument_group("speed benchmark (the default suite)")
    g.add_argument("--quick", action="store_true",
                   help="shorter timings: 0.25 s x 3 repeats instead of 1 s x 5 (~30 s)")
    g.add_argument("--profile", action="store_true", help="print cProfile tops too")
    g.add_argument("--batch", type=int, default=16384,
                   help="batch of the VectorEnv rows and the RSS run (default 16384)")
    g.add_argument("--scaling-batch", type=_int_list, default=list(SCALING_BATCHES),
                   metavar="B,B,...",
                   help="fixed batches of the N sweep; the first carries the target, the "
                        "others are (info) rows (default "
                        f"{','.join(map(str, SCALING_BATCHES))})")
    g.add_argument("--scaling-n", type=_int_list, default=list(SCALING_N), metavar="N,N,...",
                   help="follower counts of the N sweep (default "
                        f"{','.join(map(str, SCALING_N))}; the spread target covers "
                        f"N >= {SCALING_FROM})")
    g.add_argument("--budget", type=float, default=None, metavar="SECONDS",
                   help="seconds per timing repeat (overrides --quick's and the default)")
    g.add_argument("--repeats", type=int, default=None,
                   help="timing repeats, the best kept (overrides --quick's and the default)")
    g.add_argument("--no-rss", action="store_true", help="skip the peak-RSS subprocess")
    g.add_argument("--json", type=str, default=None, metavar="PATH",
                   help="also write the raw results to this file")
    g.add_argument("--require", type=_reference_list, default=[], metavar="NAME,...",
                   help="exit 1 (before timing anything) when one of these references "
                        f"cannot be imported: {', '.join(REFERENCES)}")
    g.add_argument("--strict", action="store_true",
                   help=f"--require {','.join(BENCH_EXTRA)} (the whole bench extra)")
    return p


def run_speed(args: argparse.Namespace) -> int:
    """The speed benchmark (see the module docstring); prints the report, returns the exit
    status: 0, or 1 when a reference named by ``--require`` / ``--strict`` is missing."""
    budget, reps = (0.25, 3) if args.quick else (1.0, 5)
    budget = args.budget if args.budget is not None else budget
    reps = args.repeats if args.repeats is not None else reps
    B, sweep_batches = int(args.batch), list(dict.fromkeys(args.scaling_batch))
    scaling_n = sorted(set(args.scaling_n))
    required = list(dict.fromkeys([*args.require, *(BENCH_EXTRA if args.strict else ())]))

    refs = {name: load_reference(name) for name in REFERENCES}
    print(f"platoon_env benchmark -- {time.strftime('%Y-%m-%d %H:%M')}, {platform.machine()}, "
          f"{os.cpu_count()} CPU cores, Python {platform.python_version()}, "
          f"numpy {np.__version__}; {budget:g} s x {reps} repeats per timing"
          + (" (--quick)" if args.quick else "") + f"; load average {_load_average()}",
          flush=True)
    print()
    print("References (imported in this run; a missing one is not measured):")
    print()
    print(_table(("reference", "status", "used for"),
                 [(r.name, r.status, r.used_for) for r in refs.values()]))
    print(flush=True)
    missing = [n for n in required if not refs[n].available]
    if missing:
        for n in missing:
            print(f"error: required reference {n} cannot be imported: {refs[n].error}",
                  file=sys.stderr)
        return 1

    raw: dict[str, Any] = {"budget_s": budget, "repeats": reps,
                           "references": {n: r.status for n, r in refs.items()}}
    rows: list[Row] = []
    profiles: list[str] = []
    notes: list[str] = []

    # 1. ParallelEnv vs MPE -------------------------------------------------
    ours1 = parallel_env_step()
    mpe_name = "ParallelEnv N=4 (paper_random) env-steps/s vs mpe2 simple_spread (N=4, cont.)"
    ref = refs["mpe2"]
    if ref.available:
        mpe_name = mpe_name.replace("simple_spread", ref.detail)
        t = interleaved({"ours": ours1, "mpe": mpe_step(ref)}, budget, reps, warmup=200)
        raw["parallel_env_steps_per_s"] = 1 / t["ours"]
        raw["mpe_simple_spread_steps_per_s"] = 1 / t["mpe"]
        raw["mpe_env"] = f"mpe2 {ref.version} {ref.detail}"
        r = t["mpe"] / t["ours"]
        rows.append(Row(mpe_name, r, _fmt_ratio(r), ">= 10x", r >= TARGETS["mpe"],
                        f"mpe2 {ref.version} {ref.detail}"))
    else:
        raw["parallel_env_steps_per_s"] = 1 / per_call(ours1, budget, reps, warmup=200)
        rows.append(_not_measured(mpe_name, ">= 10x", f"mpe2 not importable: {ref.error}"))
    if args.profile:
        profiles.append("ParallelEnv.step, N=4, batch of one\n" + profile(ours1, 20000))

    # 2. VectorEnv at B vs the floor, VMAS and the SB3 VecEnv ----------------
    step_b, env_b = vector_env_step(B, 4)
    vb_reps = max(reps, 3) if args.repeats is None else reps
    pairs = {layout: interleaved({"ours": step_b, "floor": floor}, budget, vb_reps)
             for layout, floor in numpy_floor_steps(B, 4).items()}
    floors = {layout: t["floor"] for layout, t in pairs.items()}
    floor_layout = min(floors, key=floors.__getitem__)
    # both sides of the ratio from the same interleaved pair (the faster floor's)
    t_vec, t_floor = pairs[floor_layout]["ours"], floors[floor_layout]
    raw["vector_env_platoon_steps_per_s"] = B / t_vec
    raw["numpy_floor_platoon_steps_per_s"] = {k: B / v for k, v in floors.items()}
    r = t_floor / t_vec
    rows.append(Row(f"PlatoonVectorEnv B={B} N=4 (obs+rew+infos) vs bare ZOH floor "
                    "X @ Ad.T + U * Bd", r, f"{100 * r:.0f} %", ">= 25 % of floor",
                    r >= TARGETS["floor"], f"floor layout {floor_layout}"))
    try:
        parts = breakdown(env_b, step_b, budget, vb_reps)
    except AttributeError as exc:
        notes.append(f"step breakdown not measured: {exc}")
    else:
        bd = {k: 1e3 * v for k, v in parts.items()}
        bd["adapter (actions, autoreset, reward sum, infos)"] = (
            bd["env.step"] - bd["core (sim.step_observe with the observations)"])
        bd["numpy floor"] = 1e3 * t_floor
        raw["breakdown_ms"] = bd
    if args.profile:
        profiles.append(f"PlatoonVectorEnv.step, B={B}, N=4\n" + profile(step_b, 100))

    vmas_name = f"PlatoonVectorEnv B={B} N=4 vs VMAS simple_spread (4 agents, CPU)"
    ref = refs["vmas"]
    if ref.available:
        t = interleaved({"ours": step_b, "vmas": vmas_step(ref, B)}, budget * 2, vb_reps,
                        warmup=5)
        import torch

        raw["vmas_simple_spread_env_steps_per_s"] = B / t["vmas"]
        raw["torch_threads"] = torch.get_num_threads()
        r = t["vmas"] / t["ours"]  # each ratio from its own interleaved pair
        rows.append(Row(vmas_name, r, _fmt_ratio(r), ">= 20x", r >= TARGETS["vmas"],
                        f"vmas {ref.version}; VMAS at {t['vmas'] / t_floor:.1f}x the floor's "
                        "time"))
    else:
        rows.append(_not_measured(vmas_name, ">= 20x", f"vmas not importable: {ref.error}"))

    sb3_name = f"SB3 VecEnv B={B} ({4 * B} sub-envs) vs PlatoonVectorEnv, same batch"
    ref = refs["sb3"]
    try:
        if not ref.available:
            raise ImportError(ref.error)
        sb = sb3_vec_env_step(B)
    except ImportError as exc:
        rows.append(_not_measured(sb3_name, "(info)", f"SB3 VecEnv not importable: {exc}"))
    else:
        t = interleaved({"ours": step_b, "sb3": sb}, budget * 2, vb_reps)
        raw["sb3_vec_env_vehicle_steps_per_s"] = 4 * B / t["sb3"]
        r = t["ours"] / t["sb3"]
        rows.append(Row(sb3_name, r, _fmt_ratio(r), "(info)", None,
                        "a list of per-vehicle info dicts every step"))
        del sb
    del step_b, env_b

    # 3. scaling in N, at each sweep batch (the first carries the target) -------
    sweeps: dict[int, dict[int, float]] = {}
    for i, sb in enumerate(sweep_batches):
        sweep_fns = {n: vector_env_step(sb, n)[0] for n in scaling_n}
        sweeps[sb] = interleaved(sweep_fns, budget / 2, 2 * reps)
        del sweep_fns
        row, per_vehicle, sweep_notes = _scaling_row(sb, scaling_n, sweeps[sb], i > 0)
        rows.append(row)
        notes.extend(sweep_notes)
        raw.setdefault("scaling_by_batch", {})[sb] = {
            "ms_per_step": {n: 1e3 * t for n, t in sweeps[sb].items()},
            "ns_per_vehicle_step": {n: 1e9 * c for n, c in per_vehicle.items()},
            "per_vehicle_cost_spread": row.value}
        if i == 0:  # the target's batch, under the keys of earlier runs too
            raw["scaling_batch"] = sb
            raw["scaling_ms_per_step"] = {n: 1e3 * t for n, t in sweeps[sb].items()}
            raw["scaling_vehicle_steps_per_s"] = {n: 1 / c for n, c in per_vehicle.items()}
            raw["scaling_ns_per_vehicle_step"] = {n: 1e9 * c for n, c in per_vehicle.items()}
            if row.verdict != "not measured":
                raw["scaling_per_vehicle_cost_spread"] = row.value
            if scaling_n[0] < SCALING_FROM:
                raw["scaling_fixed_cost_ms"] = 1e3 * sweeps[sb][scaling_n[0]]
    if args.profile and SCALING_FROM in scaling_n:
        profiles.append(f"PlatoonVectorEnv.step, batch {sweep_batches[0]}, N={SCALING_FROM} "
                        "(the fixed cost)\n"
                        + profile(vector_env_step(sweep_batches[0], SCALING_FROM)[0], 2000))
    n_max, b_max = max(scaling_n), max(sweep_batches)
    blocks = core_blocks(b_max, n_max, budget, reps)
    raw["core_blocks_ms"] = blocks
    notes.append(
        f"the core (sim.step_observe with the observations) at batch {b_max}, N={n_max} "
        f"({b_max * (n_max + 1):,} vehicles): " + ", ".join(
            f"{k} {v:.2f} ms" for k, v in blocks.items()))

    # 4. peak RSS ---------------------------------------------------------------
    rss_name = f"peak RSS of the B={B} run (subprocess)"
    if args.no_rss:
        rows.append(_not_measured(rss_name, "< 300 MB", "--no-rss"))
    else:
        try:
            rss = measure_rss(B, psutil_missing=not refs["psutil"].available)
        except (subprocess.CalledProcessError, ValueError, OSError) as exc:
            err = getattr(exc, "stderr", "") or ""
            rows.append(_not_measured(rss_name, "< 300 MB", f"RSS child failed: {exc} "
                                      + (err.strip().splitlines() or [""])[-1]))
        else:
            raw["rss_mb"] = rss
            note = (f"{rss['after_imports_mb']:.0f} MB after imports; {rss['method']}"
                    + (f"; psutil RSS at the end {rss['psutil_end_mb']:.0f} MB"
                       if "psutil_end_mb" in rss else "; psutil not installed"))
            rows.append(Row(rss_name, rss["peak_mb"], f"{rss['peak_mb']:.0f} MB", "< 300 MB",
                            rss["peak_mb"] < TARGETS["rss_mb"], note))

    # report ------------------------------------------------------------------
    print("Ratios (both sides measured in this run, repeats interleaved, best kept):")
    print()
    print(_table(("comparison", "measured", "target", "verdict", "note"),
                 [(r.name, r.shown, r.target, r.verdict, r.note) for r in rows]))
    print()
    for sweep_batch, sweep in sweeps.items():
        print(f"Scaling in N (PlatoonVectorEnv, batch {sweep_batch} platoons"
              + ("" if sweep_batch == sweep_batches[0]
                 else "; (info), beside the target's batch")
              + "):")
        print()
        print(_scaling_table(scaling_n, sweep, sweep_batch))
        print()
    print("Raw rates on this machine (context for the ratios):")
    print()
    print(f"- ParallelEnv: {raw['parallel_env_steps_per_s']:,.0f} env-steps/s"
          + (f"; {raw['mpe_env']}: {raw['mpe_simple_spread_steps_per_s']:,.0f}"
             if "mpe_simple_spread_steps_per_s" in raw else ""))
    print(f"- PlatoonVectorEnv B={B}: {raw['vector_env_platoon_steps_per_s']:,.0f} "
          "platoon-steps/s; " + "; ".join(
              f"floor {k}: {v:,.0f}" for k, v in raw["numpy_floor_platoon_steps_per_s"].items())
          + (f"; VMAS: {raw['vmas_simple_spread_env_steps_per_s']:,.0f} env-steps/s "
             f"(torch threads: {raw['torch_threads']})"
             if "vmas_simple_spread_env_steps_per_s" in raw else ""))
    if "sb3_vec_env_vehicle_steps_per_s" in raw:
        print(f"- SB3 VecEnv B={B}: {raw['sb3_vec_env_vehicle_steps_per_s']:,.0f} "
              "vehicle-steps/s")
    if "breakdown_ms" in raw:
        print(f"- one PlatoonVectorEnv step at B={B}: " + ", ".join(
            f"{k} {v:.2f} ms" for k, v in raw["breakdown_ms"].items()))
    for note in notes:
        print(f"- {note}")
    vs = raw["scaling_vehicle_steps_per_s"]
    print(f"- N sweep at batch {sweep_batches[0]}: "
          + ", ".join(f"N={n}: {vs[n]:,.0f} vehicle-steps/s" for n in scaling_n))
    print(f"- load average at the end: {_load_average()} (1, 5, 15 min)")
    for p in profiles:
        print()
        print(p)
    sys.stdout.flush()
    raw["rows"] = [{"name": r.name, "value": r.value, "target": r.target,
                    "verdict": r.verdict, "note": r.note} for r in rows]
    if args.json:
        with open(args.json, "w") as f:
            json.dump(raw, f, indent=2, default=str)
    return 0


# ---------------------------------------------------------------- the NashConv suite
def nashconv_config(n: int, heterogeneous: bool, dt: float, horizon: float) -> Any:
    """The long platoon of the NashConv timing: N followers at random gaps of 2.5-4 m,
    weights omega in [3, 8], mu = 5 (``heterogeneous``: lags tau_i in [0.3, 0.8])."""
    from platoon_env.config import PlatoonConfig

    rng = np.random.default_rng(0)
    tau = tuple(rng.uniform(0.3, 0.8, n)) if heterogeneous else 0.5
    x0 = np.zeros((n + 1, 3))
    x0[:, 1] = 2.0
    x0[1:, 0] = -np.cumsum(rng.uniform(2.5, 4.0, n))
    x0[1:, 1] += rng.uniform(-0.5, 0.5, n)
    return PlatoonConfig(
        n_followers=n, tau=tau, leader_tau=0.5, spacing=2.0, safe_distance=1.0,
        omega=tuple(rng.uniform(3.0, 8.0, n)), mu=5.0, horizon=horizon, dt=dt,
        initial_state=x0, name=f"bench_n{n}",
    )


def add_nashconv_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Options of ``platoon-env bench nashconv``."""
    p.add_argument("--n", type=int, default=100, help="followers (default 100)")
    p.add_argument("--dt", type=float, default=0.01, help="step [s] (default 0.01)")
    p.add_argument("--horizon", type=float, default=10.0, help="T [s] (default 10)")
    p.add_argument("--heterogeneous", action="store_true", help="random lags per vehicle")
    p.add_argument("--repeat", type=int, default=3, help="best-response timing repeats")
    p.add_argument("--policies", default="nash_discrete,nash_discrete_relative,linear,zero",
                   help="comma-separated baseline names")
    return p


def run_nashconv(args: argparse.Namespace) -> int:
    """Per policy: the rollout time (env steps + the policy's actions, solve at reset
    included), the closed-form best-response time of all N vehicles (vectorised over
    time) under both efforts, and NashConv; then ``nash_conv`` end to end."""
    from baselines import make_baseline
    from platoon_env.best_response import best_response
    from platoon_env.nashconv import nash_conv
    from platoon_env.policy import rollout

    cfg = nashconv_config(args.n, args.heterogeneous, args.dt, args.horizon)
    print(f"N = {cfg.n_followers} followers, K = T/dt = {cfg.n_steps} steps, "
          f"{'heterogeneous' if args.heterogeneous else 'homogeneous'} lags")
    print(f"{'policy':26s} {'rollout [s]':>12s} {'BR abs [s]':>11s} {'BR rel [s]':>11s} "
          f"{'NashConv abs':>13s} {'NashConv rel':>13s}")
    for name in [s.strip() for s in args.policies.split(",") if s.strip()]:
        t0 = time.perf_counter()
        r = rollout(cfg, make_baseline(name, cfg), seed=0)
        t_roll = time.perf_counter() - t0
        times, ncs = [], []
        for effort in ("absolute", "relative"):
            best = math.inf
            for _ in range(max(1, args.repeat)):
                t1 = time.perf_counter()
                br = best_response(cfg, r.x[0], r.u, effort=effort)
                best = min(best, time.perf_counter() - t1)
            times.append(best)
            pi = r.pi if effort == cfg.effort else nash_conv(
                cfg, make_baseline(name, cfg), effort=effort).pi_policy[0]
            ncs.append(float((pi - br.pi).sum()))
        print(f"{name:26s} {t_roll:12.3f} {times[0]:11.4f} {times[1]:11.4f} "
              f"{ncs[0]:13.4e} {ncs[1]:13.4e}", flush=True)
    t0 = time.perf_counter()
    res = nash_conv(cfg, make_baseline("nash_discrete", cfg))
    print(f"\nnash_conv(config, nash_discrete) end to end: {time.perf_counter() - t0:.3f} s, "
          f"NashConv = {res.mean:.3e} ({res.method})")
    return 0


# ---------------------------------------------------------------- wiring
def add_bench_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``platoon-env bench``'s options and suites on an ``argparse`` (sub)parser: the
    speed benchmark's options on ``p`` itself, and the suites ``nashconv`` and ``rl``
    (:func:`platoon_env.rl.bench.add_rl_bench_arguments`) as sub-commands."""
    add_speed_arguments(p)
    suites = p.add_subparsers(dest="suite", metavar="SUITE", required=False,
                              help="nashconv or rl (default: the speed benchmark)")
    add_nashconv_arguments(suites.add_parser(
        "nashconv", help="NashConv and best-response times of the baselines on a long "
        "platoon", description=run_nashconv.__doc__))
    from platoon_env.rl.bench import add_rl_bench_arguments as add_rl_arguments  # no torch

    add_rl_arguments(suites.add_parser(
        "rl", help="the RL targets: PPO training time, PI vs the exact Nash, NashConv "
        "(needs the rl extra)", description="The RL targets (platoon_env.rl.bench)."))
    return p


def run_bench(args: argparse.Namespace) -> int:
    """Handler of :func:`add_bench_arguments`: runs the suite ``args.suite`` (default the
    speed benchmark) and returns its exit status."""
    suite = getattr(args, "suite", None)
    if suite == "nashconv":
        return run_nashconv(args)
    if suite == "rl":
        from platoon_env.rl.bench import run_rl_bench as run_rl

        return int(run_rl(args))
    return run_speed(args)


def bench_main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """``platoon-env bench`` as a program of its own (``scripts/benchmark.py``)."""
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bench_arguments(p)
    return run_bench(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(bench_main())
