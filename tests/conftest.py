"""Test-suite settings: hypothesis runs derandomised (the same examples on every run and
machine), so CI is deterministic; set HYPOTHESIS_PROFILE=explore for random search."""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
