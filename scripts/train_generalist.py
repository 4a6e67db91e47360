"""Train the generalist agent (platoon_env.jax.apg, extra jax) and export it.

    python scripts/train_generalist.py OUT.npz [--iterations N] [--seed S] [--sizes 4,12,50]

The shipped ``platoon_env/assets/generalist.npz`` is this script's output with the
defaults (docs/rl.md, "The generalist agent", gives the command, the wall time and the
evaluation). Progress: one line per ``eval_every`` iterations.
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false "
                      "intra_op_parallelism_threads=1")  # one thread, as the SB3 recipe


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--iterations", type=int, default=1200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--residual-space", default="prediction", choices=("input", "prediction"))
    p.add_argument("--sizes", default="4,12,50",
                   help="platoon sizes of the training pools, comma-separated")
    a = p.parse_args()
    from platoon_env.jax import apg

    ac = apg.APGConfig(iterations=a.iterations, seed=a.seed, residual_space=a.residual_space,
                       sizes=tuple((int(n), 1.0) for n in a.sizes.split(",")))
    t0 = time.perf_counter()

    def show(row: dict) -> None:
        print(f"iteration {row['iteration']:>5d}  wall {row['wall_s']:7.1f} s  mean log J "
              + "  ".join(f"N={n}: {v:+.4f}" for n, v in row["loss"].items()), flush=True)

    out = apg.train(ac, progress=show)
    path = apg.export(out, a.out, extra={"train_seconds": round(out.seconds, 1)})
    print(f"wrote {path} ({time.perf_counter() - t0:.1f} s); config "
          f"{json.dumps(ac.to_dict()['sizes'])}", flush=True)


if __name__ == "__main__":
    main()
