"""Sphinx extension for the cmdlib book: pages that read well offline.

Loaded from ``book/_config.yml`` (``sphinx.local_extensions``).  It does what the stock
Jupyter Book 1.x build does not:

- **Executed notebook downloads.**  Each notebook page's download menu offers the page as an
  executed ``.ipynb`` (the MyST source with the outputs of the build's execution cache), written
  to ``_sources/<page>.ipynb`` beside the ``.md`` source.  sphinx-book-theme only offers the
  ``.ipynb`` when a Binder/JupyterHub launch button is configured, and myst-nb's
  ``jupyter_execute/`` copy has no outputs when the notebook came from the cache.
- **Page titles without TeX.**  A heading with math (``# Timing: $t_{exec}$``) renders through
  MathJax in the page, but the browser's title bar (and the theme's print-only heading) shows
  plain text: there the math is turned into readable text (``t_exec``, Greek letters and
  operators as Unicode) instead of TeX source; so does the text of a link to the page
  (``{doc}`04_timing```), which Sphinx takes from the title with the TeX left in.
- **Tables that fit.**  ``static/offline_book.css`` sets tables in slightly smaller type with
  tighter cells, so a table of six to eight columns fits the text column instead of scrolling.
- **The paper's figures under the paper's numbers.**  A figure whose caption begins with the
  paper's figure number ("Fig. 4 of the paper, reproduced: ...", or "The paper's Fig. 12 ...") is
  named by that caption alone: it takes no book number ("Figure 6: The paper's Fig. 4" would
  contradict itself), and the book's own figures are numbered 1, 2, ... without them
  (:func:`renumber_figures`).  Refer to such a figure with ``{ref}`` (a ``{numref}`` finds no number).
- **Each script once.**  Sphinx 7 repeats inline scripts that an extension adds after the
  builder started (``app.add_js_file(None, body=...)``); repeated ``const`` declarations are
  page errors, so duplicates are dropped from every page.
"""

from __future__ import annotations

import html
import re
from pathlib import Path

import nbformat
from docutils import nodes
from docutils.utils.math import tex2unichar
from sphinx.application import Sphinx
from sphinx.util import logging

logger = logging.getLogger(__name__)

#: TeX command name -> Unicode character (Greek letters, operators, relations, ...).
_TEX_SYMBOLS: dict[str, str] = {}
for _table in ("mathalpha", "mathord", "mathbin", "mathrel", "mathop", "mathpunct", "space"):
    _TEX_SYMBOLS.update(getattr(tex2unichar, _table))
_TEX_SYMBOLS.update({"dot": "", "ldots": "…", "cdots": "⋯", ",": " ", ";": " ", "quad": " ", "!": ""})

#: The start of a caption that names one of the paper's figures as the figure's subject.
PAPER_FIGURE = re.compile(r"^(Fig\. \d+ of the paper|The paper[’']s Figs?\. \d+)")

_MATH_SPAN = re.compile(r'<span class="math[^"]*">(.*?)</span>', re.DOTALL)
_INLINE_MATH = re.compile(r"\\\((.*?)\\\)", re.DOTALL)


def tex_to_text(tex: str) -> str:
    r"""Readable plain text for a short TeX formula (for a title bar, not for typesetting).

    >>> tex_to_text(r"t_{exec}")
    't_exec'
    >>> tex_to_text(r"n_c = 28, \theta_p \le \pi")
    'n_c = 28, θ_p ≤ π'
    """
    text = re.sub(r"\\(?:mathrm|mathbf|mathit|text|operatorname|boldsymbol)\s*\{([^{}]*)\}", r"\1", tex)
    text = re.sub(r"\\([A-Za-z]+|[,;!])", lambda m: _TEX_SYMBOLS.get(m.group(1), m.group(1)), text)
    text = re.sub(r"([_^])\{([^{}]*)\}", r"\1\2", text)
    return re.sub(r"\s+", " ", text.replace("{", "").replace("}", "")).strip()


def plain_title(title: str) -> str:
    r"""A page title (HTML, as Sphinx renders the first heading) with its math as plain text.

    >>> plain_title('Timing: <span class="math notranslate nohighlight">\\(t_{exec}\\)</span>')
    'Timing: t_exec'
    """
    title = _MATH_SPAN.sub(lambda m: html.unescape(m.group(1)), title)
    return _INLINE_MATH.sub(lambda m: html.escape(tex_to_text(m.group(1)), quote=False), title)


def executed_notebook(app: Sphinx, docname: str) -> nbformat.NotebookNode:
    """The notebook of ``docname`` with the outputs of this build's execution.

    Read from the source like myst-nb reads it, then merged with the matching executed notebook
    in the jupyter-cache (execution mode ``cache``); otherwise myst-nb's ``jupyter_execute`` copy.
    """
    from myst_nb.core.read import create_nb_reader

    source = Path(app.env.doc2path(docname))
    text = source.read_text(encoding="utf8")
    nb_config = app.env.mystnb_config
    reader = create_nb_reader(str(source), app.env.myst_config, nb_config, text)
    notebook = reader.read(text)
    if nb_config.execution_mode == "cache" and Path(nb_config.execution_cache_path).is_dir():
        from jupyter_cache import get_cache

        try:
            _, notebook = get_cache(nb_config.execution_cache_path).merge_match_into_notebook(notebook)
        except KeyError:
            logger.warning(f"[offline_book] no executed copy of {docname} in the execution cache")
    else:
        executed = Path(nb_config.output_folder, *docname.split("/")).with_suffix(".ipynb")
        if executed.is_file():
            notebook = nbformat.read(executed, as_version=4)
    notebook.metadata.pop("source_map", None)  # myst-nb's bookkeeping, not part of the notebook
    return notebook


def _add_ipynb_download(app: Sphinx, pagename: str, templatename, context: dict, doctree) -> None:
    if doctree is None or "kernelspec" not in app.env.metadata.get(pagename, {}):
        return
    target = Path(app.outdir, "_sources", *pagename.split("/")).with_suffix(".ipynb")
    target.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(executed_notebook(app, pagename), target)
    context["ipynb_source"] = pagename + ".ipynb"  # read by sphinx-book-theme's download menu


def _fix_title_and_scripts(app: Sphinx, pagename: str, templatename, context: dict, doctree) -> None:
    if context.get("title"):
        context["title"] = plain_title(context["title"])
        # sphinx-book-theme's print-only heading: the title's text, which keeps the bare TeX
        text = html.unescape(re.sub(r"<[^>]+>", "", context["title"]))
        context["pagetitle"] = html.escape(text, quote=False)
    scripts = context.get("script_files")
    if scripts:
        seen, unique = set(), []
        for script in scripts:
            key = (str(script) or "", tuple(sorted(getattr(script, "attributes", {}).items())))
            if key not in seen:
                seen.add(key)
                unique.append(script)
        scripts[:] = unique


def renumber_figures(fignumbers: dict, unnumbered: dict) -> dict:
    """Sphinx's figure numbers (``{doc: {"figure": {id: (..., n)}}}``) without the figures of
    ``unnumbered`` (``{doc: set of ids}``), the others numbered 1, 2, ... in their order (per prefix).

    >>> renumber_figures({"a": {"figure": {"f1": (1,), "f2": (2,)}}, "b": {"figure": {"f3": (3,)}}},
    ...                  {"a": {"f2"}})
    {'a': {'figure': {'f1': (1,)}}, 'b': {'figure': {'f3': (2,)}}}
    """
    out = {doc: {kind: dict(ids) for kind, ids in kinds.items()} for doc, kinds in fignumbers.items()}
    figures = sorted((tuple(n), doc, fid) for doc, kinds in fignumbers.items()
                     for fid, n in kinds.get("figure", {}).items())
    counters: dict[tuple, int] = {}
    for number, doc, fid in figures:
        if fid in unnumbered.get(doc, ()):
            del out[doc]["figure"][fid]
            continue
        prefix = number[:-1]
        counters[prefix] = counters.get(prefix, 0) + 1
        out[doc]["figure"][fid] = prefix + (counters[prefix],)
    return out


def _collect_paper_figures(app: Sphinx, doctree) -> None:
    found = set()
    for figure in doctree.findall(nodes.figure):
        caption = next(iter(figure.findall(nodes.caption)), None)
        if caption is not None and figure["ids"] and PAPER_FIGURE.match(caption.astext()):
            found.add(figure["ids"][0])
    _paper_figures(app.env)[app.env.docname] = found


def _paper_figures(env) -> dict:
    if not hasattr(env, "cmdlib_paper_figures"):
        env.cmdlib_paper_figures = {}
    return env.cmdlib_paper_figures


def _purge_paper_figures(app: Sphinx, env, docname: str) -> None:
    _paper_figures(env).pop(docname, None)


def _merge_paper_figures(app: Sphinx, env, docnames, other) -> None:
    _paper_figures(env).update({d: f for d, f in _paper_figures(other).items() if d in docnames})


def _renumber(app: Sphinx, env) -> list:
    env.toc_fignumbers = renumber_figures(env.toc_fignumbers, _paper_figures(env))
    return []


def _plain_link_titles(app: Sphinx, doctree) -> None:
    """The page's title as links to it show it (Sphinx's copy of the heading): math as plain text."""
    for store in (app.env.titles, app.env.longtitles):
        title = store.get(app.env.docname)
        for math in list(title.findall(nodes.math)) if title is not None else ():
            math.replace_self(nodes.Text(tex_to_text(math.astext())))


def _add_static_path(app: Sphinx) -> None:
    app.config.html_static_path.append(str(Path(__file__).parent / "static"))


def setup(app: Sphinx) -> dict:
    app.connect("builder-inited", _add_static_path)
    app.add_css_file("offline_book.css")
    # before sphinx-book-theme builds its header buttons (priority 501)
    app.connect("html-page-context", _add_ipynb_download, priority=400)
    app.connect("html-page-context", _fix_title_and_scripts, priority=900)
    app.connect("doctree-read", _collect_paper_figures)
    app.connect("doctree-read", _plain_link_titles, priority=900)  # after Sphinx's title collector
    app.connect("env-purge-doc", _purge_paper_figures)
    app.connect("env-merge-info", _merge_paper_figures)
    # after Sphinx's own numbering (the toctree collector's handler, priority 500)
    app.connect("env-get-updated", _renumber, priority=900)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
