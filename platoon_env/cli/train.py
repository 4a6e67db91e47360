"""Command-line glue for training and best responses (``scripts/train.py``,
``platoon-env train``, ``platoon-env best-response``).

Importing this module does not import torch or stable-baselines3; the handlers do. Use
:func:`add_train_arguments` / :func:`add_best_response_arguments` on any ``argparse``
(sub)parser and :func:`run_train` / :func:`run_best_response` as their handlers. A bad
value is a one-line usage error naming the argument (exit 2); Ctrl-C during training
saves a checkpoint and ends with one line on stderr and exit 130 (SIGTERM: the same
checkpoint, exit 143). :func:`validate_train` checks everything a run reads (the config
file, the checkpoint to resume, the scenario's fields) before the work starts.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from platoon_env.cli.args import (
    EXIT_INTERRUPTED,
    EXIT_RUNTIME,
    EXIT_USAGE,
    UsageError,
    add_deprecated_alias,
    add_progress_arguments,
    add_set_config_arguments,
    check_config_fields,
    closest,
    field_value,
    non_negative_int,
    out_dir,
    parse_seeds,
    positive_float,
    positive_int,
    read_config_file,
    scenario_name,
    scenario_settings,
    scenario_variant,
    seeds_arg,
    show_progress,
)

__all__ = [
    "add_best_response_arguments",
    "add_train_arguments",
    "config_from_args",
    "parse_seeds",
    "run_best_response",
    "run_train",
    "train_main",
    "validate_best_response",
    "validate_train",
]

LAW_CHOICES = ("lq_hold", "lq_v2v", "none")


def add_train_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The training options (defaults: the shipped settings)."""
    p.add_argument("--backend", choices=("sb3", "jax"), default="sb3",
                   help="sb3 (default): stable-baselines3 on the numpy env; jax: the "
                        "jitted PPO of platoon_env.jax.ppo (extra jax), whole loop compiled, "
                        "agent written as DIR/agent.npz + DIR/run.json (docs/jax.md)")
    p.add_argument("--algo", choices=("ppo", "sac", "td3", "apg"), default=None,
                   help="algorithm (default: ppo); apg (with --backend jax): analytic policy "
                        "gradients through the jitted env, by default the V2V generalist "
                        "over every scenario family (platoon_env.jax.apg, docs/rl.md)")
    p.add_argument("--scenario", default=None,
                   help="scenario preset, see platoon_env.core.scenarios.make_config "
                        "(default: paper_random; with imperfect information: "
                        "paper_random_realistic, leader_braking_realistic, "
                        "leader_braking_plf)")
    add_set_config_arguments(
        p, config_help="JSON file of training settings (TrainConfig fields, or a run's "
        "train_config.json), or a JSON object of scenario config fields (PlatoonConfig, "
        "e.g. {\"tau\": 0.6}: the --set fields); command-line options override it")
    p.add_argument("--steps", dest="total_timesteps", type=positive_int, default=None,
                   help="total SB3 timesteps, one per follower and env step "
                        "(default: the shipped setting)")
    p.add_argument("--seed", type=non_negative_int, default=None, help="run seed (default: 0)")
    p.add_argument("--platoons", dest="n_platoons", type=positive_int, default=None,
                   help="platoons in the vector env; sub-envs = platoons x followers "
                        "(default: 32 for PPO, 8 for SAC/TD3)")
    p.add_argument("--action-bound", type=positive_float, default=None,
                   help="the agent's actuator bound [m/s^2] (default: 3)")
    p.add_argument("--residual", choices=LAW_CHOICES, default=None,
                   help="the fixed law the actor corrects, u = law + scale a "
                        "(platoon_env.rl.laws; default: lq_hold), or none: plain PPO, "
                        "u = bound a")
    p.add_argument("--residual-scale", type=positive_float, default=None,
                   help="range of the learned correction [m/s^2] (default: 0.5)")
    p.add_argument("--observation", choices=("plain", "v2v"), default=None,
                   help="plain: the env floats (default; 12, or 16 under an information "
                        "topology); v2v: plus the predecessor's "
                        "planned effect on y_i(T), sent over V2V (platoon_env.rl.agent_spec)")
    p.add_argument("--reward", choices=("lq_shaped", "shaped", "terminal"), default=None,
                   help="training reward: terminal-mode rewards plus the LQ cost-to-go "
                        "potential (lq_shaped, default), the env's shaped mode, or terminal")
    p.add_argument("--hp", dest="hyperparams", type=field_value, action="append", default=[],
                   metavar="KEY=VALUE",
                   help="algorithm hyper-parameter (JSON value), repeatable, e.g. --hp "
                        "n_epochs=5 --hp learning_rate=3e-4")
    p.add_argument("--policy-kw", dest="policy_kwargs", type=field_value, action="append",
                   default=[], metavar="KEY=VALUE",
                   help="policy keyword (JSON value), e.g. --policy-kw 'net_arch=[128,128]'")
    p.add_argument("--lr-schedule", choices=("linear", "constant"), default=None,
                   help="learning-rate schedule (default: linear to 0)")
    p.add_argument("--eval-freq", type=non_negative_int, default=None,
                   help="timesteps between evaluations on held-out seeds (0: only at the "
                        "end)")
    p.add_argument("--seeds", dest="eval_seeds", type=seeds_arg, default=None, metavar="SPEC",
                   help="held-out evaluation seeds, 'A:B' (range), 'a,b,c' or 'N' (0..N-1) "
                        "(default: 20000:20020)")
    add_deprecated_alias(p, "--eval-seeds", "--seeds", dest="eval_seeds", type=seeds_arg,
                         default=None)
    p.add_argument("--checkpoint-freq", type=non_negative_int, default=None,
                   help="timesteps between checkpoints (0: none)")
    p.add_argument("--threads", dest="torch_threads", type=positive_int, default=None,
                   help="torch threads (default: 1)")
    p.add_argument("--resume", type=Path, default=None,
                   help="continue a run to --steps in total: a run directory (its newest "
                        "checkpoint, e.g. after Ctrl-C) or a checkpoint .zip (with its "
                        ".vecnormalize.pkl); its train_config.json is the default config "
                        "and its directory the default --out")
    p.add_argument("--out", type=out_dir, default=None, metavar="DIR",
                   help="run directory (default: runs/ppo, or the resumed run's)")
    add_progress_arguments(p)
    return p


def _run_dir_of(resume: Path) -> Path:
    if resume.is_dir():
        return resume
    return resume.parent.parent if resume.parent.name == "checkpoints" else resume.parent


def config_from_args(args: argparse.Namespace) -> Any:
    """The :class:`~platoon_env.rl.training.TrainConfig` the options describe.

    Raises:
        UsageError: a bad option, a misspelt ``--set`` field (with the nearest names),
            a ``--config`` file that is not JSON training settings, or a value the
            config refuses (its message names the field).
    """
    from platoon_env.rl.training import TrainConfig

    base: dict[str, Any] = {}
    source = args.config
    if source is None and args.resume is not None:
        run_dir = _run_dir_of(args.resume)
        cand = run_dir / "train_config.json"
        if cand.exists():
            source = cand
    if source is not None:
        base = read_config_file(Path(source), "--config" if args.config else "--resume")
    for key in ("algo", "scenario", "total_timesteps", "seed", "n_platoons", "action_bound",
                "residual_scale", "observation", "reward", "lr_schedule", "eval_freq",
                "checkpoint_freq", "torch_threads"):
        v = getattr(args, key)
        if v is not None:
            base[key] = v
    if args.residual is not None:
        base["residual"] = None if args.residual == "none" else args.residual
    if args.eval_seeds is not None:
        base["eval_seeds"] = list(args.eval_seeds)
    for key in ("scenario_overrides", "hyperparams", "policy_kwargs"):
        items = dict(getattr(args, key))
        if items:
            merged = dict(base.get(key, {}))
            merged.update(items)
            base[key] = merged
    option = "--set" if args.scenario_overrides else "--config"
    overrides = base.get("scenario_overrides", {})
    check_config_fields(overrides, option)
    if overrides:
        scenario_variant(str(base.get("scenario", "paper_random")), overrides, option)
    try:
        return TrainConfig.from_dict(base)
    except (ValueError, TypeError) as exc:
        raise UsageError(str(exc)) from None


def out_of(args: argparse.Namespace) -> Path:
    """The run directory: ``--out``, else the resumed run's, else ``runs/ppo``."""
    if args.out is not None:
        return Path(args.out)
    if args.resume is not None:
        return _run_dir_of(args.resume)
    return Path("runs/ppo")


def _interrupted(prog: str, out: Path, signum: int | None = None) -> SystemExit:
    import signal

    what = "interrupted" if signum is None else f"stopped by {signal.Signals(signum).name}"
    print(f"{prog}: {what}; checkpoint saved in {out / 'checkpoints'}, continue with "
          f"--resume {out}", file=sys.stderr)
    return SystemExit(EXIT_INTERRUPTED if signum is None else 128 + signum)


def validate_train(args: argparse.Namespace) -> tuple[Any, Path, Path | None, int]:
    """Everything a training run reads, checked before it starts:
    ``(train_config, run_dir, resume_bundle, timesteps_done)``.

    The config file and ``--set`` fields (:func:`config_from_args`), the run directory,
    and with ``--resume`` the checkpoint it continues from, verified against its manifest
    (:func:`platoon_env.rl.training.resume_point`, which says on stderr which damaged
    checkpoints it skips).

    Raises:
        UsageError: a bad option or nothing to resume.
        platoon_env.rl.training.CheckpointError: every checkpoint is damaged (a runtime
            error: the files exist but are broken).
    """
    from platoon_env.core.files import check_output_dir

    if getattr(args, "algo", None) == "apg" and getattr(args, "backend", "sb3") != "jax":
        raise UsageError("argument --algo: apg needs --backend jax")
    if getattr(args, "backend", "sb3") == "jax":
        from platoon_env.jax.runs import apg_config_from_options, config_from_options

        apg = getattr(args, "algo", None) == "apg"
        try:
            pc = (apg_config_from_options if apg else config_from_options)(vars(args))
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        out = Path(args.out) if args.out is not None else Path(
            "runs/jax_apg" if apg else "runs/jax_ppo")
        problem = check_output_dir(out)
        if problem is not None:
            raise UsageError(f"argument --out: {problem}")
        return pc, out, None, 0
    from platoon_env.rl.checkpoints import checkpoint_timesteps, resume_point

    tc = config_from_args(args)
    out = out_of(args)
    problem = check_output_dir(out)
    if problem is not None:
        raise UsageError(f"argument --out: {problem}")
    if args.resume is None:
        return tc, out, None, 0
    try:
        bundle = resume_point(args.resume)
    except FileNotFoundError as exc:
        raise UsageError(f"argument --resume: {exc}") from None
    return tc, out, bundle, max(checkpoint_timesteps(bundle), 0)


def run_train(args: argparse.Namespace, prog: str = "platoon-env train") -> int:
    """Handler of :func:`add_train_arguments` (Ctrl-C: ``SystemExit(130)`` after one
    line on stderr; SIGTERM: ``SystemExit(143)``). A run that already holds
    ``--steps`` timesteps says so and exits 0 without training."""
    if getattr(args, "backend", "sb3") == "jax":
        from platoon_env.jax.runs import run_apg_training, run_training

        try:
            pc, out, _, _ = getattr(args, "validated", None) or validate_train(args)
        except UsageError as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            raise SystemExit(EXIT_USAGE) from None
        run = run_apg_training if getattr(args, "algo", None) == "apg" else run_training
        run(pc, out, progress=show_progress(args),
            command=" ".join(shlex.quote(a) for a in [prog, *sys.argv[1:]]))
        return 0
    from platoon_env.rl.checkpoints import CheckpointError, TrainingTerminated
    from platoon_env.rl.training import train

    try:
        tc, out, bundle, done = getattr(args, "validated", None) or validate_train(args)
    except UsageError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE) from None
    except CheckpointError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(EXIT_RUNTIME) from None
    if bundle is not None and done >= tc.total_timesteps:
        print(f"nothing left to train: {bundle} holds {done} timesteps, --steps asks for "
              f"{tc.total_timesteps}; raise --steps to continue the run", flush=True)
        return 0
    command = " ".join(shlex.quote(a) for a in [Path(sys.argv[0]).name, *sys.argv[1:]])
    try:
        train(tc, out, resume=bundle, progress_bar=show_progress(args),
              command=command)
    except TrainingTerminated as exc:
        raise _interrupted(prog, out, exc.signum) from None
    except KeyboardInterrupt:
        raise _interrupted(prog, out) from None
    except CheckpointError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(EXIT_RUNTIME) from None
    return 0


def train_main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="train.py",
        description="Train an SB3 agent (one policy shared by all followers) on a platoon "
                    "scenario; writes model.zip + model.json, checkpoints, TensorBoard logs "
                    "and the run's config into --out.",
    )
    add_train_arguments(p)
    return run_train(p.parse_args(argv), prog="train.py")


# ---------------------------------------------------------------------- best response
def add_best_response_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Options of the best-response command (defaults: the documented experiment)."""
    p.add_argument("--baseline", dest="baselines", action="append", default=None,
                   metavar="NAME",
                   help="the others' controller, repeatable (default: paper_nash and "
                        "nash_discrete)")
    p.add_argument("--vehicle", type=positive_int, default=4, help="the learner (default 4)")
    p.add_argument("--scenario", default=None, type=scenario_name, metavar="NAME",
                   help="scenario preset (default: --config's, else paper_random)")
    add_set_config_arguments(p)
    p.add_argument("--steps", type=positive_int, default=None,
                   help="PPO timesteps per baseline (default: the BRConfig setting)")
    p.add_argument("--seed", type=non_negative_int, default=0,
                   help="training seed (default 0)")
    p.add_argument("--seeds", type=seeds_arg, default=None, metavar="SPEC",
                   help="evaluation seeds, 'A:B', 'a,b,c' or 'N' (default 10000:10100)")
    p.add_argument("--observation", choices=("plain", "baseline", "strategy"), default=None,
                   help="the learner's observation (platoon_env.rl.br_vec_env; default: "
                        "strategy)")
    p.add_argument("--residual-scale", type=positive_float, default=None,
                   help="range of the deviation from the baseline's own action [m/s^2] "
                        "(default 0.5)")
    p.add_argument("--plain", action="store_true",
                   help="no residual: the learner's action is its whole input")
    p.add_argument("--pool", type=positive_int, default=None,
                   help="training initial states (default 2048)")
    p.add_argument("--out", type=out_dir, default=Path("runs/best_response"), metavar="DIR",
                   help="output folder (default runs/best_response)")
    add_progress_arguments(p)
    return p


def validate_best_response(args: argparse.Namespace) -> tuple[str, dict[str, Any]]:
    """The best-response options checked before any training (:class:`UsageError`):
    known baselines, the scenario and its ``--set`` / ``--config`` fields, a learner that
    is a follower of the scenario, a writable ``--out``. Returns the scenario
    and its overrides (:func:`~platoon_env.cli.args.scenario_settings`)."""
    from platoon_env.baselines import available_baselines
    from platoon_env.core.files import check_output_dir
    from platoon_env.core.scenarios import make_config

    known = list(available_baselines(closed_loop=True))
    for b in args.baselines or []:
        if b not in known:
            raise UsageError(f"argument --baseline: unknown baseline {b!r}{closest(b, known)}")
    names, overrides = scenario_settings(args, [args.scenario] if args.scenario else None)
    name = names[0]
    n = make_config(name, **overrides).n_followers
    if args.vehicle > n:
        raise UsageError(f"argument --vehicle: {args.vehicle} is not a follower of "
                         f"{name!r} (1..{n})")
    problem = check_output_dir(args.out, files=("best_response.json",))
    if problem is not None:
        raise UsageError(f"argument --out: {problem}")
    return name, overrides


def run_best_response(args: argparse.Namespace,
                      prog: str = "platoon-env best-response") -> int:
    """Handler of :func:`add_best_response_arguments`: trains one best response per
    baseline and prints the learned gain next to the exact one."""
    try:
        scenario, overrides = validate_best_response(args)
    except UsageError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE) from None
    from platoon_env.rl.br_training import BRConfig, format_br_result, train_best_response
    from platoon_env.zoo import as_factory

    kw: dict[str, Any] = {"vehicle": args.vehicle, "scenario": scenario,
                          "seed": args.seed}
    if overrides:
        kw["scenario_overrides"] = overrides
    if args.steps is not None:
        kw["total_timesteps"] = args.steps
    if args.seeds is not None:
        kw["eval_seeds"] = args.seeds
    if args.observation is not None:
        kw["observation"] = args.observation
    if args.plain:
        kw["residual_scale"] = None
    elif args.residual_scale is not None:
        kw["residual_scale"] = args.residual_scale
    if args.pool is not None:
        kw["pool_size"] = args.pool
    results = []
    try:
        for baseline in args.baselines or ["paper_nash", "nash_discrete"]:
            bc = BRConfig(baseline=baseline, **kw)
            results.append(train_best_response(bc, args.out, baseline=as_factory(baseline),
                                               verbose=False,
                                               progress_bar=show_progress(args)))
            print(format_br_result(results[-1]), flush=True)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        raise SystemExit(EXIT_INTERRUPTED) from None
    except ValueError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    from platoon_env.core.files import atomic_write_text

    atomic_write_text(Path(args.out) / "best_response.json", json.dumps(
        [{k: v for k, v in r.items() if k != "per_seed"} for r in results], indent=1))
    return 0
