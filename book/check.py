"""Open every page of the built book in headless Chromium, offline, and check what a reader sees.

Usage::

    python book/check.py [HTML_DIR] [--screenshots DIR] [--report FILE]

``HTML_DIR`` defaults to ``book/_build/html``.  The pages are served on 127.0.0.1; every
request to any other host is blocked and reported.  A page fails when

- it asks for anything outside the book (a CDN, a font service, ...);
- a formula is left unrendered: raw ``\\(``, ``\\[``, ``$$`` or ``$x$`` in the rendered text, TeX
  without its delimiters (``t_{exec}``, as a heading's math becomes in a link text), a MathJax
  error node, or a MathJax error on the console; or the page title holds raw TeX;
- an image is missing or broken, or a figure is shrunk to less than 60 % of its size to fit the
  text column (its lettering becomes too small to read);
- a cell output holds a raw Python object repr (``<... at 0x...>``, ``Text(0, 0.5, ...)``), a
  figure as text (``<Figure size 640x480 with 1 Axes>``: not drawn) or a traceback;
- a table row has a different number of cells from its header;
- a file of the book it loads or links to is missing (a 404 from the book's own server, or a
  link to a page or download that is not in the build);
- a page with code cells does not offer its notebook as an ``.ipynb`` download;
- the page scrolls sideways at the 1280 px viewport (on the pages of :data:`FIT_TABLES`, the
  front door, so does any table in its scroll container), or the page with everything it loads
  is larger than :data:`MAX_PAGE_BYTES`;
- an explorer (``cmdlib.plots.explorer``: a ``<script class="cmdlib-explorer">`` manifest beside a
  Bokeh document) draws anything but the stored case of its buttons: every button of every
  control is clicked, then every combination is set through the buttons' models, and after each
  change the columns of every data source (length, sum and index-weighted sum, exactly) and every
  text must be those of the stored case of that combination; any console error while it is
  driven is a problem too.

A full-page screenshot of each page is kept in ``--screenshots`` (a build artefact, not in git).
The browser is Debian's Chromium (``/usr/bin/chromium``, or ``$CHROMIUM``), driven by Playwright;
Playwright's own browser download is never used.  Exit status 0 when every page passes, 1
otherwise (one line per problem), 2 when the book or the browser is missing.
"""

from __future__ import annotations

import argparse
import functools
import http.server
import os
import shutil
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from urllib.parse import unquote, urlsplit

CHROMIUM_FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]

#: A figure displayed below this fraction of its width has lettering too small to read
#: (matplotlib's 10 pt at 100 dpi is about 14 px; at 0.6 it is 8 px).
MIN_FIGURE_SCALE = 0.6

#: Seconds a page may keep requests open after its load event and MathJax.
SETTLE_TIMEOUT = 20.0

#: Pages whose tables must fit the 1280 px viewport, not scroll sideways in their own container: the
#: scoreboard is the book's front door. Other chapters may hold wide data tables (the theme gives
#: each table a scroll container), but no page may scroll sideways as a whole.
FIT_TABLES = ("notebooks/00_scoreboard.html",)

#: Largest page, with everything it loads (images, scripts, styles), in bytes.
MAX_PAGE_BYTES = 8 * 2**20

#: Seconds an explorer may take to show a clicked combination.
EXPLORER_TIMEOUT = 2.0

#: Seconds each combination may take when the check sets every combination in turn (it stops after
#: five that do not show their stored case).
EXPLORER_SWEEP_TIMEOUT = 1.0

#: Pages of Sphinx's own machinery that carry no content of the book.
SKIP_PAGES = {"genindex.html", "search.html", "py-modindex.html"}

#: JavaScript run in each page once it has loaded and MathJax has finished: returns the problems.
PAGE_CHECKS = r"""
async ([MIN_FIGURE_SCALE, fitTables]) => {
  const problems = [];
  // "in 'heading'": the section an element is in, to find it on the page
  const where = (el) => {
    const h = el.closest("section")?.querySelector("h1, h2, h3, h4, h5, h6");
    return h ? ` in '${h.textContent.replace(/#$/, "").trim().slice(0, 60)}'` : "";
  };
  if (window.MathJax && MathJax.startup && MathJax.startup.promise) {
    try { await MathJax.startup.promise; } catch (e) { problems.push("MathJax failed: " + e); }
  }
  const skip = new Set(["SCRIPT", "STYLE", "CODE", "PRE", "TEXTAREA", "NOSCRIPT"]);
  const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
  const raw = [];
  for (let n = walker.nextNode(); n; n = walker.nextNode()) {
    let p = n.parentElement, inside = false;
    while (p) { if (skip.has(p.tagName) || p.tagName.startsWith("MJX-")) { inside = true; break; } p = p.parentElement; }
    if (inside) continue;
    const t = n.textContent;
    // delimiters left in the text, or TeX stripped of them (a title used as link text: "t_{exec}")
    if (/\\\(|\\\[|\$\$|\$[A-Za-z\\{][^$\n]{0,60}\$|[A-Za-z][_^]\{[^{}\s]*\}/.test(t)) raw.push(where(n.parentElement) + ": " + JSON.stringify(t.trim().slice(0, 80)));
  }
  for (const t of raw.slice(0, 5)) problems.push("unrendered formula" + t);
  if (raw.length > 5) problems.push(`... and ${raw.length - 5} more unrendered formulas`);
  for (const e of document.querySelectorAll("mjx-merror, [data-mjx-error]")) {
    if (e.closest("mjx-assistive-mml") || e.parentElement?.closest("mjx-merror, [data-mjx-error]")) continue;  // once per error
    problems.push("MathJax error" + where(e) + ": " + (e.getAttribute("data-mjx-error") || e.textContent).slice(0, 120));
  }
  if (/\\\(|\\\[|\$/.test(document.title)) problems.push("raw TeX in the page title: " + JSON.stringify(document.title));
  for (const img of document.images) {
    const src = (img.getAttribute("src") || "").slice(0, 100);
    if (!img.complete || img.naturalWidth === 0) { problems.push("broken image: " + src); continue; }
    // A figure squeezed into the text column shrinks its lettering with it.
    const intended = Number(img.getAttribute("width")) || img.naturalWidth;
    const shown = img.getBoundingClientRect().width;
    if (shown > 0 && shown < MIN_FIGURE_SCALE * intended)
      problems.push(`figure shown at ${Math.round(100 * shown / intended)}% of its size${where(img)} (text too ` +
                    `small to read; draw it narrower than ${Math.round(shown / MIN_FIGURE_SCALE)} px): ${src}`);
  }
  const repr = /<[A-Za-z_][\w.]* (object )?at 0x[0-9a-fA-F]+>|\b(Text|Line2D|Legend)\([^\n]{0,40}|^\{'[A-Za-z_]+': /m;
  for (const out of document.querySelectorAll(".cell_output, .output")) {
    if (out.parentElement && out.parentElement.closest(".cell_output, .output")) continue;  // counted with its outer output
    const t = out.innerText || "";
    if (/Traceback \(most recent call last\)/.test(t)) problems.push("traceback in an output" + where(out) + ": " + t.slice(0, 100));
    const m = t.match(repr);
    if (m) problems.push("raw object repr in an output" + where(out) + ": " + JSON.stringify(m[0].slice(0, 80)));
    const fig = t.match(/<Figure size \d+x\d+ with \d+ Axes>/);
    if (fig) problems.push("figure shown as text, not drawn (kernel without the inline backend?)" + where(out) + ": " + fig[0]);
  }
  const width = (row) => Array.from(row.cells).reduce((s, c) => s + (c.colSpan || 1), 0);
  if (document.querySelector("div.cell") && !document.querySelector('a[href$=".ipynb"]'))
    problems.push("no .ipynb download of this notebook page");
  document.querySelectorAll("table").forEach((table, i) => {
    const rows = Array.from(table.rows);
    if (!rows.length) return;
    const n = width(rows[0]);
    rows.forEach((row, j) => {
      if (width(row) !== n) problems.push(`table ${i + 1}${where(table)}, row ${j + 1}: ${width(row)} cells, header has ${n}`);
    });
  });
  // sideways scrolling at this viewport: the page itself, or a table in its scroll container
  const page = document.scrollingElement;
  if (page.scrollWidth > page.clientWidth + 1)
    problems.push(`the page scrolls sideways at ${innerWidth} px (${page.scrollWidth} px wide, ${page.clientWidth} px shown)`);
  document.querySelectorAll("table").forEach((table, i) => {
    if (!fitTables) return;
    for (let box = table.parentElement; box && box !== document.body; box = box.parentElement) {
      if (!/(auto|scroll)/.test(getComputedStyle(box).overflowX)) continue;
      if (box.scrollWidth > box.clientWidth + 1)
        problems.push(`table ${i + 1}${where(table)} scrolls sideways at ${innerWidth} px ` +
                      `(${box.scrollWidth} px wide in ${box.clientWidth} px)`);
      break;
    }
  });
  const links = Array.from(document.querySelectorAll("a[href]"), (a) => a.href)
    .filter((h) => h.startsWith(location.origin + "/"));
  return {problems, links};
}
"""


#: JavaScript defining ``window.cmdlibExplorers``: the explorers' manifests on the page, what one of them
#: draws compared with a stored case, and a sweep of every combination through the buttons' models.
EXPLORER_HELPER = r"""
() => {
  const find = (name) => {
    for (const doc of (window.Bokeh ? Bokeh.documents : [])) { const m = doc.get_model_by_name(name); if (m) return m; }
    return null;
  };
  const fp = (a) => { let s1 = 0, s2 = 0; for (let i = 0; i < a.length; i++) { s1 += a[i]; s2 += (i + 1) * a[i]; } return [a.length, s1, s2]; };
  const same = (e, x) => e === x || (e === null && Number.isNaN(x));
  const compare = (m, key) => {
    const c = m.cases[key], out = [];
    if (!c) return [`no stored case ${key}`];
    for (const [n, model] of Object.entries(m.sources)) {
      const src = find(model);
      if (!src) { out.push(`no data source '${model}'`); continue; }
      for (const [col, e] of Object.entries(c.sources[n])) {
        const a = src.get_column(col);
        const f = a ? fp(a) : null;
        if (!f || f[0] !== e[0] || !same(e[1], f[1]) || !same(e[2], f[2]))
          out.push(`'${n}' column '${col}' is not the stored case` + (f ? ` (${f[0]} values, sum ${f[1]}; stored ${e[0]}, ${e[1]})` : " (missing)"));
      }
    }
    for (const [n, [model, attr]] of Object.entries(m.targets)) {
      const t = find(model);
      if (!t) { out.push(`no model '${model}'`); continue; }
      if (t[attr] !== c.texts[n]) out.push(`text '${n}' is ${JSON.stringify(String(t[attr]).slice(0, 80))}, stored ${JSON.stringify(c.texts[n].slice(0, 80))}`);
    }
    return out;
  };
  const manifests = () => Array.from(document.querySelectorAll("script.cmdlib-explorer"), (e) => JSON.parse(e.textContent));
  const ready = () => manifests().every((m) => m.controls.every((c) => find(c.model)));
  // every combination, set through the buttons' models (the callback runs, asynchronously, on each change)
  const sweep = async (m, timeout_ms) => {
    const models = m.controls.map((c) => find(c.model)), out = [];
    const sizes = m.controls.map((c) => c.labels.length);
    const total = sizes.reduce((a, b) => a * b, 1);
    for (let k = 0; k < total; k++) {
      let rest = k;
      const idx = sizes.map(() => 0);
      for (let j = sizes.length - 1; j >= 0; j--) { idx[j] = rest % sizes[j]; rest = Math.floor(rest / sizes[j]); }
      idx.forEach((i, j) => { if (models[j].active !== i) models[j].active = i; });
      const key = idx.map((i, j) => m.controls[j].labels[i]).join("|");
      const deadline = performance.now() + timeout_ms;
      let found = compare(m, key);
      for (let spin = 0; found.length && spin < 50; spin++) {  // the callback's promise settles in microtasks
        await Promise.resolve();
        found = compare(m, key);
      }
      while (found.length && performance.now() < deadline) {
        await new Promise((resolve) => setTimeout(resolve, 10));
        found = compare(m, key);
      }
      for (const p of found) out.push(`${key}: ${p}`);
      if (out.length >= 5) return {problems: out, cases: k + 1};  // broken: no need to wait on every case
    }
    return {problems: out, cases: total};
  };
  window.cmdlibExplorers = {manifests, ready, compare, sweep};
  return manifests().length;
}
"""


def drive_explorers(page) -> tuple[list[str], list[dict]]:
    """Click every button of every explorer on ``page``, then sweep every combination; compare each drawing.

    Returns
    -------
    (problems, stats)
        One problem per drawing that differs from its stored case; per explorer its name, the
        buttons clicked and the combinations compared.
    """
    if not page.evaluate(EXPLORER_HELPER):
        return [], []
    try:
        page.wait_for_function("() => window.cmdlibExplorers.ready()", timeout=1000 * EXPLORER_TIMEOUT)
    except Exception:  # noqa: BLE001 - Playwright's TimeoutError: reported as a problem
        return ["explorer never rendered (no Bokeh document with its controls)"], []
    problems, stats = [], []
    for m in page.evaluate("() => window.cmdlibExplorers.manifests()"):
        name, chosen = m["name"], m["initial"].split("|")
        found = page.evaluate("([m, key]) => window.cmdlibExplorers.compare(m, key)", [m, m["initial"]])
        problems += [f"explorer '{name}' at first ({m['initial']}): {p}" for p in found]
        clicks, failed = 0, 0
        for j, control in enumerate(m["controls"]):
            group = page.locator(f".{control['css']}")
            for label in control["labels"]:
                if failed:  # broken: the drawing did not follow a click; once is enough to say so
                    break
                group.get_by_role("button", name=label, exact=True).click()
                clicks += 1
                chosen[j] = label
                key = "|".join(chosen)
                found = _settled_compare(page, m, key)
                failed += bool(found)
                problems += [f"explorer '{name}' after clicking {control['name']} = {label!r} ({key}): {p}" for p in found]
        swept = {"problems": [], "cases": 0}
        if not failed:
            swept = page.evaluate("([m, t]) => window.cmdlibExplorers.sweep(m, t)", [m, 1000 * EXPLORER_SWEEP_TIMEOUT])
        problems += [f"explorer '{name}', every combination: {p}" for p in swept["problems"]]
        stats.append({"name": name, "clicks": clicks, "cases": swept["cases"],
                      "cases_stored": len(m["cases"])})
    return problems, stats


def _settled_compare(page, manifest: dict, key: str) -> list[str]:
    """The differences of the drawing from the case ``key``, polled until none or :data:`EXPLORER_TIMEOUT`."""
    deadline = time.monotonic() + EXPLORER_TIMEOUT
    while True:
        found = page.evaluate("([m, key]) => window.cmdlibExplorers.compare(m, key)", [manifest, key])
        if not found or time.monotonic() > deadline:
            return found
        page.wait_for_timeout(50)


def _serve(root: Path) -> tuple[http.server.ThreadingHTTPServer, str]:
    handler = functools.partial(_QuietHandler, directory=str(root))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}"


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:  # the report says what matters
        pass


def _is_redirect(path: Path) -> bool:
    return 'http-equiv="refresh"' in path.read_text(errors="replace")[:2000].lower()


def pages(root: Path) -> list[Path]:
    """Every HTML page of the built book, but Sphinx's index and search pages and redirects."""
    return sorted(p for p in root.rglob("*.html")
                  if p.name not in SKIP_PAGES and "_static" not in p.parts and not _is_redirect(p))


def _settle(page, inflight: set, quiet: float = 0.5) -> bool:
    """Wait until no request of ``page`` has been in flight for ``quiet`` seconds.

    Playwright's own ``networkidle`` sometimes never fires on a page whose requests have all
    finished (seen on image-heavy pages in one browser context), so the page's own request
    events are counted instead.  False when requests are still open after ``SETTLE_TIMEOUT``.
    """
    deadline = time.monotonic() + SETTLE_TIMEOUT
    quiet_since = None
    while time.monotonic() < deadline:
        now = time.monotonic()
        if inflight:
            quiet_since = None
        elif quiet_since is None:
            quiet_since = now
        elif now - quiet_since >= quiet:
            return True
        page.wait_for_timeout(100)  # lets Playwright deliver the page's events
    return False


def _missing_links(root: Path, links: list[str]) -> list[str]:
    """The links among ``links`` (absolute URLs on the book's server) to files not in ``root``."""
    missing = []
    for url in dict.fromkeys(links):
        path = unquote(urlsplit(url).path).lstrip("/")
        target = root / path
        if path and not (target.is_file() or (target / "index.html").is_file()):
            missing.append(path)
    return missing


def check_book(root: Path, screenshots: Path | None = None, chromium: str | None = None,
               explorers: dict | None = None) -> dict:
    """Open each page of ``root`` offline in Chromium and collect the problems of each.

    ``chromium`` is the browser executable (Debian's ``/usr/bin/chromium``); Playwright's own
    browser is never used, so a missing executable is an error, not a download.  ``explorers``,
    when given, receives ``{page: [stats of each explorer driven]}`` (:func:`drive_explorers`).

    Returns
    -------
    dict
        ``{page: [problem, ...]}`` for every page (an empty list is a page that passed).
    """
    from playwright.sync_api import sync_playwright

    chromium = chromium or default_chromium()
    if chromium is None or not Path(chromium).is_file():
        raise FileNotFoundError(f"Chromium not found ({chromium or 'chromium'}): apt-get install chromium, "
                                "or set CHROMIUM to the browser executable")
    root = Path(root)
    server, base = _serve(root)
    host = urlsplit(base).netloc
    results: dict[str, list[str]] = {}
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_FLAGS)
            context = browser.new_context(viewport={"width": 1280, "height": 900}, service_workers="block")
            outside: list[str] = []

            def route(r):
                if urlsplit(r.request.url).netloc == host or r.request.url.startswith(("data:", "blob:")):
                    r.continue_()
                else:
                    outside.append(r.request.url)
                    r.abort()

            context.route("**/*", route)
            for path in pages(root):
                rel = path.relative_to(root).as_posix()
                outside.clear()
                results[rel], stats = _check_page(context, root, f"{base}/{rel}", outside, screenshots)
                if explorers is not None and stats:
                    explorers[rel] = stats
            browser.close()
    finally:
        server.shutdown()
    return results


def _check_page(context, root: Path, url: str, outside: list, screenshots: Path | None) -> tuple[list, list]:
    """The problems of one page (and the stats of its explorers): loaded, checked, shot, then driven."""
    page = context.new_page()
    console = []
    page.on("console", lambda m: console.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: console.append(f"page error: {e}"))
    not_found, inflight, loaded = [], set(), []
    page.on("response", lambda r: not_found.append(r.url) if r.status >= 400 else None)
    page.on("request", inflight.add)
    page.on("requestfinished", lambda r: (inflight.discard(r), loaded.append(r.url)))
    page.on("requestfailed", inflight.discard)
    page.goto(url, wait_until="load")
    rel = unquote(urlsplit(url).path).lstrip("/")
    found = page.evaluate(PAGE_CHECKS, [MIN_FIGURE_SCALE, rel in FIT_TABLES])
    problems = list(found["problems"])
    if not _settle(page, inflight):
        problems += [f"still loading after {SETTLE_TIMEOUT:g} s: {r.url}" for r in list(inflight)[:3]]
    size = _loaded_bytes(root, loaded)
    if size > MAX_PAGE_BYTES:
        problems.append(f"the page loads {size / 2**20:.1f} MB, more than {MAX_PAGE_BYTES / 2**20:g} MB")
    problems += [f"console error: {c[:160]}" for c in console
                 if "MathJax" in c or "page error" in c or "Failed to load" in c]
    if screenshots is not None:
        shot = screenshots / (rel.replace("/", "__").removesuffix(".html") + ".png")
        shot.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(shot), full_page=True)
    console.clear()
    driven, stats = drive_explorers(page)
    problems += driven + [f"console error while driving an explorer: {c[:160]}" for c in console]
    problems += [f"request outside the book: {u}" for u in dict.fromkeys(outside)]
    problems += [f"missing file: {urlsplit(u).path}" for u in dict.fromkeys(not_found)]
    problems += [f"link to a missing file: {f}" for f in _missing_links(root, found["links"])]
    page.close()
    return _counted(problems), stats


def _loaded_bytes(root: Path, urls: list[str]) -> int:
    """Bytes of the book's files behind ``urls`` (each once): what a reader downloads for the page."""
    total = 0
    for url in dict.fromkeys(urls):
        path = root / unquote(urlsplit(url).path).lstrip("/")
        if path.is_dir():
            path = path / "index.html"
        total += path.stat().st_size if path.is_file() else 0
    return total


def _counted(problems: list[str]) -> list[str]:
    """Each problem once, in order, with ``(N times)`` when it occurred more than once."""
    counts = Counter(problems)
    return [p if counts[p] == 1 else f"{p} ({counts[p]} times)" for p in counts]


def default_chromium() -> str | None:
    """``$CHROMIUM``, else ``chromium`` (or ``chromium-browser``) on ``PATH``, else ``None``."""
    return os.environ.get("CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")


def main(argv=None) -> int:
    """Command line: check the book, print one line per problem, exit 0 / 1 / 2."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("html", nargs="?", type=Path, default=Path("book/_build/html"))
    parser.add_argument("--screenshots", type=Path, default=None, help="folder for one PNG per page")
    parser.add_argument("--report", type=Path, default=None, help="write {page: [problems]} as JSON")
    args = parser.parse_args(argv)
    if not (args.html / "index.html").is_file():
        print(f"book check: error: no built book at {args.html} (run make book)", file=sys.stderr)
        return 2
    chromium = default_chromium()
    if chromium is None:
        print("book check: error: Chromium not found (apt-get install chromium, or set CHROMIUM)", file=sys.stderr)
        return 2
    explorers: dict = {}
    t0 = time.monotonic()
    results = check_book(args.html, args.screenshots, chromium, explorers=explorers)
    if args.report is not None:
        from cmdlib.report import write_json  # atomic: a report is never half-written

        args.report.parent.mkdir(parents=True, exist_ok=True)
        write_json(args.report, results)
    bad = {p: v for p, v in results.items() if v}
    for page, problems in bad.items():
        for problem in problems:
            print(f"{page}: {problem}")
    for page, stats in explorers.items():
        for e in stats:
            print(f"{page}: explorer '{e['name']}': {e['clicks']} buttons clicked, {e['cases']} combinations "
                  f"compared ({e['cases_stored']} stored)")
    print(f"book check: {len(results) - len(bad)} of {len(results)} pages passed in {time.monotonic() - t0:.0f} s"
          + (f"; screenshots in {args.screenshots}" if args.screenshots else ""))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
