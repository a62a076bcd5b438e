"""Every notebook is a test, executed once for the tests and the book.

Each MyST Markdown notebook ``notebooks/*.md`` is executed by ``book/execute.py`` (the one
execution engine of the notebooks: read as the book reads it, run top to bottom in a fresh
kernel of *this* interpreter with the inline backend) and stored in the book's execution cache,
so the book build that ``make test`` runs next renders it from this execution instead of running
it again (``make test`` fails if the book build executes any notebook).  A failure names the
notebook, the failing cell (index and line in the ``.md`` file), its source and the traceback.
Static checks: text notebooks carry the same jupytext/kernelspec front matter
(:data:`FRONT_MATTER`), hold no outputs, never edit ``sys.path``, write no display equation
Sphinx would break, and glue every figure the book places.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import jupytext
import nbformat
import pytest
from jupyter_client.kernelspec import KernelSpecManager

from conftest import book_execute

REPO_ROOT = book_execute.REPO_ROOT
NOTEBOOK_DIR = book_execute.NOTEBOOK_DIR
NOTEBOOKS = book_execute.NOTEBOOKS
KERNEL_NAME = book_execute.KERNEL_NAME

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

#: A ``$$ ... $$`` display block (Sphinx wraps one with a row break ``\\`` in ``split``).
_DISPLAY_MATH = re.compile(r"^\$\$\n(.*?)^\$\$", re.S | re.M)
#: ``{glue:figure} name`` directives and the names a code cell glues.
_GLUE_FIGURE = re.compile(r"^```\{glue:figure\}\s+(\S+)", re.M)
_GLUED = re.compile(r"\bglue(?:_figure)?\(\s*[\"']([^\"']+)[\"']")
_PATH_HACKS = re.compile(r"\bsys\s*\.\s*path\b|\bsite\s*\.\s*addsitedir\b|\bPYTHONPATH\b")


def execute_notebook(path: Path, **options) -> nbformat.NotebookNode:
    """``book/execute.py``'s execution; a failing cell fails the test with its details."""
    try:
        return book_execute.execute_notebook(path, **options)
    except book_execute.NotebookFailed as exc:
        pytest.fail(str(exc), pytrace=False)


@pytest.mark.notebook
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path):
    execute_notebook(path, book=True)
    assert book_execute.is_stored(path)  # the book build will render this execution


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
