"""The evaluate command (``platoon-env evaluate``, ``scripts/evaluate.py``): glue over
:func:`platoon_env.analysis.evaluation.evaluate`, :mod:`platoon_env.reports.plots` and the
spec resolver :mod:`platoon_env.zoo.specs`.

Use :func:`add_evaluate_arguments` on any ``argparse`` (sub)parser and
:func:`run_evaluate` as its handler; :func:`evaluate_main` is the stand-alone command.

Exit codes: 0 (also when some policy raised: its row says so), 1 with ``--strict`` when
some row is an error row, 2 for a bad argument (one usage line naming it), 130 on
Ctrl-C.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from platoon_env.analysis.evaluation import EvaluationTable, format_markdown, write_tables
from platoon_env.analysis.rollout import Rollout
from platoon_env.cli.args import EXIT_INTERRUPTED, out_dir, scenario_name, seeds_arg
from platoon_env.zoo import evaluate
from platoon_env.zoo.specs import SHIPPED_POLICY, default_policies, is_model_path

__all__ = ["add_evaluate_arguments", "evaluate_main", "policy_arg", "run_evaluate"]

_GROUPS = ("all", "baselines")


def policy_arg(text: str) -> str:
    """argparse ``type=`` of a policy spec: a registered baseline name, a group
    (``all``, ``baselines``), :data:`~platoon_env.zoo.specs.SHIPPED_POLICY`, or the path of
    a saved model that exists."""
    if text in _GROUPS or text == SHIPPED_POLICY:
        return text
    if is_model_path(text):
        path = Path(text)
        bundle = path if path.suffix == ".zip" else path.with_name(path.name + ".zip")
        if not bundle.is_file():  # what platoon_env.rl.load_policy will open
            raise argparse.ArgumentTypeError(f"model file not found: {str(bundle)!r}")
        return text
    from baselines import available_baselines

    if text not in available_baselines(closed_loop=True):
        raise argparse.ArgumentTypeError(
            f"unknown policy {text!r}: not a baseline (see baselines.available_baselines()), "
            f"{SHIPPED_POLICY!r}, {' or '.join(repr(g) for g in _GROUPS)}, or a model path "
            "(*.zip)")
    return text


def add_evaluate_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The evaluation options on an ``argparse`` (sub)parser."""
    p.add_argument("--policies", nargs="+", default=None, metavar="POLICY", type=policy_arg,
                   help="baseline names, saved models (*.zip), 'ppo_shipped', 'all' (every "
                        "baseline incl. closed-loop variants) or 'baselines' (every open-loop "
                        "baseline); default: every baseline and the shipped agent")
    p.add_argument("--scenarios", nargs="+", default=["paper_random"], type=scenario_name,
                   help="scenario presets (default: paper_random)")
    p.add_argument("--seeds", default="10000:10100", type=seeds_arg,
                   help="env reset seeds: 'A:B' (range), 'a,b,c' or 'N' (0..N-1); default "
                        "10000:10100 (100 seeds held out from training)")
    p.add_argument("--no-nashconv", action="store_true", help="skip NashConv")
    p.add_argument("--plots", action="store_true",
                   help="also write paper-style PNGs (Fig. 2/3 per policy, Fig. 4 per scenario)")
    p.add_argument("--plot-policies", nargs="+", default=None, metavar="POLICY",
                   help="with --plots: only these policies' rollouts (default: all)")
    p.add_argument("--out", default="out/evaluation", type=out_dir, help="output folder")
    p.add_argument("--stem", default="evaluation", help="file name stem of the tables")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run the rollouts and NashConv as Ray tasks "
                        "(platoon_env.frameworks.ray_eval; needs ray): on a local Ray, or on "
                        "the cluster at ADDRESS (HOST:PORT or 'auto'); the table is the same")
    p.add_argument("--strict", action="store_true",
                   help="exit with status 1 if some policy raised (its row is an error row; "
                        "without --strict the table is written and the status is 0)")
    return p


def _expand_policies(specs: Sequence[str] | None) -> list[str]:
    if specs is None:
        return default_policies()
    out: list[str] = []
    for s in specs:
        if s == "all":
            out += default_policies(include_closed_loop=True, include_rl=False)
        elif s == "baselines":
            out += default_policies(include_rl=False)
        else:
            out.append(s)
    return out


def run_evaluate(args: argparse.Namespace) -> int:
    """Handler of :func:`add_evaluate_arguments`: evaluate, print, write tables (and
    plots); returns the exit status."""
    policies = _expand_policies(args.policies)
    seeds = list(args.seeds)
    rolls: dict[tuple[str, str], list[Rollout]] | None = {} if args.plots else None
    print(f"evaluating {len(policies)} policies on {args.scenarios}, {len(seeds)} seeds",
          flush=True)
    t0 = time.perf_counter()
    if getattr(args, "ray", None) is not None:  # --ray [ADDRESS]
        from platoon_env.frameworks.ray_eval import RAY_MISSING, evaluate_ray, ray_available

        if not ray_available():
            print(f"error: --ray: {RAY_MISSING}", file=sys.stderr)
            return 2
        table = evaluate_ray(policies, args.scenarios, seeds, nashconv=not args.no_nashconv,
                             progress=True, rollouts=rolls,
                             address=None if args.ray == "local" else args.ray)
    else:
        table = evaluate(policies, args.scenarios, seeds, nashconv=not args.no_nashconv,
                         progress=True, rollouts=rolls)
    print(format_markdown(table))
    paths = write_tables(table, args.out, stem=args.stem)
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    if rolls is not None:
        from platoon_env.reports.plots import write_plots

        chosen = _first_only(rolls)
        if args.plot_policies:
            chosen = {k: v for k, v in chosen.items() if k[0] in args.plot_policies}
        figs = write_plots(chosen, Path(args.out) / "plots", table)
        print(f"wrote {len(figs)} figures to {Path(args.out) / 'plots'}")
    print(f"evaluation took {time.perf_counter() - t0:.1f} s")
    report_errors(table)
    return 1 if table.errors and args.strict else 0


def report_errors(table: EvaluationTable) -> None:
    """One stderr line per error row of ``table``."""
    for r in table.errors:
        seed = "" if r["error_seed"] is None else f", seed {r['error_seed']}"
        print(f"error: {r['policy']} on {r['scenario']} ({r['error_stage']}{seed}): "
              f"{r['error_type']}: {r['error_message']}", file=sys.stderr)


def _first_only(rolls: Mapping[tuple[str, str], Sequence[Rollout]]) -> dict[
    tuple[str, str], list[Rollout]
]:
    return {k: list(v[:1]) for k, v in rolls.items()}


def evaluate_main(argv: Sequence[str] | None = None) -> int:
    """The stand-alone command (``scripts/evaluate.py``); Ctrl-C raises ``SystemExit(130)``
    after one line on stderr."""
    p = argparse.ArgumentParser(
        prog="evaluate.py",
        description="Evaluate baselines and saved RL agents on seeded scenarios: per-vehicle "
                    "PI, collisions, gaps, terminal errors, control energy, string stability "
                    "and NashConv, as Markdown, CSV and JSON (and PNG plots).",
    )
    add_evaluate_arguments(p)
    args = p.parse_args(argv)
    try:
        return run_evaluate(args)
    except KeyboardInterrupt:
        print(f"{p.prog}: interrupted", file=sys.stderr)
        raise SystemExit(EXIT_INTERRUPTED) from None
