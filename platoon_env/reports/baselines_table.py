"""The tables and measured discrepancies of ``docs/baselines.md``, generated
(``scripts/baselines_table.py``; ``python -m platoon_env.reports.baselines_table --help``).

Every baseline is rolled out once in the env (``paper_example()`` by default, the paper's
eq. cost: absolute effort, no collision term). Its NashConv under the other PIs is
computed from the same realised inputs (a baseline's inputs do not depend on the env's PI
settings): J_i(policy) by :func:`platoon_env.core.game.performance_index` of the rollout, and
the best responses by :func:`platoon_env.analysis.best_response.best_response` (closed form;
numerical with the terminal collision term).

A top-layer module (like ``report`` and ``cli``): it imports ``baselines``, which the
core modules never do.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from platoon_env.analysis.best_response import best_response
from platoon_env.analysis.rollout import rollout
from platoon_env.core import game
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.scenarios import paper_example
from platoon_env.envs.parallel import PlatoonParallelEnv

__all__ = [
    "GAMES",
    "NAMES",
    "add_baselines_report_arguments",
    "discrepancies",
    "evaluate_baseline",
    "main",
    "run_baselines_report",
    "table",
]

#: The open-loop baselines of the table; every one from ``paper_nash`` on also gets a
#: ``_cl`` (re-solving) row.
NAMES = (
    "zero", "linear",
    "paper_nash", "paper_estimated_nash", "paper_estimated_nash_tv",
    "nash_continuous_absolute", "nash_continuous_relative",
    "nash_discrete_absolute", "nash_discrete_relative",
    "nash_continuous_terminal_ca_absolute", "nash_continuous_terminal_ca_relative",
    "nash_discrete_terminal_ca_absolute", "nash_discrete_terminal_ca_relative",
)
#: The PIs of the NashConv columns: (effort, collision_avoidance).
GAMES = (("absolute", "off"), ("relative", "off"), ("absolute", "terminal"),
         ("relative", "terminal"))


def _pi(cfg: PlatoonConfig, x: np.ndarray, u: np.ndarray, effort: str, ca: str) -> np.ndarray:
    return game.performance_index(
        x, u, dt=cfg.dt, spacing=cfg.spacing, safe=cfg.safe_distance, omega=cfg.omega,
        mu=cfg.mu, epsilon=cfg.epsilon, effort=effort, collision_avoidance=ca,
    )["total"]


def evaluate_baseline(cfg: PlatoonConfig, name: str,
                      resolve_every: int | None = None) -> dict[str, Any]:
    """One rollout of baseline ``name`` (seed 0) and its figures: ``pi`` (N,), the first
    collision time per vehicle (None: none), ``min_gap`` (N,) [m], ``yT`` (N, 3) the
    terminal errors, ``umax`` [m/s^2], ``nc`` NashConv per game of :data:`GAMES`, and
    the wall ``seconds``. ``resolve_every``: re-solve period of a ``_cl`` variant."""
    from platoon_env.baselines import make_baseline

    kw: dict[str, Any] = {}
    if name.endswith("_cl") and resolve_every is not None:
        kw["resolve_every"] = resolve_every
    t0 = time.perf_counter()
    r = rollout(cfg, make_baseline(name, cfg, **kw), seed=0)
    y = game.errors(r.x, cfg.spacing)
    gaps = game.gaps(r.x)
    hit = gaps < np.asarray(cfg.safe_distance)
    first = [float(np.argmax(hit[:, i]) * cfg.dt) if hit[:, i].any() else None
             for i in range(cfg.n_followers)]
    ncs = {}
    for effort, ca in GAMES:
        g = cfg.replace(effort=effort, collision_avoidance=ca)
        br = best_response(g, r.x[0], r.u, x=r.x)
        ncs[(effort, ca)] = float((_pi(g, r.x, r.u, effort, ca) - br.pi).sum())
    pi_env = _pi(cfg, r.x, r.u, cfg.effort, cfg.collision_avoidance)
    if not np.allclose(pi_env, r.pi, rtol=1e-12, atol=1e-14):
        raise RuntimeError(f"{name}: the env's PI {r.pi} differs from the recomputed "
                           f"{pi_env}")
    return {
        "name": name, "pi": r.pi, "first_collision": first, "min_gap": gaps.min(axis=0),
        "yT": y[-1], "umax": float(np.abs(r.u[:, 1:]).max()), "nc": ncs,
        "seconds": time.perf_counter() - t0,
    }


def _fmt(v: float) -> str:
    if v == 0:
        return "0"
    a = abs(v)
    return f"{v:.3g}" if 1e-3 <= a < 1e4 else f"{v:.2e}"


def table(cfg: PlatoonConfig, resolve_every: int | None = 1, ca_resolve: int = 10,
          names: Sequence[str] | None = None) -> str:
    """Two Markdown tables (PIs, collisions, gaps, inputs; terminal errors and NashConv)
    of ``names`` (default: :data:`NAMES` and the ``_cl`` variants) on ``cfg``."""
    if names is None:
        names = (*NAMES, *(n + "_cl" for n in NAMES[2:]))
    rows = []
    for name in names:
        rev = ca_resolve if "terminal_ca" in name else resolve_every
        rows.append(evaluate_baseline(cfg, name, rev))
    n = cfg.n_followers
    out = []
    out.append("| baseline | " + " | ".join(f"J_{i}" for i in range(1, n + 1))
               + " | sum J | collisions (vehicle: first t [s]) | min gap per vehicle [m] "
               "| max abs u [m/s^2] |")
    out.append("|---" * (n + 5) + "|")
    for r in rows:
        coll = ", ".join(f"{i + 1}: {t:.2f}" for i, t in enumerate(r["first_collision"])
                         if t is not None) or "none"
        out.append(
            f"| `{r['name']}` | " + " | ".join(_fmt(v) for v in r["pi"])
            + f" | {_fmt(float(r['pi'].sum()))} | {coll} | "
            + " / ".join(f"{g:.2f}" for g in r["min_gap"]) + f" | {_fmt(r['umax'])} |"
        )
    out.append("")
    out.append("| baseline | max abs y_p(T) [m] | max abs y_v(T) [m/s] | NashConv abs | "
               "NashConv rel | NashConv abs + terminal CA | NashConv rel + terminal CA |")
    out.append("|---" * 7 + "|")
    for r in rows:
        nc = r["nc"]
        out.append(
            f"| `{r['name']}` | {_fmt(float(np.abs(r['yT'][:, 0]).max()))} | "
            f"{_fmt(float(np.abs(r['yT'][:, 1]).max()))} | "
            + " | ".join(_fmt(nc[g]) for g in GAMES) + " |"
        )
    return "\n".join(out)


def discrepancies(dts: Sequence[float] = (0.02, 0.01)) -> str:
    """Published trajectory formulas of the paper's controllers vs the env, measured on
    the paper example at each step ``dts``: a Markdown table."""
    from platoon_env.baselines import PaperEstimatedNash, PaperEstimatedNashTimeVarying, PaperNash

    lines = ["| controller | dt | u_max | max abs(published - env), x [m] (at t [s]) | "
             "max abs(published - env), y | max abs(corrected - env), x [m] | "
             "max abs(corrected - env), y |", "|---" * 7 + "|"]
    for cls in (PaperNash, PaperEstimatedNash, PaperEstimatedNashTimeVarying):
        for dt in dts:
            for umax in ((50.0, 1e4) if cls is PaperEstimatedNashTimeVarying else (50.0,)):
                cfg = paper_example(dt=dt, u_max=umax)
                pol = cls(cfg, precise=True)
                env = PlatoonParallelEnv(cfg)
                obs, _ = env.reset(seed=0)
                pol.reset(env)
                xs = [env.sim_state.x[0].copy()]
                while env.agents:
                    obs, *_ = env.step(pol.act(obs))
                    xs.append(env.sim_state.x[0].copy())
                x = np.array(xs)
                y = game.errors(x, cfg.spacing)
                dp = np.abs(pol.published_trajectory() - x).max(axis=(1, 2))
                lines.append(
                    f"| `{cls.__name__}` | {dt} | {umax:g} | {dp.max():.4g} "
                    f"({dp.argmax() * dt:.2f}) | "
                    f"{np.abs(pol.published_error_trajectory() - y).max():.4g} | "
                    f"{np.abs(pol.predicted_trajectory() - x).max():.3e} | "
                    f"{np.abs(pol.corrected_error_trajectory() - y).max():.3e} |"
                )
    return "\n".join(lines)


def add_baselines_report_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The report's options on an ``argparse`` (sub)parser."""
    p.add_argument("--dt", type=float, default=0.01, help="env step [s] (default 0.01)")
    p.add_argument("--resolve-every", type=int, default=1,
                   help="re-solve period of the _cl variants (steps)")
    p.add_argument("--ca-resolve-every", type=int, default=10,
                   help="re-solve period of the numerical terminal-CA _cl variants")
    p.add_argument("--baselines", default=None, metavar="NAME,...",
                   help="only these baselines (default: all, with their _cl variants)")
    p.add_argument("--no-discrepancies", action="store_true",
                   help="skip the published-formula table")
    return p


def run_baselines_report(args: argparse.Namespace) -> int:
    """Handler of :func:`add_baselines_report_arguments`: prints the tables."""
    cfg = paper_example(dt=args.dt)
    names = None if args.baselines is None else [
        s.strip() for s in args.baselines.split(",") if s.strip()]
    t0 = time.perf_counter()
    print(f"paper_example(dt={args.dt}): effort={cfg.effort}, "
          f"collision_avoidance={cfg.collision_avoidance}, epsilon={cfg.epsilon}, "
          f"u_max={cfg.u_max}; _cl re-solve every {args.resolve_every} step(s), "
          f"terminal-CA _cl every {args.ca_resolve_every}\n")
    print(table(cfg, args.resolve_every, args.ca_resolve_every, names))
    if not args.no_discrepancies:
        print("\nPublished trajectory formulas vs the env (paper example):\n")
        print(discrepancies())
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    return 0


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """The report as a program of its own (``scripts/baselines_table.py``)."""
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    add_baselines_report_arguments(p)
    return run_baselines_report(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
