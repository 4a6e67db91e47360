"""Which controllers avoid collisions in which scenarios, at what cost, and how far each
is from an equilibrium of the collision-avoidance game. Prints the tables of
``docs/collision_avoidance.md`` (markdown) to stdout.

    .venv/bin/python scripts/collision_report.py            # everything (a few minutes)
    .venv/bin/python scripts/collision_report.py --scenarios closing_in --forms terminal

For every scenario of :data:`platoon_env.core.scenarios.SCENARIOS`, every collision-avoidance
form of the PI (``terminal``: eq. cost-col; ``running``: the term integrated over
[0, T]) and every controller, one env rollout per seed gives the measured collisions,
minimum gaps and per-vehicle PI (float64 actions, ``precise=True``, so that residuals are
the controllers' and not the float32 rounding of the action space); NashConv comes from
``platoon_env.analysis.nashconv.nash_conv`` (numerical best responses for these PIs) and,
independently, from the multi-start L-BFGS best responses of
:func:`platoon_env.baselines.collision.independent_nash_conv`; the first-order
residual of the realised inputs from :func:`platoon_env.baselines.collision.first_order_residual`.
This module only wires library calls together; ``scripts/collision_report.py`` runs
:func:`main`. Set ``OPENBLAS_NUM_THREADS=1`` before numpy is imported (the script does):
on these small problems scipy's L-BFGS-B/SLSQP spend their time waking OpenBLAS's
threads, not computing.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from platoon_env.analysis.nashconv import nash_conv
from platoon_env.analysis.rollout import rollout
from platoon_env.baselines.collision.certificates import collision_free_bound
from platoon_env.baselines.collision.controller import CollisionNash
from platoon_env.baselines.collision.independent import independent_nash_conv
from platoon_env.baselines.collision.solve import first_order_residual, solve_collision_nash
from platoon_env.baselines.registry import make_baseline
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.scenarios import SCENARIOS

__all__ = ["certificates_table", "controllers", "evaluate_controller", "main", "results_table"]


def controllers(cfg: PlatoonConfig, form: str) -> list[tuple[str, Callable[[], Any]]]:
    """(label, factory) of every controller compared under the PI ``form``."""
    every = max(1, int(round(0.1 / cfg.dt)))  # receding horizon: re-solve every 0.1 s
    out: list[tuple[str, Callable[[], Any]]] = [
        ("nash_discrete (quadratic game)",
         lambda: make_baseline("nash_discrete", cfg, precise=True)),
        ("paper_estimated_nash (Thm 2)",
         lambda: make_baseline("paper_estimated_nash", cfg, precise=True)),
        ("paper_estimated_nash_tv (eq. Nash-est-t)",
         lambda: make_baseline("paper_estimated_nash_tv", cfg, precise=True)),
        (f"collision_nash_{form} OL", lambda: CollisionNash(cfg, mode=form, precise=True)),
        (f"collision_nash_{form} RH/{every}",
         lambda: CollisionNash(cfg, mode=form, resolve_every=every, precise=True)),
    ]
    out.append((f"collision_nash_{form}_safe OL (constraint gap >= r)",
                lambda: CollisionNash(cfg, mode=form, safe=True, precise=True)))
    if cfg.leader_accel is not None:
        out.append((f"collision_nash_{form}_cv RH/{every} (leader unknown)",
                    lambda: CollisionNash(cfg, mode=form, know_leader=False,
                                          resolve_every=every, precise=True)))
    return out


def _fmt(v: np.ndarray, digits: int = 3) -> str:
    return "(" + ", ".join(f"{x:.{digits}f}" for x in np.atleast_1d(v)) + ")"


def evaluate_controller(cfg: PlatoonConfig, label: str, make: Callable[[], Any],
                        seeds: Sequence[int], n_random: int) -> dict[str, Any]:
    """One row of the comparison: rollouts of ``make()`` on ``seeds``, their collisions,
    gaps, PIs, both NashConvs and the first-order residual (``error``: the controller
    refused the scenario)."""
    try:
        policy = make()
    except ValueError as exc:  # e.g. the paper's formulas need one engine lag
        return {"label": label, "error": str(exc).split(";")[0]}
    t0 = time.perf_counter()
    rolls = [rollout(cfg, policy, seed) for seed in seeds]
    policy_time = (time.perf_counter() - t0) / len(seeds)
    solver_res = getattr(policy, "max_residual", float("nan"))
    solve_time = getattr(policy, "solve_time", float("nan"))
    # constrained game (safe variant): sum_i (J_i - lower bound) bounds its NashConv
    sols = getattr(policy, "solutions", [])
    cgain = (float(np.sum(np.maximum(sols[0].pi - sols[0].lower_bound, 0.0)))
             if sols and hasattr(sols[0], "lower_bound") else float("nan"))
    res = np.array([first_order_residual(cfg, r.x[0], r.u) for r in rolls])
    nc_b = nash_conv(cfg, make(), seeds)
    nc_i = [independent_nash_conv(cfg, r.x, r.u, n_random=n_random, seed=s)
            for r, s in zip(rolls, seeds, strict=True)]
    pis = np.array([r.pi for r in rolls])
    return {
        "label": label,
        "collided": np.array([r.collided for r in rolls]),
        "min_gap": np.min([r.min_gap for r in rolls], axis=0),
        "pi": pis.mean(axis=0),
        "nc_baselines": float(np.max(nc_b.nash_conv)),
        "nc_baselines_rel": float(np.max(nc_b.relative)),
        "nc_indep": float(np.max([n.nash_conv for n in nc_i])),
        "nc_indep_rel": float(np.max([n.relative for n in nc_i])),
        "residual": float(np.max(res)),
        "solver_residual": float(solver_res),
        "time": policy_time,
        "solve_time": float(solve_time),
        "constrained_gain": cgain,
    }


def _collided(r: dict[str, Any], n_seeds: int) -> str:
    if "error" in r:
        return "n/a"
    col = r["collided"]
    if n_seeds > 1:
        return f"{int(col.sum())}/{col.size} (vehicle, seed) pairs"
    who = [str(i + 1) for i in np.flatnonzero(col[0])]
    return ", ".join(who) if who else "none"


def results_table(rows: list[dict[str, Any]], n_seeds: int) -> str:
    """The markdown table of :func:`evaluate_controller` rows."""
    head = ("| controller | collided (vehicles) | min gap [m] per vehicle | PI per vehicle | "
            "NashConv baselines (rel.) | NashConv indep. (rel.) | residual [m/s^2] | "
            "time [s] |\n|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['label']} | n/a: {r['error']} | | | | | | |")
            continue
        coll = _collided(r, n_seeds)
        solver = ("" if not np.isfinite(r["solver_residual"])
                  else f" (solver {r['solver_residual']:.1e})")
        if np.isfinite(r["constrained_gain"]):
            solver += f"; constrained-game gain bound {r['constrained_gain']:.1e}"
        lines.append(
            f"| {r['label']} | {coll} | {_fmt(r['min_gap'], 2)} | {_fmt(r['pi'])} | "
            f"{r['nc_baselines']:.3g} ({r['nc_baselines_rel']:.1e}) | "
            f"{r['nc_indep']:.3g} ({r['nc_indep_rel']:.1e}) | "
            f"{r['residual']:.1e}{solver} | {r['time']:.2f} |"
        )
    return "\n".join(lines)


def certificates_table(cfg: PlatoonConfig, forms: Sequence[str]) -> str:
    """Does the quadratic Nash collide; for every equilibrium that collides, the bound
    on the cheapest collision-free response of each colliding vehicle."""
    lines = ["| PI | equilibrium | vehicle | min gap [m] | J_i at equilibrium | "
             "lower bound, collision-free | best collision-free found | certified |",
             "|---|---|---|---|---|---|---|---|"]
    for form in ("off", *forms):
        sol = solve_collision_nash(cfg, mode=form)  # type: ignore[arg-type]
        full = np.concatenate([sol.u_leader[:, None], sol.u], axis=1)
        gaps = sol.min_gap
        for i in np.flatnonzero(gaps < np.array(cfg.safe_distance)) + 1:
            cert = collision_free_bound(cfg, int(i), sol.trajectory, full, mode=form)
            kind = "quadratic Nash" if form == "off" else f"collision_nash_{form}"
            pi_name = "eq. cost" if form == "off" else form
            lines.append(
                f"| {pi_name} | {kind} | {i} | {gaps[i - 1]:.3f} | {cert.pi:.4f} | "
                f"{cert.lower_bound:.4f} | {cert.upper_bound:.4f} | "
                f"{'yes' if cert.certified else 'no (evidence only)'} |"
            )
    if len(lines) == 2:
        return "No equilibrium collides in this scenario (no certificate needed)."
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Print the report for the command-line arguments ``argv`` (``--help``)."""
    p = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    p.add_argument("--scenarios", nargs="*",
                   default=[s for s in SCENARIOS if s != "long_platoon"],
                   help="default: every scenario but long_platoon (the benchmark's)")
    p.add_argument("--forms", nargs="*", default=["terminal", "running"])
    p.add_argument("--seeds", type=int, default=3,
                   help="seeds of scenarios with random initial states (default 3)")
    p.add_argument("--effort", choices=["absolute", "relative"], default=None,
                   help="effort term (default: each scenario's, i.e. absolute)")
    p.add_argument("--n-random", type=int, default=1,
                   help="random starts of the independent best responses (default 1)")
    args = p.parse_args(argv)
    t_all = time.perf_counter()
    print("# Collision-avoidance comparison (generated by scripts/collision_report.py)\n")
    summary: dict[tuple[str, str], list[str]] = {}
    labels: dict[str, list[str]] = {}
    for name in args.scenarios:
        base = SCENARIOS[name]()
        if args.effort is not None:
            base = base.replace(effort=args.effort)
        seeds = list(range(args.seeds)) if base.random_init else [0]
        print(f"## {name}  (N = {base.n_followers}, T = {base.horizon} s, dt = {base.dt} s, "
              f"K = {base.n_steps}, seeds {seeds})\n")
        if not base.random_init:
            print("Equilibria that collide, and whether any collision-free response of "
                  "that vehicle could be cheaper under the same PI:\n")
            print(certificates_table(base, args.forms) + "\n")
        for form in args.forms:
            cfg = base.replace(collision_avoidance=form)
            rows = [evaluate_controller(cfg, label, make, seeds, args.n_random)
                    for label, make in controllers(cfg, form)]
            labels.setdefault(form, [r["label"].split(" RH/")[0] + (" RH" if " RH/" in r["label"]
                                     else "") for r in rows][:6])
            summary[(name, form)] = [_collided(r, len(seeds)) for r in rows][:6]
            print(f"### PI with the {form} collision term (effort {cfg.effort})\n")
            print(results_table(rows, len(seeds)) + "\n")
    for form, labs in labels.items():
        print(f"### Summary: vehicles that collide, PI with the {form} term\n")
        print("| scenario | " + " | ".join(labs) + " |")
        print("|---" * (len(labs) + 1) + "|")
        for (name, f), cells in summary.items():
            if f == form:
                print(f"| {name} | " + " | ".join(cells) + " |")
        print()
    print(f"_total run time {time.perf_counter() - t_all:.0f} s_")
    return 0
