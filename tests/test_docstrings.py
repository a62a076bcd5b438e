"""Every public module, function, class and method of cmdlib has a docstring.

Modules are discovered with :func:`pkgutil.walk_packages`, so new modules are
checked as soon as they exist.  "Public" means a name not starting with ``_``
that is defined in the module itself (re-exports are checked where they are
defined).  For public classes, public methods and properties defined in the
class body are checked too.  A dataclass's auto-generated ``__doc__`` (its
signature) does not count as a docstring.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil

import pytest

import cmdlib


def _module_names() -> list[str]:
    names = [cmdlib.__name__]
    for info in pkgutil.walk_packages(cmdlib.__path__, prefix=f"{cmdlib.__name__}."):
        if info.name.rsplit(".", 1)[-1] == "__main__":
            continue  # an entry point, not API; importing it may run the CLI
        names.append(info.name)
    return sorted(names)


def _own_doc(obj: object) -> str:
    """The docstring written for ``obj`` itself (not inherited, not generated)."""
    doc = obj.__dict__.get("__doc__") if isinstance(obj, type) else getattr(obj, "__doc__", None)
    if not isinstance(doc, str):
        return ""
    if isinstance(obj, type) and dataclasses.is_dataclass(obj):
        try:
            generated = obj.__name__ + str(inspect.signature(obj)).replace(" -> None", "")
        except (TypeError, ValueError):
            generated = None
        if doc == generated:
            return ""
    return doc.strip()


def _missing_docstrings(module) -> list[str]:
    missing = []
    if not _own_doc(module):
        missing.append(f"{module.__name__} (module)")
    for name, obj in vars(module).items():
        if name.startswith("_"):
            continue
        if not (inspect.isfunction(obj) or inspect.isclass(obj)):
            continue
        if getattr(obj, "__module__", None) != module.__name__:
            continue
        if not _own_doc(obj):
            missing.append(f"{module.__name__}.{name}")
        if inspect.isclass(obj):
            for attr, member in vars(obj).items():
                if attr.startswith("_"):
                    continue
                if isinstance(member, (staticmethod, classmethod)):
                    member = member.__func__
                if isinstance(member, property):
                    member = member.fget
                if inspect.isfunction(member) and not _own_doc(member):
                    missing.append(f"{module.__name__}.{name}.{attr}")
    return missing


MODULES = _module_names()


@pytest.mark.parametrize("module_name", MODULES)
def test_public_objects_have_docstrings(module_name):
    module = importlib.import_module(module_name)
    missing = _missing_docstrings(module)
    assert not missing, "missing docstrings:\n  " + "\n  ".join(missing)


def test_checker_sees_missing_docstrings():
    import types

    module = types.ModuleType("cmdlib_probe", "A probe module.")

    def documented():
        """Has one."""

    def undocumented():
        pass

    @dataclasses.dataclass(frozen=True)
    class Plain:
        a: int = 1

    class WithMethod:
        """Documented class."""

        def method(self):
            pass

        @property
        def value(self):
            return 1

    for obj in (documented, undocumented, Plain, WithMethod):
        obj.__module__ = module.__name__
        setattr(module, obj.__name__, obj)
    assert sorted(_missing_docstrings(module)) == [
        "cmdlib_probe.Plain",
        "cmdlib_probe.WithMethod.method",
        "cmdlib_probe.WithMethod.value",
        "cmdlib_probe.undocumented",
    ]


# --------------------------------------------------------------------------- examples in the front door
#: The front-door objects whose numpydoc ``Examples`` the suite runs (each example is fast: the
#: designs come from the cache).
FRONT_DOOR = {
    "cmdlib.params": ["RobotParams"],
    "cmdlib.controller.settings": ["paper_settings"],
    "cmdlib.controller.design": ["design_controller"],
    "cmdlib.controller.online": ["DualModeMPC"],
    "cmdlib.closedloop.loop": ["simulate"],
    "cmdlib.closedloop.scenarios": ["run_scenario", "get_scenario"],
}


@pytest.mark.parametrize("module_name", sorted(FRONT_DOOR))
def test_front_door_examples_run(module_name):
    import doctest

    module = importlib.import_module(module_name)
    for name in FRONT_DOOR[module_name]:
        assert "Examples\n" in inspect.getdoc(getattr(module, name)), f"{module_name}.{name} has no Examples"
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, report=True)
    assert result.attempted >= 2 * len(FRONT_DOOR[module_name]) and result.failed == 0, result
