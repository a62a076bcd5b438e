"""Every notebook is a test, executed once for the tests and the book.

Each MyST Markdown notebook ``notebooks/*.md`` is read as the book reads it (myst-nb's
reader with the book's MyST extensions) and executed top to bottom with nbclient in a fresh
kernel running *this* interpreter (so it imports the installed ``cmdlib``), with
``notebooks/`` as working directory and matplotlib's inline backend, as in the book.  A
failure names the notebook, the failing cell (index and line in the ``.md`` file), its source
and the traceback.  A notebook that ran cleanly is stored in the book's execution cache
(``book/_build/.jupyter_cache``, jupyter-cache, matched by its code cells), so the book build
that ``make test`` runs next renders it from this execution instead of running it again
(``make test`` fails if the book build executes any notebook).  Static checks: text notebooks carry the same jupytext/kernelspec front
matter (:data:`FRONT_MATTER`), hold no outputs, never edit ``sys.path``, write no display
equation Sphinx would break, and glue every figure the book places.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import fcntl
import time

import jupytext
import nbformat
import pytest
import yaml
from jupyter_cache import get_cache
from jupyter_cache.base import CacheBundleIn
from myst_nb.core.read import read_myst_markdown_notebook
from myst_parser.config.main import MdParserConfig
from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import AsyncKernelManager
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

#: The front matter every notebook starts with, character for character (no
#: ``jupytext_version``: it changes with the jupytext release that last saved a file).
FRONT_MATTER = """---
jupytext:
  text_representation:
    extension: .md
    format_name: myst
    format_version: 0.13
kernelspec:
  display_name: Python 3
  language: python
  name: python3
---
"""

_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
#: A ``$$ ... $$`` display block (Sphinx wraps one with a row break ``\\`` in ``split``).
_DISPLAY_MATH = re.compile(r"^\$\$\n(.*?)^\$\$", re.S | re.M)
#: ``{glue:figure} name`` directives and the names a code cell glues.
_GLUE_FIGURE = re.compile(r"^```\{glue:figure\}\s+(\S+)", re.M)
_GLUED = re.compile(r"\bglue(?:_figure)?\(\s*[\"']([^\"']+)[\"']")
_PATH_HACKS = re.compile(r"\bsys\s*\.\s*path\b|\bsite\s*\.\s*addsitedir\b|\bPYTHONPATH\b")


class ThisInterpreterKernelManager(AsyncKernelManager):
    """Kernel manager whose ``python3`` kernel is always ``sys.executable``.

    With no kernel directories to search, jupyter_client falls back to
    ipykernel's built-in spec, whose command is the running interpreter, so a
    user-level kernelspec can never substitute another Python.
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


def execute_notebook(path: Path, *, timeout: int = CELL_TIMEOUT, book: bool = False) -> nbformat.NotebookNode:
    """Execute a text notebook; on error fail the test with cell details.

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
        resources={"metadata": {"path": str(path.parent)}},
        on_cell_start=lambda cell, cell_index: started.append(cell_index),
    )
    failure = None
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
        if errors:
            error = "\n".join(errors[-1].traceback)
        else:  # timeout, dead kernel, ...
            error = f"{type(exc).__name__}: {exc}"
        failure = (
            f"notebook {_display(path)} failed in {where}\n"
            f"---- cell source ----\n{source}\n"
            f"---- error ----\n{_ANSI.sub('', error)}"
        )
    if failure is not None:
        pytest.fail(failure, pytrace=False)
    if book:
        store_for_the_book(nb, path, time.perf_counter() - start)
    return nb


@pytest.mark.notebook
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path):
    execute_notebook(path, book=True)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_clean_myst_text(path):
    text = path.read_text(encoding="utf-8")
    assert text.startswith("---\n"), f"{path.name}: missing YAML front matter"
    nb = jupytext.reads(text, fmt="md:myst")
    meta = nb.metadata
    fmt = meta.get("jupytext", {}).get("text_representation", {}).get("format_name")
    assert fmt == "myst", f"{path.name}: jupytext format_name must be 'myst', got {fmt!r}"
    kernel = meta.get("kernelspec", {}).get("name")
    assert kernel == KERNEL_NAME, f"{path.name}: kernelspec name must be {KERNEL_NAME!r}, got {kernel!r}"
    code = [cell for cell in nb.cells if cell.cell_type == "code"]
    assert code, f"{path.name}: no code cells"
    for index, cell in enumerate(nb.cells):
        assert not cell.get("outputs"), f"{path.name}: cell {index} stores outputs"
        if cell.cell_type == "code":
            assert not _PATH_HACKS.search(cell.source), (
                f"{path.name}: cell {index} edits the import path; import the installed cmdlib instead:\n"
                f"{cell.source}"
            )


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_front_matter_is_the_common_one(path):
    text = path.read_text(encoding="utf-8")
    assert text.startswith(FRONT_MATTER), (
        f"{path.name}: the front matter differs from the one every notebook uses "
        f"(tests/test_notebooks.py FRONT_MATTER):\n{text[:text.find(chr(10) + '---', 4) + 4]}"
    )


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_display_math_has_no_tag_sphinx_would_break(path):
    """Sphinx puts a ``$$`` block with a row break into ``split``, where MathJax rejects ``\\tag``.

    A numbered multi-line equation is written as ``\\begin{equation*} ... \\tag{n} \\end{equation*}``
    (MyST's amsmath, passed to MathJax unchanged), preceded by a ``(eq-n)=`` target to link to.
    """
    text = path.read_text(encoding="utf-8")
    bad = [m.group(1).strip()[:60] for m in _DISPLAY_MATH.finditer(text)
           if "\\tag" in m.group(1) and "\\\\" in m.group(1)]
    assert not bad, f"{path.name}: \\tag in a multi-line $$ block (MathJax: not allowed in split): {bad}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_every_placed_figure_is_glued(path):
    text = path.read_text(encoding="utf-8")
    nb = jupytext.reads(text, fmt="md:myst")
    glued = {name for cell in nb.cells if cell.cell_type == "code" for name in _GLUED.findall(cell.source)}
    placed = _GLUE_FIGURE.findall(text)
    missing = sorted(set(placed) - glued)
    assert not missing, f"{path.name}: {{glue:figure}} of names no code cell glues: {missing}"
    twice = sorted({name for name in placed if placed.count(name) > 1})
    assert not twice, f"{path.name}: figures placed twice: {twice}"


def test_notebooks_are_text_only():
    assert NOTEBOOKS, f"no notebooks found in {NOTEBOOK_DIR}"
    stray = sorted(p.name for p in NOTEBOOK_DIR.glob("*.ipynb"))
    assert not stray, f".ipynb files in notebooks/ (keep only MyST .md sources): {stray}"


def test_kernel_runs_this_interpreter(tmp_path):
    nb = nbformat.v4.new_notebook(
        cells=[nbformat.v4.new_code_cell("import os, sys, cmdlib\nprint(sys.prefix)\nprint(os.getcwd())")]
    )
    nb.metadata["kernelspec"] = {"name": KERNEL_NAME, "display_name": "Python 3", "language": "python"}
    path = tmp_path / "probe.md"
    path.write_text(jupytext.writes(nb, fmt="md:myst"), encoding="utf-8")
    executed = execute_notebook(path, timeout=120)
    prefix, cwd = executed.cells[0].outputs[0]["text"].split()
    assert prefix == sys.prefix
    assert Path(cwd).resolve() == tmp_path.resolve()


def test_failure_report_names_cell_and_source(tmp_path):
    nb = nbformat.v4.new_notebook(
        cells=[
            nbformat.v4.new_markdown_cell("# probe"),
            nbformat.v4.new_code_cell("x = 1"),
            nbformat.v4.new_code_cell("y = x / 0  # the failing line"),
        ]
    )
    nb.metadata["kernelspec"] = {"name": KERNEL_NAME, "display_name": "Python 3", "language": "python"}
    path = tmp_path / "broken.md"
    path.write_text(jupytext.writes(nb, fmt="md:myst"), encoding="utf-8")
    with pytest.raises(pytest.fail.Exception) as info:
        execute_notebook(path, timeout=120)
    message = str(info.value)
    assert "failed in cell 2" in message
    assert "y = x / 0  # the failing line" in message
    assert "ZeroDivisionError" in message
    assert "\x1b[" not in message


def test_default_kernelspec_is_this_interpreter():
    """The ``python3`` spec Jupyter tools (the book build) find runs this Python."""
    spec = KernelSpecManager().get_kernel_spec(KERNEL_NAME)
    command = spec.argv[0]
    if command in {"python", "python3", f"python{sys.version_info[0]}.{sys.version_info[1]}"}:
        return  # jupyter_client substitutes sys.executable for these
    assert os.path.abspath(command) == os.path.abspath(sys.executable), (
        f"kernelspec {spec.resource_dir} runs {command}, not {sys.executable}; run `make install`"
    )
