"""Speed of the platoon envs next to the references, measured side by side in one run.

    python scripts/benchmark.py            # full run (a few minutes on 2 cores)
    python scripts/benchmark.py --quick    # shorter timings, smaller scaling batch
    python scripts/benchmark.py --profile  # also print cProfile tops of the hot paths

Prints ratios (measured in this run, on this machine) and the raw rates behind them:

1. ``PlatoonParallelEnv`` (N = 4, batch of one, fixed valid actions, resets included)
   env-steps/s against ``mpe2``'s ``simple_spread_v3`` parallel env (N = 4, continuous).
2. ``PlatoonVectorEnv`` at batch B = 16384, N = 4 (observations, rewards and infos
   included, autoresets included) against the numpy floor ``X = X @ Ad.T + U * Bd``
   on arrays of the same shapes (the fastest of two layouts), and against VMAS on the
   CPU (``simple_spread``, 4 agents, same batch) when ``vmas`` is importable.
3. Vehicle-steps/s against N in {1, 4, 16, 64, 256, 1024} at a fixed batch.
4. Peak RSS of the B = 16384 run, in a subprocess of its own (so the number is that
   run's, not this process's).

Reference packages are in the ``bench`` extra; a missing one turns its row into "n/a".
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import platform
import pstats
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

TARGETS = {"mpe": 10.0, "floor": 0.20, "vmas": 20.0, "rss_mb": 300.0}
SCALING_N = (1, 4, 16, 64, 256, 1024)


# ---------------------------------------------------------------- timing helpers
def per_call(fn: Callable[[], Any], budget_s: float, repeats: int, warmup: int = 3) -> float:
    """Best (smallest) over ``repeats`` of the mean seconds per call, each repeat calling
    ``fn`` for about ``budget_s``. The minimum is the least noisy estimate on a shared
    machine (other processes only ever add time)."""
    for _ in range(warmup):
        fn()
    return min(_mean_call(fn, budget_s) for _ in range(repeats))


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


def paired(
    a: Callable[[], Any], b: Callable[[], Any], budget_s: float, repeats: int, warmup: int = 3
) -> tuple[float, float]:
    """:func:`interleaved` of two functions."""
    t = interleaved({0: a, 1: b}, budget_s, repeats, warmup)
    return t[0], t[1]


@dataclass
class Row:
    name: str
    ratio: float | None  # ours / reference (or fraction of the floor)
    target: str
    met: bool | None
    note: str = ""


def fmt_ratio(r: float | None, pct: bool = False) -> str:
    if r is None:
        return "n/a"
    return f"{100 * r:.0f} %" if pct else f"{r:.1f}x"


# ---------------------------------------------------------------- 1. ParallelEnv vs MPE
def parallel_env_step() -> Callable[[], Any]:
    from platoon_env import PlatoonParallelEnv, paper_random

    env = PlatoonParallelEnv(paper_random())
    env.reset(seed=0)
    actions = {a: np.zeros(1, dtype=np.float32) for a in env.possible_agents}

    def step() -> None:
        _, _, term, trunc, _ = env.step(actions)
        if term["vehicle_1"] or trunc["vehicle_1"]:
            env.reset()

    return step


def mpe_step() -> Callable[[], Any] | None:
    try:
        from mpe2 import simple_spread_v3
    except ImportError:
        return None
    env = simple_spread_v3.parallel_env(N=4, continuous_actions=True)
    env.reset(seed=0)
    actions = {
        a: np.zeros(env.action_space(a).shape, dtype=np.float32) for a in env.possible_agents
    }

    def step() -> None:
        env.step(actions)
        if not env.agents:
            env.reset()

    return step


# ---------------------------------------------------------------- 2. batch of 16384
def vector_env_step(batch: int, n: int, seed: int = 0) -> tuple[Callable[[], Any], Any]:
    from platoon_env import PlatoonConfig, paper_random
    from platoon_env.vector import PlatoonVectorEnv

    cfg = (
        paper_random(action_scale="normalized")
        if n == 4
        else PlatoonConfig(n_followers=n, init_noise=(0.5, 0.5, 0.3), action_scale="normalized")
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
    """Seconds per call of the env's step and of the core's ``sim.step`` and
    ``sim.observe`` on its batch, interleaved (to split a step into core and adapter)."""
    from platoon_env import sim

    model, state = env.batch.model, env.batch.state
    u0 = np.zeros(state.u_prev[:, 1:].shape)
    return interleaved({"env.step": step,
                        "sim.step": lambda: sim.step(model, state, u0),
                        "sim.observe": lambda: sim.observe(model, state)}, budget, reps)


def vmas_step(batch: int) -> Callable[[], Any] | None:
    try:
        import torch
        import vmas
    except ImportError:
        return None
    # One torch thread, as numpy runs here: apples to apples, and with two threads on two
    # cores VMAS was no faster on an idle machine and several times slower on a busy one.
    torch.set_num_threads(1)
    env = vmas.make_env(
        scenario="simple_spread", num_envs=batch, device="cpu", continuous_actions=True,
        n_agents=4, seed=0,
    )
    env.reset()
    actions = [torch.zeros((batch, 2)) for _ in env.agents]

    def step() -> None:
        env.step(actions)

    return step


def sb3_vec_env_step(batch: int) -> Callable[[], Any] | None:
    try:
        from platoon_env.vector import PlatoonSB3VecEnv
    except ImportError:
        return None
    venv = PlatoonSB3VecEnv(num_platoons=batch)
    venv.seed(0)
    venv.reset()
    actions = np.zeros((venv.num_envs, 1), dtype=np.float32)

    def step() -> None:
        venv.step(actions)

    return step


# ---------------------------------------------------------------- 4. RSS child
def _rss_mb() -> tuple[float, float]:
    """(current, peak) RSS of this process [MB]. On Linux from /proc/self/status
    (VmRSS, VmHWM): unlike ``getrusage``'s ru_maxrss, VmHWM starts afresh at exec, so
    the parent's footprint at fork does not leak into the child's peak."""
    try:
        with open("/proc/self/status") as f:
            fields = dict(line.split(":", 1) for line in f if ":" in line)
        return (int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024)
    except OSError:  # not Linux: psutil for the current RSS, ru_maxrss for the peak
        import resource

        import psutil

        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        peak_mb = peak / 2**20 if sys.platform == "darwin" else peak / 1024
        return psutil.Process().memory_info().rss / 2**20, peak_mb


def rss_child(batch: int) -> None:
    """Build the B-platoon VectorEnv, run two full episodes (autoresets included) and
    print JSON with the RSS after imports and the peak RSS of this process [MB]."""
    import platoon_env  # noqa: F401  (everything the env needs, imported first)
    from platoon_env.vector import PlatoonVectorEnv

    base, _ = _rss_mb()
    env = PlatoonVectorEnv(num_envs=batch)
    env.reset(seed=0)
    actions = np.zeros((batch, env.config.n_followers), dtype=np.float32)
    for _ in range(2 * env.config.n_steps + 2):
        env.step(actions)
    _, peak = _rss_mb()
    print(json.dumps({"after_imports_mb": base, "peak_mb": peak}))


def measure_rss(batch: int) -> dict[str, float]:
    out = subprocess.run(
        [sys.executable, __file__, "--rss-child", "--batch", str(batch)],
        check=True, capture_output=True, text=True,
    )
    result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


# ---------------------------------------------------------------- profile
def profile(fn: Callable[[], Any], calls: int, top: int = 12) -> str:
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(calls):
        fn()
    prof.disable()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    return buf.getvalue()


# ---------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="shorter timings (about 1 minute)")
    ap.add_argument("--profile", action="store_true", help="print cProfile tops too")
    ap.add_argument("--batch", type=int, default=16384, help="batch of the vector rows")
    ap.add_argument("--scaling-batch", type=int, default=None,
                    help="fixed batch of the N sweep (default 64)")
    ap.add_argument("--json", type=str, default=None, help="also write results to this file")
    ap.add_argument("--rss-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.rss_child:
        rss_child(args.batch)
        return 0

    budget, reps = (0.25, 3) if args.quick else (1.0, 5)
    sweep_batch = args.scaling_batch or 64
    B = args.batch
    raw: dict[str, Any] = {}
    rows: list[Row] = []
    profiles: list[str] = []

    # 1. ParallelEnv vs MPE -------------------------------------------------
    ours1 = parallel_env_step()
    mpe = mpe_step()
    if mpe is not None:
        t_ours1, t_mpe = paired(ours1, mpe, budget, reps, warmup=200)
        raw["parallel_env_steps_per_s"] = 1 / t_ours1
        raw["mpe_simple_spread_steps_per_s"] = 1 / t_mpe
        r = t_mpe / t_ours1
        rows.append(Row("ParallelEnv N=4 env-steps/s vs mpe2 simple_spread_v3 (N=4, cont.)",
                        r, ">= 10x", r >= TARGETS["mpe"]))
    else:
        t_ours1 = per_call(ours1, budget, reps, warmup=200)
        raw["parallel_env_steps_per_s"] = 1 / t_ours1
        rows.append(Row("ParallelEnv N=4 env-steps/s vs mpe2 simple_spread_v3", None,
                        ">= 10x", None, "mpe2 not installed"))
    if args.profile:
        profiles.append("ParallelEnv.step, N=4, batch of one\n" + profile(ours1, 20000))

    # 2. vector env at B vs floor and VMAS -------------------------------------
    step_b, env_b = vector_env_step(B, 4)
    vb_reps = max(reps, 3)
    floors: dict[str, float] = {}
    t_vecs = []
    for layout, floor in numpy_floor_steps(B, 4).items():
        t_v, floors[layout] = paired(step_b, floor, budget, vb_reps)
        t_vecs.append(t_v)
    t_vec = min(t_vecs)
    raw["vector_env_platoon_steps_per_s"] = B / t_vec
    floor_layout = min(floors, key=floors.__getitem__)
    t_floor = floors[floor_layout]
    raw["numpy_floor_platoon_steps_per_s"] = {k: B / v for k, v in floors.items()}
    r = t_floor / t_vec
    rows.append(Row(f"VectorEnv B={B} N=4 (obs+rew+infos) vs numpy ZOH floor",
                    r, ">= 20 % of floor", r >= TARGETS["floor"],
                    f"floor layout {floor_layout}"))
    # where the vector step's time goes (core pieces, same batch)

    parts = breakdown(env_b, step_b, budget, vb_reps)
    raw["breakdown_ms"] = {k: 1e3 * v for k, v in parts.items()}
    raw["breakdown_ms"]["adapter (actions, reward sum, infos)"] = 1e3 * (
        parts["env.step"] - parts["sim.step"] - parts["sim.observe"])
    raw["breakdown_ms"]["numpy floor"] = 1e3 * t_floor
    if args.profile:
        profiles.append(f"PlatoonVectorEnv.step, B={B}, N=4\n" + profile(step_b, 100))
    vm = vmas_step(B)
    if vm is not None:
        t_v, t_vmas = paired(step_b, vm, budget * 2, vb_reps, warmup=5)
        raw["vmas_simple_spread_env_steps_per_s"] = B / t_vmas
        import torch

        raw["torch_threads"] = torch.get_num_threads()
        r = t_vmas / t_v  # each ratio from its own interleaved pair
        rows.append(Row(f"VectorEnv B={B} N=4 vs VMAS simple_spread (4 agents, CPU)",
                        r, ">= 20x", r >= TARGETS["vmas"],
                        f"VMAS at {t_vmas / t_floor:.1f}x the floor's time"))
        del vm
    else:
        rows.append(Row(f"VectorEnv B={B} N=4 vs VMAS simple_spread", None, ">= 20x", None,
                        "vmas not installed"))
    sb = sb3_vec_env_step(B)
    if sb is not None:
        t_v, t_sb = paired(step_b, sb, budget * 2, vb_reps)
        raw["sb3_vec_env_vehicle_steps_per_s"] = 4 * B / t_sb
        rows.append(Row(f"SB3 VecEnv B={B} ({4 * B} sub-envs) vs VectorEnv, same batch",
                        t_v / t_sb, "(info)", None, "list of per-vehicle info dicts"))
        del sb
    del step_b, env_b

    # 3. scaling in N ----------------------------------------------------------
    sweep_fns = {n: vector_env_step(sweep_batch, n)[0] for n in SCALING_N}
    sweep: dict[int, float] = interleaved(sweep_fns, budget / 2, 2 * reps)
    del sweep_fns
    raw["scaling_batch"] = sweep_batch
    raw["scaling_ms_per_step"] = {n: 1e3 * t for n, t in sweep.items()}
    raw["scaling_vehicle_steps_per_s"] = {n: sweep_batch * n / t for n, t in sweep.items()}
    # linear growth: the cost per vehicle-step stays flat once the per-call overhead
    # (which dominates up to N = 16 at this batch) is amortised
    per_vehicle = {n: sweep[n] / (sweep_batch * n) for n in SCALING_N}
    big = [per_vehicle[n] for n in SCALING_N if n >= 64]
    spread = max(big) / min(big)
    raw["scaling_ns_per_vehicle_step"] = {n: 1e9 * c for n, c in per_vehicle.items()}
    raw["scaling_per_vehicle_cost_spread_n_ge_64"] = spread

    # 4. peak RSS ---------------------------------------------------------------
    rss = measure_rss(B)
    raw["rss_mb"] = rss
    rows.append(Row(f"peak RSS of the B={B} run (subprocess)", None, "< 300 MB",
                    rss["peak_mb"] < TARGETS["rss_mb"],
                    f"{rss['peak_mb']:.0f} MB peak ({rss['after_imports_mb']:.0f} MB after "
                    "imports)"))

    # report ------------------------------------------------------------------
    print(f"platoon_env benchmark -- {time.strftime('%Y-%m-%d')}, {platform.machine()}, "
          f"{os.cpu_count()} CPU cores, Python {platform.python_version()}, "
          f"numpy {np.__version__}" + (" (--quick)" if args.quick else ""))
    print()
    print("| comparison | ratio | target | met | note |")
    print("|---|---|---|---|---|")
    for row in rows:
        pct = "floor" in row.name
        ratio = fmt_ratio(row.ratio, pct) if row.ratio is not None else "-"
        met = "n/a" if row.met is None else ("yes" if row.met else "NO")
        print(f"| {row.name} | {ratio} | {row.target} | {met} | {row.note} |")
    print()
    print(f"Scaling in N (PlatoonVectorEnv, batch {sweep_batch} platoons):")
    print()
    print("| N | step time / that at N=1 | step time / that at N/4 (linear: 4) "
          "| vehicle-steps/s / that at N=1024 |")
    print("|---|---|---|---|")
    vs = raw["scaling_vehicle_steps_per_s"]
    for n in SCALING_N:
        prev = f"{sweep[n] / sweep[n // 4]:.1f}" if n // 4 in sweep else "-"
        print(f"| {n} | {sweep[n] / sweep[1]:.1f} | {prev} | {vs[n] / vs[1024]:.2f} |")
    print()
    print(f"Cost per vehicle-step for N >= 64: max / min = {spread:.2f} (1.00 = exactly linear)")
    print()
    print("Raw rates on this machine (context for the ratios):")
    print()
    bd = raw["breakdown_ms"]
    print(f"- ParallelEnv: {raw['parallel_env_steps_per_s']:,.0f} env-steps/s"
          + (f"; mpe2 simple_spread_v3: {raw['mpe_simple_spread_steps_per_s']:,.0f}"
             if "mpe_simple_spread_steps_per_s" in raw else ""))
    print(f"- VectorEnv B={B}: {raw['vector_env_platoon_steps_per_s']:,.0f} platoon-steps/s; "
          + "; ".join(f"floor {k}: {v:,.0f}"
                      for k, v in raw["numpy_floor_platoon_steps_per_s"].items())
          + (f"; VMAS: {raw['vmas_simple_spread_env_steps_per_s']:,.0f} env-steps/s "
             f"(torch threads: {raw['torch_threads']})"
             if "vmas_simple_spread_env_steps_per_s" in raw else ""))
    if "sb3_vec_env_vehicle_steps_per_s" in raw:
        print(f"- SB3 VecEnv B={B}: {raw['sb3_vec_env_vehicle_steps_per_s']:,.0f} "
              "vehicle-steps/s")
    print(f"- one VectorEnv step at B={B}: " + ", ".join(f"{k} {v:.2f} ms"
                                                       for k, v in bd.items()))
    print("- N sweep: " + ", ".join(f"N={n}: {vs[n]:,.0f} vehicle-steps/s" for n in SCALING_N))
    for p in profiles:
        print()
        print(p)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(raw, f, indent=2, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
