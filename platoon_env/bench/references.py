"""The reference packages of the speed benchmark (the ``bench`` extra, and SB3): each
imported or its ImportError kept, never raised."""

from __future__ import annotations

import argparse
import importlib
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

#: The references ``--require`` and ``--strict`` know; ``--strict`` requires the first
#: three (the ``bench`` extra), ``sb3`` comes with the ``rl`` extra.
REFERENCES = ("mpe2", "vmas", "psutil", "sb3")
BENCH_EXTRA = ("mpe2", "vmas", "psutil")
MPE_ENV_NAMES = ("simple_spread_v4", "simple_spread_v3")  # newest first (mpe2 1.2: v4)


# ---------------------------------------------------------------- references
@dataclass
class Reference:
    """One reference package as found in this run: ``version`` and ``detail`` when it was
    imported, ``error`` (the ImportError's text) when not."""

    name: str
    used_for: str
    version: str = ""
    detail: str = ""
    error: str = ""
    module: Any = field(default=None, repr=False)

    @property
    def available(self) -> bool:
        return not self.error

    @property
    def status(self) -> str:
        if self.error:
            return f"not measured: {self.error}"
        return ", ".join(s for s in (self.version, self.detail) if s)


def import_error(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _imported(ref: Reference, names: tuple[str, ...], extra: str = "bench") -> list[Any] | None:
    """The modules ``names``, or None with ``ref.error`` set (the ImportError and the
    extra that installs them)."""
    try:
        return [importlib.import_module(n) for n in names]
    except ImportError as exc:
        ref.error = import_error(exc) + f" (pip install 'platoon-env[{extra}]')"
        return None


def _load_mpe2() -> Reference:
    ref = Reference("mpe2", "ParallelEnv vs MPE simple_spread")
    # pygame (imported by mpe2) prints a banner to stdout unless told not to
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    mods = _imported(ref, ("mpe2",))
    if mods is None:
        return ref
    ref.version = str(getattr(mods[0], "__version__", "?"))
    errors = []
    for env_name in MPE_ENV_NAMES:
        try:
            ref.module = importlib.import_module(f"mpe2.{env_name}")
        except ImportError as exc:
            errors.append(import_error(exc))
            continue
        ref.detail = env_name
        return ref
    ref.error = f"mpe2 {ref.version} has none of {', '.join(MPE_ENV_NAMES)}: " + "; ".join(
        errors)
    return ref


def _load_vmas() -> Reference:
    ref = Reference("vmas", "VectorEnv vs VMAS simple_spread")
    mods = _imported(ref, ("torch", "vmas"))
    if mods is not None:
        torch, ref.module = mods
        ref.version = str(getattr(ref.module, "__version__", "?"))
        ref.detail = f"torch {torch.__version__}, 1 torch thread"
    return ref


def _load_psutil() -> Reference:
    ref = Reference("psutil", "RSS cross-check (peak from /proc/self/status on Linux)")
    mods = _imported(ref, ("psutil",))
    if mods is not None:
        ref.module = mods[0]
        ref.version = str(ref.module.__version__)
    return ref


def _load_sb3() -> Reference:
    ref = Reference("sb3", "SB3 VecEnv vs VectorEnv (info)")
    mods = _imported(ref, ("stable_baselines3",), extra="rl")
    if mods is not None:
        ref.module = mods[0]
        ref.version = f"stable-baselines3 {ref.module.__version__}"
    return ref


_LOADERS: dict[str, Callable[[], Reference]] = {
    "mpe2": _load_mpe2, "vmas": _load_vmas, "psutil": _load_psutil, "sb3": _load_sb3,
}


def load_reference(name: str) -> Reference:
    """Import the reference ``name`` (one of :data:`REFERENCES`); never raises
    ImportError: a missing package comes back with ``error`` set."""
    return _LOADERS[name]()


def reference_list(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in names if s not in REFERENCES]
    if unknown:
        raise argparse.ArgumentTypeError(
            f"unknown reference(s) {', '.join(unknown)}; choose from {', '.join(REFERENCES)}")
    return names
