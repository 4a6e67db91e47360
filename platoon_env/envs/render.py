"""Frames of the platoon on the road. matplotlib is imported lazily, only here, and only
when a frame is drawn: the core install (no ``plot`` extra) builds, steps and passes the
upstream checkers without it, and rendering without it raises
``gymnasium.error.DependencyNotInstalled`` with the install line."""

from __future__ import annotations

import warnings
from types import ModuleType
from typing import Any

import numpy as np
from gymnasium.error import DependencyNotInstalled
from numpy.typing import NDArray

from platoon_env.core.config import PlatoonConfig


def frame(config: PlatoonConfig, x: NDArray[np.float64], t: float) -> NDArray[np.uint8]:
    """An RGB frame (H, W, 3) uint8 of the platoon at state x (N+1, 3).

    Vehicles are drawn at their positions relative to the leader; a tick marks where
    each follower should be (d_i behind its predecessor) and a bar shows its spacing
    error y_p (red: too close, blue: too far); the safe distance r_i is shaded.
    """
    _require_matplotlib()
    # the Agg canvas is used explicitly, without switching matplotlib's global backend
    # (which would leave a later human render with no window)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 2.4), dpi=80)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    p = x[:, 0] - x[0, 0]
    d = np.asarray(config.spacing)
    r = np.asarray(config.safe_distance)
    span = max(float(np.sum(d)) * 1.3, float(-p.min()) + 1.0, 1.0)
    ax.axhspan(-0.6, 0.6, color="0.85", zorder=0)
    for i in range(1, config.n_vehicles):
        gap = p[i - 1] - p[i]
        target = p[i - 1] - d[i - 1]
        err = gap - d[i - 1]
        color = "tab:red" if gap < r[i - 1] else ("tab:orange" if err < 0 else "tab:blue")
        ax.axvspan(p[i - 1] - r[i - 1], p[i - 1], ymin=0.42, ymax=0.58, color="0.6", alpha=0.4)
        ax.plot([target, target], [-0.55, 0.55], color="k", lw=0.8, ls=":")
        ax.plot([p[i], target], [-0.45, -0.45], color=color, lw=3)
        ax.text(p[i], 0.7, f"{i}\n{err:+.2f} m", ha="center", va="bottom", fontsize=7)
    ax.scatter(p[1:], np.zeros(config.n_followers), marker=">", s=120, c="tab:green", zorder=3)
    ax.scatter([0.0], [0.0], marker=">", s=160, c="k", zorder=3)
    ax.text(0.0, 0.7, "L", ha="center", va="bottom", fontsize=8)
    ax.set_xlim(-span, 0.1 * span)
    ax.set_ylim(-1.0, 1.6)
    ax.set_yticks([])
    ax.set_xlabel("position relative to the leader [m]")
    ax.set_title(f"t = {t:.2f} s", fontsize=9)
    fig.tight_layout()
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    return img.astype(np.uint8)


def declared_modes(modes: list[str]) -> list[str]:
    """The render modes an env declares in ``metadata["render_modes"]``: ``modes`` where
    matplotlib is installed, none without it, so that the upstream checkers (which render
    every declared mode) pass on the core install. Looked up, not imported."""
    import importlib.util

    try:
        found = importlib.util.find_spec("matplotlib") is not None
    except (ImportError, ValueError):  # a blocked import: sys.modules["matplotlib"] = None
        found = False
    return list(modes) if found else []


#: The install line of rendering's extra, in every DependencyNotInstalled it raises.
INSTALL_LINE = "pip install 'platoon-env[plot]'"


def _require_matplotlib() -> ModuleType:
    try:
        import matplotlib
    except ImportError as exc:
        raise DependencyNotInstalled(
            f"rendering needs matplotlib, which is not installed: {INSTALL_LINE}"
        ) from exc
    return matplotlib


class NoDisplay:
    """The viewer of a human render where matplotlib has no interactive backend (no
    display): frames are dropped, and the env was warned once, when it was made."""


def _interactive(backend: str) -> bool:
    try:
        from matplotlib.backends import BackendFilter, backend_registry

        names = backend_registry.list_builtin(BackendFilter.INTERACTIVE)
    except ImportError:  # matplotlib < 3.9
        from matplotlib import rcsetup

        names = rcsetup.interactive_bk  # type: ignore[attr-defined]
    return backend.lower() in {b.lower() for b in names}


def show(img: NDArray[np.uint8], viewer: Any) -> Any:
    """Show a frame in a matplotlib window (``render_mode="human"``); returns the viewer
    to pass next time. Without an interactive backend (no display) it warns once, on the
    first frame, and returns a :class:`NoDisplay` viewer that drops later frames."""
    if isinstance(viewer, NoDisplay):
        return viewer
    _require_matplotlib()
    import matplotlib.pyplot as plt

    if viewer is None:
        backend = plt.get_backend()
        if not _interactive(backend):
            warnings.warn(
                f"render_mode='human' cannot show frames: matplotlib's backend {backend!r} "
                "is not interactive (no display?); use render_mode='rgb_array' to get "
                "the frames, or set MPLBACKEND to an interactive backend",
                stacklevel=3,
            )
            return NoDisplay()
        fig, ax = plt.subplots(figsize=(img.shape[1] / 80, img.shape[0] / 80), dpi=80)
        ax.axis("off")
        handle = ax.imshow(img)
        viewer = (fig, handle)
    else:
        viewer[1].set_data(img)
    viewer[0].canvas.draw_idle()
    plt.pause(0.001)
    return viewer


def close(viewer: Any) -> None:
    if isinstance(viewer, NoDisplay):
        return
    import matplotlib.pyplot as plt

    plt.close(viewer[0])
