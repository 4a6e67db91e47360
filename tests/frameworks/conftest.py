"""Fixtures of the framework tests; imports no framework at collection time (the main
suite skips the modules whose framework is missing).

Ray, where installed, is kept on loopback and silent: a local (single-node) Ray binds
127.0.0.1 instead of the host's first non-loopback address
(``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, read when ray is imported: set here, before
any test module imports it), and sends no usage statistics."""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import pytest

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")


@pytest.fixture
def local_ray() -> Iterator[Any]:
    """A local Ray with 2 CPUs in this process (started on first use, kept for the
    following tests; a test that needs its own cluster shuts it down first)."""
    ray = pytest.importorskip("ray")
    if not ray.is_initialized():
        from platoon_env.frameworks.ray_eval import init_ray

        init_ray(num_cpus=2)
    yield ray


def stop_namespace_processes(ns: str) -> None:
    """Kill every process in the network namespace ``ns`` (a Ray cluster a test started
    there), then delete the namespace. ``ray stop`` is not used: it stops every Ray
    process of the machine, the local Ray of this test session included."""
    import signal
    import subprocess

    pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True,
                          text=True).stdout.split()
    for pid in pids:
        try:
            os.kill(int(pid), signal.SIGKILL)
        except (ProcessLookupError, ValueError):
            pass
    subprocess.run(["ip", "netns", "delete", ns], capture_output=True)
    # what `ray stop` also does: forget the killed cluster's address, or the next
    # ray.init() of this machine would try to join it
    try:
        from ray._common.utils import reset_ray_address
    except ImportError:
        return
    reset_ray_address()
