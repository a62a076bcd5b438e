"""Deferred imports: the one place where cmdlib imports its own modules by name.

``import cmdlib`` and the command line's argument parsing must not load numpy, scipy,
python-control or cvxpy (slow to import) before anything needs them.  The front
door (:mod:`cmdlib`) resolves its names on first use through :func:`attach` (PEP 562); the
command line reaches a subcommand, and a subcommand the library, through :func:`module`
stand-ins that import the module when an attribute is first read.

Both take the module names as string literals, and ``tests/test_layering.py`` reads them as
imports of the module they appear in: a deferred import obeys the layers like any other.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["attach", "module"]


def attach(package: str, names: Mapping[str, str]) -> tuple[Callable[[str], Any], Callable[[], list]]:
    """Module-level ``__getattr__`` and ``__dir__`` of a package whose names live in its modules.

    ``names`` maps each public name to ``"module:attribute"`` (the name is that attribute of the
    module) or ``"module"`` (the name is the module itself).  A resolved name is stored in the
    package's namespace, so it is looked up once.  Assign the two functions at the package's
    top level.
    """
    names = dict(names)

    def __getattr__(name: str) -> Any:
        target = names.get(name)
        if target is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module_name, _, attribute = target.partition(":")
        value = importlib.import_module(module_name)
        if attribute:
            value = getattr(value, attribute)
        setattr(importlib.import_module(package), name, value)
        return value

    def __dir__() -> list:
        return sorted(set(vars(importlib.import_module(package))) | set(names))

    return __getattr__, __dir__


class _Deferred:
    """Stand-in for a module, imported when one of its attributes is first read."""

    __slots__ = ("_name",)

    def __init__(self, name: str) -> None:
        object.__setattr__(self, "_name", name)

    def __getattr__(self, attribute: str) -> Any:
        return getattr(importlib.import_module(self._name), attribute)

    def __setattr__(self, attribute: str, value: Any) -> None:
        setattr(importlib.import_module(self._name), attribute, value)

    def __repr__(self) -> str:
        return f"<deferred module {self._name!r}>"


def module(name: str) -> Any:
    """A stand-in for the module ``name`` that imports it when an attribute is first read.

    Assign it at the top of a module (``closedloop = lazy.module("cmdlib.closedloop")``) and use
    it like the module; ``monkeypatch.setattr(stand_in, name, value)`` patches the real module.
    ``name`` is absolute; the stand-in is not a module object (``isinstance(x, types.ModuleType)``
    is false).
    """
    return _Deferred(name)
