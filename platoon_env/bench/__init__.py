"""The benchmarks behind ``platoon-env bench``: the envs' speed next to reference envs,
measured side by side in one run, and the NashConv evaluator's cost.

The package: :mod:`~platoon_env.bench.timing` (interleaved best-of-repeats),
:mod:`~platoon_env.bench.references` (mpe2, VMAS, psutil, SB3, each imported or its
ImportError kept), :mod:`~platoon_env.bench.steps` (the timed steps, the numpy floor, the
RSS child), :mod:`~platoon_env.bench.speed` (targets, rows, tables, the speed suite),
:mod:`~platoon_env.bench.nashconv_speed`, :mod:`~platoon_env.bench.machine` (the CPU model
and numpy's BLAS, printed with every speed report); this module re-exports their public
names and wires the suites to ``platoon-env bench``.

Suites (``platoon-env bench [SUITE] ...``; ``scripts/benchmark.py`` and
``scripts/bench_nashconv.py`` are wrappers of the first two):

* (default) the speed benchmark, :func:`run_speed`. Prints, for this run on this machine
  (its CPU model and numpy's BLAS build in the first line and in ``--json``), a table of
  the references it could import (or the ImportError that kept each one out), the ratios
  with their targets and "target met" / "missed" / "not measured", the scaling in N and
  the raw rates behind the ratios:

  1. ``PlatoonParallelEnv`` (N = 4, ``paper_random``, batch of one, zero actions,
     resets included) env-steps/s against ``mpe2``'s ``simple_spread_v4`` parallel env
     (``simple_spread_v3`` before mpe2 1.2; N = 4, continuous). Target >= 10x.
  2. ``PlatoonVectorEnv`` at B = 16384, N = 4 (observations, rewards, infos and
     autoresets included) against the bare ZOH floor ``X @ Ad.T + U * Bd`` on arrays of
     the same sizes (the faster of two layouts). Target >= 25 % of the floor's rate.
  3. The same VectorEnv against VMAS ``simple_spread`` on the CPU (4 agents, same batch,
     one torch thread). Target >= 20x.
  4. The cost per vehicle-step of the VectorEnv at a fixed batch (256 platoons,
     :data:`SCALING_BATCHES`), N from 16 to 4096: max / min within 1.5x.
     ``--scaling-batch`` takes several batches: the first carries the target, the
     others (by default 64, where the fixed cost of a step dominates the N = 16 point) are
     shown beside it as (info) rows.
  5. Peak RSS of the B = 16384 run in a subprocess of its own. Target < 300 MB.
  6. (info) the SB3 VecEnv (one follower per sub-env) against the VectorEnv.

* ``nashconv``: rollout, closed-form best-response and NashConv times of the baselines on
  a long platoon, :func:`run_nashconv` (:mod:`platoon_env.bench.nashconv_speed` imports
  ``baselines``: a top-layer module like ``cli`` and ``report``).
* ``rl``: the RL targets, :func:`platoon_env.bench.learning.run_rl_bench` (needs the ``rl`` extra).

The references are the ``bench`` extra (``pip install 'platoon-env[bench]'``). A missing
one turns its rows into "not measured" with the reason; ``--require mpe2,vmas`` or
``--strict`` (all of them) makes the command exit 1 when a named one cannot be imported.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from platoon_env.bench.machine import blas_build, cpu_model
from platoon_env.bench.nashconv_speed import add_nashconv_arguments, nashconv_config, run_nashconv
from platoon_env.bench.references import REFERENCES, Reference, load_reference
from platoon_env.bench.speed import (
    SCALING_BATCHES,
    SCALING_N,
    TARGETS,
    Row,
    add_speed_arguments,
    run_speed,
)
from platoon_env.bench.steps import (
    breakdown,
    core_blocks,
    measure_rss,
    mpe_step,
    numpy_floor_steps,
    parallel_env_step,
    rss_child,
    sb3_vec_env_step,
    vector_env_step,
    vmas_step,
)
from platoon_env.bench.timing import interleaved, per_call, profile

__all__ = [
    "REFERENCES",
    "SCALING_BATCHES",
    "SCALING_N",
    "TARGETS",
    "add_bench_arguments",
    "add_nashconv_arguments",
    "add_speed_arguments",
    "bench_main",
    "blas_build",
    "breakdown",
    "core_blocks",
    "cpu_model",
    "interleaved",
    "load_reference",
    "measure_rss",
    "mpe_step",
    "nashconv_config",
    "numpy_floor_steps",
    "parallel_env_step",
    "per_call",
    "profile",
    "Reference",
    "Row",
    "rss_child",
    "run_bench",
    "run_nashconv",
    "run_speed",
    "sb3_vec_env_step",
    "vector_env_step",
    "vmas_step",
]


# ---------------------------------------------------------------- wiring
def add_bench_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``platoon-env bench``'s options and suites on an ``argparse`` (sub)parser: the
    speed benchmark's options on ``p`` itself, and the suites ``nashconv`` and ``rl``
    (:func:`platoon_env.bench.learning.add_rl_bench_arguments`) as sub-commands."""
    add_speed_arguments(p)
    suites = p.add_subparsers(dest="suite", metavar="SUITE", required=False,
                              help="nashconv or rl (default: the speed benchmark)")
    add_nashconv_arguments(suites.add_parser(
        "nashconv", help="NashConv and best-response times of the baselines on a long "
        "platoon", description=run_nashconv.__doc__))
    from platoon_env.bench.learning import add_rl_bench_arguments as add_rl_arguments  # no torch

    add_rl_arguments(suites.add_parser(
        "rl", help="the RL targets: PPO training time, PI vs the exact Nash, NashConv "
        "(needs the rl extra)", description="The RL targets (platoon_env.bench.learning)."))
    from platoon_env.bench import jax_speed  # imports no jax: the suite's child does

    jax_speed.add_jax_speed_arguments(suites.add_parser(
        "jax", help="the jitted JAX rollout vs the numpy VectorEnv at B = 1..65536 (needs "
        "the jax extra)", description=jax_speed.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter))
    from platoon_env.bench import jax_train  # imports no jax: the suite's children do

    jax_train.add_jax_train_arguments(suites.add_parser(
        "jax-train", help="wall time to 2 %% of Nash: the jitted JAX PPO vs the SB3 recipe "
        "(needs the jax and rl extras)", description=jax_train.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter))
    return p


def run_bench(args: argparse.Namespace) -> int:
    """Handler of :func:`add_bench_arguments`: runs the suite ``args.suite`` (default the
    speed benchmark) and returns its exit status."""
    suite = getattr(args, "suite", None)
    if suite == "jax":
        from platoon_env.bench.jax_speed import run_jax_speed

        return run_jax_speed(args)
    if suite == "jax-train":
        from platoon_env.bench.jax_train import run_jax_train

        return run_jax_train(args)
    if suite == "nashconv":
        return run_nashconv(args)
    if suite == "rl":
        from platoon_env.bench.learning import run_rl_bench as run_rl

        return int(run_rl(args))
    return run_speed(args)


def bench_main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """``platoon-env bench`` as a program of its own (``scripts/benchmark.py``)."""
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bench_arguments(p)
    return run_bench(p.parse_args(argv))
