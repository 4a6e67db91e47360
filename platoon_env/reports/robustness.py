"""The robustness study of docs/information.md: every controller under growing sensor
noise, V2V delay and packet loss, and the CACC law's string stability against its
closed-form bound. ``scripts/robustness.py`` (``--help``) runs it.

A top-layer module, like :mod:`platoon_env.reports.reproduction`: it names policies through
:func:`platoon_env.zoo.specs.make_policy` and takes the CACC transfer functions from
``platoon_env.baselines.classical``; every number comes from rollouts of the env
(:func:`platoon_env.analysis.rollout.rollout`, metrics of
:func:`platoon_env.analysis.evaluation.episode_metrics`).

**Sweeps** (:func:`sweep`): on each scenario (the paper example and ``leader_braking``,
both on dt = 0.1 so that V2V messages go at 10 Hz, the ETSI CAM / SAE BSM rate), one
option grows at a time from perfect information, the others at 0:

* ``delay``: V2V delay 0, 0.1, 0.2, 0.3, 0.5, 1.0 s (0..10 steps);
* ``loss``: packet loss 0, 10, 30, 50, 90 %;
* ``noise``: sensor noise c x :data:`RADAR_NOISE`, c = 0, 0.5, 1, 2, 4;

plus the :data:`REALISTIC` setting (0.1 s, 10 %, c = 1). Random settings are averaged
over :data:`SEEDS`; each cell reports the mean J_sum = sum_i J_i, the fraction of
episodes with a collision, the smallest gap over all episodes [m] and the mean string
stability ratio max_t |y_{N,p}| / max_t |y_{1,p}| (> 1: the spacing error grows down the
platoon).

**String stability of CACC** (:func:`cacc_string_table`): the env's steady-state
amplitude ratio of successive vehicles' inputs under a sinusoidal leader, maximised
over a frequency grid, against sup |Gamma_d| of the discrete transfer function and the
largest string-stable delay against the continuous bound theta_c(h)
(:func:`platoon_env.baselines.classical.critical_delay`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from platoon_env.analysis.evaluation import episode_metrics
from platoon_env.analysis.rollout import rollout
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.information import delay_steps
from platoon_env.core.scenarios import RADAR_NOISE, make_config

__all__ = [
    "POLICIES",
    "RADAR_NOISE",
    "REALISTIC",
    "SWEEPS",
    "Cell",
    "cacc_string_table",
    "critical_delays",
    "format_sweep",
    "scenario",
    "setting_options",
    "sweep",
]

F64 = NDArray[np.float64]


#: The realistic setting: 100 ms V2V delay, 10 % loss, radar noise.
REALISTIC = {"delay_s": 0.1, "loss": 0.1, "noise": 1.0}

#: One option at a time (the others at 0): name -> values.
SWEEPS: dict[str, tuple[float, ...]] = {
    "delay_s": (0.0, 0.1, 0.2, 0.3, 0.5, 1.0),
    "loss": (0.0, 0.1, 0.3, 0.5, 0.9),
    "noise": (0.0, 0.5, 1.0, 2.0, 4.0),
}

#: The controllers compared (registry names; an RL model path is added by the caller).
POLICIES = ("linear", "cacc", "paper_nash_cl", "nash_discrete", "nash_discrete_cl")

#: Seeds of the random settings (loss, noise); deterministic ones run once.
SEEDS = tuple(range(5))

SCENARIOS = ("paper_example", "leader_braking")


def scenario(name: str) -> PlatoonConfig:
    """The study's version of a scenario: dt = 0.1 (10 Hz V2V)."""
    return make_config(name, dt=0.1)


def setting_options(config: PlatoonConfig, delay_s: float = 0.0, loss: float = 0.0,
                    noise: float = 0.0) -> dict[str, Any]:
    """Config fields of a setting: the delay in seconds rounded to the grid
    (:func:`platoon_env.core.information.delay_steps`), the loss probability, the noise as a
    multiple of :data:`RADAR_NOISE`."""
    return {
        "v2v_delay": delay_steps(delay_s, config.dt),
        "packet_loss": float(loss),
        "sensor_noise": tuple(float(noise) * s for s in RADAR_NOISE),
    }


@dataclass
class Cell:
    """Metrics of one policy in one setting, over its seeds."""

    J_sum: float
    collision: float  # fraction of episodes with a collision
    min_gap: float  # [m], over every episode
    string_stability: float  # mean over episodes
    episodes: int

    def to_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


@dataclass
class SweepResult:
    """``cells[scenario][policy][(option, value)]``; ``labels[policy]`` its label."""

    cells: dict[str, dict[str, dict[tuple[str, float], Cell]]] = field(default_factory=dict)
    labels: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {s: {p: {f"{o}={v:g}": c.to_dict() for (o, v), c in cells.items()}
                    for p, cells in per.items()} for s, per in self.cells.items()}


def _seeds_for(opts: dict[str, Any], config: PlatoonConfig,
               seeds: Sequence[int]) -> Sequence[int | None]:
    random = opts["packet_loss"] > 0 or any(s > 0 for s in opts["sensor_noise"]) or (
        config.random_init)
    return seeds if random else (0,)


def run_cell(config: PlatoonConfig, spec: Any, seeds: Iterable[int | None]) -> Cell:
    """Roll ``spec`` out on ``seeds`` of ``config`` and aggregate (:class:`Cell`)."""
    from platoon_env.zoo.specs import make_policy

    rows = []
    for seed in seeds:
        policy = make_policy(spec, config)
        rows.append(episode_metrics(rollout(config, policy, seed=seed)))
    return Cell(
        J_sum=float(np.mean([r["J_sum"] for r in rows])),
        collision=float(np.mean([r["collision"] for r in rows])),
        min_gap=float(np.min([r["min_gap"] for r in rows])),
        string_stability=float(np.mean([r["string_stability"] for r in rows])),
        episodes=len(rows),
    )


def settings(sweeps: dict[str, tuple[float, ...]] = SWEEPS
             ) -> list[tuple[str, float, dict[str, float]]]:
    """(option, value, setting kwargs) of every column: the sweeps, then "realistic"."""
    out: list[tuple[str, float, dict[str, float]]] = []
    for opt, values in sweeps.items():
        for v in values:
            out.append((opt, v, {opt: v}))
    out.append(("realistic", 1.0, dict(REALISTIC)))
    return out


def sweep(policies: Sequence[Any] = POLICIES, scenarios: Sequence[str] = SCENARIOS,
          labels: dict[str, str] | None = None, progress: bool = False,
          sweeps: dict[str, tuple[float, ...]] = SWEEPS,
          seeds: Sequence[int] = SEEDS) -> SweepResult:
    """Every policy on every scenario and setting (module docstring); random settings
    on ``seeds``."""
    from platoon_env.zoo.specs import spec_label

    res = SweepResult()
    for spec in policies:
        res.labels[str(spec)] = (labels or {}).get(str(spec), spec_label(spec))
    for sname in scenarios:
        base = scenario(sname)
        res.cells[sname] = {}
        for spec in policies:
            per: dict[tuple[str, float], Cell] = {}
            done: dict[tuple[Any, ...], Cell] = {}
            for opt, v, kw in settings(sweeps):
                opts = setting_options(base, **kw)
                key = (opts["v2v_delay"], opts["packet_loss"], opts["sensor_noise"])
                if key not in done:  # value 0 of every sweep is perfect information
                    cfg = base.replace(**opts)
                    done[key] = run_cell(cfg, spec, _seeds_for(opts, cfg, seeds))
                per[(opt, v)] = done[key]
            res.cells[sname][str(spec)] = per
            if progress:
                print(f"  {sname} {res.labels[str(spec)]}: done", flush=True)
    return res


def _fmt(x: float, digits: int = 2) -> str:
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:.{digits}f}" if abs(x) < 1e4 else f"{x:.3g}"


_OPTION_HEADERS = {"delay_s": "delay [s]", "loss": "loss", "noise": "noise (x radar)"}


def format_sweep(res: SweepResult, scenario_name: str, option: str) -> str:
    """A Markdown table: one row per policy, one column group per value of ``option``
    (``"realistic"`` for the combined setting): J_sum / collision rate / min gap /
    string stability ratio."""
    per = res.cells[scenario_name]
    values = [v for (o, v) in next(iter(per.values())) if o == option]
    head = _OPTION_HEADERS.get(option, option)
    if option == "realistic":
        cols = ["realistic (0.1 s, 10 %, radar noise)"]
    elif option == "loss":
        cols = [f"{head} {v:.0%}" for v in values]
    else:
        cols = [f"{head} {v:g}" for v in values]
    lines = ["| policy | " + " | ".join(cols) + " |",
             "|---|" + "---|" * len(cols)]
    for spec, cells in per.items():
        row = []
        for v in values:
            c = cells[(option, v)]
            row.append(f"{_fmt(c.J_sum, 1)} / {c.collision:.0%} / {_fmt(c.min_gap)} / "
                       f"{_fmt(c.string_stability)}")
        lines.append(f"| {res.labels[spec]} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def critical_delays(policies: Sequence[Any] = POLICIES, scenario_name: str = "leader_braking",
                    max_steps: int = 10, labels: dict[str, str] | None = None
                    ) -> list[dict[str, Any]]:
    """Per policy: the string stability ratio on ``scenario_name`` for every V2V delay
    d = 0..max_steps (no loss, no noise) and the smallest d at which it exceeds 1
    (``None``: never within the range; 0: already without delay)."""
    from platoon_env.zoo.specs import spec_label

    base = scenario(scenario_name)
    out = []
    for spec in policies:
        ratios = []
        for d in range(max_steps + 1):
            cfg = base.replace(v2v_delay=d)
            ratios.append(run_cell(cfg, spec, (0,)).string_stability)
        lost = next((d for d, r in enumerate(ratios) if r > 1.0), None)
        out.append({"policy": (labels or {}).get(str(spec), spec_label(spec)),
                    "ratios": ratios, "loses_at_steps": lost,
                    "loses_at_s": None if lost is None else lost * base.dt})
    return out


def training_distribution_table(policies: Sequence[Any], seeds: Sequence[int] = tuple(
        range(20_000, 20_020)), labels: dict[str, str] | None = None) -> str:
    """Markdown: every policy on ``paper_random`` (the RL agents' training distribution,
    on the training's held-out seeds) with perfect information and with the realistic
    setting (``paper_random_realistic``): mean J_sum, collision rate, min gap."""
    from platoon_env.zoo.specs import spec_label

    cols = {"perfect information": make_config("paper_random"),
            "realistic (0.1 s, 10 %, radar noise)": make_config("paper_random_realistic")}
    lines = ["| policy | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for spec in policies:
        cells = [run_cell(cfg, spec, seeds) for cfg in cols.values()]
        label = (labels or {}).get(str(spec), spec_label(spec))
        lines.append(f"| {label} | " + " | ".join(
            f"{c.J_sum:.2f} / {c.collision:.0%} / {c.min_gap:.2f}" for c in cells) + " |")
    return "\n".join(lines)


# ---------------------------------------------------------------- CACC string stability
def sine_leader(w: float, time_gap: float, d: int, dt: float = 0.1, horizon: float = 100.0,
                n: int = 2, speed: float = 15.0, amplitude: float = 0.5) -> PlatoonConfig:
    """The string-stability test platoon: n followers (tau = 0.5 s, d_i = 2 m) at
    ``speed`` in the CACC law's equilibrium (gaps d_i + h v), the leader commanding
    u_0 = amplitude cos(w t) (a cosine, so that the Nyquist frequency pi/dt excites the
    platoon too), V2V delay d steps."""
    K = int(round(horizon / dt))
    x0 = np.zeros((n + 1, 3))
    x0[:, 1] = speed
    x0[:, 0] = -(2.0 + time_gap * speed) * np.arange(n + 1)
    return PlatoonConfig(n_followers=n, tau=0.5, leader_tau=0.5, spacing=2.0,
                         safe_distance=1.0, horizon=horizon, dt=dt, initial_state=x0,
                         leader_accel=amplitude * np.cos(w * dt * np.arange(K)),
                         v2v_delay=d, name="sine_leader")


def _amplitude(sig: F64, t: F64, w: float) -> float:
    M = np.stack([np.cos(w * t), np.sin(w * t), np.ones_like(t)], axis=1)
    c, *_ = np.linalg.lstsq(M, sig, rcond=1e-9)  # drops sin(w t) = 0 at w = pi / dt
    return float(np.hypot(c[0], c[1]))


def measured_string_gain(w: float, time_gap: float, d: int, dt: float = 0.1) -> float:
    """The env's steady-state ratio |u_2| / |u_1| of the CACC law under a sinusoidal
    leader of frequency w [rad/s] (the last half of a 100 s episode)."""
    from platoon_env.baselines.classical import CACC

    cfg = sine_leader(w, time_gap, d, dt)
    r = rollout(cfg, CACC(cfg, time_gap=time_gap, precise=True))
    t = r.t[:-1]
    sel = t >= 0.5 * cfg.horizon
    return _amplitude(r.u[sel, 2], t[sel], w) / _amplitude(r.u[sel, 1], t[sel], w)


#: Lowest frequency [rad/s] of the env's string-gain measurement: three periods in the
#: 50 s over which the steady-state amplitudes are fitted.
W_MIN = 0.4


def cacc_string_table(time_gaps: Sequence[float] = (0.0, 0.5, 1.0), dt: float = 0.1,
                      max_steps: int = 12, n_w: int = 10) -> list[dict[str, Any]]:
    """Per time gap h and delay d: sup |Gamma_d| of the discrete transfer function (over
    every w up to pi/dt), and over a measurement grid (``n_w`` frequencies from
    :data:`W_MIN` to pi/dt, plus the theory's worst one when above W_MIN) both
    max |Gamma_d| and the env's measured gain; per h, the largest d that is string
    stable for the theory and for the env (every d' <= d), and the continuous bound
    theta_c(h)."""
    from platoon_env.baselines.classical import (
        FREQUENCY_GRID,
        cacc_gamma_discrete,
        critical_delay,
        critical_delay_steps,
        lag_compensating_gains,
    )

    tau = 0.5
    g = lag_compensating_gains(tau)
    w_all = np.concatenate([FREQUENCY_GRID[FREQUENCY_GRID < np.pi / dt], [np.pi / dt]])
    base_grid = np.geomspace(W_MIN, np.pi / dt, n_w)
    rows = []
    for h in time_gaps:
        theta = critical_delay(tau, g, h)
        d_theory = critical_delay_steps(tau, dt, g, h, max_steps)
        d_env = -1
        per_d = []
        for d in range(max_steps + 1):
            mag = np.abs(cacc_gamma_discrete(w_all, tau, dt, g, d, h))
            j = int(np.argmax(mag))
            w_star = float(w_all[j])
            ws = np.unique(np.concatenate([base_grid, [w_star] if w_star >= W_MIN else []]))
            on_grid = float(np.abs(cacc_gamma_discrete(ws, tau, dt, g, d, h)).max())
            measured = max(measured_string_gain(float(w), h, d, dt) for w in ws)
            per_d.append({"d": d, "theory_sup": float(mag[j]), "w_star": w_star,
                          "theory_on_grid": on_grid, "env_max": measured})
            if measured <= 1.0 + 1e-9 and d_env == d - 1:
                d_env = d
        rows.append({"time_gap": h, "theta_c": theta, "d_theory": d_theory,
                     "d_env": d_env, "per_delay": per_d})
    return rows


def format_cacc_table(rows: list[dict[str, Any]], dt: float) -> str:
    lines = ["| time gap h [s] | theta_c(h) [s] (continuous bound) | largest stable d "
             "(theory, grid) | largest stable d (env) | (d_c + 1) dt [s] |",
             "|---|---|---|---|---|"]
    for r in rows:
        dc = r["d_env"]
        eff = "-" if dc < 0 else f"{(dc + 1) * dt:.2f}"
        lines.append(f"| {r['time_gap']:g} | {r['theta_c']:.3f} | {r['d_theory']} | "
                     f"{dc} | {eff} |")
    lines.append("")
    lines.append("| h [s] | d | sup abs(Gamma_d), all w (theory) | at w [rad/s] | max "
                 "abs(Gamma_d) on the measurement grid (theory) | same grid, env |")
    lines.append("|---|---|---|---|---|---|")
    for r in rows:
        for p in r["per_delay"]:
            lines.append(f"| {r['time_gap']:g} | {p['d']} | {p['theory_sup']:.4f} | "
                         f"{p['w_star']:.3f} | {p['theory_on_grid']:.6f} | "
                         f"{p['env_max']:.6f} |")
    return "\n".join(lines)


# ---------------------------------------------------------------- plots
def plot_sweeps(res: SweepResult, path: Path, option: str) -> Path:
    """J_sum and the string stability ratio against one option, both scenarios."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(res.cells), figsize=(5.2 * len(res.cells), 7),
                             squeeze=False)
    for col, (sname, per) in enumerate(res.cells.items()):
        for spec, cells in per.items():
            vals = [v for (o, v) in cells if o == option]
            J = [cells[(option, v)].J_sum for v in vals]
            ss = [cells[(option, v)].string_stability for v in vals]
            x = [100 * v for v in vals] if option == "loss" else vals
            axes[0, col].plot(x, J, "o-", label=res.labels[spec])
            axes[1, col].plot(x, ss, "o-", label=res.labels[spec])
        axes[0, col].set_title(sname)
        axes[0, col].set_yscale("log")
        axes[0, col].set_ylabel("sum of J_i (mean over seeds)")
        axes[1, col].axhline(1.0, color="k", lw=0.8, ls=":")
        axes[1, col].set_ylabel("string stability ratio")
        xlabel = {"delay_s": "V2V delay [s]", "loss": "packet loss [%]",
                  "noise": "sensor noise [x radar level]"}[option]
        axes[1, col].set_xlabel(xlabel)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_cacc(rows: list[dict[str, Any]], dt: float, path: Path) -> Path:
    """Per time gap: max |Gamma_d| on the measurement grid (theory, line), the env's
    measured gain there (markers) and sup over every w (thin dotted line) against the
    effective delay (d + 1) dt; the continuous bound theta_c(h) as a dashed line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.8, 4.4))
    for r in rows:
        per = r["per_delay"]
        eff = [(p["d"] + 1) * dt for p in per]
        line, = ax.plot(eff, [p["theory_on_grid"] for p in per], "-",
                        label=f"h = {r['time_gap']:g} s: theory, max on the grid")
        ax.plot(eff, [p["env_max"] for p in per], "o", color=line.get_color(),
                label=f"h = {r['time_gap']:g} s: env")
        ax.plot(eff, [p["theory_sup"] for p in per], ":", color=line.get_color(), lw=1)
        if r["time_gap"] > 0:
            ax.axvline(r["theta_c"], color=line.get_color(), ls="--", lw=0.8)
    ax.axhline(1.0, color="k", lw=0.8, ls=":")
    ax.set_xlabel("effective feedforward delay (d + 1) dt [s]   (dashed: theta_c(h))")
    ax.set_ylabel("string gain: max over frequency")
    ax.set_title("CACC, dt = 0.1: theory (lines; dotted: sup over all w) and env",
                 fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_json(obj: Any, path: Path) -> None:
    path.write_text(json.dumps(obj, indent=1, default=lambda o: o.tolist()
                               if isinstance(o, np.ndarray) else str(o)))


# ---------------------------------------------------------------- command line
def main(argv: Sequence[str] | None = None, prog: str = "robustness.py") -> int:
    """Run the study and write its tables (Markdown + JSON) and plots."""
    import argparse
    import time

    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("out/robustness"),
                   help="folder of the tables and JSON (default out/robustness)")
    p.add_argument("--img", type=Path, default=Path("docs/img"),
                   help="folder of the PNG plots (default docs/img)")
    p.add_argument("--model", action="append", default=[], metavar="LABEL=PATH",
                   help="an RL agent to compare (repeatable), e.g. ppo_info=runs/x/model.zip")
    p.add_argument("--quick", action="store_true",
                   help="2 seeds, short delay sweep, no CACC frequency sweep (a smoke run)")
    args = p.parse_args(argv)
    sweeps, seeds = dict(SWEEPS), SEEDS
    if args.quick:
        seeds = SEEDS[:2]
        sweeps["delay_s"] = (0.0, 0.2)
    policies: list[Any] = list(POLICIES)
    labels: dict[str, str] = {}
    for item in args.model:
        label, _, path = item.partition("=")
        if not path:
            p.error(f"--model expects LABEL=PATH, got {item!r}")
        policies.append(path)
        labels[path] = label
    args.out.mkdir(parents=True, exist_ok=True)
    args.img.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = sweep(policies, labels=labels, progress=True, sweeps=sweeps, seeds=seeds)
    md = []
    for sname in res.cells:
        for opt in (*sweeps, "realistic"):
            md.append(f"### {sname}: {opt}\n\nJ_sum / collision rate / min gap [m] / "
                      f"string stability ratio\n\n{format_sweep(res, sname, opt)}\n")
    crit = critical_delays(policies, labels=labels, max_steps=4 if args.quick else 10)
    md.append("### String stability ratio on leader_braking against the V2V delay\n")
    md.append("| policy | " + " | ".join(f"d={d}" for d in range(len(crit[0]["ratios"])))
              + " | loses string stability at |")
    md.append("|---|" + "---|" * (len(crit[0]["ratios"]) + 1))
    for c in crit:
        at = "never (in range)" if c["loses_at_steps"] is None else (
            f"d = {c['loses_at_steps']} ({c['loses_at_s']:.1f} s)")
        md.append(f"| {c['policy']} | " + " | ".join(f"{r:.3f}" for r in c["ratios"])
                  + f" | {at} |")
    md.append("")
    md.append("### paper_random (20 held-out seeds): perfect against realistic information\n")
    md.append("J_sum / collision rate / min gap [m]\n")
    md.append(training_distribution_table(
        policies, seeds=range(20_000, 20_002 if args.quick else 20_020), labels=labels))
    md.append("")
    out: dict[str, Any] = {"sweep": res.to_dict(), "critical_delays": crit,
                           "labels": res.labels}
    if not args.quick:
        rows = cacc_string_table(dt=0.1)
        md.append("### CACC string stability: closed-form bound against the env (dt = 0.1)\n")
        md.append(format_cacc_table(rows, 0.1) + "\n")
        plot_cacc(rows, 0.1, args.img / "info_cacc_string.png")
        out["cacc"] = rows
    for opt in sweeps:
        plot_sweeps(res, args.img / f"info_{opt.split('_')[0]}.png", opt)
    (args.out / "robustness.md").write_text("\n".join(md))
    write_json(out, args.out / "robustness.json")
    print("\n".join(md))
    print(f"[{prog}] {time.perf_counter() - t0:.0f} s; wrote {args.out}/robustness.md, "
          f"robustness.json and {args.img}/info_*.png")
    return 0
