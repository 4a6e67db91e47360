"""Argument parsing shared by the command lines (``platoon-env``, ``scripts/``, the train
CLI in :mod:`platoon_env.cli.train`): seed lists and argparse ``type=`` checks that turn a
bad value into a one-line usage error naming the argument (exit 2).

Every ``*_arg`` function raises :class:`argparse.ArgumentTypeError`, which argparse
reports as ``<prog>: error: argument --name: <message>``.
"""

from __future__ import annotations

import argparse
import difflib
from collections.abc import Iterable
from pathlib import Path

from platoon_env.analysis.evaluation import parse_seeds
from platoon_env.core.files import check_output_dir, check_output_file

__all__ = [
    "EXIT_INTERRUPTED",
    "EXIT_RUNTIME",
    "EXIT_USAGE",
    "UsageError",
    "closest",
    "existing_file",
    "non_negative_int",
    "out_dir",
    "out_file",
    "parse_seeds",
    "scenario_name",
    "seeds_arg",
]

#: Exit status of a command ended by Ctrl-C (128 + SIGINT), after one line on stderr.
EXIT_INTERRUPTED = 130
#: Exit status of a bad argument (argparse's own), after one usage line naming it.
EXIT_USAGE = 2
#: Exit status of a command that failed at run time (a file it reads is damaged, ...),
#: after one line naming what failed.
EXIT_RUNTIME = 1


class UsageError(ValueError):
    """A bad argument found after parsing (by the validation before the work): the
    command prints ``<prog>: error: <message>`` and exits with :data:`EXIT_USAGE`."""


def closest(name: str, known: Iterable[str], n: int = 3) -> str:
    """``"; did you mean 'a', 'b'?"`` for the known names nearest to ``name``
    (``difflib``), or ``""`` when none is near."""
    near = difflib.get_close_matches(name, list(known), n=n, cutoff=0.5)
    return f"; did you mean {', '.join(repr(m) for m in near)}?" if near else ""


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
    """argparse ``type=`` of an output folder: an existing folder or one that can be
    created (nothing on its way is a regular file, the nearest existing folder is
    writable); nothing is created here."""
    if not text:
        raise argparse.ArgumentTypeError("expected a folder, got ''")
    problem = check_output_dir(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return Path(text)


def out_file(text: str) -> Path:
    """argparse ``type=`` of an output file: not a folder, in a folder that exists or
    can be created and written."""
    if not text:
        raise argparse.ArgumentTypeError("expected a file name, got ''")
    problem = check_output_file(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return Path(text)


def existing_file(text: str) -> Path:
    """argparse ``type=`` of an input file that exists and is a regular file (its
    contents are checked where it is read)."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"file not found: {text!r}")
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text!r} is not a file")
    return path


def scenario_name(text: str) -> str:
    """argparse ``type=`` of a scenario preset name
    (:data:`platoon_env.core.scenarios.SCENARIOS`)."""
    from platoon_env.core.scenarios import SCENARIOS

    if text not in SCENARIOS:
        raise argparse.ArgumentTypeError(
            f"unknown scenario {text!r}; known: {', '.join(sorted(SCENARIOS))}")
    return text
