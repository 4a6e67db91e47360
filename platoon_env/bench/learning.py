"""The RL targets, measured and printed (``scripts/bench_rl.py``; not unit tests).

1. PPO with the shipped settings (``TrainConfig()`` defaults) on ``paper_random``
   (random initial states around the paper example, dt = 0.1): training time on this
   machine (target: <= 10 min on 2 CPU cores; wall, CPU time and load average are
   printed, the cores are shared) and throughput inside ``model.learn``; the raw
   VecEnv's rate and that of the full wrapper stack, so the overhead is visible.
2. Mean per-vehicle PI of the trained agent on 100 held-out seeds against the exact
   Nash equilibrium of the discretised game (``nash_discrete``; target: within 5 %) and
   the fixed law it corrects (``lq_hold``), with NashConv.
3. (``--br``) The best-response experiment
   (:func:`~platoon_env.rl.br_training.train_best_response`): PPO for one vehicle
   against the paper's Theorem 1 controller ``paper_nash`` under the stated PI (exact
   gain > 0; target: >= 50 % of it) and against ``nash_discrete`` (exact gain 0;
   target: no gain beyond the noise), next to the exact gains.

Usage::

    python scripts/bench_rl.py                          # train + evaluate (~10 min)
    python scripts/bench_rl.py --model platoon_env/assets/ppo_paper_random.zip
    python scripts/bench_rl.py --model ... --br         # add the best-response runs
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np


def env_throughput(tc: Any, seconds: float = 3.0) -> dict[str, float]:
    """Steps/s of the raw PlatoonSB3VecEnv and of the full training stack, random actions."""
    from platoon_env.rl.training import make_training_env
    from platoon_env.rl.vec_env import sb3_vec_env

    out = {}
    stack = make_training_env(tc)
    raw = sb3_vec_env(num_platoons=tc.platoons, config=tc.training_config())
    for name, venv in (("raw_vec_env", raw), ("wrapped_vec_env", stack)):
        venv.seed(0)
        venv.reset()
        rng = np.random.default_rng(0)
        acts = rng.uniform(-0.1, 0.1, (64, venv.num_envs, 1)).astype(np.float32)
        n = 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            venv.step(acts[n % 64])
            n += 1
        out[name] = n * venv.num_envs / (time.perf_counter() - t0)
    return out


class VecTruncateAtHorizon:
    """The time-limit reading of the horizon, for the termination-vs-truncation ablation:
    an SB3 VecEnv wrapper that reports every episode end at t = T as a *truncation*
    (``info["TimeLimit.truncated"] = True``), so SB3 bootstraps gamma V(s_T) there,
    as if T were not part of the game (docs/rl.md). Built lazily (SB3)."""

    def __new__(cls, venv: Any) -> Any:
        from stable_baselines3.common.vec_env import VecEnvWrapper

        class _Truncate(VecEnvWrapper):
            def reset(self) -> Any:
                return self.venv.reset()

            def step_wait(self) -> Any:
                obs, rew, dones, infos = self.venv.step_wait()
                for j in np.flatnonzero(dones).tolist():
                    infos[j]["TimeLimit.truncated"] = True
                return obs, rew, dones, infos

        return _Truncate(venv)


def read_curve(run_dir: str | os.PathLike[str]) -> list[tuple[int, float]]:
    """(timesteps, mean J) of a run's periodic evaluations (``evaluations.csv``)."""
    import csv

    with (Path(run_dir) / "evaluations.csv").open() as fh:
        return [(int(r["timesteps"]), float(r["J_mean"])) for r in csv.DictReader(fh)]


def plot_learning_curves(
    curves: dict[str, Any], out_png: Path, *, nash: float, law: float | None = None,
    title: str = "", ylabel: str = "mean per-vehicle J, validation seeds",
) -> Path:
    """PI against timesteps for several runs (``label -> [(timesteps, J), ...]``), with
    the exact Nash level (and the law's) drawn: the whole range on a log scale (left) and
    the band from Nash - 2 % to Nash + 12 % (right); written to ``out_png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.4), dpi=110)
    for ax, zoom in zip(axes, (False, True), strict=True):
        for label, pts in curves.items():
            arr = np.asarray(pts, dtype=float)
            ax.plot(arr[:, 0] / 1e6, arr[:, 1], marker="o", ms=3, label=label)
        ax.axhline(nash, color="k", lw=1.2, ls="--", label=f"exact discrete Nash ({nash:.3f})")
        ax.axhline(1.05 * nash, color="k", lw=0.8, ls=":", label="Nash + 5 %")
        if law is not None:
            ax.axhline(law, color="tab:gray", lw=1.0, ls="-.",
                       label=f"lq_hold law ({law:.3f})")
        ax.set_xlabel("timesteps [millions]")
        ax.grid(True, which="both", alpha=0.3)
        if zoom:
            ax.set_ylim(0.98 * nash, 1.12 * nash)
            ax.set_title("near the equilibrium")
        else:
            ax.set_yscale("log")
            ax.set_ylabel(ylabel)
            ax.set_title(title)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png)
    plt.close(fig)
    return out_png


def imitation_limit(
    config: Any,
    observation: str,
    train_seeds: Any,
    eval_seeds: Any,
    *,
    epochs: int = 30,
    hidden: int = 64,
    seed: int = 0,
) -> dict[str, Any]:
    """How close a shared, memoryless actor on ``observation`` can get to the exact Nash
    equilibrium, measured without RL: behaviour cloning of the Nash inputs.

    The exact equilibrium is rolled out on ``train_seeds`` (the ``lq_v2v`` law, which is
    ``nash_discrete``, :mod:`platoon_env.rl.laws`); an MLP of the shipped actor's size
    (two tanh layers) is fitted by least squares to the Nash inputs' deviation from the
    ``lq_hold`` law, from the agent's features (the 12 own floats, or 15 with
    ``"v2v"``), and the cloned policy u = lq_hold + MLP is rolled out on ``eval_seeds``.
    Whatever the clone misses is what this observation cannot tell a shared actor about
    the predecessors' plans (up to the clone's own fitting error and the shift from the
    equilibrium's state distribution to its own). Returns the mean per-vehicle PI of the
    clone, of the law and of Nash, per vehicle and in all."""
    import torch

    from platoon_env.analysis.rollout import rollout_batch
    from platoon_env.rl.agent_spec import AgentIO, AgentSpec
    from platoon_env.rl.laws import LQLawPolicy, LQTables, lq_hold_inputs

    torch.manual_seed(seed)
    nash = LQLawPolicy(config, "lq_v2v")
    io = AgentIO(AgentSpec(config.u_max, observation, "lq_hold"), config)
    tables = LQTables(config)
    feats, targets = [], []

    def record(obs: Any) -> Any:
        u = nash.inputs_batch(obs)
        feats.append(io.features(obs).reshape(-1, io.spec.obs_dim))
        targets.append((u - lq_hold_inputs(tables, obs)).reshape(-1))
        return u

    rollout_batch(config, record, list(train_seeds))
    X = np.concatenate(feats).astype(np.float64)
    Y = np.concatenate(targets)
    mean, std = X.mean(axis=0), X.std(axis=0) + 1e-8
    Xt = torch.tensor((X - mean) / std, dtype=torch.float32)
    Yt = torch.tensor(Y, dtype=torch.float32)[:, None]
    net = torch.nn.Sequential(torch.nn.Linear(X.shape[1], hidden), torch.nn.Tanh(),
                              torch.nn.Linear(hidden, hidden), torch.nn.Tanh(),
                              torch.nn.Linear(hidden, 1))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)
    for _ in range(epochs):
        perm = torch.randperm(len(Xt))
        for j in range(0, len(Xt), 2048):
            idx = perm[j:j + 2048]
            opt.zero_grad()
            loss = torch.mean((net(Xt[idx]) - Yt[idx]) ** 2)
            loss.backward()
            opt.step()
        sched.step()
    with torch.no_grad():
        mse = float(torch.mean((net(Xt) - Yt) ** 2))

    def clone(obs: Any) -> Any:
        f = io.features(obs)
        z = torch.tensor((f.reshape(-1, f.shape[-1]) - mean) / std, dtype=torch.float32)
        with torch.no_grad():
            d = net(z).numpy().reshape(obs.shape[:-1])
        return lq_hold_inputs(tables, obs) + d

    seeds = list(eval_seeds)
    j_clone = rollout_batch(config, clone, seeds).pi.mean(axis=0)
    j_law = rollout_batch(config, LQLawPolicy(config, "lq_hold").inputs_batch, seeds
                          ).pi.mean(axis=0)
    j_nash = rollout_batch(config, nash.inputs_batch, seeds).pi.mean(axis=0)
    return {"observation": observation, "train_seeds": len(list(train_seeds)),
            "eval_seeds": len(seeds), "fit_mse": mse, "target_var": float(Y.var()),
            "J_clone": j_clone.tolist(), "J_lq_hold": j_law.tolist(),
            "J_nash": j_nash.tolist(), "J_mean_clone": float(j_clone.mean()),
            "J_mean_lq_hold": float(j_law.mean()), "J_mean_nash": float(j_nash.mean()),
            "ratio_clone": float(j_clone.mean() / j_nash.mean())}


def add_rl_bench_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The benchmark's options on an ``argparse`` (sub)parser."""
    p.add_argument("--model", type=Path, default=None,
                   help="evaluate this saved agent instead of training one")
    p.add_argument("--steps", type=int, default=None,
                   help="training timesteps (default: the shipped setting)")
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--seeds", default="10000:10100",
                   help="held-out evaluation seeds (default: 100 seeds 10000:10100)")
    p.add_argument("--out", type=Path, default=Path("runs/bench_rl"), help="output folder")
    p.add_argument("--br", action="store_true", help="also run the best-response experiments")
    p.add_argument("--br-steps", type=int, default=None,
                   help="timesteps per BR run (default: the BRConfig setting)")
    p.add_argument("--br-vehicle", type=int, default=4, help="the learned vehicle of the BR runs")
    p.add_argument("--ablation", action="store_true",
                   help="train the shipped recipe twice, the end at T reported as a "
                        "termination (as the env does) and as a truncation "
                        "(VecTruncateAtHorizon: SB3 bootstraps there), same budget and "
                        "seeds, and compare")
    p.add_argument("--limits", action="store_true",
                   help="behaviour-cloning limits of a shared memoryless actor on the plain "
                        "and the v2v observation (imitation_limit)")
    p.add_argument("--plot", dest="plots", action="append", default=[], metavar="LABEL=RUN",
                   help="add a run directory's learning curve to OUT/learning_curves.png "
                        "(repeatable; the runs of this benchmark are added themselves)")
    p.add_argument("--throughput-seconds", type=float, default=3.0,
                   help="seconds per env-throughput measurement (default: 3)")
    p.add_argument("--no-progress", action="store_true")
    return p


def run_rl_bench(args: argparse.Namespace) -> int:
    """Handler of :func:`add_rl_bench_arguments`; writes ``<out>/bench_rl.json``."""

    from platoon_env.analysis.evaluation import format_markdown, parse_seeds, write_tables
    from platoon_env.rl import TrainConfig, evaluate_batched, load_policy, train
    from platoon_env.rl.br_training import BRConfig, train_best_response
    from platoon_env.zoo import as_factory, evaluate

    seeds = parse_seeds(args.seeds)
    args.out.mkdir(parents=True, exist_ok=True)
    curves: dict[str, Path] = {}
    ablation_curves: dict[str, Path] = {}
    for item in args.plots:
        label, _, run = item.rpartition("=")
        curves[label] = Path(run)
    report: dict[str, Any] = {"machine": f"{os.cpu_count()} CPU(s)",
                              "load_average_at_start": os.getloadavg(),
                              "date": time.strftime("%Y-%m-%d %H:%M")}
    tc = TrainConfig(seed=args.seed, **({} if args.steps is None else
                                        {"total_timesteps": args.steps}))
    report["env_throughput"] = env_throughput(tc, args.throughput_seconds)
    print("env steps/s with random actions (SB3 timesteps = follower steps): " + ", ".join(
        f"{k} {v:,.0f}" for k, v in report["env_throughput"].items()), flush=True)

    if args.model is None:
        t0 = time.perf_counter()
        res = train(tc, args.out / "ppo", progress_bar=not args.no_progress,
                    command="python scripts/bench_rl.py")
        wall = time.perf_counter() - t0
        model = res.best_path or res.model_path  # the shipped rule: the best evaluation
        curves["shipped recipe"] = args.out / "ppo"
        report["training"] = {
            "timesteps": res.timesteps, "wall_seconds": wall,
            "learn_seconds": res.learn_seconds, "learn_cpu_seconds": res.learn_cpu_seconds,
            "steps_per_second_in_learn": res.steps_per_second_total,
            "steps_per_second_in_learn_without_eval": res.steps_per_second,
            "cpu_seconds": res.learn_cpu_seconds,
            "load_average": os.getloadavg(),
            "within_10_min": wall <= 600,
        }
        print(f"training: {res.timesteps:,} timesteps, {wall / 60:.1f} min wall "
              f"({res.learn_seconds / 60:.1f} min in learn, "
              f"{res.learn_cpu_seconds / 60:.1f} CPU-min; "
              f"load average {os.getloadavg()[0]:.1f}), {res.steps_per_second_total:,.0f} "
              f"steps/s inside model.learn ({res.steps_per_second:,.0f} without periodic "
              f"evaluation); target <= 10 min: {'met' if wall <= 600 else 'NOT met'}",
              flush=True)
    else:
        model = args.model
        meta = json.loads(model.with_suffix(".json").read_text())
        report["training"] = {"from_bundle": str(model), "command": meta.get("command"),
                              "recorded": meta.get("training_result")}

    t0 = time.perf_counter()
    from platoon_env.rl.laws import LQLawPolicy

    def lq_hold_law(cfg: Any) -> LQLawPolicy:
        return LQLawPolicy(cfg, "lq_hold")

    table = evaluate([("ppo", str(model)), "nash_discrete", ("lq_hold", lq_hold_law)],
                     ["paper_random"], seeds, progress=True)
    print(format_markdown(table))
    write_tables(table, args.out, stem="bench_rl_eval")
    ppo, nash, law = table.row("ppo"), table.row("nash_discrete"), table.row("lq_hold")
    ratio = ppo["J_mean"] / nash["J_mean"]
    report["evaluation"] = {
        "seeds": len(seeds), "J_mean_ppo": ppo["J_mean"], "J_mean_nash": nash["J_mean"],
        "ratio": ratio, "within_5_percent": ratio <= 1.05,
        "J_mean_lq_hold": law["J_mean"], "ratio_lq_hold": law["J_mean"] / nash["J_mean"],
        "J_ppo": [ppo[f"J_{i}"] for i in range(1, 5)],
        "J_nash": [nash[f"J_{i}"] for i in range(1, 5)],
        "nash_conv_ppo": ppo["nash_conv"], "nash_conv_nash": nash["nash_conv"],
        "collision_rate_ppo": ppo["collision"], "collision_rate_nash": nash["collision"],
        "seconds": time.perf_counter() - t0,
    }
    print(f"mean per-vehicle PI on {len(seeds)} held-out seeds: PPO {ppo['J_mean']:.4f}, "
          f"exact discrete Nash {nash['J_mean']:.4f}: ratio {ratio:.4f} (target <= 1.05: "
          f"{'met' if ratio <= 1.05 else f'NOT met, short by {100 * (ratio - 1.05):.1f} points'}"
          f"); the law lq_hold {law['J_mean']:.4f} (ratio {law['J_mean'] / nash['J_mean']:.4f}); "
          f"NashConv PPO {ppo['nash_conv']:.4g}, Nash {nash['nash_conv']:.2g}", flush=True)

    if args.br:
        report["best_response"] = []
        for baseline in ("paper_nash", "nash_discrete"):
            kw = {} if args.br_steps is None else {"total_timesteps": args.br_steps}
            bc = BRConfig(vehicle=args.br_vehicle, baseline=baseline, eval_seeds=seeds, **kw)
            r = train_best_response(bc, args.out / "br", baseline=as_factory(baseline),
                                    progress_bar=not args.no_progress)
            report["best_response"].append(
                {k: v for k, v in r.items() if k not in ("config", "per_seed")})

    if args.ablation:
        report["ablation"] = {}
        for semantics, wrapper in (("termination", None), ("truncation", VecTruncateAtHorizon)):
            out = args.out / f"ablation_{semantics}"
            t0 = time.perf_counter()
            c0 = time.process_time()
            r = train(tc, out, progress_bar=not args.no_progress, env_wrapper=wrapper,
                      command=f"python scripts/bench_rl.py --ablation ({semantics})")
            cfg = tc.scenario_config()
            row: dict[str, Any] = {"wall_seconds": time.perf_counter() - t0,
                                   "cpu_seconds": time.process_time() - c0}
            for which, path in (("final", r.model_path), ("best", r.best_path)):
                if path is not None:
                    pi = evaluate_batched(load_policy(path), cfg, seeds).pi
                    row[f"J_mean_{which}"] = float(pi.mean())
            row["validation"] = [(e["timesteps"], e["J_mean"]) for e in r.evaluations]
            report["ablation"][semantics] = row
            ablation_curves[f"end at T reported as {semantics}"] = out
            print(f"ablation ({semantics} at T): held-out mean J final "
                  f"{row.get('J_mean_final', float('nan')):.4f}, best "
                  f"{row.get('J_mean_best', float('nan')):.4f} (Nash "
                  f"{nash['J_mean']:.4f}); {row['wall_seconds']:.0f} s wall, "
                  f"{row['cpu_seconds']:.0f} s CPU", flush=True)

    if args.limits:
        from platoon_env.core.scenarios import make_config

        cfg = make_config("paper_random")
        report["limits"] = []
        for obs in ("plain", "v2v"):
            lim = imitation_limit(cfg, obs, range(100_000, 102_000), seeds)
            report["limits"].append(lim)
            print(f"behaviour cloning of the exact Nash, shared memoryless actor, observation "
                  f"{obs}: mean J {lim['J_mean_clone']:.4f} = Nash x {lim['ratio_clone']:.4f} "
                  f"(lq_hold {lim['J_mean_lq_hold']:.4f})", flush=True)

    if curves or ablation_curves:
        from platoon_env.analysis.rollout import rollout_batch
        from platoon_env.rl.laws import LQLawPolicy

        cfg = tc.scenario_config()
        val = list(tc.eval_seeds)
        nash_v = rollout_batch(cfg, LQLawPolicy(cfg, "lq_v2v").inputs_batch, val).pi.mean()
        law_v = rollout_batch(cfg, LQLawPolicy(cfg, "lq_hold").inputs_batch, val).pi.mean()
        for name, runs, title in (
                ("learning_curves", curves, "PPO on paper_random"),
                ("ablation", ablation_curves,
                 "the shipped recipe: the end at T as termination or truncation")):
            if runs:
                pts = {label: read_curve(run) for label, run in runs.items()}
                png = plot_learning_curves(pts, args.out / f"{name}.png", nash=float(nash_v),
                                           law=float(law_v), title=title)
                report[name] = str(png)
                print(f"wrote {png}")

    (args.out / "bench_rl.json").write_text(json.dumps(report, indent=1, default=float))
    print(f"wrote {args.out / 'bench_rl.json'}")
    return 0


def rl_bench_main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_rl.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_rl_bench_arguments(p)
    return run_rl_bench(p.parse_args(argv))
