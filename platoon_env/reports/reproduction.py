"""The main job: reproduce the paper's Section V example in the env, compare every
controller on it and on a seeded batch of random scenarios, and write a Markdown report
with figures that says which of the paper's claims the env confirms.

Everything is measured in the env (``platoon_env.analysis.rollout.rollout``,
``platoon_env.analysis.evaluation``; figures by ``platoon_env.reports.plots``); the paper's formulas
only supply the *predicted* curves drawn over the integrated ones. Library code: the
``platoon-env reproduce`` command is a thin wrapper around :func:`reproduce`.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import secrets
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from platoon_env.analysis import evaluation as ev
from platoon_env.analysis.rollout import Rollout, rollout
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.files import check_output_dir
from platoon_env.core.scenarios import paper_example, paper_random
from platoon_env.reports import plots
from platoon_env.zoo.specs import SHIPPED_POLICY, default_policies, evaluate

F64 = NDArray[np.float64]


@dataclass
class Claim:
    """One claim of the paper and what the env measured."""

    claim: str
    where: str
    measured: str
    verdict: str  # "confirmed", "not confirmed", "confirmed with a correction"


@dataclass
class ReproduceResult:
    out: Path
    claims: list[Claim]
    tables: dict[str, ev.EvaluationTable]
    figures: list[Path]
    numbers: dict[str, Any] = field(default_factory=dict)
    wall_time: float = 0.0


#: The controllers of the comparison tables (registry names; the shipped RL agent is
#: added when available). Aliases
#: (e.g. ``nash_discrete`` = ``nash_discrete_absolute`` under eq. cost) are left out.
MAIN_POLICIES = (
    "zero",
    "linear",
    "paper_nash",
    "paper_estimated_nash",
    "paper_estimated_nash_tv",
    "nash_continuous_absolute",
    "nash_continuous_relative",
    "nash_discrete_absolute",
    "nash_discrete_relative",
    "nash_discrete_terminal_ca_absolute",
    "nash_discrete_absolute_cl",
    "collision_nash_running",
)

#: The numerical equilibria of the collision-avoidance game drawn in Fig. 3 / Fig. 4
#: (``collision_nash_terminal`` is the same equilibrium as
#: ``nash_discrete_terminal_ca_absolute``, by an independent solver: compared below).
CA_POLICIES = ("collision_nash_terminal", "collision_nash_running")


def _log(msg: str, quiet: bool) -> None:
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


def _first_collision(r: Rollout) -> dict[int, float]:
    """vehicle -> first sampled time [s] at which its gap was below r_i."""
    gaps = r.x[:, :-1, 0] - r.x[:, 1:, 0]
    below = gaps < np.asarray(r.config.safe_distance)
    out = {}
    for i in range(below.shape[1]):
        idx = np.flatnonzero(below[:, i])
        if idx.size:
            out[i + 1] = float(r.t[idx[0]])
    return out


def _traj_collisions(x: F64, t: F64, safe: Any) -> dict[int, float]:
    gaps = x[:, :-1, 0] - x[:, 1:, 0]
    below = gaps < np.asarray(safe)
    return {i + 1: float(t[np.flatnonzero(below[:, i])[0]])
            for i in range(below.shape[1]) if below[:, i].any()}


def _fmt_coll(c: dict[int, float]) -> str:
    return ", ".join(f"vehicle {i} at t = {t:.2f} s" for i, t in c.items()) or "none"


def reproduce(
    out: str | Path = "out",
    *,
    n_random: int = 20,
    dt: float = 0.01,
    nashconv: bool = True,
    include_rl: bool = True,
    quiet: bool = False,
    workers: int | None = None,
) -> ReproduceResult:
    """Run the main job and write ``out/report.md``, figures and tables.

    The files appear together or not at all (:func:`staged_folder`): an error or
    Ctrl-C before the report is complete leaves ``out`` as it was.

    Args:
        out: output folder (created; must not be an existing file).
        n_random: number of seeded random scenarios around the paper example (seeds
            0..n_random-1 of ``paper_random``, dt = 0.1; 0: no such table).
        dt: the paper example's env step (default 0.01).
        nashconv: compute NashConv for every row.
        include_rl: add the shipped PPO agent when the ``rl`` extra is installed.
        quiet: no progress output.
        workers: processes that compute the comparison tables and draw their figures
            beside the main process (default: 2, or 0 on a 1-CPU machine; 0: all in
            this process). The report is the same for every value.
    """
    final = Path(out)
    if n_random < 0:
        raise ValueError(f"n_random must be >= 0, got {n_random}")
    if workers is not None and workers < 0:
        raise ValueError(f"workers must be >= 0, got {workers}")
    problem = check_report_folder(final)
    if problem is not None:  # before a minute of work, not after it
        raise OutputLocationError(problem)
    with staged_folder(final) as work:
        with _Pool(_default_workers() if workers is None else workers) as pool:
            return _run(final, work, pool, n_random=n_random, dt=dt, nashconv=nashconv,
                        include_rl=include_rl, quiet=quiet)


#: What a report folder holds: files by glob pattern, and its one subfolder.
REPORT_FILES = ("report.md", "numbers.json", "fig*.png", "comparison_*.md",
                "comparison_*.csv", "comparison_*.json")
REPORT_FOLDERS = ("rollouts",)


class OutputLocationError(OSError):
    """An output folder where the results cannot be written or moved into place; the
    message names the path and what is in the way."""


def check_report_folder(final: str | Path, files: Sequence[str] = REPORT_FILES,
                        folders: Sequence[str] = REPORT_FOLDERS) -> str | None:
    """Why the report cannot be published into ``final``, or ``None``: ``final`` is a
    folder or can be made one (:func:`platoon_env.core.files.check_output_dir`), no
    existing entry matching ``files`` is a folder, and none of ``folders`` is a file."""
    final = Path(final)
    fixed = tuple(f for f in files if not any(c in f for c in "*?["))
    problem = check_output_dir(final, files=fixed)
    if problem is not None or not final.is_dir():
        return problem
    for pattern in files:
        for match in final.glob(pattern):
            if match.is_dir():
                return (f"{str(match)!r} is a folder; the output file {match.name!r} "
                        "cannot replace it")
    for name in folders:
        if (final / name).exists() and not (final / name).is_dir():
            return f"{str(final / name)!r} is a file; the output folder {name!r} needs its place"
    return None


@contextlib.contextmanager
def staged_folder(final: str | Path) -> Iterator[Path]:
    """Write a folder's files all at once: the block writes into the yielded staging
    folder (hidden, next to ``final``, so renames stay on one file system); when it
    ends, the files move into ``final`` -- one rename when ``final`` is new or empty,
    else file by file with ``report.md`` last and Ctrl-C held until done (other files
    already in ``final`` stay). If the block raises (Ctrl-C included), the staging
    folder is removed and ``final`` is left as it was. If the files cannot move into
    ``final`` (a folder where a file goes, ...), nothing is moved,
    :class:`OutputLocationError` says what is in the way, and the complete results stay
    in the staging folder it names.
    """
    final = Path(final)
    if final.exists() and not final.is_dir():
        raise NotADirectoryError(f"{str(final)!r} exists and is not a folder")
    problem = check_output_dir(final)
    if problem is not None:
        raise OutputLocationError(problem)
    final.parent.mkdir(parents=True, exist_ok=True)
    work = _staging_dir(final)
    try:
        yield work
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    _publish(work, final)


def _staging_dir(final: Path) -> Path:
    for _ in range(100):
        work = final.parent / f".{final.name}.partial-{os.getpid()}-{secrets.token_hex(4)}"
        try:
            work.mkdir()
        except FileExistsError:
            continue
        return work
    raise FileExistsError(f"no free staging folder next to {final}")


@contextlib.contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) until the block is done, then raise KeyboardInterrupt."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


def _conflict(work: Path, final: Path) -> str | None:
    """What in ``final`` stands where a staged entry must go, or ``None``."""
    if not final.is_dir():
        return None
    for src in work.rglob("*"):
        dst = final / src.relative_to(work)
        if src.is_file() and dst.is_dir():
            return f"{str(dst)!r} is a folder; the output file {dst.name!r} cannot replace it"
        if src.is_dir() and dst.exists() and not dst.is_dir():
            return f"{str(dst)!r} is a file; the output folder {dst.name!r} needs its place"
    return None


def _publish(work: Path, final: Path) -> None:
    problem = _conflict(work, final)
    if problem is not None:
        raise OutputLocationError(f"{problem}; nothing was moved into {final}, the complete "
                                  f"results are in {work}")
    with _sigint_deferred():
        if final.is_dir() and not any(final.iterdir()):
            final.rmdir()
        if not final.exists():
            os.rename(work, final)
            return
        files = sorted((p for p in work.rglob("*") if p.is_file()),
                       key=lambda p: (p.name == "report.md" and p.parent == work, str(p)))
        for src in files:
            dst = final / src.relative_to(work)
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
        shutil.rmtree(work, ignore_errors=True)


# ---------------------------------------------------------------- parallel parts
def _default_workers() -> int:
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cpus = os.cpu_count() or 1
    return 2 if cpus > 1 else 0


def _worker_init() -> None:
    # Ctrl-C reaches the whole process group: the main process alone handles it (it
    # ends the workers), so a worker never dies half-way with a task unanswered
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _call(fn: Callable[..., Any], args: tuple[Any, ...]) -> tuple[str, Any]:
    """Run one task in a worker; a KeyboardInterrupt (or SystemExit) comes back as a
    value, since the pool's workers pass on only ``Exception``."""
    try:
        return "ok", fn(*args)
    except Exception:
        raise
    except BaseException as exc:
        return "base", type(exc).__name__


class _Done:
    def __init__(self, value: Any) -> None:
        self.value = value

    def get(self) -> tuple[str, Any]:
        return "ok", self.value


class _Task:
    """A result of :class:`_Pool`: computed in a worker, or here when asked for."""

    def __init__(self, fn: Callable[..., Any], args: tuple[Any, ...], pending: Any) -> None:
        self._fn, self._args, self._pending = fn, args, pending

    def result(self) -> Any:
        if self._pending is None:
            self._pending = _Done(self._fn(*self._args))
        kind, value = self._pending.get()
        if kind == "base":
            if value == "KeyboardInterrupt":
                raise KeyboardInterrupt
            raise RuntimeError(f"a worker of the main job ended with {value}")
        return value


class _Pool:
    """Worker processes for the independent parts of the job (``n`` = 0: none, every
    task runs in this process when its result is asked for). Each task is a pure
    function of its arguments, so where it runs changes no number. Leaving the block
    by an exception (Ctrl-C included) ends the workers before the staging folder they
    write into is removed."""

    def __init__(self, n: int) -> None:
        self.n = n
        self._pool: Any = None

    def __enter__(self) -> _Pool:
        if self.n > 0:
            methods = multiprocessing.get_all_start_methods()
            # fork: the workers start with the modules already imported
            ctx = multiprocessing.get_context("fork" if "fork" in methods else None)
            self._pool = ctx.Pool(self.n, initializer=_worker_init)
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if self._pool is None:
            return
        if exc_type is None:
            self._pool.close()
        else:
            self._pool.terminate()
        self._pool.join()

    def submit(self, fn: Callable[..., Any], *args: Any) -> _Task:
        pending = None if self._pool is None else self._pool.apply_async(_call, (fn, args))
        return _Task(fn, args, pending)


def _evaluate_cell(policy: str, config: PlatoonConfig, seeds: list[int | None],
                   nashconv: bool, keep: bool) -> tuple[ev.EvaluationTable, list[Rollout]]:
    """One policy on one scenario: a table of one row, and its episodes if ``keep``."""
    rolls: dict[tuple[str, str], list[Rollout]] = {}
    table = evaluate([policy], [config], seeds=seeds, nashconv=nashconv,
                     rollouts=rolls if keep else None)
    return table, next(iter(rolls.values()), [])


def _cell_cost(policy: str, config: PlatoonConfig, n_seeds: int) -> float:
    """A rough relative cost of a cell, to start the longest first (the order changes
    no result, only how evenly the workers are loaded)."""
    heavy = {"collision_nash_running": 8.0, "nash_discrete_absolute_cl": 3.0,
             SHIPPED_POLICY: 2.0, "nash_discrete_terminal_ca_absolute": 1.5}
    return heavy.get(policy, 1.0) * n_seeds * (config.n_steps + 200)


def _merge_tables(cells: list[ev.EvaluationTable], seeds: list[int | None],
                  nashconv: bool, created: str) -> ev.EvaluationTable:
    """The table ``evaluate(policies, scenarios, seeds)`` makes, from its cells in its
    order (scenario by scenario, policy by policy)."""
    table = ev.EvaluationTable(meta={"seeds": seeds, "scenarios": {}, "nashconv": nashconv,
                                     "created": created})
    for cell in cells:
        table.meta["scenarios"].update(cell.meta["scenarios"])
        table.rows.extend(cell.rows)
        table.episodes.extend(cell.episodes)
    return table


def _run(
    final: Path, out: Path, pool: _Pool, *, n_random: int, dt: float, nashconv: bool,
    include_rl: bool, quiet: bool,
) -> ReproduceResult:
    """The main job, writing into ``out`` (the staging folder) the report of ``final``.
    The comparison tables (step 4), one task per policy and scenario, start first in
    ``pool`` and run while this process checks the paper's claims (steps 1-3)."""
    from platoon_env.baselines import make_baseline

    t_start = time.perf_counter()
    figs: list[Path] = []
    claims: list[Claim] = []
    numbers: dict[str, Any] = {}
    cfg = paper_example(dt=dt)
    cfg_ca = cfg.replace(collision_avoidance="terminal", name="paper_example_ca")
    cfg_run = cfg.replace(collision_avoidance="running", name="paper_example_ca_running")

    policies: list[Any] = list(MAIN_POLICIES)
    if include_rl and SHIPPED_POLICY in default_policies(include_rl=True):
        policies.append(SHIPPED_POLICY)
    groups: list[tuple[str, list[PlatoonConfig], list[int | None], bool]] = [
        ("paper_example", [cfg, cfg_ca, cfg_run], [None], True)]
    if n_random > 0:
        groups.append(("paper_random", [paper_random()], list(range(n_random)), False))
    cells: dict[tuple[str, str], _Task] = {}
    todo = []
    for _, scenarios, seeds, keep in groups:
        for c in scenarios:
            case_seeds = seeds if c.random_init else [None]
            todo += [(_cell_cost(p, c, len(case_seeds)), c.name, p, c, case_seeds, keep)
                     for p in policies]
    if pool.n > 0:
        plots.load_pyplot()  # imported once here, not in every worker
    created = time.strftime("%Y-%m-%d %H:%M:%S")
    for _, name, p, c, case_seeds, keep in sorted(todo, key=lambda t: -t[0]):
        cells[(name, p)] = pool.submit(_evaluate_cell, p, c, case_seeds, nashconv, keep)

    # ------------------------------------------------ 1. the game without CA (Fig. 2)
    _log("[1/5] Theorem 1 on the paper example: published eq. (traj) vs the env", quiet)
    th1: Any = make_baseline("paper_nash", cfg)
    r_th1 = rollout(cfg, th1, name="paper_nash")
    published = th1.published_trajectory()  # (K+1, N+1, 3)
    corrected = th1.predicted_trajectory()
    figs.append(plots.plot_rollout(
        r_th1, out / "fig2_theorem1.png", predicted=published,
        predicted_label="published eq. (traj)",
        title="Fig. 2: Theorem 1 (paper_nash) -- env integration (solid) vs the "
              "published trajectory eq. (traj) (dashed)"))
    err_pub = float(np.abs(published - r_th1.x).max())
    err_cor = float(np.abs(corrected - r_th1.x).max())
    coll_pub = _traj_collisions(published, r_th1.t, cfg.safe_distance)
    coll_env = _first_collision(r_th1)
    dv_pub = (published[:, 1:, 1] - published[:, :1, 1]).min(axis=0)
    dv_env = (r_th1.x[:, 1:, 1] - r_th1.x[:, :1, 1]).min(axis=0)
    yT = r_th1.y[-1]
    numbers["theorem1"] = {
        "max_abs_published_minus_env": err_pub,
        "max_abs_corrected_minus_env": err_cor,
        "published_collisions": coll_pub,
        "env_collisions": coll_env,
        "env_min_gap": r_th1.min_gap.tolist(),
        "published_min_v_minus_v0": dv_pub.tolist(),
        "env_min_v_minus_v0": dv_env.tolist(),
        "env_terminal_error_max": float(np.abs(yT).max()),
        "pi": r_th1.pi.tolist(),
    }
    claims.append(Claim(
        "The followers achieve the desired platoon at T = 10 (Fig. 2).", "Sec. V",
        f"env: max_i |y_i(T)| = {np.abs(yT).max():.3g} (spacing {np.abs(yT[:, 0]).max():.3g} m, "
        f"velocity {np.abs(yT[:, 1]).max():.3g} m/s) -- the terminal penalty omega_i "
        "trades a small error against effort, as eq. (sol-yTT) predicts",
        "confirmed"))
    claims.append(Claim(
        "State trajectories of the equilibrium are eq. (notion-x) / eq. (traj).",
        "Theorem 1",
        f"max |published - env| = {err_pub:.3g} (positions [m]); the integral of the "
        f"controls is Psi(t) e^{{(T-t)A^T}}, not Psi(t): corrected formula vs env "
        f"{err_cor:.2g} (O(dt^2))",
        "not confirmed (corrected formula shipped)"))
    claims.append(Claim(
        "A collision between the leader and vehicle 1 occurs at about t = 5.", "Sec. V, Fig. 2",
        f"published eq. (traj): {_fmt_coll(coll_pub)}; env integration of the same "
        f"controls: {_fmt_coll(coll_env)} (min gaps "
        f"{', '.join(f'{g:.3f}' for g in r_th1.min_gap)} m)",
        "not confirmed: an artefact of eq. (traj)" if not coll_env else "confirmed"))
    claims.append(Claim(
        "Vehicles 3 and 4 brake below the leader's velocity (v_i < v_0).", "Sec. V, Fig. 2",
        "min_t (v_i - v_0): published "
        + ", ".join(f"{v:.2f}" for v in dv_pub) + "; env "
        + ", ".join(f"{v:.2f}" for v in dv_env) + " m/s (vehicle 3 starts at v_3 - v_0 = -0.5)",
        "not confirmed (only in the published formula)"
        if dv_env[3] > -0.1 else "confirmed"))

    # ------------------------------------------------ 2. Nash claims (NashConv)
    _log("[2/5] NashConv of Theorem 1 under both effort terms", quiet)
    from platoon_env.analysis.nashconv import nash_conv

    nc_abs = nash_conv(cfg, make_baseline("paper_nash", cfg), effort="absolute")
    nc_rel = nash_conv(cfg, make_baseline("paper_nash", cfg), effort="relative")
    nc_ex = nash_conv(cfg, make_baseline("nash_discrete", cfg), effort="absolute")
    nca, ncr, nce = (float(n.nash_conv[0]) for n in (nc_abs, nc_rel, nc_ex))
    numbers["nashconv"] = {"paper_nash_absolute": nca, "paper_nash_relative": ncr,
                           "nash_discrete_absolute": nce}
    claims.append(Claim(
        "Theorem 1 is the unique open-loop Nash equilibrium of the game with PI eq. (cost).",
        "Theorem 1",
        f"NashConv of Theorem 1 under eq. (cost) (int u_i^2): {nca:.3g} "
        f"(sum J = {r_th1.pi.sum():.3g}); under int (u_(i-1) - u_i)^2, the integrand its "
        f"proof minimises: {ncr:.2g}; the exact equilibrium of eq. (cost) in "
        f"the env (nash_discrete): {nce:.2g}",
        "not confirmed for eq. (cost); confirmed for the relative-effort game"))

    # ------------------------------------------------ 3. with CA (Fig. 3, Fig. 4)
    _log("[3/5] the estimated Nash strategy eq. (Nash-est-t) with collision avoidance", quiet)
    tv: Any = make_baseline("paper_estimated_nash_tv", cfg_ca)
    r_tv = rollout(cfg_ca, tv, name="paper_estimated_nash_tv")
    pub_tv = tv.published_trajectory()
    figs.append(plots.plot_rollout(
        r_tv, out / "fig3_estimated_nash_tv.png", predicted=pub_tv,
        predicted_label="published eq. (Nash-traj-est-t)",
        title="Fig. 3: eq. (Nash-est-t) -- env integration (solid) vs the published "
              "eq. (Nash-traj-est-t) (dashed)"))
    figs.append(plots.plot_rollout(
        Rollout(config=cfg_ca, policy="published", seed=None, t=r_tv.t, x=pub_tv,
                u=np.zeros((cfg.n_steps, cfg.n_vehicles)), pi=np.full(4, np.nan),
                components={}, min_gap=(pub_tv[:, :-1, 0] - pub_tv[:, 1:, 0]).min(0),
                collided=np.zeros(4, bool), clipped=np.zeros((cfg.n_steps, 4), bool)),
        out / "fig3_published_curve.png",
        title="Fig. 3 as the paper draws it: the published eq. (Nash-traj-est-t) alone "
              "(inputs not shown: no controller produces this curve)"))
    ca_rolls: dict[str, Rollout] = {"paper_estimated_nash_tv": r_tv}
    for label in CA_POLICIES:
        ca_rolls[label] = rollout(cfg_ca, make_baseline(label, cfg_ca), name=label)
    if "collision_nash_running" in ca_rolls:
        figs.append(plots.plot_rollout(
            ca_rolls["collision_nash_running"], out / "fig3_collision_nash_running.png",
            title="numerical open-loop Nash equilibrium with the running collision term "
                  "(env integration)"))
    figs.append(plots.plot_collision_risk(
        cfg, cfg.x0, out / "fig4_collision_risk.png",
        rollouts={k: v for k, v in list(ca_rolls.items())[:3]},
        title="Fig. 4: f(e^{tA} y_i(0)) of eq. (func-f)"))
    t_f, f = plots.collision_risk_curves(cfg, cfg.x0)
    peaks = [float(t_f[np.argmax(f[:, i])]) for i in range(f.shape[1])]
    peak_vals = f.max(axis=0)
    u_max_tv = float(np.abs(r_tv.u[:, 1:]).max())
    coll_tv = _first_collision(r_tv)
    coll_tv_pub = _traj_collisions(pub_tv, r_tv.t, cfg.safe_distance)
    numbers["estimated_nash_tv"] = {
        "max_abs_u": u_max_tv, "env_collisions": coll_tv,
        "published_collisions": coll_tv_pub,
        "max_abs_published_minus_env": float(np.abs(pub_tv - r_tv.x).max()),
        "pi": r_tv.pi.tolist(), "clipped_steps": int(r_tv.clipped.sum()),
    }
    numbers["collision_risk_peaks"] = {"t": peaks, "f": peak_vals.tolist()}
    claims.append(Claim(
        "With eq. (Nash-est-t) the collision between the leader and vehicle 1 is "
        "eradicated and all followers are collision-free.", "Sec. V, Fig. 3",
        f"env: the controls ask for |u| up to {u_max_tv:.4g} m/s^2 at t = 0 (z_i(0) = y_i(0) "
        f"in eq. (Nash-est-t)); integrated: collisions {_fmt_coll(coll_tv)}; "
        f"sum J = {r_tv.pi.sum():.3g}. The published curve eq. (Nash-traj-est-t) "
        f"({'collision-free' if not coll_tv_pub else _fmt_coll(coll_tv_pub)}) is z_i(t), "
        "not the trajectory of these controls",
        "not confirmed" if coll_tv else "confirmed"))
    if "collision_nash_terminal" in ca_rolls:
        # two independent implementations of the terminal-CA equilibrium must agree
        other = rollout(cfg_ca, make_baseline("nash_discrete_terminal_ca", cfg_ca))
        diff = float(np.abs(other.u - ca_rolls["collision_nash_terminal"].u).max())
        numbers["terminal_ca_implementations_max_abs_u_diff"] = diff
        claims.append(Claim(
            "(our check) Two independent solvers of the terminal-CA equilibrium agree.",
            "platoon_env.baselines.nash vs platoon_env.baselines.collision",
            f"max |u difference| = {diff:.2g} m/s^2",
            "confirmed" if diff < 1e-6 else "not confirmed"))
    for label in [k for k in ca_rolls if k.startswith("collision_nash")]:
        r = ca_rolls[label]
        claims.append(Claim(
            f"(our check) The exact (numerical) equilibrium of the CA game, {label}, is "
            "collision-free on the paper example.", "Sec. IV",
            f"collisions {_fmt_coll(_first_collision(r))}, min gap "
            f"{r.min_gap.min():.3f} m, sum J = {r.pi.sum():.4g}",
            "confirmed" if not r.collided.any() else "not confirmed"))
    # ... but not in general: the closing-in scenario of the scenario library
    try:
        from platoon_env.core.scenarios import make_config

        ci = make_config("closing_in")
    except ValueError:
        ci = None
    if ci is not None:
        parts = []
        collided_any = False
        for label, mode in (("nash_discrete", "off"), ("collision_nash_terminal", "terminal"),
                            ("collision_nash_running", "running")):
            c = ci.replace(collision_avoidance=mode)
            r = rollout(c, make_baseline(label, c), name=label)
            collided_any |= bool(r.collided.any() and mode != "off")
            parts.append(f"{label}: {_fmt_coll(_first_collision(r))}")
            numbers.setdefault("closing_in", {})[label] = {
                "collided": r.collided.tolist(), "min_gap": r.min_gap.tolist(),
                "pi": r.pi.tolist()}
        claims.append(Claim(
            "(our check) The CA term of eq. (cost-col) makes the equilibrium avoid "
            "collisions.", "Sec. IV; scenario closing_in",
            "; ".join(parts) + ". The term is a bump of height 1/epsilon around gap = r, "
            "symmetric in the gap: it prices a collision, it does not forbid it "
            "(docs/collision_avoidance.md certifies that no collision-free response is "
            "cheaper)",
            "not confirmed in general" if collided_any else "confirmed"))
    claims.append(Claim(
        "f(e^{tA} y_i(0)) peaks for vehicles 1, 2, 4 at about t = 4, 8, 6; vehicle 3 "
        "faces no collision risk.", "Sec. V, Fig. 4",
        "peak times " + ", ".join(f"v{i + 1}: {p:.2f} s" for i, p in enumerate(peaks))
        + "; peak values " + ", ".join(f"{v:.3g}" for v in peak_vals)
        + f" (f <= 1/epsilon^2 = {1 / cfg.epsilon**2:.4g}; epsilon = {cfg.epsilon} is our "
        "choice, the paper gives none: peak times do not depend on it)",
        _peak_verdict(peaks, peak_vals)))

    # ------------------------------------------------ 4. comparison tables
    _log("[4/5] comparison of every controller (paper example, with CA, random starts)",
         quiet)
    tables: dict[str, ev.EvaluationTable] = {}
    rolls: dict[tuple[str, str], list[Rollout]] = {}
    drawn: list[_Task] = []
    for name, scenarios, seeds, keep in groups:
        cell_tables: list[ev.EvaluationTable] = []
        for c in scenarios:
            for p in policies:
                cell, kept = cells[(c.name, p)].result()
                cell_tables.append(cell)
                if keep:
                    rolls[(cell.rows[0]["policy"], c.name)] = kept
                if not quiet:
                    print(ev._progress_line(cell.rows[0]), flush=True)
        tables[name] = _merge_tables(cell_tables, seeds, nashconv, created)
        if name == "paper_example":
            drawn += [pool.submit(plots.run_plot_job, job)
                      for job in plots.plot_jobs(rolls, out / "rollouts", tables[name])]
    for name, table in tables.items():
        ev.write_tables(table, out, stem=f"comparison_{name}")
    figs.extend(task.result() for task in drawn)

    # ------------------------------------------------ 5. the report
    _log("[5/5] writing the report", quiet)
    wall = time.perf_counter() - t_start
    result = ReproduceResult(out=final, claims=claims, tables=tables,
                             figures=[final / p.relative_to(out) for p in figs],
                             numbers=numbers, wall_time=wall)
    (out / "numbers.json").write_text(json.dumps(_jsonable(numbers), indent=2))
    (out / "report.md").write_text(render_markdown(result, cfg))
    return result


def _peak_verdict(peaks: Sequence[float], vals: F64) -> str:
    claimed = {0: 4.0, 1: 8.0, 3: 6.0}
    ok = all(abs(peaks[i] - t) <= 1.0 for i, t in claimed.items())
    low3 = vals[2] < 0.05 * vals.max()
    if ok and low3:
        return "confirmed"
    return "partly confirmed" if ok or low3 else "not confirmed"


def _jsonable(o: Any) -> Any:
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.generic):
        return o.item()
    return o


def render_markdown(result: ReproduceResult, cfg: PlatoonConfig) -> str:
    lines = [
        "# Reproduction of the paper's Section V example in platoon_env",
        "",
        f"Generated by `platoon-env reproduce --out {result.out}` in "
        f"{result.wall_time:.1f} s. Paper example: N = 4, tau = 0.5, T = 10, "
        f"dt = {cfg.dt}, epsilon = {cfg.epsilon} (our choice), u_max = {cfg.u_max:g}. "
        "Every number is measured in the env (exact zero-order-hold integration of the "
        "controls); the paper's formulas only supply the dashed curves.",
        "",
        "## The paper's claims, checked",
        "",
        "| claim | where | measured in the env | verdict |",
        "|---|---|---|---|",
    ]
    for c in result.claims:
        lines.append(f"| {c.claim} | {c.where} | {c.measured} | **{c.verdict}** |")
    lines += ["", "## Figures", ""]
    for p in result.figures:
        if p.parent == result.out:
            lines.append(f"![{p.stem}]({p.name})")
            lines.append("")
    for name, table in result.tables.items():
        lines += [f"## Comparison: {name}", "",
                  f"(also `comparison_{name}.csv` / `.json`)", "",
                  ev.format_markdown(table), ""]
    lines += [
        "## Notes", "",
        "* J_i is the env's PI at t = T (`info['pi']`), under the scenario's PI: "
        "`paper_example` is eq. (cost), `paper_example_ca` adds the terminal collision "
        "term of eq. (cost-col), `paper_example_ca_running` the same term integrated over "
        "[0, T]; `paper_random` is eq. (cost) from Gaussian starts around the example "
        "(dt = 0.1, seeds 0..n-1).",
        "* NashConv: sum over vehicles of J_i(policy) - J_i(best response to the others' "
        "realised inputs), in the discretised game the env plays (closed form for the "
        "quadratic PI, numerical with the collision term).",
        "* See docs/baselines.md and docs/collision_avoidance.md for the derivations.",
    ]
    return "\n".join(lines) + "\n"
