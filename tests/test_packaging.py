"""Project shape: single-sourced dependencies, required paths, build entry points."""

from __future__ import annotations

import os
import re
import subprocess
import tomllib
from pathlib import Path

import yaml

REPO_ROOT = Path(__file__).resolve().parent.parent

REQUIRED_DIRS = ["book", "notebooks", "cmdlib", "data", "tests"]
REQUIRED_FILES = ["environment.yml", "README.md", "pyproject.toml", "Makefile", ".ci/run", "data/README.md"]
MAKE_TARGETS = ["install", "test", "book", "book-check", "lab", "cache", "clean"]
CONDA_ONLY = {"python", "pip"}  # environment plumbing, not in pyproject
PIP_TO_CONDA: dict[str, str] = {}  # PyPI name -> conda-forge name, where they differ

_REQ = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(?:\[[^\]]*\])?\s*(.*?)\s*$")


def _normalise(name: str) -> str:
    """PEP 503 normalised project name."""
    return re.sub(r"[-_.]+", "-", name).lower()


def _parse(requirement: str) -> tuple[str, str]:
    """(normalised name, specifier without spaces) of a pip or conda requirement."""
    match = _REQ.match(requirement.split(";")[0])
    assert match, f"cannot parse requirement {requirement!r}"
    name, spec = match.groups()
    spec = spec.replace(" ", "")
    if spec.startswith("=") and not spec.startswith("=="):
        spec = "=" + spec  # conda's single '=' pin means '=='
    return _normalise(name), spec


def _pyproject_requirements() -> dict[str, str]:
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]
    requirements = list(project["dependencies"])
    extras = project["optional-dependencies"]
    for extra in ("test", "book"):
        requirements += extras[extra]
    out: dict[str, str] = {}
    for requirement in requirements:
        name, spec = _parse(requirement)
        assert out.get(name, spec) == spec, f"{name} has two specifiers in pyproject.toml"
        out[PIP_TO_CONDA.get(name, name)] = spec
    return out


def _environment_requirements() -> tuple[dict[str, str], dict]:
    env = yaml.safe_load((REPO_ROOT / "environment.yml").read_text())
    out: dict[str, str] = {}
    pip_section: list[str] = []
    for entry in env["dependencies"]:
        if isinstance(entry, dict):
            pip_section += entry["pip"]
            continue
        name, spec = _parse(entry)
        out[name] = spec
    for entry in pip_section:
        if entry.replace(" ", "") in {"-e.", "-e.[test,book]", "."}:
            continue
        name, spec = _parse(entry)
        assert name not in out, f"{name} listed twice in environment.yml"
        out[name] = spec
    return out, env


def test_pyproject_and_environment_list_the_same_packages():
    pyproject = _pyproject_requirements()
    environment, env = _environment_requirements()
    for name in CONDA_ONLY:
        environment.pop(name, None)
    only_pyproject = sorted(set(pyproject) - set(environment))
    only_environment = sorted(set(environment) - set(pyproject))
    assert not only_pyproject and not only_environment, (
        f"only in pyproject.toml: {only_pyproject}; only in environment.yml: {only_environment}"
    )
    different = {n: (pyproject[n], environment[n]) for n in pyproject if pyproject[n] != environment[n]}
    assert not different, f"version specifiers differ (pyproject, environment): {different}"


def test_environment_is_conda_forge_python_311_with_the_package():
    env = yaml.safe_load((REPO_ROOT / "environment.yml").read_text())
    assert env["channels"] == ["conda-forge"]
    plain = [d.replace(" ", "") for d in env["dependencies"] if isinstance(d, str)]
    assert "python=3.11" in plain and "pip" in plain
    pip_section = next(d["pip"] for d in env["dependencies"] if isinstance(d, dict))
    assert any(entry.replace(" ", "").startswith("-e.") for entry in pip_section)


def test_python_requirement_and_jupyter_book_major():
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]
    assert project["requires-python"] == ">=3.11"
    book = dict(_parse(r) for r in project["optional-dependencies"]["book"])
    assert book["jupyter-book"].endswith("<2"), "the book needs Jupyter Book 1.x (2.x downloads its theme)"


def test_required_paths_exist():
    missing = [d for d in REQUIRED_DIRS if not (REPO_ROOT / d).is_dir()]
    missing += [f for f in REQUIRED_FILES if not (REPO_ROOT / f).is_file()]
    assert not missing, f"missing top-level paths: {missing}"


def test_ci_script_runs_make_test_strictly():
    script = REPO_ROOT / ".ci" / "run"
    text = script.read_text()
    assert text.startswith("#!/usr/bin/env bash") or text.startswith("#!/bin/bash")
    assert "set -euo pipefail" in text
    assert re.search(r"^\s*make\b.*\btest\b", text, re.MULTILINE)
    assert os.access(script, os.X_OK), ".ci/run must be executable"


def test_makefile_has_the_documented_targets():
    text = (REPO_ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([A-Za-z][A-Za-z0-9_-]*)\s*:(?!=)", text, re.MULTILINE))
    assert set(MAKE_TARGETS) <= targets, f"missing make targets: {sorted(set(MAKE_TARGETS) - targets)}"
    phony = set(" ".join(re.findall(r"^\.PHONY\s*:(.*)$", text, re.MULTILINE)).split())
    assert set(MAKE_TARGETS) <= phony


def _toc_files(toc: dict) -> list[str]:
    files = [toc["root"]]
    stack = list(toc.get("parts", [])) + [{"chapters": toc.get("chapters", [])}]
    while stack:
        node = stack.pop()
        for key in ("chapters", "sections"):
            for entry in node.get(key, []):
                if "file" in entry:
                    files.append(entry["file"])
                stack.append(entry)
    return files


def test_book_toc_lists_existing_files_and_every_notebook():
    toc = yaml.safe_load((REPO_ROOT / "book" / "_toc.yml").read_text())
    assert toc["format"] == "jb-book"
    files = _toc_files(toc)
    missing = [f for f in files if not (REPO_ROOT / f"{f}.md").is_file()]
    assert not missing, f"book/_toc.yml lists files that do not exist: {missing}"
    notebooks = {f"notebooks/{p.stem}" for p in (REPO_ROOT / "notebooks").glob("*.md")}
    absent = sorted(notebooks - set(files))
    assert not absent, f"notebooks missing from book/_toc.yml (they would not be built): {absent}"


def test_book_config_is_strict_and_offline():
    config = yaml.safe_load((REPO_ROOT / "book" / "_config.yml").read_text())
    execute = config["execute"]
    assert execute["execute_notebooks"] == "cache"
    assert execute["raise_on_error"] is True and execute["allow_errors"] is False
    assert config["only_build_toc_files"] is True
    for pattern in (".venv", "data", "tests", "cmdlib", "README.md"):
        assert pattern in config["exclude_patterns"], pattern
    assert not any(config.get("launch_buttons", {}).get(k) for k in ("binderhub_url", "jupyterhub_url", "colab_url", "thebe"))
    html = config.get("html", {})
    assert not any(html.get(k) for k in ("use_repository_button", "use_issues_button", "use_edit_page_button"))


def test_book_serves_mathjax_and_loads_nothing_from_outside():
    config = yaml.safe_load((REPO_ROOT / "book" / "_config.yml").read_text())
    sphinx = config["sphinx"]["config"]
    extensions = sphinx["extensions"]
    assert "sphinx-mathjax-offline" in extensions and "offline_book" in extensions
    assert "sphinx_thebe" not in extensions, "sphinx_thebe puts a CDN URL (and a page error) on every page"
    assert "://" not in sphinx["mathjax_path"], "MathJax must be served from the build"
    assert sphinx["nb_ipywidgets_js"] == {}, "no widget manager or require.js from a CDN"
    assert sphinx["intersphinx_mapping"] == {}
    local = config["sphinx"]["local_extensions"]
    assert (REPO_ROOT / "book" / local["offline_book"] / "offline_book.py").is_file()
    extras = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert "sphinx-mathjax-offline" in {_parse(r)[0] for r in extras["book"]}
    assert "playwright" in {_parse(r)[0] for r in extras["test"]}


def test_make_test_ends_with_the_book_check():
    text = (REPO_ROOT / "Makefile").read_text()
    recipe = re.search(r"^test:.*\n((?:\t.*\n)+)", text, re.MULTILINE).group(1).splitlines()
    assert "pytest" in recipe[0] and "$(MAKE) --no-print-directory book-check" in "\n".join(recipe[1:]), recipe
    # dry runs: the whole `make test` ends with the browser check, a selection of tests skips the book
    dry = lambda *extra: subprocess.run(["make", "-n", "test", *extra], cwd=REPO_ROOT, capture_output=True,  # noqa: E731
                                        text=True, timeout=60).stdout
    assert "book/check.py" in dry()
    assert "book/check.py" not in dry("PYTEST_ARGS=-k packaging")
    check = re.search(r"^book-check:\s*book\b.*\n((?:\t.*\n)+)", text, re.MULTILINE)
    assert check, "book-check must build the book first"
    assert re.search(r"book/check\.py .*--screenshots .*--report", check.group(1))
    assert "book/_build/" in (REPO_ROOT / ".gitignore").read_text().split(), "screenshots are build artefacts"


def test_ci_installs_chromium_only_when_missing():
    text = (REPO_ROOT / ".ci" / "run").read_text()
    assert re.search(r"\[ -x .*chromium.*\] \|\| missing\+=\(chromium\)", text)
    assert "apt-get install" in text and "apt-get update" in text
