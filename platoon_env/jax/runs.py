"""A JAX training run as ``platoon-env train --backend jax`` makes it: train
(:func:`platoon_env.jax.ppo.train`), export the best actor to ``<out>/agent.npz`` (and
the final one to ``<out>/final.npz``), evaluate the agent in the numpy env on held-out
seeds against ``nash_discrete``, and write the run record ``<out>/run.json``.
With ``--algo apg``, the same for APG gradient play (:mod:`platoon_env.jax.apg`; by
default the generalist, :func:`run_apg_training`): ``<out>/agent.npz`` is the final
actor (APG keeps no best-of-evaluations copy).

The default budget (:data:`DEFAULT_TIMESTEPS` agent timesteps of the structured
variant) is the one ``docs/jax.md`` measures against the 2 % target.
"""

from __future__ import annotations

import functools
import json
import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from platoon_env.core.config import PlatoonConfig
from platoon_env.jax.ppo import PPOConfig, TrainOutput, export, nash_reference, train

__all__ = ["DEFAULT_TIMESTEPS", "TEST_SEEDS", "apg_config_from_options", "config_from_options",
           "evaluate_numpy", "run_apg_training", "run_training"]

#: The default budget of ``platoon-env train --backend jax`` (agent timesteps).
DEFAULT_TIMESTEPS = PPOConfig().total_timesteps

#: Held-out seeds of the final numpy evaluation (those of ``platoon-env bench rl``),
#: disjoint from the evaluation seeds that choose the best actor.
TEST_SEEDS = tuple(range(10_000, 10_100))


def evaluate_numpy(npz: str | os.PathLike[str], pc: PPOConfig | PlatoonConfig,
                   seeds: Sequence[int] = TEST_SEEDS) -> dict[str, Any]:
    """The exported agent in the numpy env (:func:`platoon_env.rl.numpy_actor.load_agent`,
    one batched rollout, :func:`platoon_env.analysis.rollout.rollout_batch`) and
    ``nash_discrete``'s plans on the same seeds (:func:`platoon_env.jax.ppo.nash_reference`):
    mean per-vehicle J_i and the gap, on the run's scenario (or the config given)."""
    from platoon_env.analysis.rollout import rollout_batch
    from platoon_env.rl.numpy_actor import load_agent

    cfg = pc if isinstance(pc, PlatoonConfig) else pc.scenario_config()
    agent = load_agent(npz, config=cfg)
    res = rollout_batch(cfg, functools.partial(agent.inputs_batch, config=cfg), list(seeds))
    J = res.pi
    J_nash = nash_reference(cfg, seeds)[2]
    return {"seeds": f"{min(seeds)}:{max(seeds) + 1}" if list(seeds) == list(
                range(min(seeds), max(seeds) + 1)) else list(seeds),
            "J_mean": float(J.mean()), "J_nash": float(J_nash.mean()),
            "gap": float(J.mean() / J_nash.mean() - 1.0),
            "J_per_vehicle": J.mean(axis=0).tolist(),
            "collision_rate": float(np.asarray(res.collided).any(axis=1).mean())}


def _progress_line(row: dict[str, Any]) -> None:
    print(f"step {row['timesteps']:>9,d}  wall {row['wall_s']:6.1f} s  "
          f"J {row['J_mean']:.4f}  gap to nash_discrete {100 * row['gap']:+6.2f} %", flush=True)


def run_training(pc: PPOConfig, out: str | os.PathLike[str], *, progress: bool = True,
                 command: str | None = None, test_seeds: Sequence[int] = TEST_SEEDS
                 ) -> dict[str, Any]:
    """Train, export and evaluate (module docstring); returns the run record."""
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    if progress:
        print(f"JAX PPO ({pc.variant}) on {pc.scenario}: {pc.n_updates} updates of "
              f"{pc.timesteps_per_update:,d} timesteps; evaluation on {len(pc.eval_seeds)} "
              "held-out seeds (compile time included in the wall time)", flush=True)
    t0 = time.perf_counter()
    res: TrainOutput = train(pc, progress=_progress_line if progress else None)
    agent = export(res, out_dir / "agent.npz", best=True)
    export(res, out_dir / "final.npz", best=False)
    train_s = time.perf_counter() - t0
    ev = evaluate_numpy(agent, pc, test_seeds)
    import jax

    record = {
        "backend": "jax",
        "trainer": "platoon_env.jax.ppo",
        "command": command,
        "config": pc.to_dict(),
        "agent": str(agent.name),
        "final_agent": "final.npz",
        "train_seconds": train_s,
        "nash_J_eval_seeds": res.nash_J,
        "history": res.history,
        "numpy_evaluation": ev,
        "versions": {"python": platform.python_version(), "jax": jax.__version__,
                     "numpy": np.__version__},
        "platform": sys.platform,
    }
    (out_dir / "run.json").write_text(json.dumps(record, indent=1))
    if progress:
        print(f"wrote {out_dir / 'agent.npz'} (best of the evaluations) and "
              f"{out_dir / 'run.json'}; {train_s:.1f} s", flush=True)
        print(f"numpy env, {len(list(test_seeds))} held-out seeds: J {ev['J_mean']:.4f}, "
              f"nash_discrete {ev['J_nash']:.4f}, gap {100 * ev['gap']:+.2f} %", flush=True)
    return record


#: ``platoon-env train`` options that the JAX backend does not take.
_SB3_ONLY = {"algo": "--algo", "observation": "--observation", "reward": "--reward",
             "policy_kwargs": "--policy-kw", "checkpoint_freq": "--checkpoint-freq",
             "torch_threads": "--threads", "resume": "--resume"}


def config_from_options(opts: dict[str, Any]) -> PPOConfig:
    """The :class:`PPOConfig` of ``platoon-env train --backend jax``'s options (the
    argparse namespace as a dict; ``None``: not given). ``--residual none`` is the
    plain variant, ``--platoons`` the platoons stepped together, ``--eval-freq``
    timesteps are rounded to whole updates, ``--hp KEY=VALUE`` sets any PPOConfig field
    and ``--config FILE`` reads a JSON object of them (a run's ``run.json`` ``config``).

    Raises:
        ValueError: an option of the SB3 backend only, or a bad value; the message
            starts with the option's name.
    """
    for key, flag in _SB3_ONLY.items():
        v = opts.get(key)
        if v not in (None, [], False) and not (key == "algo" and v == "ppo"):
            raise ValueError(f"argument {flag}: not available with --backend jax")
    d: dict[str, Any] = {}
    if opts.get("config") is not None:
        loaded = json.loads(Path(opts["config"]).read_text(encoding="utf-8"))
        d.update(loaded.get("config", loaded) if isinstance(loaded, dict) else {})
    simple = {"scenario": "scenario", "total_timesteps": "total_timesteps", "seed": "seed",
              "n_platoons": "num_envs", "action_bound": "action_bound",
              "residual_scale": "residual_scale", "lr_schedule": "lr_schedule"}
    for key, name in simple.items():
        if opts.get(key) is not None:
            d[name] = opts[key]
    if opts.get("scenario_overrides"):
        d["scenario_overrides"] = {**d.get("scenario_overrides", {}),
                                   **dict(opts["scenario_overrides"])}
    if opts.get("residual") is not None:
        if opts["residual"] not in ("lq_hold", "none"):
            raise ValueError(f"argument --residual: {opts['residual']!r} is not available with "
                             "--backend jax (lq_hold: the structured variant, none: plain)")
        d["variant"] = "structured" if opts["residual"] == "lq_hold" else "plain"
    if opts.get("eval_seeds") is not None:
        d["eval_seeds"] = list(opts["eval_seeds"])
    for key, value in opts.get("hyperparams") or []:
        d[key] = value
    try:
        pc = PPOConfig.from_dict(d)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"argument --hp/--set: {exc}") from None
    if opts.get("eval_freq") is not None:
        f = int(opts["eval_freq"])
        pc.eval_every = 0 if f == 0 else max(1, round(f / pc.timesteps_per_update))
    return pc


#: ``platoon-env train`` options that ``--algo apg`` does not take (``--hp`` sets the
#: APGConfig fields instead: iterations, batch, pool, learning_rate, hidden, sizes, ...).
_NOT_APG = {"total_timesteps": "--steps", "n_platoons": "--platoons", "reward": "--reward",
            "policy_kwargs": "--policy-kw", "lr_schedule": "--lr-schedule",
            "eval_freq": "--eval-freq", "eval_seeds": "--seeds",
            "checkpoint_freq": "--checkpoint-freq", "torch_threads": "--threads",
            "resume": "--resume", "scenario_overrides": "--set", "config": "--config"}

#: Scenarios of the numpy evaluation at the end of an APG run of the generalist.
APG_TEST_SCENARIOS = ("paper_random", "leader_braking", "heterogeneous_lags")


def apg_config_from_options(opts: dict[str, Any]) -> Any:
    """The :class:`platoon_env.jax.apg.APGConfig` of ``platoon-env train --backend jax
    --algo apg``'s options: ``--scenario`` (default: the generalist), ``--seed``,
    ``--action-bound``, ``--residual-scale``, ``--observation`` and ``--hp KEY=VALUE``
    for any other field.

    Raises:
        ValueError: an option APG does not take, or a bad value; the message starts with
            the option's name.
    """
    from platoon_env.jax.apg import APGConfig

    for key, flag in _NOT_APG.items():
        if opts.get(key) not in (None, [], {}, False):
            raise ValueError(f"argument {flag}: not available with --algo apg")
    if opts.get("residual") not in (None, "lq_hold"):
        raise ValueError("argument --residual: --algo apg trains a residual on lq_hold")
    d: dict[str, Any] = {}
    for key in ("scenario", "seed", "action_bound", "residual_scale", "observation"):
        if opts.get(key) is not None:
            d[key] = opts[key]
    for key, value in opts.get("hyperparams") or []:
        d[key] = tuple(tuple(v) if isinstance(v, list) else v for v in value) if (
            isinstance(value, list)) else value
    try:
        return APGConfig(**d)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"argument --hp/--scenario: {exc}") from None


def run_apg_training(ac: Any, out: str | os.PathLike[str], *, progress: bool = True,
                     command: str | None = None, test_seeds: Sequence[int] = TEST_SEEDS
                     ) -> dict[str, Any]:
    """Train with APG, export ``<out>/agent.npz``, evaluate it in the numpy env against
    ``nash_discrete`` (the run's scenario, or :data:`APG_TEST_SCENARIOS` for the
    generalist) and write ``<out>/run.json``; returns the run record."""
    import jax

    from platoon_env.core.scenarios import make_config
    from platoon_env.jax import apg

    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)

    def show(row: dict[str, Any]) -> None:
        print(f"iteration {row['iteration']:>5d}  wall {row['wall_s']:7.1f} s  mean log J  "
              + "  ".join(f"N={n}: {v:+.4f}" for n, v in row["loss"].items()), flush=True)

    if progress:
        print(f"JAX APG on {ac.scenario}: {ac.iterations} iterations of {ac.batch} games "
              f"(sizes {[n for n, _ in ac.sizes]}); compile time included in the wall time",
              flush=True)
    t0 = time.perf_counter()
    res = apg.train(ac, progress=show if progress else None)
    agent = apg.export(res, out_dir / "agent.npz")
    train_s = time.perf_counter() - t0
    scenarios = APG_TEST_SCENARIOS if ac.scenario == apg.GENERALIST else (ac.scenario,)
    evaluation = {s: evaluate_numpy(agent, make_config(s), test_seeds) for s in scenarios}
    record = {
        "backend": "jax", "trainer": "platoon_env.jax.apg", "command": command,
        "config": ac.to_dict(), "agent": str(agent.name), "train_seconds": train_s,
        "history": res.history, "numpy_evaluation": evaluation,
        "versions": {"python": platform.python_version(), "jax": jax.__version__,
                     "numpy": np.__version__},
        "platform": sys.platform,
    }
    (out_dir / "run.json").write_text(json.dumps(record, indent=1, default=str))
    if progress:
        print(f"wrote {agent} and {out_dir / 'run.json'}; {train_s:.1f} s", flush=True)
        for s, ev in evaluation.items():
            print(f"numpy env, {s}, {len(list(test_seeds))} held-out seeds: J "
                  f"{ev['J_mean']:.4f}, nash_discrete {ev['J_nash']:.4f}, gap "
                  f"{100 * ev['gap']:+.2f} %", flush=True)
    return record
