"""Test-suite settings: hypothesis runs derandomised (the same examples on every run and
machine), so CI is deterministic; set HYPOTHESIS_PROFILE=explore for random search."""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="session")
def _sb3_log_folder(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """SB3's default logger makes an empty ``<tempdir>/SB3-<date-time>`` folder at every
    ``learn()`` of a model without a logger of its own (the package's own trainings set
    one: ``rl.training.quiet_logger``); the tests' plain SB3 models log into one folder
    of pytest's session instead of the system's tempdir."""
    old = os.environ.get("SB3_LOGDIR")
    os.environ["SB3_LOGDIR"] = str(tmp_path_factory.mktemp("sb3_logs"))
    yield
    if old is None:
        os.environ.pop("SB3_LOGDIR", None)
    else:
        os.environ["SB3_LOGDIR"] = old
