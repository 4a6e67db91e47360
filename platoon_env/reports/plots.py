"""Paper-style figures (PNG) of rollouts and evaluation tables: the matplotlib half of
:mod:`platoon_env.analysis.evaluation`. matplotlib is imported by the plot functions only (with
the ``Agg`` backend unless one is already chosen).

* :func:`plot_rollout`: positions, velocities, accelerations and inputs over time (the
  paper's Fig. 2 and 3), optionally with a predicted trajectory dashed over them;
* :func:`plot_collision_risk`: the collision-risk function f of eq. (func-f) along the
  free response and along integrated trajectories (the paper's Fig. 4), from
  :func:`collision_risk_curves`;
* :func:`plot_pi_bars`: per-vehicle PI bars of a table; :func:`write_plots` all of them
  for the rollouts an evaluation kept (:func:`plot_jobs` lists them as independent jobs).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from platoon_env.analysis.evaluation import EvaluationTable
from platoon_env.analysis.rollout import Rollout
from platoon_env.core import game, sim
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.model import model_of

__all__ = [
    "RISK_PANEL_PREFERENCE",
    "collision_risk_curves",
    "load_pyplot",
    "plot_collision_risk",
    "plot_pi_bars",
    "plot_jobs",
    "plot_rollout",
    "run_plot_job",
    "write_plots",
]

F64 = NDArray[np.float64]

#: Labels whose rollouts :func:`write_plots` draws first (at most three) in the
#: collision-risk figure: the shipped agent (``platoon_env.zoo.specs.SHIPPED_POLICY``),
#: the exact equilibrium, Theorem 1.
RISK_PANEL_PREFERENCE = ("ppo_shipped", "nash_discrete", "paper_nash")


def load_pyplot() -> Any:
    """``matplotlib.pyplot``, imported as the plot functions import it (e.g. once
    before forking processes that draw)."""
    return _pyplot()


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def plot_rollout(
    r: Rollout,
    path: str | os.PathLike[str],
    *,
    title: str | None = None,
    predicted: F64 | None = None,
    predicted_t: F64 | None = None,
    predicted_label: str = "predicted",
) -> Path:
    """Positions, velocities, accelerations and control inputs of every vehicle over
    time, four panels side by side (the paper's Fig. 2 and 3), as a PNG.

    Args:
        r: the episode (states on the env grid, inputs held over each step).
        predicted: optional (M, N+1, 3) trajectory (e.g. a formula's prediction), drawn
            dashed over the integrated one; ``predicted_t`` (M,) its times (default: an
            even grid on [0, T]).
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6), constrained_layout=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    n1 = r.x.shape[1]
    labels = ["leader"] + [f"vehicle {i}" for i in range(1, n1)]
    if predicted is not None and predicted_t is None:
        predicted_t = np.linspace(0.0, r.config.horizon, predicted.shape[0])
    for j, (ax, ylabel) in enumerate(
        zip(axes[:3], ("position p [m]", "velocity v [m/s]", "acceleration a [m/s^2]"),
            strict=True)
    ):
        for i in range(n1):
            c = colors[i % len(colors)]
            ax.plot(r.t, r.x[:, i, j], color=c, lw=1.4, label=labels[i])
            if predicted is not None:
                ax.plot(predicted_t, predicted[:, i, j], color=c, lw=1.0, ls="--")
        ax.set_ylabel(ylabel)
    ax = axes[3]
    tt = np.repeat(r.t, 2)[1:-1]
    for i in range(n1):
        ax.plot(tt, np.repeat(r.u[:, i], 2), color=colors[i % len(colors)], lw=1.2)
    ax.set_ylabel("control input u [m/s^2]")
    for ax in axes:
        ax.set_xlabel("time t [s]")
        ax.grid(alpha=0.3)
    handles, labs = axes[0].get_legend_handles_labels()
    if predicted is not None:
        from matplotlib.lines import Line2D

        handles += [Line2D([], [], color="k", lw=1.4), Line2D([], [], color="k", ls="--")]
        labs += ["env (integrated)", predicted_label]
    axes[0].legend(handles, labs, fontsize=7, loc="best")
    coll = np.flatnonzero(r.collided) + 1
    note = f"collisions: vehicles {coll.tolist()}" if coll.size else "no collision"
    fig.suptitle(title or f"{r.policy} on {r.config.name} (seed {r.seed}): "
                 f"sum J = {r.pi.sum():.4g}, {note}", fontsize=10)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def collision_risk_curves(
    config: PlatoonConfig, x0: Any, t: Any | None = None, y: F64 | None = None
) -> tuple[F64, F64]:
    """f(e^{tA} y_i(0)) of eq. (func-f) for every follower: (t (M,), f (M, N)).

    The free response e^{tA} y_i(0) is the sim's (:func:`platoon_env.core.sim.free_errors`:
    e^{tA_{i-1}} x_{i-1}(0) - e^{tA_i} x_i(0) - d_hat_i, which is e^{tA} y_i(0) when the
    lags are equal), so ``t`` must lie on the env grid t_k = k dt; it defaults to the
    whole grid (K+1 points). With ``y`` ((M, N, 3) errors, e.g. ``Rollout.y``, at times
    ``t``) f is evaluated on it instead (the risk along an integrated trajectory).
    """
    if y is None:
        k = _grid_steps(config, t)
        K = config.n_steps
        x = np.broadcast_to(np.asarray(x0, dtype=float), (k.shape[0], config.n_vehicles, 3))
        # time t_k from the start = time to go T - t_{K-k} in the sim's prediction
        y = sim.free_errors(model_of(config), x, K - k)
        t = config.dt * k.astype(np.float64) if t is None else np.asarray(t, dtype=float)
    else:
        t = np.asarray(t, dtype=float)
    f = game.collision_risk(y, config.spacing, config.safe_distance, config.mu, config.epsilon)
    return t, f


def _grid_steps(config: PlatoonConfig, t: Any | None) -> NDArray[np.int64]:
    """The step indices k of times ``t`` on the env grid (all of 0..K when None)."""
    if t is None:
        return np.arange(config.n_steps + 1, dtype=np.int64)
    tt = np.atleast_1d(np.asarray(t, dtype=float))
    k = np.rint(tt / config.dt).astype(np.int64)
    off = (np.abs(k * config.dt - tt) > 1e-9 * max(1.0, config.horizon)) | (k < 0) | (
        k > config.n_steps)
    if off.any():
        raise ValueError(f"t must lie on the env grid k * dt (dt = {config.dt}) in [0, T]; "
                         f"got {tt[off][:3].tolist()}")
    return k


def plot_collision_risk(
    config: PlatoonConfig,
    x0: Any,
    path: str | os.PathLike[str],
    *,
    rollouts: Mapping[str, Rollout] | None = None,
    title: str | None = None,
    log: bool = False,
) -> Path:
    """The collision-risk function f(e^{tA} y_i(0)) of eq. (func-f) over t in [0, T] for
    every follower (the paper's Fig. 4), as a PNG. ``rollouts`` (label -> episode) adds
    panels with f(y_i(t)) along integrated trajectories."""
    plt = _pyplot()
    extra = list((rollouts or {}).items())
    fig, axes = plt.subplots(1, 1 + len(extra), figsize=(5 * (1 + len(extra)), 3.6),
                             constrained_layout=True, squeeze=False)
    axes = axes[0]
    t, f = collision_risk_curves(config, x0)
    panels = [("f(e^{tA} y_i(0)) (free response)", t, f)]
    for label, r in extra:
        tr, fr = collision_risk_curves(config, None, r.t, r.y)
        panels.append((f"f(y_i(t)) along {label}", tr, fr))
    for ax, (name, tt, ff) in zip(axes, panels, strict=True):
        for i in range(ff.shape[1]):
            k = int(np.argmax(ff[:, i]))
            ax.plot(tt, ff[:, i], lw=1.4,
                    label=f"vehicle {i + 1} (peak {ff[k, i]:.3g} at t = {tt[k]:.2f} s)")
        ax.set_xlabel("time t [s]")
        ax.set_ylabel("f")
        ax.set_title(name, fontsize=9)
        if log:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title or f"collision-risk function of eq. (func-f), {config.name}",
                 fontsize=10)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_pi_bars(table: EvaluationTable, path: str | os.PathLike[str],
                 scenario: str | None = None) -> Path:
    """Bar chart of the mean per-vehicle J_i of every policy (one scenario), log scale."""
    plt = _pyplot()
    rows = [r for r in table.rows if scenario is None or r["scenario"] == scenario]
    if not rows:
        raise ValueError(f"no rows for scenario {scenario!r}")
    n = sum(1 for k in rows[0] if k.startswith("J_") and k[2:].isdigit())
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(rows) + 2), 3.8), constrained_layout=True)
    w = 0.8 / n
    xs = np.arange(len(rows))
    for i in range(n):
        ax.bar(xs + (i - (n - 1) / 2) * w, [r[f"J_{i + 1}"] for r in rows], w,
               label=f"J_{i + 1}")
    ax.set_xticks(xs, [r["policy"] for r in rows], rotation=30, ha="right", fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("mean J_i")
    ax.legend(fontsize=7)
    ax.set_title(f"per-vehicle PI, {scenario or rows[0]['scenario']}", fontsize=10)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


#: One figure of :func:`write_plots`: the name of a plot function of this module, its
#: positional and keyword arguments (plain data, so a job can run in another process).
PlotJob = tuple[str, tuple[Any, ...], dict[str, Any]]


def write_plots(
    rollouts: Mapping[tuple[str, str], Sequence[Rollout]],
    out_dir: str | os.PathLike[str],
    table: EvaluationTable | None = None,
) -> list[Path]:
    """For every (policy, scenario), the paper-style plot of its first episode
    (``<scenario>__<policy>.png``); for every scenario, the collision-risk function of
    that episode's initial state with the policies' integrated risks
    (``<scenario>__collision_risk.png``) and, given the table, the per-vehicle PI bars
    (``<scenario>__pi.png``). The figures are those of :func:`plot_jobs`, in its order."""
    return [run_plot_job(job) for job in plot_jobs(rollouts, out_dir, table)]


def plot_jobs(
    rollouts: Mapping[tuple[str, str], Sequence[Rollout]],
    out_dir: str | os.PathLike[str],
    table: EvaluationTable | None = None,
) -> list[PlotJob]:
    """The figures :func:`write_plots` draws, as independent jobs (:func:`run_plot_job`),
    so that a caller can draw them in parallel."""
    out = Path(out_dir)
    jobs: list[PlotJob] = []
    by_scenario: dict[str, dict[str, Rollout]] = {}
    for (label, scen), eps in rollouts.items():
        if not eps:
            continue
        r = eps[0]
        jobs.append(("plot_rollout", (r, out / f"{_safe(scen)}__{_safe(label)}.png"), {}))
        by_scenario.setdefault(scen, {})[label] = r
    for scen, rs in by_scenario.items():
        first = next(iter(rs.values()))
        preferred = [k for k in RISK_PANEL_PREFERENCE if k in rs]
        order = preferred + [k for k in rs if k not in preferred]
        shown = {k: rs[k] for k in order[:3]}
        jobs.append(("plot_collision_risk",
                     (first.config, first.x[0], out / f"{_safe(scen)}__collision_risk.png"),
                     {"rollouts": shown}))
        if table is not None:
            jobs.append(("plot_pi_bars", (table, out / f"{_safe(scen)}__pi.png"),
                         {"scenario": scen}))
    return jobs


def run_plot_job(job: PlotJob) -> Path:
    """Draw one figure of :func:`plot_jobs`; returns its path."""
    name, args, kwargs = job
    if name not in _PLOT_FUNCTIONS:
        raise ValueError(f"unknown plot function {name!r}; expected one of {_PLOT_FUNCTIONS}")
    # looked up at call time, so the module's current function draws it
    fn = globals()[name]
    return fn(*args, **kwargs)  # type: ignore[no-any-return]


_PLOT_FUNCTIONS = ("plot_rollout", "plot_collision_risk", "plot_pi_bars")


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
