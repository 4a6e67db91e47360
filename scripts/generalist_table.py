"""The generalist agent against nash_discrete on every named scenario (docs/rl.md).

    python scripts/generalist_table.py [--seeds 10000:10040] [--policy generalist] [--out F.json]

Per scenario: the mean per-vehicle PI of the agent, of ``lq_hold`` (the law it starts
from), of the shipped plain-observation specialist and of ``nash_discrete``, each
policy's gap to ``nash_discrete``, the share of lq_hold's gap the agent closes, the
episodes with a collision and NashConv. Scenarios without random starts run once.
"""

from __future__ import annotations

import argparse
import json

from platoon_env.cli.args import seeds_arg
from platoon_env.core.scenarios import SCENARIOS, make_config
from platoon_env.rl.laws import LQLawPolicy
from platoon_env.zoo import evaluate


def _episodes(row: dict) -> int:
    """Episodes with a collision (the row's ``collision`` is their share)."""
    return round(row["collision"] * row["seeds"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=seeds_arg, default=seeds_arg("10000:10040"))
    p.add_argument("--policy", default="generalist")
    p.add_argument("--scenario", nargs="+", default=list(SCENARIOS))
    p.add_argument("--out", default=None, help="also write the rows as JSON")
    p.add_argument("--extrapolation", action="store_true",
                   help="instead of the named scenarios, games outside the training "
                        "distribution: N = 100, tau = 2 s, omega = 15, dt = 0.05 s")
    a = p.parse_args()
    scenarios: list = list(a.scenario)
    if a.extrapolation:
        cases = [("long_platoon", {"n_followers": 100}), ("paper_random", {"tau": 2.0}),
                 ("paper_random", {"omega": 15.0}), ("leader_braking", {"tau": 2.0}),
                 ("paper_random", {"dt": 0.05})]
        scenarios = [make_config(n, **kw).replace(
            name=n + " " + ", ".join(f"{k}={v:g}" for k, v in kw.items())) for n, kw in cases]
    names = ["agent", "lq_hold", "ppo_shipped", "nash_discrete"]
    policies = [("agent", a.policy), ("lq_hold", LQLawPolicy), "ppo_shipped", "nash_discrete"]
    print("| scenario | N | agent gap | lq_hold gap | ppo_shipped gap | learned share "
          "| coll agent/nash | NashConv agent | NashConv ppo_shipped |")
    print("|---|---|---|---|---|---|---|---|---|")
    rows = []
    for s in scenarios:
        t = evaluate(policies, [s], a.seeds, progress=False)
        s = s if isinstance(s, str) else s.name
        r = {n: t.row(n, s) for n in names}
        J = {n: r[n]["J_sum"] for n in names}
        gap = {n: J[n] / J["nash_discrete"] - 1.0 for n in names}
        share = (J["lq_hold"] - J["agent"]) / (J["lq_hold"] - J["nash_discrete"])
        n_f = sum(1 for k in r["agent"] if k.startswith("J_") and k[2:].isdigit())
        rows.append({"scenario": s, "N": n_f, "seeds": r["agent"]["seeds"], "J_sum": J,
                     "gap": gap, "learned_share": share,
                     "collisions": {n: r[n]["collision"] for n in names},
                     "nash_conv": {n: r[n]["nash_conv"] for n in names}})
        print(f"| {s} | {n_f} | {100 * gap['agent']:+.2f} % | {100 * gap['lq_hold']:+.1f} % "
              f"| {100 * gap['ppo_shipped']:+.1f} % | {100 * share:.0f} % "
              f"| {_episodes(r['agent'])}/{_episodes(r['nash_discrete'])} "
              f"| {r['agent']['nash_conv']:.3g} | {r['ppo_shipped']['nash_conv']:.3g} |",
              flush=True)
    if a.out:
        with open(a.out, "w", encoding="utf-8") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
