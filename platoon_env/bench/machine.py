"""The machine behind a bench run: CPU model and the BLAS numpy was built with.

The bench's ratios compare engines on one machine, and how far apart they are depends on
the CPU (vector width, cache sizes) and on the BLAS numpy calls for the floor's matmul
(OpenBLAS, MKL, Accelerate and their kernels differ by several times on small
matrices), so every report names both next to its figures.
"""

from __future__ import annotations

import platform
from typing import Any

import numpy as np

__all__ = ["blas_build", "cpu_model"]

#: The BLAS sections of numpy < 1.26's ``numpy.__config__`` (distutils builds), best
#: first: the ILP64 build numpy's wheels use, then the LP64 one, then the vendors.
_LEGACY_BLAS_INFOS = ("blas_ilp64_opt_info", "blas_opt_info", "openblas64__info",
                      "openblas_info", "blis_info", "mkl_info", "accelerate_info",
                      "blas_mkl_info", "atlas_blas_info", "blas_info")


def cpu_model(cpuinfo: str = "/proc/cpuinfo") -> str:
    """The CPU's model name: ``model name`` of ``cpuinfo`` on Linux (x86; ARM kernels
    name it ``Model`` or ``Hardware``, if at all), else :func:`platform.processor`, else
    :func:`platform.machine`; never empty (``"unknown"`` at worst)."""
    try:
        with open(cpuinfo, encoding="utf-8", errors="replace") as f:
            for line in f:
                key, sep, value = line.partition(":")
                if sep and key.strip() in ("model name", "Model", "Hardware") and value.strip():
                    return " ".join(value.split())
    except OSError:  # not Linux, or no /proc
        pass
    return platform.processor().strip() or platform.machine().strip() or "unknown"


def _meson_blas(config: Any) -> str | None:
    """The BLAS of ``numpy.show_config(mode="dicts")`` (numpy >= 1.26, meson builds):
    name and version, and OpenBLAS's own build line (integer size, DYNAMIC_ARCH, build
    target, thread limit) when it has one."""
    blas = config["Build Dependencies"]["blas"]
    if not blas.get("found", True):
        return "none found at build time"
    version = str(blas.get("version", "")).strip()
    text = " ".join(s for s in (str(blas.get("name", "")).strip(), version) if s)
    extra = " ".join(str(blas.get("openblas configuration", "")).split())
    if version:  # the line opens with "OpenBLAS <version>", already said
        extra = extra.removeprefix(f"OpenBLAS {version}").strip()
    if extra and extra.lower() != "unknown":
        text = f"{text} ({extra})" if text else extra
    return text or None


def _legacy_blas(config: Any) -> str | None:
    """The BLAS libraries of numpy < 1.26's ``numpy.__config__`` (no version there)."""
    for name in _LEGACY_BLAS_INFOS:
        info = getattr(config, name, None)
        if isinstance(info, dict) and info.get("libraries"):
            libraries = list(dict.fromkeys(str(lib) for lib in info["libraries"]))
            return f"{', '.join(libraries)} (numpy {name}; version not recorded)"
    return None


def blas_build() -> str:
    """The BLAS numpy was built with, e.g. ``"scipy-openblas 0.3.27.44.3 (USE64BITINT
    DYNAMIC_ARCH NO_AFFINITY Haswell MAX_THREADS=64)"``; never empty.

    numpy >= 1.26 reports it in ``show_config(mode="dicts")``; older numpy has no
    ``mode`` (``TypeError``) and keeps distutils' ``*_info`` dicts in ``numpy.__config__``
    instead, with the libraries' names only. Nothing is printed either way.
    """
    try:
        found = _meson_blas(np.show_config(mode="dicts"))
    except (TypeError, KeyError, AttributeError, ValueError):
        found = None
    if found is None:
        try:
            found = _legacy_blas(np.__config__)
        except Exception:  # an unexpected layout: still name what can be named
            found = None
    return found or "unknown"
