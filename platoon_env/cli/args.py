"""Argument parsing shared by the command lines (``platoon-env``, ``scripts/``, the train
CLI in :mod:`platoon_env.cli.train`): seed lists and argparse ``type=`` checks that turn a
bad value into a one-line usage error naming the argument (exit 2).

Every ``*_arg`` function raises :class:`argparse.ArgumentTypeError`, which argparse
reports as ``<prog>: error: argument --name: <message>``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from platoon_env.analysis.evaluation import parse_seeds

__all__ = [
    "EXIT_INTERRUPTED",
    "non_negative_int",
    "out_dir",
    "parse_seeds",
    "scenario_name",
    "seeds_arg",
]

#: Exit status of a command ended by Ctrl-C (128 + SIGINT), after one line on stderr.
EXIT_INTERRUPTED = 130


def seeds_arg(text: str) -> list[int]:
    """argparse ``type=`` of a seed list (:func:`parse_seeds`)."""
    try:
        return parse_seeds(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def non_negative_int(text: str) -> int:
    """argparse ``type=`` of an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {value}")
    return value


def out_dir(text: str) -> Path:
    """argparse ``type=`` of an output folder: anything but an existing non-folder."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} exists and is not a folder")
    return path


def scenario_name(text: str) -> str:
    """argparse ``type=`` of a scenario preset name
    (:data:`platoon_env.core.scenarios.SCENARIOS`)."""
    from platoon_env.core.scenarios import SCENARIOS

    if text not in SCENARIOS:
        raise argparse.ArgumentTypeError(
            f"unknown scenario {text!r}; known: {', '.join(sorted(SCENARIOS))}")
    return text
