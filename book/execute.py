"""Execute the book's notebooks once, several at a time, into the book's execution cache.

Usage::

    python book/execute.py [--jobs N] [NOTEBOOK ...]

Each MyST Markdown notebook ``notebooks/*.md`` is read as the book reads it (myst-nb's reader with
the book's MyST extensions) and executed top to bottom with nbclient in a fresh kernel running
*this* interpreter (so it imports the installed ``cmdlib``), with ``notebooks/`` as working
directory and matplotlib's inline backend, as in the book.  A notebook that ran cleanly is stored
in the book's execution cache (``book/_build/.jupyter_cache``, jupyter-cache, matched by its code
cells), from which the book build renders it without running it again.

Jupyter Book executes notebooks one after the other, so a build from nothing keeps one core busy.
``make book`` runs this first: every notebook that has no matching execution in the cache is
executed, ``--jobs`` at a time (default: every core), the slowest first, one line on the terminal
per notebook done.  ``tests/test_notebooks.py`` executes each notebook through the same functions
(that is how ``make test`` leaves the book nothing to execute).  Exit status 0 when every notebook
ran, 1 when one failed (its cell, source and traceback are printed), 2 for a notebook that is not
in ``notebooks/``.
"""

from __future__ import annotations

import argparse
import fcntl
import os
import re
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

import jupytext
import nbformat
import yaml
from jupyter_cache import get_cache
from jupyter_cache.base import CacheBundleIn
from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import AsyncKernelManager
from myst_nb.core.read import read_myst_markdown_notebook
from myst_parser.config.main import MdParserConfig
from nbclient import NotebookClient
from traitlets import default

REPO_ROOT = Path(__file__).resolve().parent.parent
NOTEBOOK_DIR = REPO_ROOT / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.md"))
CELL_TIMEOUT = 600  # seconds per cell
KERNEL_NAME = "python3"
#: The book's execution cache (``execute.cache`` of book/_config.yml, empty: the default under
#: ``--path-output book``), which the book build reads.
BOOK_EXECUTION_CACHE = REPO_ROOT / "book" / "_build" / ".jupyter_cache"
#: The kernels draw as in the book (the Makefile's ``make book`` sets the same backend).
INLINE_BACKEND = "module://matplotlib_inline.backend_inline"
#: The notebooks, slowest first (their times in a clean-clone ``make test``): started first, so that
#: several at a time finish together (the others follow in file order).
SLOW_FIRST = ("04_timing", "10_deploy", "00_scoreboard", "03h_feasibility", "06_beyond", "05_experiment",
              "07_navigation", "04_simulation", "02_model", "08_campaign", "03_controller", "09_attribution")

_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


class NotebookFailed(Exception):
    """A notebook's cell raised (or timed out, or the kernel died); the message names the cell."""


class ThisInterpreterKernelManager(AsyncKernelManager):
    """Kernel manager whose ``python3`` kernel is always ``sys.executable``.

    With no kernel directories to search, jupyter_client falls back to ipykernel's built-in spec,
    whose command is the running interpreter, so a user-level kernelspec can never substitute
    another Python.
    """

    @default("kernel_spec_manager")
    def _kernel_spec_manager_default(self) -> KernelSpecManager:
        return KernelSpecManager(kernel_dirs=[])


def _display(path: Path) -> str:
    return str(path.relative_to(REPO_ROOT)) if path.is_relative_to(REPO_ROOT) else str(path)


def _line_of(text: str, source: str) -> int | None:
    """1-based line in ``text`` where ``source`` starts, if found."""
    if not source.strip():
        return None
    position = text.find(source)
    return None if position < 0 else text.count("\n", 0, position) + 1


def slow_first(name: str) -> int:
    """Sort key of a notebook's stem: its place in :data:`SLOW_FIRST`, the rest after."""
    return SLOW_FIRST.index(name) if name in SLOW_FIRST else len(SLOW_FIRST)


def read_as_the_book(path: Path) -> nbformat.NotebookNode:
    """The notebook as the book build reads it: myst-nb's reader with the book's MyST extensions."""
    config = yaml.safe_load((REPO_ROOT / "book" / "_config.yml").read_text(encoding="utf-8"))
    extensions = config["parse"]["myst_enable_extensions"]
    return read_myst_markdown_notebook(path.read_text(encoding="utf-8"),
                                       MdParserConfig(enable_extensions=set(extensions)),
                                       add_source_map=True, path=str(path))


def store_for_the_book(nb: nbformat.NotebookNode, path: Path, seconds: float,
                       cache_dir: Path = BOOK_EXECUTION_CACHE) -> None:
    """Put an executed notebook into the book's execution cache (one writer at a time)."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    with open(cache_dir.parent / ".jupyter_cache.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        get_cache(str(cache_dir)).cache_notebook_bundle(
            CacheBundleIn(nb, str(path), data={"execution_seconds": seconds}),
            check_validity=False, overwrite=True)


def is_stored(path: Path, cache_dir: Path = BOOK_EXECUTION_CACHE) -> bool:
    """Whether the book's execution cache holds an execution of this notebook's code cells."""
    if not (cache_dir / "global.db").is_file():
        return False
    with open(cache_dir.parent / ".jupyter_cache.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            get_cache(str(cache_dir)).match_cache_notebook(read_as_the_book(path))
        except KeyError:
            return False
    return True


def execute_notebook(path: Path, *, timeout: int = CELL_TIMEOUT, book: bool = False) -> nbformat.NotebookNode:
    """Execute a text notebook; :class:`NotebookFailed` names the failing cell.

    Parameters
    ----------
    path : pathlib.Path
        A ``.md`` text notebook.
    timeout : int, optional
        Seconds allowed per cell.
    book : bool, optional
        Read it as the book does and, when it ran cleanly, store it in the book's execution
        cache (:func:`store_for_the_book`).

    Returns
    -------
    nbformat.NotebookNode
        The executed notebook.
    """
    text = path.read_text(encoding="utf-8")
    nb = read_as_the_book(path) if book else jupytext.reads(text, fmt="md:myst")
    started: list[int] = []
    client = NotebookClient(
        nb,
        kernel_manager_class=ThisInterpreterKernelManager,
        timeout=timeout,
        kernel_name=KERNEL_NAME,
        allow_errors=False,
        record_timing=False,  # per-cell timings in the metadata would change the book cache's hash
        extra_arguments=["--IPKernelApp.log_level=ERROR"],  # no start-up warnings on the terminal
        resources={"metadata": {"path": str(path.parent)}},
        on_cell_start=lambda cell, cell_index: started.append(cell_index),
    )
    start = time.perf_counter()
    try:
        client.execute(env={**os.environ, "MPLBACKEND": INLINE_BACKEND})
    except Exception as exc:  # CellExecutionError, CellTimeoutError, DeadKernelError, ...
        index = started[-1] if started else None
        cell = nb.cells[index] if index is not None else None
        source = cell.source if cell is not None else ""
        line = _line_of(text, source)
        where = f"cell {index}" + (f" (line {line} of {path.name})" if line else "")
        errors = [out for out in (cell.get("outputs", []) if cell is not None else []) if out.output_type == "error"]
        error = "\n".join(errors[-1].traceback) if errors else f"{type(exc).__name__}: {exc}"
        raise NotebookFailed(f"notebook {_display(path)} failed in {where}\n"
                             f"---- cell source ----\n{source}\n"
                             f"---- error ----\n{_ANSI.sub('', error)}") from None
    if book:
        store_for_the_book(nb, path, time.perf_counter() - start)
    return nb


def execute_missing(paths, *, jobs: int) -> list[str]:
    """Execute, ``jobs`` at a time, every notebook of ``paths`` the cache has no execution of.

    Prints one line per notebook done (its time, how many are left); returns the failures' messages.
    """
    missing = sorted((p for p in paths if not is_stored(p)), key=lambda p: (slow_first(p.stem), p.name))
    print(f"book/execute.py: {len(paths) - len(missing)} of {len(paths)} notebooks already executed; "
          f"executing {len(missing)}, {jobs} at a time", flush=True)
    failures: list[str] = []
    t0 = time.perf_counter()

    def run(path: Path) -> float:
        start = time.perf_counter()
        execute_notebook(path, book=True)
        return time.perf_counter() - start

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(run, path): path for path in missing}
        for done, future in enumerate(as_completed(futures), 1):
            path = futures[future]
            try:
                seconds = future.result()
                print(f"[{done}/{len(missing)}] {path.stem}: {seconds:.0f} s "
                      f"({time.perf_counter() - t0:.0f} s in all)", flush=True)
            except NotebookFailed as exc:
                failures.append(str(exc))
                print(f"[{done}/{len(missing)}] {path.stem}: FAILED", flush=True)
    return failures


def main(argv=None) -> int:
    """Command line of this module (see its docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("notebooks", nargs="*", type=Path, metavar="NOTEBOOK",
                        help="notebooks to execute (default: every notebooks/*.md)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, metavar="N",
                        help="notebooks executed at a time (default: the number of cores)")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        print(f"book/execute.py: error: --jobs must be at least 1, got {args.jobs}", file=sys.stderr)
        return 2
    paths = [p.resolve() for p in args.notebooks] or NOTEBOOKS
    stray = [str(p) for p in paths if p not in NOTEBOOKS]
    if stray:
        print(f"book/execute.py: error: not a notebook of {_display(NOTEBOOK_DIR)}: {stray[0]}", file=sys.stderr)
        return 2
    failures = execute_missing(paths, jobs=args.jobs)
    for message in failures:
        print(message, file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
