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
