"""The robustness study (platoon_env.reports.robustness), the imperfect-information scenarios
and the training recipe with the information options on."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from platoon_env import make_config
from platoon_env.core.scenarios import RADAR_NOISE, REALISTIC_INFORMATION
from platoon_env.reports import robustness as rb

pytest.importorskip("baselines")


def test_realistic_scenarios() -> None:
    for name, topo in (("paper_random_realistic", "predecessor"),
                       ("leader_braking_realistic", "predecessor"),
                       ("leader_braking_plf", "predecessor_leader")):
        c = make_config(name)
        assert (c.v2v_delay, c.packet_loss, c.sensor_noise, c.topology) == (
            1, 0.1, RADAR_NOISE, topo)
        assert c.dt == 0.1 and c.imperfect_information
        # the delay stays 0.1 s on another grid
        assert make_config(name, dt=0.01).v2v_delay == 10
    assert REALISTIC_INFORMATION["v2v_delay"] == 1


def test_setting_options_and_cells() -> None:
    base = rb.scenario("leader_braking")
    opts = rb.setting_options(base, delay_s=0.3, loss=0.1, noise=2.0)
    assert opts == {"v2v_delay": 3, "packet_loss": 0.1,
                    "sensor_noise": tuple(2.0 * s for s in RADAR_NOISE)}
    cell = rb.run_cell(base.replace(**opts), "nash_discrete_cl", (0, 1))
    assert cell.episodes == 2 and np.isfinite(cell.J_sum)


def test_critical_delays_follow_the_information_each_law_uses() -> None:
    """The delay reaches the CACC law (its feedforward) and not the Nash re-solves (no
    V2V data): CACC's string ratio grows with d and exceeds 1, nash_discrete_cl's is
    the same at every d (exactly for d >= 1, where it reads the float32 observations;
    to their rounding against d = 0, where it reads the exact state) and below 1."""
    rows = {r["policy"]: r for r in rb.critical_delays(["cacc", "nash_discrete_cl"],
                                                        max_steps=2)}
    cacc, nash = rows["cacc"], rows["nash_discrete_cl"]
    assert cacc["loses_at_steps"] == 0 and np.all(np.diff(cacc["ratios"]) > 0)
    r = nash["ratios"]
    assert nash["loses_at_steps"] is None and r[1] == r[2] and abs(r[0] - r[1]) < 1e-6


@pytest.mark.slow
def test_quick_study_writes_tables_and_plots(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    sweeps = dict(rb.SWEEPS)
    assert rb.main(["--quick", "--out", str(tmp_path), "--img", str(tmp_path)]) == 0
    assert rb.SWEEPS == sweeps  # the quick run leaves the module's settings alone
    md = (tmp_path / "robustness.md").read_text()
    assert "### leader_braking: realistic" in md and "| cacc |" in md
    data = json.loads((tmp_path / "robustness.json").read_text())
    assert set(data["sweep"]) == {"paper_example", "leader_braking"}
    for name in ("info_delay.png", "info_loss.png", "info_noise.png"):
        assert (tmp_path / name).stat().st_size > 1000


def test_train_runs_with_the_information_options(tmp_path: Path) -> None:
    """``platoon-env train`` (the shipped recipe, unchanged) runs a few thousand steps on
    paper_random with delay, loss and noise on, and its evaluation sees them."""
    pytest.importorskip("stable_baselines3")
    from platoon_env.cli import main as cli

    out = tmp_path / "run"
    rc = cli.main(["train", "--scenario", "paper_random", "--set", "v2v_delay=1",
                   "--set", "packet_loss=0.1", "--set", "sensor_noise=[0.1, 0.1, 0.2]",
                   "--steps", "3200", "--platoons", "4", "--eval-freq", "0",
                   "--checkpoint-freq", "0", "--no-progress", "--out", str(out)])
    assert rc == 0
    tc = json.loads((out / "train_config.json").read_text())
    text = json.dumps(tc)
    assert '"v2v_delay": 1' in text and '"packet_loss": 0.1' in text
    assert (out / "model.zip").exists()
    res = json.loads((out / "result.json").read_text())
    assert res  # the final held-out evaluation ran on the imperfect-information config


def _hand_cell(config: object, spec: str, seeds: list[int]) -> dict[str, float]:
    """A cell by hand: the rollouts of ``seeds``, their metrics from the raw arrays."""
    from platoon_env.analysis.rollout import rollout
    from platoon_env.zoo.specs import make_policy

    J, hit, low, ratio = [], [], [], []
    for s in seeds:
        r = rollout(config, make_policy(spec, config), seed=s)  # type: ignore[arg-type]
        gaps = r.x[:, :-1, 0] - r.x[:, 1:, 0]  # (K+1, N)
        y = gaps - np.atleast_1d(r.config.spacing)
        J.append(float(np.sum(r.pi)))
        hit.append(float(np.any(gaps < np.atleast_1d(r.config.safe_distance))))
        low.append(float(gaps.min()))
        ratio.append(float(np.abs(y[:, -1]).max() / np.abs(y[:, 0]).max()))
    return {"J_sum": float(np.mean(J)), "collision": float(np.mean(hit)),
            "min_gap": float(np.min(low)), "string_stability": float(np.mean(ratio)),
            "episodes": len(seeds)}


def test_sweep_cells_are_the_hand_loop_over_their_seeds() -> None:
    """Every cell of a small sweep on leader_braking (the leader brakes) against a hand
    loop: a random setting (loss, noise) over all the seeds, a deterministic one (delay,
    perfect information) once, on seed 0; means of J_sum, the collision rate and the
    string ratio, the smallest gap of all episodes."""
    seeds = [3, 1, 4]
    sweeps = {"delay_s": (0.0, 0.2), "loss": (0.3,), "noise": (1.0, 2.0)}
    policies = ["linear", "nash_discrete"]
    res = rb.sweep(policies, scenarios=["leader_braking"], sweeps=sweeps, seeds=seeds)
    base = rb.scenario("leader_braking")
    cells = res.cells["leader_braking"]
    keys = [(o, v) for o, vs in sweeps.items() for v in vs] + [("realistic", 1.0)]
    mixed = 0
    for spec in policies:
        assert sorted(cells[spec]) == sorted(keys)
        for opt, v in keys:
            kw = dict(rb.REALISTIC) if opt == "realistic" else {opt: v}
            opts = rb.setting_options(base, **kw)
            random = opts["packet_loss"] > 0 or max(opts["sensor_noise"]) > 0
            want = _hand_cell(base.replace(**opts), spec, seeds if random else [0])
            got = cells[spec][(opt, v)].to_dict()
            assert got["episodes"] == want["episodes"], (spec, opt, v)
            for c in ("J_sum", "collision", "min_gap", "string_stability"):
                assert got[c] == pytest.approx(want[c], rel=1e-9), (spec, opt, v, c)
            mixed += 0 < got["collision"] < 1
    # the noisy cells' episodes differ: some collide and some do not
    assert mixed > 0
    noisy = cells["nash_discrete"]
    assert len({noisy[k].J_sum for k in [("noise", 1.0), ("noise", 2.0), ("delay_s", 0.0)]}) == 3
