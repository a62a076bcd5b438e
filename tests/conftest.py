"""Shared pytest set-up for the cmdlib test suite.

- matplotlib is headless (``MPLBACKEND=Agg``) in the tests and in the notebook
  kernels they start (kernels inherit the environment);
- this interpreter's Jupyter data directory comes first on ``JUPYTER_PATH`` so
  the ``python3`` kernelspec found by Jupyter tools is the one of the
  environment running the tests, not a user-level one.
"""

from __future__ import annotations

import importlib.util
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


def _book_execute():
    """``book/execute.py``, the notebooks' one execution engine (the tests and ``make book``)."""
    if "book_execute" in sys.modules:
        return sys.modules["book_execute"]
    spec = importlib.util.spec_from_file_location("book_execute", REPO_ROOT / "book" / "execute.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


book_execute = _book_execute()


def pytest_collection_modifyitems(config, items):
    """Notebook executions first, the slowest first (``book/execute.py``'s ``SLOW_FIRST``: so that the
    two workers finish together: ``--dist loadgroup --no-loadscope-reorder`` hands them out in this
    order, a module marked ``xdist_group`` as one unit); the rest in file order."""
    def rank(item):
        if item.get_closest_marker("notebook") is None:
            return len(book_execute.SLOW_FIRST) + 1
        return book_execute.slow_first(item.callspec.id if hasattr(item, "callspec") else item.name)
    items.sort(key=rank)
