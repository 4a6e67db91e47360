"""A saved RL agent run in numpy: inference without torch or stable-baselines3.

A trained agent is a bundle ``<stem>.zip`` (the SB3 model) + ``<stem>.json`` (action
bound, observation statistics, ...; :mod:`platoon_env.rl.sb3_policy`). The exporter
(``platoon-env export <stem>.zip``, :mod:`platoon_env.rl.export`, needs the ``rl`` extra)
writes ``<stem>.npz`` beside them: the actor's weights, its activations, the action
space and a copy of the bundle's JSON, plus the SHA-256 of the zip it was exported from.
This module reads that file with numpy alone:

* :class:`MLPActor`: the deterministic actor (``predict`` as SB3's
  ``model.predict(obs, deterministic=True)``: the MLP's mean action, clipped to the
  action space, or tanh-squashed and rescaled for SAC/TD3);
* :func:`load_agent`: the agent as a joint policy (:class:`NumpyPolicy`), the same
  :class:`platoon_env.rl.sb3_policy.SB3Policy` wrapper (observation normalisation, features,
  action convention, ``reset``/``act``) with the numpy actor in place of the SB3 model,
  so both give the same actions (:func:`platoon_env.rl.export.export_model` refuses to
  write an export whose actions differ from SB3's by more than its ``tolerance``);
* :func:`usable_export`: the ``.npz`` for a model path when it exists and was exported
  from that very zip (a retrained zip with an old ``.npz`` is *stale* and is not used);
* :func:`verify_model_file`: a model path's files checked for form before they are used
  (a truncated or foreign ``.zip``/``.npz`` raises :class:`ModelFileError` naming it).

:func:`platoon_env.zoo.specs.make_policy` resolves ``"ppo_shipped"`` and model paths to
the numpy agent when a usable export exists, so ``platoon-env reproduce`` and
``platoon-env evaluate`` need no torch; training and resuming load the SB3 model
(:func:`platoon_env.rl.load_policy`).

Example:
    >>> from platoon_env import make_config
    >>> from platoon_env.rl.numpy_actor import load_agent
    >>> from platoon_env.analysis.rollout import rollout
    >>> cfg = make_config("paper_random")
    >>> r = rollout(cfg, load_agent(config=cfg), seed=0)   # the shipped agent, no torch
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from platoon_env.core import sim
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.files import atomic_path, file_sha256
from platoon_env.rl.sb3_policy import ObsNormalizer, SB3Policy, shipped_model_path, sidecar_path

__all__ = [
    "ACTIVATIONS",
    "EXPORT_FORMAT",
    "MLPActor",
    "ModelFileError",
    "NumpyPolicy",
    "StaleExportError",
    "export_path",
    "export_status",
    "file_sha256",
    "load_agent",
    "read_export",
    "usable_export",
    "verify_model_file",
    "write_export",
]

F64 = NDArray[np.float64]
EXPORT_FORMAT = 1


def _identity(x: F64, p: F64) -> F64:
    return x


def _elu(x: F64, p: F64) -> F64:
    alpha = float(p[0]) if p.size else 1.0
    return np.where(x > 0, x, alpha * np.expm1(np.minimum(x, 0.0)))


def _leaky_relu(x: F64, p: F64) -> F64:
    slope = float(p[0]) if p.size else 0.01
    return np.where(x >= 0, x, slope * x)


def _sigmoid(x: F64, p: F64) -> F64:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def _gelu(x: F64, p: F64) -> F64:
    from scipy.special import erf

    return 0.5 * x * (1.0 + erf(x / np.sqrt(2.0)))


def _gelu_tanh(x: F64, p: F64) -> F64:
    return 0.5 * x * (1.0 + np.tanh(np.sqrt(2.0 / np.pi) * (x + 0.044715 * x**3)))


#: Activation name -> f(x, params) (params: ELU's alpha, LeakyReLU's negative slope).
ACTIVATIONS = {
    "identity": _identity,
    "tanh": lambda x, p: np.tanh(x),
    "relu": lambda x, p: np.maximum(x, 0.0),
    "elu": _elu,
    "leaky_relu": _leaky_relu,
    "sigmoid": _sigmoid,
    "silu": lambda x, p: x * _sigmoid(x, p),
    "gelu": _gelu,
    "gelu_tanh": _gelu_tanh,
}


class StaleExportError(ValueError):
    """The ``.npz`` was exported from another version of the model zip beside it."""


class ModelFileError(ValueError):
    """A model file (``.zip`` bundle, its JSON, or a ``.npz`` export) that cannot be
    read: truncated, damaged or of another kind. The message names the file."""


class MLPActor:
    """A deterministic MLP actor with SB3's ``predict`` (module docstring).

    Args:
        weights: per layer, (out, in) matrices (torch's ``Linear.weight`` layout).
        biases: per layer, (out,) vectors.
        activations: per layer, a name of :data:`ACTIVATIONS` applied after it
            (the last layer's is ``"identity"`` for PPO/A2C, ``"tanh"`` for SAC/TD3).
        action_low, action_high: the model's action space (a Box).
        squash_output: the output is in [-1, 1] and rescaled to [low, high] (SAC/TD3);
            otherwise it is clipped to [low, high] (PPO/A2C), as SB3's ``predict`` does.
        activation_params: per layer, the activation's parameters (may be empty).

    The forward pass runs in float64 on the float32 observations (SB3 runs float32); the
    difference is a float32 rounding, below 1e-6 on actions in [-1, 1].
    """

    def __init__(
        self,
        weights: Sequence[NDArray[Any]],
        biases: Sequence[NDArray[Any]],
        activations: Sequence[str],
        action_low: NDArray[Any],
        action_high: NDArray[Any],
        squash_output: bool = False,
        activation_params: Sequence[NDArray[Any]] | None = None,
    ) -> None:
        if not (len(weights) == len(biases) == len(activations) >= 1):
            raise ValueError(
                f"need as many weights, biases and activations (>= 1), got {len(weights)}, "
                f"{len(biases)}, {len(activations)}")
        self.weights = [np.asarray(w, dtype=np.float64) for w in weights]
        self.biases = [np.asarray(b, dtype=np.float64).reshape(-1) for b in biases]
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if w.ndim != 2 or w.shape[0] != b.shape[0]:
                raise ValueError(f"layer {i}: weight {w.shape} and bias {b.shape} disagree")
            if i and w.shape[1] != self.weights[i - 1].shape[0]:
                raise ValueError(f"layer {i}: takes {w.shape[1]} inputs, layer {i - 1} "
                                 f"gives {self.weights[i - 1].shape[0]}")
        unknown = [a for a in activations if a not in ACTIVATIONS]
        if unknown:
            raise ValueError(f"unknown activations {unknown}; known: {sorted(ACTIVATIONS)}")
        self.activations = [str(a) for a in activations]
        params = activation_params if activation_params is not None else [()] * len(weights)
        self.activation_params = [np.asarray(p, dtype=np.float64).reshape(-1) for p in params]
        self.action_low = np.asarray(action_low, dtype=np.float32).reshape(-1)
        self.action_high = np.asarray(action_high, dtype=np.float32).reshape(-1)
        if self.action_low.shape != (self.action_dim,) or self.action_high.shape != (
                self.action_dim,):
            raise ValueError(f"action bounds must have shape ({self.action_dim},)")
        self.squash_output = bool(squash_output)

    @property
    def obs_dim(self) -> int:
        return int(self.weights[0].shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.weights[-1].shape[0])

    def forward(self, obs: NDArray[Any]) -> F64:
        """The network's output (M, action_dim) for observations (M, obs_dim)."""
        x = np.asarray(obs, dtype=np.float32).astype(np.float64).reshape(-1, self.obs_dim)
        for w, b, act, p in zip(self.weights, self.biases, self.activations,
                                self.activation_params, strict=True):
            x = ACTIVATIONS[act](x @ w.T + b, p)
        return x

    def predict(
        self,
        observation: NDArray[Any],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], Any]:
        """SB3's ``model.predict(observation, deterministic=True)``: actions
        (M, action_dim) float32 for (M, obs_dim) observations, (action_dim,) for one."""
        if not deterministic:
            raise ValueError("the exported actor is deterministic only (it holds no noise "
                             "model); sample with the SB3 model (platoon_env.rl.load_policy)")
        obs = np.asarray(observation)
        single = obs.ndim == 1
        a = self.forward(obs)
        low, high = self.action_low.astype(np.float64), self.action_high.astype(np.float64)
        if self.squash_output:
            a = low + 0.5 * (a + 1.0) * (high - low)
        else:
            a = np.clip(a, low, high)
        out = a.astype(np.float32)
        return (out[0] if single else out), state

    def arrays(self) -> dict[str, NDArray[Any]]:
        """The actor as named arrays (the ``.npz`` layout, :func:`write_export`)."""
        d: dict[str, NDArray[Any]] = {
            "n_layers": np.array(len(self.weights)),
            "activations": np.array(self.activations),
            "action_low": self.action_low,
            "action_high": self.action_high,
            "squash_output": np.array(self.squash_output),
        }
        layers = zip(self.weights, self.biases, self.activation_params, strict=True)
        for i, (w, b, p) in enumerate(layers):
            d[f"weight_{i}"] = w.astype(np.float32)
            d[f"bias_{i}"] = b.astype(np.float32)
            d[f"activation_params_{i}"] = p
        return d

    @classmethod
    def from_arrays(cls, d: Mapping[str, NDArray[Any]]) -> MLPActor:
        n = int(d["n_layers"])
        return cls(
            [d[f"weight_{i}"] for i in range(n)], [d[f"bias_{i}"] for i in range(n)],
            [str(a) for a in np.asarray(d["activations"]).reshape(-1)],
            d["action_low"], d["action_high"], bool(d["squash_output"]),
            [d[f"activation_params_{i}"] for i in range(n)],
        )


# ---------------------------------------------------------------------- files
def export_path(model_path: str | os.PathLike[str]) -> Path:
    """``<stem>.npz`` beside ``<stem>.zip`` (a ``.npz`` path is returned as is)."""
    p = Path(model_path)
    if p.suffix == ".npz":
        return p
    return p.with_suffix(".npz") if p.suffix == ".zip" else p.with_name(p.name + ".npz")


def _zip_of(npz: Path) -> Path:
    return npz.with_suffix(".zip")


def write_export(
    path: str | os.PathLike[str],
    actor: MLPActor,
    meta: Mapping[str, Any],
    source_sha256: str,
    info: Mapping[str, Any] | None = None,
) -> Path:
    """Write an export: the actor's arrays, the bundle JSON ``meta``, the SHA-256 of the
    zip it came from and ``info`` (exporter versions, the check's result) as JSON."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    arrays = actor.arrays()
    arrays.update({
        "format_version": np.array(EXPORT_FORMAT),
        "meta_json": np.array(json.dumps(dict(meta), sort_keys=True)),
        "info_json": np.array(json.dumps(dict(info or {}), sort_keys=True)),
        "source_sha256": np.array(str(source_sha256)),
    })
    with atomic_path(p) as tmp, open(tmp, "wb") as f:
        # np.savez_compressed(path) would append ".npz" to odd names
        np.savez_compressed(f, **arrays)  # type: ignore[arg-type]
    return p


def _not_an_export(path: Path, exc: BaseException) -> ModelFileError:
    return ModelFileError(f"{path}: not a readable numpy model export ({type(exc).__name__}: "
                          f"{exc}; truncated, or not written by platoon-env export)")


def read_export(path: str | os.PathLike[str]) -> tuple[MLPActor, dict[str, Any], dict[str, Any]]:
    """``(actor, meta, header)`` of an export; ``header`` has ``format_version``,
    ``source_sha256`` and the exporter's ``info``.

    Raises:
        ModelFileError: the file is not a readable export (the message names it).
    """
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as d:
            version = int(d["format_version"])
            if version > EXPORT_FORMAT:
                raise ValueError(f"{path}: export format {version} is newer than this "
                                 f"platoon_env reads ({EXPORT_FORMAT}); upgrade platoon-env")
            actor = MLPActor.from_arrays(d)
            meta = json.loads(str(d["meta_json"]))
            header = {"format_version": version, "source_sha256": str(d["source_sha256"]),
                      "info": json.loads(str(d["info_json"]))}
    except ValueError as exc:
        if str(exc).startswith(f"{path}: export format"):
            raise
        raise _not_an_export(p, exc) from None
    except (OSError, EOFError, KeyError, TypeError, zipfile.BadZipFile) as exc:
        raise _not_an_export(p, exc) from None
    return actor, meta, header


def verify_model_file(path: str | os.PathLike[str]) -> None:
    """Check a model path's files for form before they are used: a ``.npz`` export
    reads back (:func:`read_export`); a bundle ``<stem>.zip`` is a zip archive with SB3's
    ``data`` entry and a ``<stem>.json`` object beside it, and its ``<stem>.npz``, if
    there is one, reads back too (a ``<stem>.npz`` without its zip is checked alone).

    Raises:
        FileNotFoundError: the model file does not exist.
        ModelFileError: a file is truncated, damaged or of another kind (named).
    """
    p = Path(path)
    if p.suffix == ".npz":
        if not p.is_file():
            raise FileNotFoundError(f"model file not found: {p}")
        read_export(p)
        return
    zp = p if p.suffix == ".zip" else p.with_name(p.name + ".zip")
    if not zp.is_file():
        if export_path(zp).is_file():  # an export without its zip runs on its own
            read_export(export_path(zp))
            return
        raise FileNotFoundError(f"model file not found: {zp}")
    try:
        with zipfile.ZipFile(zp) as z:
            if "data" not in z.namelist():
                raise ModelFileError(f"{zp}: not an SB3 model archive (no 'data' entry: "
                                     "truncated, or another kind of zip)")
            bad = z.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise ModelFileError(f"{zp}: not a readable SB3 model zip ({exc}; truncated or not "
                             "a model)") from None
    if bad is not None:
        raise ModelFileError(f"{zp}: damaged zip archive (entry {bad!r} fails its CRC)")
    side = sidecar_path(zp)
    if side.is_file():
        try:
            meta = json.loads(side.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise ModelFileError(f"{side}: not a bundle's JSON ({exc}; truncated?)") from None
        if not isinstance(meta, dict):
            raise ModelFileError(f"{side}: not a bundle's JSON (a JSON "
                                 f"{type(meta).__name__}, not an object)")
    npz = export_path(zp)
    if npz.is_file():
        read_export(npz)


def export_status(model_path: str | os.PathLike[str]) -> str:
    """``"fresh"`` (the ``.npz`` was exported from the zip beside it, or there is no zip),
    ``"stale"`` (the zip changed since) or ``"missing"`` (no ``.npz``)."""
    npz = export_path(model_path)
    if not npz.is_file():
        return "missing"
    zp = _zip_of(npz)
    if not zp.is_file():
        return "fresh"
    try:
        with np.load(npz, allow_pickle=False) as d:
            recorded = str(d["source_sha256"])
    except (OSError, EOFError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise _not_an_export(npz, exc) from None
    return "fresh" if recorded == file_sha256(zp) else "stale"


def usable_export(model_path: str | os.PathLike[str]) -> Path | None:
    """The ``.npz`` to run for a model path, or None (missing or stale)."""
    return export_path(model_path) if export_status(model_path) == "fresh" else None


def export_command(model_path: str | os.PathLike[str]) -> str:
    """The command that (re-)exports a model."""
    return f"platoon-env export {Path(model_path).with_suffix('.zip')}"


# ---------------------------------------------------------------------- policy
class NumpyPolicy(SB3Policy):
    """:class:`platoon_env.rl.sb3_policy.SB3Policy` driven by an :class:`MLPActor`: the same
    normalisation, features and action convention, no torch. Deterministic only;
    cannot be saved as an SB3 bundle (export the SB3 model instead)."""

    def save(self, path: str | os.PathLike[str], extra: Mapping[str, Any] | None = None) -> Path:
        raise TypeError("a numpy agent is an export, not an SB3 bundle: save the SB3 model "
                        "and export it (platoon-env export MODEL.zip)")


def policy_from_meta(
    actor: MLPActor,
    meta: Mapping[str, Any],
    config: PlatoonConfig | None = None,
    name: str | None = None,
    label: str = "ppo",
) -> NumpyPolicy:
    """The joint policy of an actor and its bundle JSON, built as
    :func:`platoon_env.rl.load_policy` builds the SB3 one. The actor must take the
    agent spec's ``obs_dim`` inputs (12, or 16 for an agent trained under an
    information topology, + 3 for ``"v2v"``: :class:`platoon_env.rl.agent_spec.AgentSpec`);
    ``ValueError`` otherwise."""
    norm = meta.get("obs_norm")
    obs_norm = None if norm is None else ObsNormalizer(
        norm["mean"], norm["var"], norm.get("clip", 10.0), norm.get("epsilon", 1e-8))
    kwargs: dict[str, Any] = {}
    spec = meta.get("agent")
    try:
        from platoon_env.rl.agent_spec import AgentSpec
    except ImportError:  # a platoon_env without agent specs: plain agents only
        if spec is not None:
            raise ValueError("this bundle has an agent spec; this platoon_env has no "
                             "platoon_env.rl.agent_spec to read it") from None
        bound, obs_dim = float(meta["action_bound"]), sim.OBS_DIM
    else:
        agent = (AgentSpec.from_dict(spec) if spec is not None
                 else AgentSpec(float(meta["action_bound"])))
        bound, obs_dim = agent.action_bound, agent.obs_dim
        kwargs["agent"] = agent
    if actor.obs_dim != obs_dim:
        raise ValueError(f"the actor takes {actor.obs_dim} inputs, the agent's observations "
                         f"have {obs_dim}")
    return NumpyPolicy(actor, bound, obs_norm, config=config,
                       name=name or meta.get("name") or label, deterministic=True,
                       meta=dict(meta), **kwargs)


def load_agent(
    path: str | os.PathLike[str] | None = None,
    config: PlatoonConfig | None = None,
    name: str | None = None,
) -> NumpyPolicy:
    """A saved agent's export as a joint policy, numpy only.

    Args:
        path: ``<stem>.zip`` (its ``<stem>.npz`` is read) or ``<stem>.npz``; ``None``:
            the shipped agent (:func:`platoon_env.rl.sb3_policy.shipped_model_path`).
        config: the scenario, used when reset from observations instead of an env.
        name: label in tables (default: the bundle's name, else the file stem).

    Raises:
        FileNotFoundError: no ``.npz`` (export the model: ``platoon-env export``).
        StaleExportError: the zip beside the ``.npz`` is not the one it was exported from.
    """
    src = shipped_model_path() if path is None else Path(path)
    npz = export_path(src)
    status = export_status(npz)
    if status == "missing":
        raise FileNotFoundError(f"no exported weights at {npz}: run `{export_command(npz)}` "
                                "(needs the rl extra)")
    if status == "stale":
        raise StaleExportError(f"{npz} was exported from another {_zip_of(npz).name}: "
                               f"re-export with `{export_command(npz)}`")
    actor, meta, _ = read_export(npz)
    return policy_from_meta(actor, meta, config=config, name=name, label=npz.stem)
