"""Evaluation of joint policies on fixed, seeded scenarios: metrics of rollouts and
tables (Markdown, CSV, JSON).

Every policy -- any object with the policy interface ``reset(env)`` / ``act(obs) ->
actions dict`` (:class:`platoon_env.analysis.rollout.Policy`), or a factory ``config ->
policy`` -- is rolled out by :func:`platoon_env.analysis.rollout.rollout` on
:class:`platoon_env.envs.parallel.PlatoonParallelEnv`, and every number in the table comes
from that env: the PI values J_i are the env's ``info["pi"]`` at t = T (whatever the
reward mode), the states and inputs are the env's own core state. This module resolves
no names: :func:`platoon_env.zoo.evaluate` is this function for baseline names and
saved models (:mod:`platoon_env.zoo.specs` turns each name into a factory).

Metrics of one episode (:func:`episode_metrics`), all from the integrated trajectory:

* ``J_i``: the performance index of follower i (eq. cost, or eq. cost-col with the
  collision term, as configured), and ``J_sum`` = sum_i J_i;
* ``collision``: 1 if some gap p_{i-1} - p_i fell below r_i at a sample, else 0;
  ``collided_vehicles``: how many followers did;
* ``min_gap`` [m]: the smallest sampled gap over vehicles and time;
* ``terminal_spacing_error`` [m] and ``terminal_velocity_error`` [m/s]: max_i |y_{i,p}(T)|
  and max_i |y_{i,v}(T)|;
* ``control_energy`` [m^2/s^3]: sum_i int_0^T u_i^2 dt (exact for the held inputs;
  independent of the configured effort term);
* ``string_stability``: max_t |y_{N,p}(t)| / max_t |y_{1,p}(t)|, how the largest spacing
  error grows from the first follower to the last (< 1: attenuated);
* ``clipped_steps``: (vehicle, step) pairs whose action the env clipped.

NashConv (exact exploitability, from ``platoon_env.analysis.nashconv.nash_conv``) is computed per
policy and scenario on the same seeds. The plots are in :mod:`platoon_env.reports.plots`, the
command line in :mod:`platoon_env.cli.evaluate`.

Example:
    >>> from platoon_env.analysis.evaluation import evaluate, write_tables, format_markdown
    >>> table = evaluate(["nash_discrete", "zero"], ["paper_random"], seeds=range(10))
    >>> print(format_markdown(table))               # doctest: +SKIP
    >>> write_tables(table, "out", stem="eval")     # eval.md, eval.csv, eval.json
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from platoon_env.analysis.rollout import Policy, Rollout, is_policy, policy_name, rollout
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.scenarios import make_config

__all__ = [
    "ERROR_COLUMNS",
    "METRIC_COLUMNS",
    "EvaluationTable",
    "PolicyFactory",
    "episode_metrics",
    "evaluate",
    "format_csv",
    "format_markdown",
    "nash_conv_summary",
    "read_table",
    "write_tables",
]

PolicyFactory = Callable[[PlatoonConfig], Policy]

#: Columns of a row whose policy raised (its metrics are NaN): the exception's type
#: name, the first line of its message, where it raised (``construction``,
#: ``rollout`` -- reset or act --, or ``nash_conv``, whose row keeps its metrics) and on
#: which seed (None: before any seed).
ERROR_COLUMNS = ("error_type", "error_message", "error_stage", "error_seed")
_MAX_MESSAGE = 300

#: Scalar columns of the table, in order (per-vehicle J_i and NashConv gains follow J_).
METRIC_COLUMNS = (
    "J_sum",
    "J_mean",
    "collision",
    "collided_vehicles",
    "min_gap",
    "terminal_spacing_error",
    "terminal_velocity_error",
    "control_energy",
    "string_stability",
    "clipped_steps",
)

def episode_metrics(r: Rollout) -> dict[str, Any]:
    """The metrics of one episode (module docstring); ``J`` is the (N,) list of J_i."""
    y = r.y  # (K+1, N, 3)
    first = float(np.max(np.abs(y[:, 0, 0])))
    last = float(np.max(np.abs(y[:, -1, 0])))
    ss = last / first if first > 0 else (0.0 if last == 0 else math.inf)
    return {
        "J": r.pi.tolist(),
        "J_sum": float(r.pi.sum()),
        "J_mean": float(r.pi.mean()),
        "collision": float(r.collided.any()),
        "collided_vehicles": float(r.collided.sum()),
        "min_gap": float(r.min_gap.min()),
        "terminal_spacing_error": float(np.max(np.abs(y[-1, :, 0]))),
        "terminal_velocity_error": float(np.max(np.abs(y[-1, :, 1]))),
        "control_energy": float(r.config.dt * np.sum(r.u[:, 1:] ** 2)),
        "string_stability": ss,
        "clipped_steps": float(r.clipped.sum()),
    }


# ---------------------------------------------------------------------- seeds
def parse_seeds(text: str) -> list[int]:
    """``'A:B'`` -> range(A, B); ``'a,b,c'`` -> [a, b, c]; ``'N'`` -> range(N).

    Raises:
        ValueError: not integers in one of these forms, or no seed at all (e.g.
            ``'10:5'``, ``'0'``), with a message that quotes ``text``.
    """
    s = text.strip()
    try:
        if ":" in s:
            a, b = s.split(":", 1)
            seeds = list(range(int(a), int(b)))
        elif "," in s:
            seeds = [int(p) for p in s.split(",") if p.strip()]
        else:
            seeds = list(range(int(s)))
    except ValueError:
        raise ValueError(
            f"invalid seeds {text!r}: expected 'A:B' (range), 'a,b,c' or 'N' (0..N-1) "
            "with integers"
        ) from None
    if not seeds:
        raise ValueError(f"no seeds in {text!r}" + (
            " (A:B needs B > A)" if ":" in s else ""))
    return seeds


# ---------------------------------------------------------------------- policies
def _is_policy(spec: Any) -> bool:
    return is_policy(spec)


def _check(spec: Any, where: str) -> None:
    """Refuse what is neither a policy nor a factory, before any rollout."""
    if not (_is_policy(spec) or (callable(spec) and not isinstance(spec, str))):
        hint = (" (a name: platoon_env.zoo.evaluate resolves baseline names and model "
                "paths)" if isinstance(spec, (str, os.PathLike)) else "")
        raise TypeError(f"{where} = {spec!r} is neither a policy (reset/act) nor a factory "
                        f"config -> policy{hint}")


def _label(spec: Any) -> str:
    return policy_name(spec, getattr(spec, "__name__", "policy"))


def _make(spec: Any, config: PlatoonConfig) -> Policy:
    if _is_policy(spec):
        return spec  # type: ignore[no-any-return]
    return spec(config)  # type: ignore[no-any-return]


# ---------------------------------------------------------------------- NashConv
def nash_conv_summary(
    config: PlatoonConfig, policy: Policy, seeds: Sequence[int | None],
    rollouts: Sequence[Rollout] | None = None,
) -> dict[str, Any]:
    """NashConv of ``policy`` on ``config`` over ``seeds``, from
    ``platoon_env.analysis.nashconv.nash_conv`` (exact closed form for the quadratic PI, numerical
    lower bound with a collision term).

    Returns ``{"nash_conv": mean over seeds, "gains": (N,) mean per-vehicle gains,
    "per_seed": (S,) list, "relative": mean NashConv / sum_i J_i, "numerical": bool,
    "method": str, "seconds": float}``. ``rollouts``: the policy's episodes on the seeds,
    reused when ``config`` is its own game config (``nash_conv``'s ``rollouts``).
    """
    from platoon_env.analysis.nashconv import game_config
    from platoon_env.analysis.nashconv import nash_conv as _nash_conv

    reuse = rollouts is not None and game_config(config) == config
    res = _nash_conv(config, policy, seeds=list(seeds), rollouts=rollouts if reuse else None)
    return {
        "nash_conv": float(res.mean),
        "gains": np.asarray(res.gains, dtype=float).mean(axis=0).tolist(),
        "per_seed": np.asarray(res.nash_conv, dtype=float).tolist(),
        "relative": float(np.mean(res.relative)),
        "numerical": bool(res.numerical),
        "method": str(res.method),
        "seconds": float(res.seconds),
    }


# ---------------------------------------------------------------------- the table
@dataclass
class EvaluationTable:
    """Rows (one per policy and scenario) of means over the seeds, plus every episode.

    Attributes:
        rows: list of dicts; keys ``policy``, ``scenario``, ``seeds`` (count), ``J_1``..
            ``J_N``, :data:`METRIC_COLUMNS`, ``J_sum_std``, ``nash_conv``,
            ``nash_conv_1``..``nash_conv_N`` (NaN when not computed), ``eval_time_s``;
            a row whose policy raised also has :data:`ERROR_COLUMNS` (see :attr:`errors`).
        episodes: one dict per (policy, scenario, seed) that ran, with the same metrics.
        meta: how the table was made (seeds, scenarios' configs, time).
    """

    rows: list[dict[str, Any]] = field(default_factory=list)
    episodes: list[dict[str, Any]] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def columns(self) -> list[str]:
        cols: list[str] = []
        for row in self.rows:
            for k in row:
                if k not in cols:
                    cols.append(k)
        return cols

    @property
    def errors(self) -> list[dict[str, Any]]:
        """The rows whose policy raised (construction, rollout or NashConv)."""
        return [r for r in self.rows if r.get("error_type")]

    def row(self, policy: str, scenario: str | None = None) -> dict[str, Any]:
        for r in self.rows:
            if r["policy"] == policy and (scenario is None or r["scenario"] == scenario):
                return r
        raise KeyError(f"no row for policy {policy!r}, scenario {scenario!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"rows": self.rows, "episodes": self.episodes, "meta": self.meta}


def _resolve_scenario(s: str | PlatoonConfig) -> tuple[str, PlatoonConfig]:
    if isinstance(s, PlatoonConfig):
        return s.name, s
    return s, make_config(s)


def evaluate(
    policies: Sequence[Any],
    scenarios: Sequence[str | PlatoonConfig] = ("paper_random",),
    seeds: Iterable[int | None] = range(100),
    *,
    nashconv: bool = True,
    progress: bool = False,
    keep_rollouts: bool | None = None,
    rollouts: dict[tuple[str, str], list[Rollout]] | None = None,
) -> EvaluationTable:
    """Evaluate every policy on every scenario on the same seeds.

    Args:
        policies: policy objects or factories ``config -> policy``; a ``(label,
            policy)`` pair sets the row's label. Names (baselines, model paths) are
            :func:`platoon_env.zoo.evaluate`'s: this layer takes policies, not names.
        scenarios: preset names (``make_config``) or configs. A scenario whose episodes
            do not depend on the seed (not ``config.random_episodes``: no random start,
            sensor noise or packet loss) is evaluated once (seed ``None``) whatever
            ``seeds`` holds.
        seeds: the env reset seeds (e.g. 100 held-out seeds).
        nashconv: also compute NashConv (:mod:`platoon_env.analysis.nashconv`) per row.
        progress: print one line per row.
        rollouts: fill ``rollouts[(label, scenario)]`` with the episodes (for plots).
        keep_rollouts: deprecated and ignored (a warning): only ``rollouts`` receives
            the episodes, which NashConv reuses whether they are kept or not.

    A policy that raises an ``Exception`` on a scenario -- when it is made, or on a
    seed's reset or step -- does not stop the evaluation: its row has NaN metrics and
    the :data:`ERROR_COLUMNS` (:attr:`EvaluationTable.errors` lists such rows); if only
    its NashConv raises, the row keeps its metrics. ``KeyboardInterrupt`` propagates.
    """
    if keep_rollouts is not None:
        warnings.warn("evaluate(keep_rollouts=...) is deprecated and ignored; pass a dict "
                      "as rollouts= to receive the episodes", DeprecationWarning, stacklevel=2)
    seed_list = list(seeds)
    for i, entry in enumerate(policies):
        _check(entry[1] if isinstance(entry, tuple) else entry, f"policies[{i}]")
    table = EvaluationTable(meta={
        "seeds": seed_list,
        "scenarios": {},
        "nashconv": nashconv,
        "created": time.strftime("%Y-%m-%d %H:%M:%S"),
    })
    for scen in scenarios:
        sname, cfg = _resolve_scenario(scen)
        case_seeds: list[int | None] = seed_list if cfg.random_episodes else [None]
        if not case_seeds:
            raise ValueError(f"seeds is empty, but scenario {sname!r} draws its episodes "
                             "at random (starts, sensor noise or packet loss): give at least "
                             "one seed")
        table.meta["scenarios"][sname] = {"config": cfg.to_dict(), "seeds": case_seeds}
        for entry in policies:
            label, spec = entry if isinstance(entry, tuple) else (_label(entry), entry)
            row = _evaluate_one(table, label, spec, sname, cfg, case_seeds, nashconv=nashconv,
                                rollouts=rollouts)
            table.rows.append(row)
            if progress:
                print(_progress_line(row), flush=True)
    return table


def _evaluate_one(
    table: EvaluationTable,
    label: str,
    spec: Any,
    sname: str,
    cfg: PlatoonConfig,
    case_seeds: list[int | None],
    *,
    nashconv: bool,
    rollouts: dict[tuple[str, str], list[Rollout]] | None,
) -> dict[str, Any]:
    """The row of one policy on one scenario; its episodes go into ``table.episodes``.
    A policy that raises (construction, reset or act) gives an error row instead."""
    t0 = time.perf_counter()
    eps: list[dict[str, Any]] = []
    kept: list[Rollout] = []  # every episode: NashConv reuses them
    seed: int | None = None
    stage = "construction"
    try:
        policy = _make(spec, cfg)
        stage = "rollout"
        for seed in case_seeds:
            r = rollout(cfg, policy, seed, name=label)
            m = episode_metrics(r)
            eps.append(m)
            table.episodes.append({"policy": label, "scenario": sname, "seed": seed, **m})
            kept.append(r)
    except Exception as exc:  # the row says so; the rest of the table is produced
        if rollouts is not None:
            rollouts[(label, sname)] = kept
        row = _error_row(label, sname, len(eps), cfg.n_followers, exc, stage,
                         None if stage == "construction" else seed)
        row["eval_time_s"] = time.perf_counter() - t0
        return row
    if rollouts is not None:
        rollouts[(label, sname)] = kept
    row = _aggregate(label, sname, eps, cfg.n_followers)
    if nashconv:
        try:
            nc = nash_conv_summary(cfg, policy, case_seeds, rollouts=kept)
        except Exception as exc:  # the metrics stand; NashConv is reported missing
            _nan_nash_conv(row, cfg.n_followers)
            row.update(_error_columns(exc, "nash_conv", None))
        else:
            row["nash_conv"] = nc["nash_conv"]
            for i, g in enumerate(nc["gains"] or [math.nan] * cfg.n_followers):
                row[f"nash_conv_{i + 1}"] = g
            row["nash_conv_method"] = nc["method"] + (" (numerical)" if nc["numerical"]
                                                       else " (exact)")
    else:
        _nan_nash_conv(row, cfg.n_followers)
    row["eval_time_s"] = time.perf_counter() - t0
    return row


def _nan_nash_conv(row: dict[str, Any], n: int) -> None:
    row["nash_conv"] = math.nan
    for i in range(n):
        row[f"nash_conv_{i + 1}"] = math.nan


def _error_columns(exc: BaseException, stage: str, seed: int | None) -> dict[str, Any]:
    lines = str(exc).strip().splitlines()
    message = lines[0] if lines else ""
    if len(message) > _MAX_MESSAGE:
        message = message[: _MAX_MESSAGE - 3] + "..."
    return {"error_type": type(exc).__name__, "error_message": message,
            "error_stage": stage, "error_seed": seed}


def _error_row(label: str, scenario: str, completed: int, n: int, exc: BaseException,
               stage: str, seed: int | None) -> dict[str, Any]:
    """A row whose metrics are NaN, with :data:`ERROR_COLUMNS` saying what raised."""
    row: dict[str, Any] = {"policy": label, "scenario": scenario, "seeds": completed}
    for i in range(n):
        row[f"J_{i + 1}"] = math.nan
    for c in METRIC_COLUMNS:
        row[c] = math.nan
    row["J_sum_std"] = math.nan
    _nan_nash_conv(row, n)
    row.update(_error_columns(exc, stage, seed))
    return row


def _progress_line(row: dict[str, Any]) -> str:
    head = f"  {row['scenario']:>16s}  {row['policy']:<28s}"
    if row.get("error_type") and row.get("error_stage") != "nash_conv":
        where = "" if row["error_seed"] is None else f", seed {row['error_seed']}"
        return (f"{head} ERROR in {row['error_stage']}{where}: {row['error_type']}: "
                f"{row['error_message']}  ({row['eval_time_s']:.1f} s)")
    line = (f"{head} J_sum = {row['J_sum']:.5g}  NashConv = {row['nash_conv']:.3g}  "
            f"({row['eval_time_s']:.1f} s)")
    if row.get("error_type"):
        line += f"  [NashConv failed: {row['error_type']}: {row['error_message']}]"
    return line


def _aggregate(label: str, scenario: str, eps: list[dict[str, Any]], n: int) -> dict[str, Any]:
    row: dict[str, Any] = {"policy": label, "scenario": scenario, "seeds": len(eps)}
    J = np.array([e["J"] for e in eps], dtype=float)  # (S, N)
    for i in range(n):
        row[f"J_{i + 1}"] = float(J[:, i].mean())
    for c in METRIC_COLUMNS:
        vals = np.array([e[c] for e in eps], dtype=float)
        row[c] = float(vals.min() if c == "min_gap" else vals.mean())
    row["J_sum_std"] = float(J.sum(axis=1).std())
    return row


# ---------------------------------------------------------------------- writing
def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        if v == 0:
            return "0"
        if abs(v) >= 1e4 or abs(v) < 1e-3:
            return f"{v:.3g}"
        return f"{v:.4g}"
    return "-" if v is None else str(v)


#: Columns left out of the Markdown table (still in CSV and JSON).
_MD_SKIP = ("J_mean", "J_sum_std", "nash_conv_method", "eval_time_s")


def format_markdown(table: EvaluationTable, columns: Sequence[str] | None = None) -> str:
    """The table as GitHub Markdown (means over seeds; ``min_gap`` is the minimum)."""
    cols = list(columns) if columns is not None else [
        c for c in table.columns if c not in _MD_SKIP and not c.startswith("nash_conv_")
    ]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in table.rows:
        lines.append("| " + " | ".join(_fmt(row.get(c)).replace("|", "\\|") for c in cols)
                     + " |")
    return "\n".join(lines) + "\n"


def format_csv(table: EvaluationTable) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=table.columns, lineterminator="\n")
    w.writeheader()
    for row in table.rows:
        w.writerow({k: ("" if v is None else v) for k, v in row.items()})
    return buf.getvalue()


def _json_safe(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {str(k): _json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_json_safe(v) for v in o]
    if isinstance(o, np.generic):
        return _json_safe(o.item())
    return o


def write_tables(
    table: EvaluationTable, out_dir: str | os.PathLike[str], stem: str = "evaluation"
) -> dict[str, Path]:
    """Write ``<stem>.md``, ``<stem>.csv`` and ``<stem>.json`` (rows, every episode and
    the meta data; NaN as null) into ``out_dir``; returns the paths by format."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"md": out / f"{stem}.md", "csv": out / f"{stem}.csv", "json": out / f"{stem}.json"}
    paths["md"].write_text(format_markdown(table))
    paths["csv"].write_text(format_csv(table))
    paths["json"].write_text(json.dumps(_json_safe(table.to_dict()), indent=1))
    return paths


def read_table(path: str | os.PathLike[str]) -> EvaluationTable:
    """Read a table written by :func:`write_tables` (the JSON file); nulls become NaN."""
    d = json.loads(Path(path).read_text())

    def nan(row: dict[str, Any]) -> dict[str, Any]:
        return {k: (math.nan if v is None else v) for k, v in row.items()}

    return EvaluationTable([nan(r) for r in d["rows"]], d["episodes"], d["meta"])
