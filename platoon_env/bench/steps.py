"""The timed steps of the speed benchmark: the envs, the references, the numpy floor,
the split of one VectorEnv step, the core in blocks, and the peak-RSS child process."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from collections.abc import Callable
from typing import Any

import numpy as np

from platoon_env.bench.references import Reference, import_error
from platoon_env.bench.timing import interleaved


# ---------------------------------------------------------------- the timed steps
def parallel_env_step() -> Callable[[], Any]:
    """One ``PlatoonParallelEnv(paper_random())`` step with zero actions, resets included."""
    from platoon_env.core.scenarios import paper_random
    from platoon_env.envs.parallel import PlatoonParallelEnv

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
    from platoon_env.core.config import PlatoonConfig
    from platoon_env.core.scenarios import paper_random
    from platoon_env.envs.vector import PlatoonVectorEnv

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
    from platoon_env.core.dynamics import zoh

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
    from platoon_env.core import sim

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

    # One torch thread, as numpy runs here: the ratio compares single-threaded engines, and
    # torch's threads would compete for the cores the bench shares with its floor.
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
    for module in ("platoon_env.rl.vec_env", "platoon_env.envs.vector"):
        try:
            return importlib.import_module(module).PlatoonSB3VecEnv
        except (ImportError, AttributeError) as exc:
            errors.append(f"{module}: {import_error(exc)}")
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
    from platoon_env.envs.vector import PlatoonVectorEnv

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


def core_blocks(batch: int, n: int, budget: float, reps: int) -> dict[str, float]:
    """Milliseconds per call of the core of a VectorEnv step (``sim.step_observe`` with
    the float32 observations) of B platoons of N followers, in blocks of
    ``sim.STEP_BLOCK_VEHICLES`` vehicles (the default) and in one block, interleaved."""
    from platoon_env.core import sim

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
