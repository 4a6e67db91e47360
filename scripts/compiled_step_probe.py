#!/usr/bin/env python
"""What a compiled step would cost: a measurement for docs/dev/benchmark.md ("Targets
missed"), not a second core. Needs numba (``pip install numba``; not a dependency).

The default config's VectorEnv step (one lag, absolute effort, terminal rewards,
perfect information) as one numba loop over the vehicles: clip and scale the actions,
the exact ZOH update of :func:`platoon_env.core.sim.step`, the 12 observation fields, the
rewards, the effort, the gaps and collision flags, ``pi`` and the joint reward. Checked
against the package's own step (``PlatoonVectorEnv``) to 1e-12 before it is timed;
the order of its sums is not the core's, so its last bits are not the point. Timed, per
vehicle-step at batch B over the N sweep of ``platoon-env bench``:

* ``kernel, reused outputs``: the loop alone, writing into the same arrays each step;
* ``kernel, fresh outputs``: each step's outputs new ``np.empty`` arrays, as the env's
  contract requires (a state, its infos and its observation are values their holders
  keep: the PlatoonVectorEnv docstring);
* ``numpy VectorEnv``: ``bench.vector_env_step``, the package's step, in the same run;
* ``numpy core``: its core call alone (``sim.step_observe`` with the observations);
* ``projected``: the kernel with fresh outputs plus what the VectorEnv spends outside
  its core (VectorEnv minus core: the action check, the joint reward, ``pi``, the infos,
  the reset amortised, the Python layers), the step a compiled core would give.

    python scripts/compiled_step_probe.py [--batch 256] [--n 1,16,64,256,1024,4096]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from platoon_env.bench import per_call, vector_env_step

try:
    import numba
except ImportError as exc:  # pragma: no cover - the probe's one requirement
    raise SystemExit(f"this probe needs numba (pip install numba): {exc}") from exc


@numba.njit(cache=False)
def _step(X, act, co, fc, effort, min_gap, collided, Xn, obs, U, fl, bo, jr):  # type: ignore[no-untyped-def]  # noqa: N803
    # co: dt pa va pu vu au aa c0 c1 c2 s ttg bound scale u_leader (the step's scalars)
    # fc: (N, 5) spacing, safe, omega, mu, tau; fl: (4, B, N) reward effort min_gap pi;
    # bo: (3, B, N) in_collision collided clipped
    dt, pa, va, pu, vu, au, aa = co[0], co[1], co[2], co[3], co[4], co[5], co[6]
    c0, c1, c2, s, ttg, bound, scale = co[7], co[8], co[9], co[10], co[11], co[12], co[13]
    B, n1 = X.shape[1], X.shape[2]
    for b in range(B):
        U[b, 0] = co[14]
        for i in range(n1 - 1):
            x = np.float64(act[b, i])
            c = min(max(x, -bound), bound)
            bo[2, b, i] = c != x
            U[b, i + 1] = c * scale
        for j in range(n1):
            p, v, a, u = X[0, b, j], X[1, b, j], X[2, b, j], U[b, j]
            Xn[0, b, j] = ((p + dt * v) + pa * a) + pu * u
            Xn[1, b, j] = (v + va * a) + vu * u
            Xn[2, b, j] = aa * a + au * u
        total = 0.0
        for i in range(n1 - 1):
            gap = Xn[0, b, i] - Xn[0, b, i + 1]
            dv = Xn[1, b, i] - Xn[1, b, i + 1]
            da = Xn[2, b, i] - Xn[2, b, i + 1]
            e = dt * (U[b, i + 1] * U[b, i + 1])
            y = gap - fc[i, 0]
            obs[b, i, 0] = y
            obs[b, i, 1] = dv
            obs[b, i, 2] = da
            obs[b, i, 3] = (y + s * dv) + c0 * da
            obs[b, i, 4] = dv + c1 * da
            obs[b, i, 5] = c2 * da
            obs[b, i, 6] = gap - fc[i, 1]
            obs[b, i, 7] = ttg
            obs[b, i, 8] = U[b, i]
            obs[b, i, 9] = fc[i, 2]
            obs[b, i, 10] = fc[i, 3]
            obs[b, i, 11] = fc[i, 4]
            hit = gap < fc[i, 1]
            bo[0, b, i] = hit
            bo[1, b, i] = collided[b, i] or hit
            fl[0, b, i] = -e
            fl[1, b, i] = effort[b, i] + e
            fl[2, b, i] = min(min_gap[b, i], gap)
            fl[3, b, i] = fl[1, b, i]
            total -= e
        jr[b] = total


class Probe:
    """The kernel on B platoons of the package's default N-follower config, from the
    state of a ``PlatoonVectorEnv`` after one step (so that it is checked against it)."""

    def __init__(self, batch: int, n: int) -> None:
        self.step_env, self.env = vector_env_step(batch, n)
        self.step_env()  # a stepped state, t > 0
        m = self.env.batch.model
        co, cfg, st = m.coeffs, m.config, self.env.batch.state
        if not np.all(co.aa == co.aa[0]) or cfg.collision_avoidance != "off":
            raise SystemExit("the probe covers one lag without collision avoidance")
        k1 = int(st.k[0]) + 1
        free = m.free_row(k1)[:, 1]  # c0, c1, c2 of a follower at k + 1
        amap = self.env.action_map
        self.co = np.array([cfg.dt, co.pa[0], co.va[0], co.pu[0], co.vu[0], co.au[0],
                            co.aa[0], *free, cfg.horizon - cfg.dt * k1, 1.0 - k1 / m.n_steps,
                            amap.bound, amap.scale, m.leader_u[int(st.k[0])]])
        self.fc = np.column_stack([m.spacing, m.safe, m.obs_static])
        self.X = np.ascontiguousarray(st.x.transpose(2, 0, 1))
        self.state = (st.effort, st.min_gap, st.collided)
        self.act = np.random.default_rng(0).uniform(-1.5, 1.5, (batch, n)).astype(np.float32)
        self.batch, self.n = batch, n
        self.reused = self.outputs()

    def outputs(self) -> tuple[np.ndarray, ...]:
        B, n = self.batch, self.n
        return (np.empty((3, B, n + 1)), np.empty((B, n, 12), np.float32), np.empty((B, n + 1)),
                np.empty((4, B, n)), np.empty((3, B, n), bool), np.empty(B))

    def run(self, out: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        _step(self.X, self.act, self.co, self.fc, *self.state, *out)
        return out

    def reused_step(self) -> None:
        self.run(self.reused)

    def fresh_step(self) -> None:
        self.run(self.outputs())

    def check(self) -> tuple[float, float]:
        """The package's step on the same actions: (max difference of the float64
        outputs relative to max(|value|, 1), max absolute difference of the float32
        observations); the flags must be equal."""
        Xn, obs, _, fl, bo, jr = self.run(self.outputs())
        state = self.env.batch.state
        ref_obs, ref_r, _, _, infos = self.env.step(self.act)
        ref_x = self.env.batch.state.x.transpose(2, 0, 1)
        worst = 0.0
        for got, ref in ((Xn, ref_x), (jr, ref_r), (fl[3], infos["pi"]),
                         (fl[2], infos["min_gap"])):
            scale = np.maximum(np.abs(ref), 1.0)
            worst = max(worst, float(np.max(np.abs(got - ref) / scale)))
        assert np.array_equal(bo[1], infos["collided"]) and np.array_equal(bo[2], infos["clipped"])
        u = self.env.action_map.inputs(self.act, state.done)[0]
        self.core = (state, u)  # for timing the core on the same state
        return worst, float(np.max(np.abs(obs.reshape(self.batch, -1) - ref_obs)))

    def core_step(self) -> None:
        """The numpy core's call of the VectorEnv step (sim.step_observe)."""
        from platoon_env.core import sim

        state, u = self.core
        obs = np.empty((self.batch, self.n, sim.OBS_DIM), dtype=np.float32)
        sim.step_observe(self.env.batch.model, state, u, observations=obs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--n", default="1,16,64,256,1024,4096")
    p.add_argument("--budget", type=float, default=0.5, help="seconds a timing repeat")
    args = p.parse_args()
    B = args.batch
    first = Probe(B, 2)
    t0 = time.perf_counter()
    first.run(first.outputs())
    print(f"numba {numba.__version__}: first call (compile) {time.perf_counter() - t0:.2f} s")
    print(f"batch {B}; ns per vehicle-step (us a step at N = 1)")
    names = ("reused outputs", "fresh outputs", "numpy VectorEnv", "numpy core", "projected")
    print(f"{'N':>5} {'rel diff':>8} {'obs diff':>8} " + " ".join(f"{h:>15}" for h in names))
    rows = []
    for n in (int(v) for v in args.n.split(",")):
        probe = Probe(B, n)
        diff, obs_diff = probe.check()
        times = [per_call(probe.reused_step, args.budget, 3),
                 per_call(probe.fresh_step, args.budget, 3),
                 per_call(probe.step_env, args.budget, 3),
                 per_call(probe.core_step, args.budget, 3)]
        times.append(times[1] + times[2] - times[3])
        unit = 1e6 if n == 1 else 1e9 / (B * n)
        rows.append((n, [t * unit for t in times]))
        print(f"{n:>5} {diff:>8.1e} {obs_diff:>8.1e} "
              + " ".join(f"{t * unit:>15.1f}" for t in times), flush=True)
    sweep = [r for n, r in rows if n >= 16]
    if sweep:
        cols = list(zip(*sweep, strict=True))
        print("max/min over N >= 16: " + ", ".join(
            f"{name} {max(c) / min(c):.2f}x" for name, c in zip(names, cols, strict=True)))


if __name__ == "__main__":
    main()
