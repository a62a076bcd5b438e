"""Shared pytest set-up for the cmdlib test suite.

- matplotlib is headless (``MPLBACKEND=Agg``) in the tests and in the notebook
  kernels they start (kernels inherit the environment);
- this interpreter's Jupyter data directory comes first on ``JUPYTER_PATH`` so
  the ``python3`` kernelspec found by Jupyter tools is the one of the
  environment running the tests, not a user-level one.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent

os.environ.setdefault("MPLBACKEND", "Agg")

_venv_jupyter = str(Path(sys.prefix) / "share" / "jupyter")
_jupyter_path = [p for p in os.environ.get("JUPYTER_PATH", "").split(os.pathsep) if p]
if _venv_jupyter not in _jupyter_path:
    os.environ["JUPYTER_PATH"] = os.pathsep.join([_venv_jupyter, *_jupyter_path])


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """Absolute path of the repository root."""
    return REPO_ROOT


#: The slowest tests, started first so that the two workers (``--dist load --maxschedchunk 1``:
#: each worker holds its running test and one more) finish together; measured with
#: ``pytest --durations``.  Pairs are ordered so that no worker starts with the two longest.
SLOW_FIRST = ("05_experiment", "09_attribution", "00_scoreboard", "04_timing", "03h_feasibility",
              "06_beyond", "07_navigation", "08_campaign", "04_simulation")


def pytest_collection_modifyitems(config, items):
    """Notebook executions first, the slowest first (see :data:`SLOW_FIRST`); the rest in file order."""
    def rank(item):
        if item.get_closest_marker("notebook") is None:
            return len(SLOW_FIRST) + 1
        name = item.callspec.id if hasattr(item, "callspec") else item.name
        return SLOW_FIRST.index(name) if name in SLOW_FIRST else len(SLOW_FIRST)
    items.sort(key=rank)
