"""The evaluate command (``platoon-env evaluate``, ``scripts/evaluate.py``): glue over
:func:`platoon_env.analysis.evaluation.evaluate`, :mod:`platoon_env.reports.plots` and the
spec resolver :mod:`platoon_env.zoo.specs`.

Use :func:`add_evaluate_arguments` on any ``argparse`` (sub)parser and
:func:`run_evaluate` as its handler; :func:`evaluate_main` is the stand-alone command.

Exit codes: 0 (also when some policy raised: its row says so), 1 with ``--strict`` when
some row is an error row, or when a model file is damaged (one line naming it), 2 for a
bad argument (one usage line naming it), 130 on Ctrl-C. :func:`validate_evaluate`
checks the output folder and every model file before the evaluation starts; the tables
and plots appear in ``--out`` together, each file replaced atomically.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from platoon_env.analysis.evaluation import EvaluationTable, format_markdown, write_tables
from platoon_env.analysis.rollout import Rollout
from platoon_env.cli.args import (
    EXIT_INTERRUPTED,
    EXIT_RUNTIME,
    EXIT_USAGE,
    UsageError,
    add_deprecated_alias,
    add_progress_arguments,
    add_set_config_arguments,
    closest,
    out_dir,
    scenario_name,
    scenario_settings,
    seeds_arg,
    show_progress,
)
from platoon_env.core.config import PlatoonConfig
from platoon_env.zoo import evaluate
from platoon_env.zoo.specs import (
    SHIPPED_AGENTS,
    default_policies,
    is_model_path,
    shipped_path,
)

__all__ = ["add_evaluate_arguments", "evaluate_main", "evaluation_scenarios", "policy_arg",
           "run_evaluate", "validate_evaluate"]

_GROUPS = ("all", "baselines")


def policy_arg(text: str) -> str:
    """argparse ``type=`` of a policy spec: a registered baseline name, a group
    (``all``, ``baselines``), a shipped agent (:data:`~platoon_env.zoo.specs.SHIPPED_AGENTS`),
    or the path of a saved model that exists."""
    if text in _GROUPS or text in SHIPPED_AGENTS:
        return text
    if is_model_path(text):
        path = Path(text)
        if path.suffix == ".npz":  # the numpy export runs on its own
            bundle = path
        else:
            bundle = path if path.suffix == ".zip" else path.with_name(path.name + ".zip")
            if not bundle.is_file() and bundle.with_suffix(".npz").is_file():
                bundle = bundle.with_suffix(".npz")
        if not bundle.is_file():  # what platoon_env.zoo.specs.make_policy will open
            raise argparse.ArgumentTypeError(f"model file not found: {str(bundle)!r}")
        return text
    from platoon_env.baselines import available_baselines

    if text not in available_baselines(closed_loop=True):
        raise argparse.ArgumentTypeError(
            f"unknown policy {text!r}: not a baseline "
            "(see platoon_env.baselines.available_baselines()), "
            f"{' or '.join(repr(a) for a in SHIPPED_AGENTS)}, "
            f"{' or '.join(repr(g) for g in _GROUPS)}, or a model path "
            "(*.zip or *.npz)")
    return text


def add_evaluate_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The evaluation options on an ``argparse`` (sub)parser."""
    p.add_argument("--policies", nargs="+", default=None, metavar="POLICY", type=policy_arg,
                   help="baseline names, saved models (*.zip, or their numpy export "
                        "*.npz), 'ppo_shipped', 'generalist', 'all' (every "
                        "baseline incl. closed-loop variants) or 'baselines' (every open-loop "
                        "baseline); default: every baseline and the shipped agent")
    p.add_argument("--scenario", dest="scenarios", nargs="+", action="extend", default=None,
                   type=scenario_name, metavar="NAME",
                   help="scenario presets, several or repeated (default: --config's, else "
                        "paper_random)")
    add_deprecated_alias(p, "--scenarios", "--scenario", action="extend", dest="scenarios",
                         nargs="+", default=None, type=scenario_name)
    add_set_config_arguments(p, scenarios="each scenario")
    p.add_argument("--seeds", default="10000:10100", type=seeds_arg, metavar="SPEC",
                   help="env reset seeds: 'A:B' (range), 'a,b,c' or 'N' (0..N-1); default "
                        "10000:10100 (100 seeds held out from training)")
    p.add_argument("--no-nashconv", action="store_true", help="skip NashConv")
    p.add_argument("--plots", action="store_true",
                   help="also write paper-style PNGs (Fig. 2/3 per policy, Fig. 4 per scenario)")
    p.add_argument("--plot-policies", nargs="+", default=None, metavar="POLICY",
                   help="with --plots: only these policies' rollouts (default: all)")
    p.add_argument("--out", default="out/evaluation", type=out_dir, metavar="DIR",
                   help="output folder (default: out/evaluation)")
    p.add_argument("--stem", default="evaluation", type=_stem,
                   help="file name stem of the tables")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run the rollouts and NashConv as Ray tasks "
                        "(platoon_env.frameworks.ray_eval; needs ray): on a local Ray, or on "
                        "the cluster at ADDRESS (HOST:PORT or 'auto'); the table is the same")
    p.add_argument("--ray-timeout", default=60.0, type=_seconds, metavar="SECONDS",
                   help="with --ray ADDRESS: give up, with one line naming the address, "
                        "when the cluster has not answered after SECONDS (default 60)")
    p.add_argument("--strict", action="store_true",
                   help="exit with status 1 if some policy raised (its row is an error row; "
                        "without --strict the table is written and the status is 0)")
    add_progress_arguments(p)
    return p


def _seconds(text: str) -> float:
    """argparse ``type=`` of a timeout: a positive, finite number of seconds."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (0 < value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}")
    return value


def _stem(text: str) -> str:
    """argparse ``type=`` of a file name stem: a plain name, no folder part."""
    if not text or text in (".", "..") or "/" in text or "\\" in text or "\0" in text:
        raise argparse.ArgumentTypeError(f"expected a file name without a folder, got {text!r}")
    return text


def validate_evaluate(args: argparse.Namespace) -> list[str]:
    """The checks before an evaluation starts; returns the expanded policy specs.

    Raises:
        UsageError: ``--out`` cannot receive the tables (a folder where a table goes,
            a file on the way) or ``--plot-policies`` names no evaluated policy.
        platoon_env.rl.numpy_actor.ModelFileError: a model file is damaged (named).
    """
    from platoon_env.core.files import check_output_dir
    from platoon_env.zoo.specs import spec_label

    policies = _expand_policies(args.policies)
    evaluation_scenarios(args)
    files = tuple(f"{args.stem}.{ext}" for ext in ("md", "csv", "json"))
    problem = check_output_dir(args.out, files=files)
    plots = Path(args.out) / "plots"
    if problem is None and args.plots and plots.exists() and not plots.is_dir():
        problem = f"{str(plots)!r} is a file; the plots folder needs its place"
    if problem is not None:
        raise UsageError(f"argument --out: {problem}")
    labels = [spec_label(p) for p in policies]
    for name in args.plot_policies or []:
        if name not in labels:
            raise UsageError(f"argument --plot-policies: {name!r} is not among the evaluated "
                             f"policies{closest(name, labels)}")
    for spec in policies:
        if spec in SHIPPED_AGENTS or is_model_path(spec):
            from platoon_env.rl.numpy_actor import verify_model_file

            verify_model_file(shipped_path(spec) if spec in SHIPPED_AGENTS else spec)
    return policies


def evaluation_scenarios(args: argparse.Namespace) -> list[str | PlatoonConfig]:
    """The scenarios of ``--scenario``, ``--set`` and ``--config``: the preset names
    themselves when no field is overridden, else each preset's variant config (the
    table's ``meta["scenarios"][name]["config"]`` shows its fields).

    Raises:
        UsageError: a misspelt field (with the nearest names), a value a config refuses,
            or a bad ``--config`` file.
    """
    names, overrides = scenario_settings(args, args.scenarios)
    if not overrides:  # names: the table and its seeds exactly as before --set existed
        return list(names)
    from platoon_env.core.scenarios import make_config

    return [make_config(n, **overrides) for n in names]


def _describe(scenarios: Sequence[str | PlatoonConfig]) -> str:
    """``['paper_random']``, and for variants the fields that differ from the preset."""
    from platoon_env.core.scenarios import make_config

    names = [s if isinstance(s, str) else s.name for s in scenarios]
    first = scenarios[0]
    if isinstance(first, str):
        return str(names)
    try:
        preset = make_config(first.name).to_dict()
    except ValueError:  # --set name=...: no preset to compare with
        return f"{names} (a variant)"
    changed = {k: v for k, v in first.to_dict().items() if preset.get(k) != v}
    return f"{names} ({', '.join(f'{k}={v}' for k, v in changed.items())})"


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
    from platoon_env.rl.numpy_actor import ModelFileError

    try:
        policies = getattr(args, "validated", None) or validate_evaluate(args)
    except UsageError as exc:
        print(f"platoon-env evaluate: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (ModelFileError, FileNotFoundError) as exc:
        print(f"platoon-env evaluate: error: {exc}", file=sys.stderr)
        return EXIT_RUNTIME
    try:
        scenarios = evaluation_scenarios(args)
    except UsageError as exc:
        print(f"platoon-env evaluate: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    seeds = list(args.seeds)
    rolls: dict[tuple[str, str], list[Rollout]] | None = {} if args.plots else None
    progress = show_progress(args)
    if not getattr(args, "quiet", False):
        print(f"evaluating {len(policies)} policies on {_describe(scenarios)}, "
              f"{len(seeds)} seeds", flush=True)
    t0 = time.perf_counter()
    if getattr(args, "ray", None) is not None:  # --ray [ADDRESS]
        from platoon_env.frameworks.ray_eval import RAY_MISSING, evaluate_ray, ray_available

        if not ray_available():
            print(f"error: --ray: {RAY_MISSING}", file=sys.stderr)
            return 2
        table = evaluate_ray(policies, scenarios, seeds, nashconv=not args.no_nashconv,
                             progress=progress, rollouts=rolls,
                             address=None if args.ray == "local" else args.ray,
                             timeout_s=getattr(args, "ray_timeout", 60.0))
    else:
        table = evaluate(policies, scenarios, seeds, nashconv=not args.no_nashconv,
                         progress=progress, rollouts=rolls)
    print(format_markdown(table))
    from platoon_env.reports.reproduction import staged_folder

    out = Path(args.out)
    with staged_folder(out) as work:  # all files appear together, each one atomically
        paths = write_tables(table, work, stem=args.stem)
        figs = []
        if rolls is not None:
            from platoon_env.reports.plots import write_plots

            chosen = _first_only(rolls)
            if args.plot_policies:
                chosen = {k: v for k, v in chosen.items() if k[0] in args.plot_policies}
            figs = write_plots(chosen, work / "plots", table)
    print("wrote " + ", ".join(str(out / p.name) for p in paths.values()))
    if rolls is not None:
        print(f"wrote {len(figs)} figures to {out / 'plots'}")
    if not getattr(args, "quiet", False):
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
